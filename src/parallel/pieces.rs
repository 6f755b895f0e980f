//! Checkpoints over processes written in parallel: one file per process and an index.
//!
//! Each process writes the particles it owns (with whatever travels with them) to its own
//! piece, `DIR/checkpoint_STEP_pRANK.bin` (sealed, atomic), at the same time as the others;
//! no particle passes through rank 0. Once every piece is on disk, rank 0 replaces the index
//! `DIR/checkpoint.bin` (sealed, atomic), which names the pieces with their particle counts
//! and the span of heights (y) their particles occupy, and only then removes the pieces of
//! older checkpoints. A run ended between the two writes leaves the previous index and its
//! pieces whole: the new pieces are not named by anything and go at the next checkpoint.
//!
//! Any number of processes resumes it: each reads the index and only the pieces whose
//! particles can belong to its slab or to its neighbours' (those it owns or takes as
//! ghosts), so a resume reads each particle on about three processes, not on all.

use super::{Communicator, ProcessGrid};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One process's piece as the index names it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    /// file name inside the run folder
    pub file: String,
    pub particles: usize,
    /// lowest and highest particle position along x, y and z (m; on a periodic axis, as
    /// one unbroken interval that may reach below 0 or above the box side)
    pub spans: [(f64, f64); 3],
}

/// The pieces of one checkpoint, in the order of the processes that wrote them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pieces {
    /// the DEM step of the checkpoint (in the pieces' file names)
    pub step: u64,
    pub pieces: Vec<Piece>,
}

impl Pieces {
    pub fn particles(&self) -> usize {
        self.pieces.iter().map(|p| p.particles).sum()
    }
}

/// The file name of `rank`'s piece of the checkpoint at DEM step `step`.
pub fn file_name(step: u64, rank: usize) -> String {
    format!("checkpoint_{step:010}_p{rank:04}.bin")
}

fn is_piece_name(name: &str) -> bool {
    name.starts_with("checkpoint_") && name.ends_with(".bin") && name.contains("_p")
}

/// The positions `xs` (m, along one axis) of the particles of the sub-box's part `[lo, hi)`
/// of that axis as one interval: on a periodic axis a particle that drifted across the wrap
/// since the last rebuild counts on the sub-box's side of it. `None` for no particles.
pub fn span(xs: impl Iterator<Item = f64>, part: (f64, f64), length: f64, periodic: bool) -> Option<(f64, f64)> {
    let centre = 0.5 * (part.0 + part.1);
    xs.map(|y| if periodic { centre + (y - centre - length * ((y - centre) / length).round()) } else { y })
        .fold(None, |acc: Option<(f64, f64)>, y| Some(acc.map_or((y, y), |(a, b)| (a.min(y), b.max(y)))))
}

/// Every process writes `payload` (its own particles, sealed with `tag`) as its piece of
/// the checkpoint at `step`, with `particles` and `spans` for the index. Rank 0 gets the
/// pieces for the index once every process's piece is on disk; the others get `None`. A
/// process that cannot write makes every process fail (none is left waiting).
#[allow(clippy::too_many_arguments)]
pub fn write<C: Communicator>(
    comm: &C,
    dir: &Path,
    step: u64,
    tag: &[u8; 8],
    payload: &[u8],
    particles: usize,
    spans: Option<[(f64, f64); 3]>,
) -> std::io::Result<Option<Pieces>> {
    let file = file_name(step, comm.rank());
    let written = crate::io::atomic::write(&dir.join(&file), &crate::io::sealed::seal(tag, payload));
    let failed = comm.max(&[written.is_err() as u8 as f64])[0] > 0.0;
    written?;
    if failed {
        return Err(std::io::Error::other("another process could not write its checkpoint piece"));
    }
    // an empty sub-box has no span: it can never be wanted
    let spans = spans.unwrap_or([(f64::INFINITY, f64::NEG_INFINITY); 3]);
    let entry = bincode::serialize(&Piece { file, particles, spans }).expect("a piece entry serialises");
    let Some(all) = comm.gather(entry) else { return Ok(None) };
    let pieces = all.iter().map(|b| bincode::deserialize(b).expect("a piece entry from this build")).collect();
    Ok(Some(Pieces { step, pieces }))
}

/// Removes from `dir` every checkpoint piece that `keep` does not name (older checkpoints',
/// or those of one that was cut short before its index). Rank 0 calls it after the index
/// naming `keep` is in place.
pub fn retire(dir: &Path, keep: &Pieces) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let name = entry?.file_name();
        let Some(name) = name.to_str() else { continue };
        if is_piece_name(name) && !keep.pieces.iter().any(|p| p.file == name) {
            std::fs::remove_file(dir.join(name))?;
        }
    }
    Ok(())
}

/// Whether the process `rank` of `grid` needs `piece` to resume: whether any of its
/// particles can lie in the sub-box of `rank` or of a neighbour (it owns them or takes
/// ghosts from them): the piece's span meets the process's band along every cut axis.
pub fn wanted(grid: &ProcessGrid, rank: usize, piece: &Piece) -> bool {
    if piece.particles == 0 {
        return false;
    }
    (0..3).filter(|&k| grid.dims[k] > 1).all(|k| {
        let l = grid.length[k];
        let (lo, hi) = grid.band(rank, k);
        let shifts: &[f64] = if grid.periodic[k] { &[-1.0, 0.0, 1.0] } else { &[0.0] };
        let (a, b) = piece.spans[k];
        shifts.iter().any(|s| a + s * l <= hi && b + s * l >= lo)
    })
}

/// The pieces of the checkpoint in `dir` whose index lists `index` that process `rank` of
/// `grid` needs ([`wanted`]), read, checked (tag, length, checksum; against the index:
/// `global_count` particles in all, each piece's count and step, as `count_and_step`
/// tells them) and decoded. An error names the file.
pub fn read_for<T: serde::de::DeserializeOwned>(
    dir: &Path,
    index: &Pieces,
    tag: &[u8; 8],
    (grid, rank): (&ProcessGrid, usize),
    global_count: usize,
    count_and_step: impl Fn(&T) -> (usize, u64),
) -> Result<Vec<T>, String> {
    let named = dir.join("checkpoint.bin");
    if index.particles() != global_count {
        return Err(format!(
            "{}: its pieces hold {} particles where the run has {global_count}",
            named.display(),
            index.particles()
        ));
    }
    index
        .pieces
        .iter()
        .filter(|p| wanted(grid, rank, p))
        .map(|p| {
            let path = dir.join(&p.file);
            let bytes = std::fs::read(&path).map_err(|e| {
                format!(
                    "{}: cannot read this piece of the checkpoint (named by {}): {e}",
                    path.display(),
                    named.display()
                )
            })?;
            let payload = crate::io::sealed::unseal(&bytes, tag, &path, "checkpoint piece")?;
            let piece: T = bincode::deserialize(payload)
                .map_err(|e| format!("{}: not a foamdem checkpoint piece ({e})", path.display()))?;
            let (n, step) = count_and_step(&piece);
            if n != p.particles || step != index.step {
                return Err(format!(
                    "{}: a piece of {n} particles at DEM step {step} where {} names {} at step {}",
                    path.display(),
                    named.display(),
                    p.particles,
                    index.step
                ));
            }
            Ok(piece)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::Domain;
    use nalgebra::Vector3;

    fn piece(lo: f64, hi: f64) -> Piece {
        Piece { file: String::new(), particles: 1, spans: [(0.0, 1.0), (lo, hi), (0.0, 1.0)] }
    }

    #[test]
    fn a_slab_that_drifted_across_the_wrap_stays_one_interval() {
        // slab [9, 12) of a periodic 12 m side; a particle drifted to 12.2, wrapped to 0.2
        let s = span([9.5, 11.0, 0.2].into_iter(), (9.0, 12.0), 12.0, true).unwrap();
        assert!((s.0 - 9.5).abs() < 1e-12 && (s.1 - 12.2).abs() < 1e-12, "{s:?}");
        // walled: heights as they are
        assert_eq!(span([3.0, 1.0].into_iter(), (0.0, 4.0), 12.0, false), Some((1.0, 3.0)));
        assert_eq!(span(std::iter::empty(), (0.0, 4.0), 12.0, true), None);
    }

    #[test]
    fn a_process_reads_the_pieces_of_its_slab_and_its_neighbours() {
        // 12 m periodic in 4 slabs of 3 m: rank 0 owns [0, 3), its neighbours [9, 12), [3, 6)
        let d = Domain::new(Vector3::new(1.0, 12.0, 1.0), [true; 3]);
        let s = ProcessGrid::new(&d, 4, None, 0.1).unwrap();
        // pieces of a run on 12 processes (1 m slabs), each particle within 0.05 m of its slab
        let old: Vec<Piece> = (0..12).map(|r| piece(r as f64 - 0.05, r as f64 + 1.05)).collect();
        let wanted_by =
            |s: &ProcessGrid, rank: usize| -> Vec<usize> { (0..12).filter(|&k| wanted(s, rank, &old[k])).collect() };
        // rank 0 wants y in [-3, 6] (its slab and [9, 12) below it, across the wrap): old 0-6
        // (old 6 starts at 5.95) and old 8-11 shifted by -12 (old 8 ends at 9.05 - 12 = -2.95);
        // old 7 spans [6.95, 8.05], or [-5.05, -3.95] shifted: not wanted
        assert_eq!(wanted_by(&s, 0), vec![0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11]);
        // rank 1 wants [0, 9]: old 0-9 (old 9 starts at 8.95) and old 11 shifted ([-1.05, 0.05])
        assert_eq!(wanted_by(&s, 1), vec![0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11]);
        // an empty piece is never read
        assert!(!wanted(&s, 0, &Piece { particles: 0, ..piece(0.0, 1.0) }));
        // walled: no wrap, so rank 0 of 4 wants [0, 6]: old 0-6
        let mut w = d.clone();
        w.periodic[1] = false;
        assert_eq!(wanted_by(&ProcessGrid::new(&w, 4, None, 0.1).unwrap(), 0), vec![0, 1, 2, 3, 4, 5, 6]);
        // 8 slabs of 1.5 m: rank 3 owns [4.5, 6) and wants [3, 7.5]: old 2 (to 3.05) to old 7
        assert_eq!(wanted_by(&ProcessGrid::new(&d, 8, None, 0.1).unwrap(), 3), vec![2, 3, 4, 5, 6, 7]);
    }

    /// On a grid cut along x too, a process reads only the pieces that meet its band along
    /// x as well: 8 x 1 x 1 processes on a periodic 8 m x side, rank 0 owning [0, 1) wants
    /// x in [-1, 2], so of pieces 1 m wide it reads those at 0, 1 and 7 (across the wrap).
    #[test]
    fn a_grid_reads_the_pieces_of_its_band_along_every_cut_axis() {
        let d = Domain::new(Vector3::new(8.0, 12.0, 1.0), [true; 3]);
        let g = ProcessGrid::new(&d, 8, Some([8, 1, 1]), 0.1).unwrap();
        let at = |x: f64| Piece {
            file: String::new(),
            particles: 1,
            spans: [(x + 0.05, x + 0.95), (0.0, 12.0), (0.0, 1.0)],
        };
        let read: Vec<usize> = (0..8).filter(|&k| wanted(&g, 0, &at(k as f64))).collect();
        assert_eq!(read, vec![0, 1, 7]);
        // y is not cut: any height is wanted
        let high = Piece { spans: [(0.1, 0.9), (20.0, 30.0), (0.0, 1.0)], ..at(0.0) };
        assert!(wanted(&g, 0, &high));
    }
}
