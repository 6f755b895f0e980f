//! A communicator that counts what its process receives, by kind: the measured
//! communication volume of a run over processes (docs/scaling.md).

use super::{Communicator, Tag};
use std::sync::atomic::{AtomicU64, Ordering};

/// What a message carried.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// migrants, ghosts and their state (the DEM's sub-boxes)
    Particles,
    /// the split gas's halo planes inside its step
    GasHalo,
    /// the coupling's planes of a split gas: the deposit summed into owners, the planes a
    /// process reads next to its slab
    GasPlanes,
    /// tree sums, all-gathers and gathers (reductions, windows, the multigrid's coarse
    /// levels, checkpoints, snapshots)
    Collective,
}

const SLOTS: usize = 14;

/// The tags of a kind (slot 0: the all-gathers, which carry no tag).
fn slots(k: Kind) -> &'static [usize] {
    use Tag::*;
    match k {
        Kind::Particles => &[
            MigrateDown as usize,
            MigrateUp as usize,
            GhostsDown as usize,
            GhostsUp as usize,
            HaloDown as usize,
            HaloUp as usize,
        ],
        Kind::GasHalo => &[GasHaloDown as usize, GasHaloUp as usize],
        Kind::GasPlanes => &[GasOwners as usize, GasFill as usize],
        Kind::Collective => &[0, Collective as usize, Gather as usize, Sum as usize],
    }
}

/// Bytes and messages received, per tag (slot 0: all-gathers).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Received {
    pub bytes: [u64; SLOTS],
    pub messages: [u64; SLOTS],
}

impl Received {
    /// (bytes, messages) of a kind.
    pub fn of(&self, k: Kind) -> (u64, u64) {
        slots(k).iter().fold((0, 0), |(b, m), &s| (b + self.bytes[s], m + self.messages[s]))
    }

    pub fn add(&mut self, other: &Received) {
        for s in 0..SLOTS {
            self.bytes[s] += other.bytes[s];
            self.messages[s] += other.messages[s];
        }
    }

    /// What arrived since `before`.
    pub fn since(&self, before: &Received) -> Received {
        Received {
            bytes: std::array::from_fn(|s| self.bytes[s] - before.bytes[s]),
            messages: std::array::from_fn(|s| self.messages[s] - before.messages[s]),
        }
    }
}

/// `inner` with every byte it receives counted (an all-gather counts the other
/// processes' parts).
pub struct Metered<'c, C: Communicator> {
    inner: &'c C,
    bytes: [AtomicU64; SLOTS],
    messages: [AtomicU64; SLOTS],
}

impl<'c, C: Communicator> Metered<'c, C> {
    pub fn new(inner: &'c C) -> Self {
        Self { inner, bytes: Default::default(), messages: Default::default() }
    }

    pub fn received(&self) -> Received {
        Received {
            bytes: std::array::from_fn(|k| self.bytes[k].load(Ordering::Relaxed)),
            messages: std::array::from_fn(|k| self.messages[k].load(Ordering::Relaxed)),
        }
    }

    /// An allreduce of `len` doubles as a recursive doubling receives it: log2 P times.
    fn count_allreduce(&self, len: usize) {
        let stages = self.size().next_power_of_two().trailing_zeros() as usize;
        if stages > 0 {
            self.count(0, 8 * len * stages);
        }
    }

    fn count(&self, slot: usize, bytes: usize) {
        self.bytes[slot].fetch_add(bytes as u64, Ordering::Relaxed);
        self.messages[slot].fetch_add(1, Ordering::Relaxed);
    }
}

impl<C: Communicator> Communicator for Metered<'_, C> {
    fn rank(&self) -> usize {
        self.inner.rank()
    }
    fn size(&self) -> usize {
        self.inner.size()
    }
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>> {
        let got = self.inner.exchange(outgoing, incoming);
        for (&(_, tag), bytes) in incoming.iter().zip(&got) {
            self.count(tag as usize, bytes.len());
        }
        got
    }
    fn exchange_f64(&self, outgoing: &[(usize, Tag, &[f64])], incoming: &mut [(usize, Tag, &mut [f64])]) {
        self.inner.exchange_f64(outgoing, incoming);
        for (_, tag, v) in incoming.iter() {
            self.count(*tag as usize, 8 * v.len());
        }
    }
    /// The inner communicator's maxima (MPI's allreduce), counted as what a recursive
    /// doubling receives: the values, log2 P times.
    fn max(&self, values: &[f64]) -> Vec<f64> {
        let top = self.inner.max(values);
        self.count_allreduce(values.len());
        top
    }
    fn max_while(&self, values: &[f64], work: &mut dyn FnMut()) -> Vec<f64> {
        let top = self.inner.max_while(values, work);
        self.count_allreduce(values.len());
        top
    }
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>> {
        let all = self.inner.all_gather(bytes);
        let others: usize = all.iter().enumerate().filter(|&(r, _)| r != self.rank()).map(|(_, b)| b.len()).sum();
        self.count(0, others);
        all
    }
    fn all_gather_f64_into(&self, mine: &[f64], counts: &[usize], all: &mut [f64]) {
        self.inner.all_gather_f64_into(mine, counts, all);
        let others: usize = counts.iter().enumerate().filter(|&(r, _)| r != self.rank()).map(|(_, c)| c).sum();
        self.count(0, 8 * others);
    }
    fn threads_may_call(&self) -> bool {
        self.inner.threads_may_call()
    }
}
