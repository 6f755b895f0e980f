//! Domain decomposition over processes: the box cut into a grid of sub-boxes (slabs along
//! y, the long axis, unless `domain.process_grid` says otherwise), each process owning the
//! particles of its sub-box and holding ghost copies of the particles of its neighbours
//! within the neighbour-list reach (docs/parallel.md).
//!
//! Public face: [`Communicator`] (the seam: MPI processes with the `mpi` feature, threads
//! of one process in [`threads`] for the tests and machines without MPI, or one process
//! alone), [`ProcessGrid`] (who owns what) and [`DecomposedDem`] (the DEM stage over a
//! communicator). `pipeline::decomposed` runs a scene on it.

mod decomposed;
mod grid;
mod group;
pub mod metered;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod pieces;
pub mod planes;
pub mod threads;
mod wire;

pub use decomposed::{Carried, DecomposedDem, DecomposedState, DemSettings, Totals, Traffic};
pub use grid::{GhostRoute, ProcessGrid};
pub use group::Group;

/// Message tags: what a message is, so that two messages between the same pair of
/// processes cannot be taken for each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Tag {
    /// particles (and their springs) moving to their new owner at a rebuild, to the
    /// process below along the stage's axis (`Down`) or above (`Up`)
    MigrateDown = 1,
    MigrateUp = 3,
    /// ghost copies for a neighbouring process, at a rebuild
    GhostsDown = 2,
    GhostsUp = 5,
    /// the state of the ghosts, every step
    HaloDown = 4,
    HaloUp = 13,
    /// collectives built from point-to-point messages (thread communicator)
    Collective = 6,
    /// gathers to the root
    Gather = 7,
    /// the planes of a gas vector for the process below / above (the native gas spread
    /// over processes, `team::run_spread`)
    GasHaloDown = 8,
    GasHaloUp = 9,
    /// the partial sums of `Communicator::sum`
    Sum = 10,
    /// a process's deposit on planes another owns (`planes::sum_into_owners`)
    GasOwners = 11,
    /// an owner's planes for a process that reads them (`planes::fill_from_owners`)
    GasFill = 12,
}

impl Tag {
    /// The tag of a message of the staged exchange to the process on `side` (0 below, 1
    /// above): (down, up) by side. The one received from `side` carries the other.
    pub fn towards(side: usize, (down, up): (Tag, Tag)) -> Tag {
        if side == 0 {
            down
        } else {
            up
        }
    }
}

/// The processes a decomposed run spans. Every process calls the collective methods in
/// the same order.
pub trait Communicator {
    /// this process, 0..size
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// Send every `(to, tag, bytes)` of `outgoing`, then receive one message for every
    /// `(from, tag)` of `incoming`, returned in that order. Messages between two
    /// processes with one tag arrive in the order sent.
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>>;
    /// Element-wise sums over the processes along a fixed tree (recursive doubling), so
    /// every process, and every run with the same number of processes, gets the same bits; each process receives its values'
    /// size log2 P times (an all-gather would receive it P times: the deposit of a coupled
    /// run is 5 doubles per cell).
    fn sum(&self, values: &[f64]) -> Vec<f64> {
        let (r, n) = (self.rank(), self.size());
        let mut total = values.to_vec();
        if n == 1 {
            return total;
        }
        let mut other = vec![0.0; values.len()];
        // the largest power of two not above n; the ranks beyond it fold into rank - p2
        let p2 = 1 << n.ilog2();
        if r >= p2 {
            self.exchange_f64(&[(r - p2, Tag::Sum, &total)], &mut [(r - p2, Tag::Sum, &mut other)]);
            return other;
        }
        if r + p2 < n {
            self.exchange_f64(&[], &mut [(r + p2, Tag::Sum, &mut other)]);
            add(&mut total, &other);
        }
        let mut mask = 1;
        while mask < p2 {
            let partner = r ^ mask;
            self.exchange_f64(&[(partner, Tag::Sum, &total)], &mut [(partner, Tag::Sum, &mut other)]);
            add(&mut total, &other);
            mask <<= 1;
        }
        if r + p2 < n {
            self.exchange_f64(&[(r + p2, Tag::Sum, &total)], &mut []);
        }
        total
    }
    /// Element-wise maxima over the processes.
    fn max(&self, values: &[f64]) -> Vec<f64> {
        let parts = self.all_gather(bytes_of(values));
        let mut top = vec![f64::NEG_INFINITY; values.len()];
        for p in parts {
            for (t, v) in top.iter_mut().zip(f64s_of(&p)) {
                *t = t.max(v);
            }
        }
        top
    }
    /// [`Self::max`] of `values` with `work` done meanwhile: where the transport can, the
    /// reduction's messages travel while `work` exchanges its own (under MPI an
    /// MPI_Iallreduce around it), so the latencies of the two overlap. The same maxima as
    /// `max`; `work` may exchange messages but make no collective call.
    fn max_while(&self, values: &[f64], work: &mut dyn FnMut()) -> Vec<f64> {
        work();
        self.max(values)
    }
    /// Every process's bytes, in rank order, on every process.
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>>;
    /// Whether any one thread at a time may make the calls (not only the one that started
    /// the communicator): a team region spread over processes calls from its thread 0.
    fn threads_may_call(&self) -> bool {
        true
    }
    /// `exchange` of doubles, each received straight into its buffer, whose length the
    /// sender's message must have (the gas's halo planes: no byte copies).
    fn exchange_f64(&self, outgoing: &[(usize, Tag, &[f64])], incoming: &mut [(usize, Tag, &mut [f64])]) {
        let out = outgoing.iter().map(|&(to, tag, v)| (to, tag, bytes_of(v))).collect();
        let from: Vec<(usize, Tag)> = incoming.iter().map(|(f, t, _)| (*f, *t)).collect();
        for ((_, _, dst), bytes) in incoming.iter_mut().zip(self.exchange(out, &from)) {
            assert_eq!(bytes.len(), 8 * dst.len(), "a message of another length than its buffer");
            for (d, x) in dst.iter_mut().zip(f64s_of(&bytes)) {
                *d = x;
            }
        }
    }
    /// Every process's `mine` into `all`, in rank order, process r's part `counts[r]`
    /// doubles long (every process knows the counts: no count exchange).
    fn all_gather_f64_into(&self, mine: &[f64], counts: &[usize], all: &mut [f64]) {
        assert_eq!(counts.iter().sum::<usize>(), all.len());
        for (d, x) in all.iter_mut().zip(self.all_gather(bytes_of(mine)).iter().flat_map(|b| f64s_of(b))) {
            *d = x;
        }
    }
    /// Every process's bytes, in rank order, on rank 0 (`None` elsewhere).
    fn gather(&self, bytes: Vec<u8>) -> Option<Vec<Vec<u8>>> {
        let all = self.all_gather(bytes);
        (self.rank() == 0).then_some(all)
    }
}

/// One process alone: the decomposition degenerates to the serial DEM.
pub struct Single;

impl Communicator for Single {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>> {
        // messages to oneself, matched by tag in order
        let mut pending = outgoing;
        incoming
            .iter()
            .map(|&(_, tag)| {
                let k = pending.iter().position(|m| m.1 == tag).expect("a message to oneself with this tag");
                pending.remove(k).2
            })
            .collect()
    }
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>> {
        vec![bytes]
    }
}

/// mine += theirs: the two partners of a tree sum add the same two partials, and the sum of
/// two doubles does not depend on their order, so both get the same bits.
fn add(mine: &mut [f64], theirs: &[f64]) {
    for (m, t) in mine.iter_mut().zip(theirs) {
        *m += t;
    }
}

pub(crate) fn bytes_of(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub(crate) fn f64s_of(bytes: &[u8]) -> impl Iterator<Item = f64> + '_ {
    bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
}
