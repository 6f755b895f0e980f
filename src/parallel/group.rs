//! A group of consecutive processes of a communicator, itself a communicator: the
//! processes that split one copy of the native gas when there are more processes than
//! the gas has pairs of y-planes (docs/parallel.md, "The native gas over processes").
//!
//! Its messages are the parent's point-to-point messages between the group's members;
//! its collectives are built from them (the parent's own collectives would wait for every
//! process). Groups are disjoint and every process runs the same sequence of calls, so
//! the messages of concurrent groups never meet.

use super::{Communicator, Tag};
use std::ops::Range;

#[derive(Clone, Copy)]
pub struct Group<'c> {
    parent: &'c dyn Communicator,
    /// the parent's ranks start .. start + size
    start: usize,
    size: usize,
}

impl<'c> Group<'c> {
    /// Every process of `parent`.
    pub fn whole(parent: &'c dyn Communicator) -> Self {
        Self { parent, start: 0, size: parent.size() }
    }

    /// The parent's processes split into `groups` groups of consecutive ranks as equal as
    /// they go (sizes differ by one at most); this process's.
    pub fn of(parent: &'c dyn Communicator, groups: usize) -> Self {
        let members = Self::members(parent.size(), groups, parent.rank());
        Self { parent, start: members.start, size: members.len() }
    }

    /// The parent ranks of the group of `rank` among `processes` split into `groups`.
    pub fn members(processes: usize, groups: usize, rank: usize) -> Range<usize> {
        let groups = groups.clamp(1, processes.max(1));
        (0..groups)
            .map(|g| crate::team::slab(processes, g, groups))
            .find(|m| m.contains(&rank))
            .expect("every rank is in a group")
    }

    /// Whether this is the parent's first group (ranks from 0).
    pub fn is_first(&self) -> bool {
        self.start == 0
    }

    fn parent_rank(&self, member: usize) -> usize {
        debug_assert!(member < self.size, "member {member} of a group of {}", self.size);
        self.start + member
    }
}

impl Communicator for Group<'_> {
    fn rank(&self) -> usize {
        self.parent.rank() - self.start
    }
    fn size(&self) -> usize {
        self.size
    }
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>> {
        let outgoing = outgoing.into_iter().map(|(to, tag, b)| (self.parent_rank(to), tag, b)).collect();
        let incoming: Vec<(usize, Tag)> = incoming.iter().map(|&(from, tag)| (self.parent_rank(from), tag)).collect();
        self.parent.exchange(outgoing, &incoming)
    }
    fn exchange_f64(&self, outgoing: &[(usize, Tag, &[f64])], incoming: &mut [(usize, Tag, &mut [f64])]) {
        let outgoing: Vec<(usize, Tag, &[f64])> =
            outgoing.iter().map(|&(to, tag, v)| (self.parent_rank(to), tag, v)).collect();
        let mut incoming: Vec<(usize, Tag, &mut [f64])> =
            incoming.iter_mut().map(|(from, tag, v)| (self.parent_rank(*from), *tag, &mut **v)).collect();
        self.parent.exchange_f64(&outgoing, &mut incoming)
    }
    /// From every other member and to it, point to point.
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>> {
        let me = self.rank();
        let others: Vec<usize> = (0..self.size).filter(|&m| m != me).collect();
        let outgoing = others.iter().map(|&m| (m, Tag::Gather, bytes.clone())).collect();
        let incoming: Vec<(usize, Tag)> = others.iter().map(|&m| (m, Tag::Gather)).collect();
        let mut got = self.exchange(outgoing, &incoming).into_iter();
        (0..self.size).map(|m| if m == me { bytes.clone() } else { got.next().expect("one per member") }).collect()
    }
    fn threads_may_call(&self) -> bool {
        self.parent.threads_may_call()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parallel::threads::run_ranks;

    /// Seven processes in two groups (ranks 0-2 and 3-6): sums, maxima and all-gathers
    /// over each group alone, the same bits on every member as the group's own sums.
    #[test]
    fn groups_sum_and_gather_among_their_members() {
        assert_eq!((Group::members(7, 2, 2), Group::members(7, 2, 3)), (0..3, 3..7));
        assert_eq!(Group::members(5, 9, 4), 4..5, "at most one group per process");
        let out = run_ranks(7, |c| {
            let g = Group::of(c, 2);
            let r = c.rank() as f64;
            let sum = g.sum(&[r, 0.1 * r]);
            let max = g.max(&[r]);
            let all = g.all_gather(vec![c.rank() as u8]);
            (g.rank(), g.size(), g.is_first(), sum, max, all)
        });
        for (r, (gr, size, first, sum, max, all)) in out.iter().enumerate() {
            let members = if r < 3 { 0..3 } else { 3..7 };
            assert_eq!((*gr, *size, *first), (r - members.start, members.len(), r < 3));
            let exact: f64 = members.clone().map(|m| m as f64).sum();
            assert_eq!(sum[0], exact, "rank {r}");
            assert_eq!(sum[1].to_bits(), out[members.start].3[1].to_bits(), "rank {r}: the same bits in a group");
            assert_eq!(max[0], (members.end - 1) as f64);
            assert_eq!(all, &members.map(|m| vec![m as u8]).collect::<Vec<_>>());
        }
    }
}
