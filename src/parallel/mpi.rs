//! The communicator over MPI processes (rsmpi over the system's OpenMPI), with the `mpi`
//! feature: `mpirun -np N foamdem run SCENE`.

use super::{Communicator, Tag};
use mpi::datatype::PartitionMut;
use mpi::topology::SimpleCommunicator;
use mpi::traits::Communicator as _;
use mpi::traits::*;
use mpi::Count;

pub struct MpiComm {
    world: SimpleCommunicator,
    rank: usize,
    size: usize,
    /// MPI_THREAD_SERIALIZED or better: a pool thread may call, one at a time
    serialized: bool,
}

/// MPI started (the environment lives until the returned `Universe` is dropped, which
/// finalises it), with the communicator of all processes; `None` if it already was.
/// Asks for MPI_THREAD_SERIALIZED: the native gas's solvers call from a team thread.
pub fn initialize() -> Option<(mpi::environment::Universe, MpiComm)> {
    let (universe, provided) = mpi::initialize_with_threading(mpi::Threading::Serialized)?;
    let mut comm = MpiComm::new(universe.world());
    comm.serialized = provided >= mpi::Threading::Serialized;
    Some((universe, comm))
}

/// Stop every process of the run with `code`, from anywhere (a panic hook).
pub fn abort_all(code: i32) -> ! {
    SimpleCommunicator::world().abort(code)
}

impl MpiComm {
    pub fn new(world: SimpleCommunicator) -> Self {
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        Self { world, rank, size, serialized: false }
    }

    /// Stop every process with `code` (a process that cannot go on must not leave the
    /// others waiting for its messages).
    pub fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }
}

impl Communicator for MpiComm {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn exchange(&self, outgoing: Vec<(usize, Tag, Vec<u8>)>, incoming: &[(usize, Tag)]) -> Vec<Vec<u8>> {
        mpi::request::scope(|scope| {
            let sends: Vec<_> = outgoing
                .iter()
                .map(|(to, tag, bytes)| {
                    self.world.process_at_rank(*to as i32).immediate_send_with_tag(scope, &bytes[..], *tag as i32)
                })
                .collect();
            let got = incoming
                .iter()
                .map(|&(from, tag)| self.world.process_at_rank(from as i32).receive_vec_with_tag::<u8>(tag as i32).0)
                .collect();
            for s in sends {
                s.wait();
            }
            got
        })
    }
    fn threads_may_call(&self) -> bool {
        self.serialized
    }
    fn exchange_f64(&self, outgoing: &[(usize, Tag, &[f64])], incoming: &mut [(usize, Tag, &mut [f64])]) {
        mpi::request::scope(|scope| {
            let sends: Vec<_> = outgoing
                .iter()
                .map(|&(to, tag, v)| {
                    self.world.process_at_rank(to as i32).immediate_send_with_tag(scope, v, tag as i32)
                })
                .collect();
            for (from, tag, dst) in incoming.iter_mut() {
                let status = self.world.process_at_rank(*from as i32).receive_into_with_tag(&mut dst[..], *tag as i32);
                assert_eq!(status.count(f64::equivalent_datatype()) as usize, dst.len(), "a message of another length");
            }
            for s in sends {
                s.wait();
            }
        })
    }
    fn all_gather_f64_into(&self, mine: &[f64], counts: &[usize], all: &mut [f64]) {
        let counts: Vec<Count> = counts.iter().map(|&c| c as Count).collect();
        let displs = displacements(&counts);
        let mut partition = PartitionMut::new(all, &counts[..], &displs[..]);
        self.world.all_gather_varcount_into(mine, &mut partition);
    }
    /// One MPI_Allreduce (log2 P stages), not the trait's all-gather of every process's
    /// values: a decomposed step asks for a maximum every step (the rebuild decision).
    /// NaN counts as -inf, as in the gathered maxima (f64::max passes it over).
    fn max(&self, values: &[f64]) -> Vec<f64> {
        let send = nan_as_lowest(values);
        let mut top = vec![0.0; values.len()];
        self.world.all_reduce_into(&send[..], &mut top[..], mpi::collective::SystemOperation::max());
        top
    }
    /// One MPI_Iallreduce, started before `work` and waited for after it: the DEM's
    /// rebuild decision travels while the ghosts' state does.
    fn max_while(&self, values: &[f64], work: &mut dyn FnMut()) -> Vec<f64> {
        let send = nan_as_lowest(values);
        let mut top = vec![0.0; values.len()];
        mpi::request::scope(|scope| {
            let request = self.world.immediate_all_reduce_into(
                scope,
                &send[..],
                &mut top[..],
                mpi::collective::SystemOperation::max(),
            );
            work();
            request.wait();
        });
        top
    }
    fn all_gather(&self, bytes: Vec<u8>) -> Vec<Vec<u8>> {
        let mut counts = vec![0 as Count; self.size];
        self.world.all_gather_into(&(bytes.len() as Count), &mut counts[..]);
        let displs = displacements(&counts);
        let total: usize = counts.iter().map(|&c| c as usize).sum();
        if total == 0 {
            // every process knows it from the counts; MPI refuses empty buffers here
            return vec![Vec::new(); self.size];
        }
        let mut buf = vec![0u8; total];
        {
            let mut partition = PartitionMut::new(&mut buf[..], &counts[..], &displs[..]);
            self.world.all_gather_varcount_into(&bytes[..], &mut partition);
        }
        counts.iter().zip(&displs).map(|(&c, &d)| buf[d as usize..(d + c) as usize].to_vec()).collect()
    }
}

/// Where each process's part starts in a gather of parts `counts` long.
fn displacements(counts: &[Count]) -> Vec<Count> {
    counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect()
}

/// The values of a maximum with NaN as -inf, as the gathered maxima take it (f64::max
/// passes it over); MPI's MAX of a NaN is not defined.
fn nan_as_lowest(values: &[f64]) -> Vec<f64> {
    values.iter().map(|&v| if v.is_nan() { f64::NEG_INFINITY } else { v }).collect()
}
