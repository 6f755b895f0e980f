//! The block schedule of the in-place steps: in which order one thread runs the contact
//! and integration stages of its chunks so that a step needs one barrier.

/// The order in which one thread of the in-place steps works through its block of chunks
/// (`Dem::in_place_steps`), fixed until the next rebuild.
///
/// A chunk's integration overwrites its particles, so it waits for the contact stages of
/// the chunk and of its sources (the lower chunks whose lists reach into it, the only other
/// readers). Chunks whose sources are all in the block are integrated on this thread as
/// soon as those are done, while their particles are in cache; the block's *leftovers*,
/// with sources in lower blocks, wait for those blocks' *boundary* chunks (sources of a
/// higher block's chunk), which each thread therefore runs first and then publishes. So a
/// step needs one barrier (for the largest speed), and a thread hands its neighbour what
/// it needs early in the step instead of at a second barrier at its end.
#[derive(Debug)]
pub(super) struct BlockSchedule {
    /// the block's chunks in the order of their contact stages: boundary chunks first
    pub(super) order: Vec<usize>,
    /// how many of `order` are boundary chunks
    pub(super) boundary: usize,
    /// (k, chunk): integrate the chunk once the contact stage `order[k]` is done, by k
    pub(super) fused: Vec<(usize, usize)>,
    /// the block's chunks integrated after the lower blocks' boundary stages
    pub(super) leftovers: Vec<usize>,
}

impl BlockSchedule {
    /// The schedule of the chunks `mine` out of `n_chunks` (blocks ascend with the thread
    /// index, and sources are lower chunks, so only higher blocks read this one).
    pub(super) fn of_block<'s>(
        mine: std::ops::Range<usize>,
        n_chunks: usize,
        sources: impl Fn(usize) -> &'s [u32],
    ) -> Self {
        let local = |ci: usize| mine.contains(&ci).then(|| ci - mine.start);
        let mut is_boundary = vec![false; mine.len()];
        for ci in mine.end..n_chunks {
            for &s in sources(ci) {
                if let Some(k) = local(s as usize) {
                    is_boundary[k] = true;
                }
            }
        }
        let mut order: Vec<usize> = mine.clone().filter(|&ci| is_boundary[ci - mine.start]).collect();
        let boundary = order.len();
        order.extend(mine.clone().filter(|&ci| !is_boundary[ci - mine.start]));
        let mut position = vec![0usize; mine.len()];
        for (k, &ci) in order.iter().enumerate() {
            position[ci - mine.start] = k;
        }
        let mut fused = Vec::new();
        let mut leftovers = Vec::new();
        for ci in mine.clone() {
            let mut at = Some(position[ci - mine.start]);
            for &s in sources(ci) {
                at = match (at, local(s as usize)) {
                    (Some(a), Some(k)) => Some(a.max(position[k])),
                    _ => None,
                };
            }
            match at {
                Some(k) => fused.push((k, ci)),
                None => leftovers.push(ci),
            }
        }
        fused.sort_unstable();
        Self { order, boundary, fused, leftovers }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sources of a toy list of 12 chunks: each chunk gathers from the two below it, and
    /// the two highest also from chunk 0 (a periodic wrap).
    pub(super) fn toy_sources() -> Vec<Vec<u32>> {
        (0..12u32)
            .map(|c| {
                let mut s: Vec<u32> = (c.saturating_sub(2)..c).collect();
                if c >= 10 {
                    s.insert(0, 0);
                    s.dedup();
                }
                s
            })
            .collect()
    }

    /// Every block's schedule keeps the rule that lets the steps run in place: a chunk is
    /// integrated only after its own contact stage and those of all its sources, on this
    /// thread (fused, after the last of them in the order) or after the lower blocks'
    /// boundary stages (leftovers: exactly the chunks with a source below the block); the
    /// boundary chunks, run first, are exactly those a higher block gathers from.
    #[test]
    pub(super) fn block_schedules_integrate_after_every_reader() {
        let sources = toy_sources();
        let src = |ci: usize| sources[ci].as_slice();
        for bounds in [vec![0, 12], vec![0, 6, 12], vec![0, 4, 8, 12], vec![0, 3, 3, 12]] {
            for t in 0..bounds.len() - 1 {
                let mine = bounds[t]..bounds[t + 1];
                let s = BlockSchedule::of_block(mine.clone(), 12, src);
                let mut sorted = s.order.clone();
                sorted.sort_unstable();
                assert_eq!(sorted, mine.clone().collect::<Vec<_>>(), "order is the block");
                for (k, &ci) in s.order.iter().enumerate() {
                    let read_above = (mine.end..12).any(|c| sources[c].contains(&(ci as u32)));
                    assert_eq!(k < s.boundary, read_above, "chunk {ci} of block {mine:?}");
                }
                let position = |ci: usize| s.order.iter().position(|&c| c == ci).unwrap();
                let mut integrated: Vec<usize> = s.leftovers.clone();
                for &(k, ci) in &s.fused {
                    assert!(sources[ci].iter().all(|&x| mine.contains(&(x as usize))), "fused {ci} reads below");
                    let last_reader = sources[ci].iter().map(|&x| position(x as usize)).fold(position(ci), usize::max);
                    assert_eq!(k, last_reader, "chunk {ci} integrated right after its last reader");
                    integrated.push(ci);
                }
                for &ci in &s.leftovers {
                    assert!(sources[ci].iter().any(|&x| (x as usize) < mine.start), "leftover {ci}");
                }
                assert!(s.fused.windows(2).all(|w| w[0].0 <= w[1].0), "fused by stage");
                integrated.sort_unstable();
                assert_eq!(integrated, mine.collect::<Vec<_>>(), "each chunk integrated once");
            }
        }
        // one thread: no boundary, no leftovers
        let s = BlockSchedule::of_block(0..12, 12, src);
        assert_eq!((s.boundary, s.leftovers.len()), (0, 0));
    }
}
