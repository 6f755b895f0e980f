//! SPMD execution: every thread of the current rayon pool runs the same closure once
//! (`rayon::broadcast`), owns a fixed block of the work (z-planes of the fluid solvers,
//! chunks of the DEM's neighbour list), and meets the others at a spinning barrier.
//!
//! Why not one rayon region per pass: a solve on 16 x 64 x 16 cells is a few hundred
//! operations of 10-50 us each, and a DEM step of 50k particles two passes of about 100 us.
//! Per region, rayon wakes a sleeping worker and hands the chunks to whichever thread
//! steals them, so data moves between the two cores' L2 caches from one pass to the next,
//! and on these virtual machines the wake-up alone can cost as much as the pass. Measured
//! here (2 cores, a 64k-element pass followed by a serial quarter pass): rayon regions
//! 63.8 us against 72.5 us serial, the team 44.0 us against an ideal 43.5 us; two blocks
//! of 68 us of arithmetic: a rayon region 185 us, the team with a barrier 75 us. With a
//! fixed block per thread each vector stays where it is used, and a barrier costs well
//! under a microsecond.
//!
//! Results never depend on the thread count: inner products are summed per plane (in a
//! fixed order within the plane) and the plane sums added in plane order by every thread.

use crate::parallel::{Communicator, Tag};
use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// A barrier that counts arrivals and generations and spins (yielding after a while, in
/// case the machine has fewer cores than the pool has threads).
struct SpinBarrier {
    arrived: AtomicUsize,
    generation: AtomicUsize,
    size: usize,
}

impl SpinBarrier {
    fn wait(&self) {
        if self.size == 1 {
            return;
        }
        let g = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.size {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.store(g.wrapping_add(1), Ordering::Release);
        } else {
            spin_until(|| self.generation.load(Ordering::Acquire) != g);
        }
    }
}

/// Spin until `done()`, yielding after a while in case the machine has fewer cores than the
/// pool has threads.
fn spin_until(done: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !done() {
        if spins < 1 << 11 {
            std::hint::spin_loop();
            spins += 1;
        } else {
            std::thread::yield_now();
        }
    }
}

/// How far each thread of a team has got (a count it publishes, such as steps whose
/// boundary work is done), for hand-overs between two threads where a barrier would make
/// every thread wait for the slowest: a thread that needs another's results waits only for
/// that thread's count, and only if it is not there yet.
pub struct Progress(Vec<PaddedCount>);

/// One thread's count on a cache line of its own, so that publishing it does not evict the
/// line another thread is polling for a different count.
#[repr(align(128))]
struct PaddedCount(AtomicU64);

impl Progress {
    pub fn new(threads: usize) -> Self {
        Self((0..threads).map(|_| PaddedCount(AtomicU64::new(0))).collect())
    }

    /// Thread `index` has got to `count`: everything it wrote before is visible to a thread
    /// that [`Self::wait_for`]s this count.
    pub fn publish(&self, index: usize, count: u64) {
        self.0[index].0.store(count, Ordering::Release);
    }

    /// Wait until thread `index` has published `count` or more (spinning, then yielding,
    /// as the barrier does).
    pub fn wait_for(&self, index: usize, count: u64) {
        spin_until(|| self.0[index].0.load(Ordering::Acquire) >= count);
    }
}

/// Most values one reduction carries per plane.
pub const MAX_SUMS: usize = 8;

struct Partials(Vec<UnsafeCell<[f64; MAX_SUMS]>>);
// SAFETY: each slot is written by the one thread that owns its plane, between barriers
// (`Team::sum_planes`), and read by all only after the barrier that follows.
unsafe impl Sync for Partials {}

/// The processes a team region spans besides this process's threads (the native gas
/// decomposed in z-slabs over the processes of a run, docs/parallel.md): each process
/// owns a block of the planes, its threads split that block, and thread 0 of each process
/// speaks for it between two barriers.
struct Spread<'a> {
    comm: &'a dyn Communicator,
}

// SAFETY: only thread 0 of a team calls the communicator, while every other thread of the
// team waits at a barrier, so the calls are serialised (MPI_THREAD_SERIALIZED, which
// `parallel::mpi::initialize` asks for)
unsafe impl Sync for Spread<'_> {}

/// Whether a grid of `planes` z-planes is worth spreading over `ranks` processes: at least
/// two planes each, so a halo is one plane of a neighbour.
pub fn spreads(planes: usize, ranks: usize) -> bool {
    ranks > 1 && planes >= 2 * ranks
}

/// Process `rank`'s block of `count` planes split over `size` processes.
pub fn slab(count: usize, rank: usize, size: usize) -> Range<usize> {
    count * rank / size..count * (rank + 1) / size
}

/// Bring the planes just below and above this process's slab of `v` (a grid of `nz`
/// planes of `plane` values, periodic along z) from the processes that own them. Every
/// process calls it.
pub fn halo_planes(comm: &dyn Communicator, v: &mut [f64], plane: usize, nz: usize) {
    let (r, n) = (comm.rank(), comm.size());
    let mine = slab(nz, r, n);
    let (below, above) = ((r + n - 1) % n, (r + 1) % n);
    let (k_above, k_below) = (mine.end % nz, (mine.start + nz - 1) % nz);
    // the slab has at least two planes (`spreads`), so the planes sent and the two
    // received are four different planes, borrowed at once
    let (mut low, mut high, mut up, mut down) = (None, None, None, None);
    for (k, p) in v[..nz * plane].chunks_mut(plane).enumerate() {
        let slot = match k {
            _ if k == mine.start => &mut low,
            _ if k == mine.end - 1 => &mut high,
            _ if k == k_above => &mut up,
            _ if k == k_below => &mut down,
            _ => continue,
        };
        *slot = Some(p);
    }
    let four = "four different planes of the grid";
    let (low, high, up, down) = (low.expect(four), high.expect(four), up.expect(four), down.expect(four));
    comm.exchange_f64(
        &[(below, Tag::GasHaloDown, &*low), (above, Tag::GasHaloUp, &*high)],
        &mut [(above, Tag::GasHaloDown, up), (below, Tag::GasHaloUp, down)],
    );
}

/// Every process's slab of `v` (a grid of `nz` planes of `plane` values) on every
/// process. Every process calls it.
pub fn gather_slabs(comm: &dyn Communicator, v: &mut [f64], plane: usize, nz: usize) {
    let n = comm.size();
    let mine = slab(nz, comm.rank(), n);
    let counts: Vec<usize> = (0..n).map(|r| slab(nz, r, n).len() * plane).collect();
    let part = v[mine.start * plane..mine.end * plane].to_vec();
    comm.all_gather_f64_into(&part, &counts, &mut v[..nz * plane]);
}

/// One thread's handle inside `run`.
pub struct Team<'a> {
    pub index: usize,
    pub size: usize,
    barrier: &'a SpinBarrier,
    /// two buffers, used alternately: a thread can be at most one reduction ahead
    partials: &'a [Partials; 2],
    round: Cell<usize>,
    spread: Option<&'a Spread<'a>>,
}

impl Team<'_> {
    pub fn barrier(&self) {
        self.barrier.wait();
    }

    /// This thread's contiguous block of 0..count.
    pub fn block(&self, count: usize) -> Range<usize> {
        self.block_of(0..count)
    }

    /// This thread's contiguous block of `range`.
    pub fn block_of(&self, range: Range<usize>) -> Range<usize> {
        let n = range.len();
        range.start + n * self.index / self.size..range.start + n * (self.index + 1) / self.size
    }

    /// Whether the region spans several processes.
    pub fn spread(&self) -> bool {
        self.spread.is_some()
    }

    /// This process's contiguous block of 0..count (all of it in a region of one process).
    pub fn rank_block(&self, count: usize) -> Range<usize> {
        match self.spread {
            None => 0..count,
            Some(s) => slab(count, s.comm.rank(), s.comm.size()),
        }
    }

    /// This thread's block of this process's block of 0..count: the planes it owns in a
    /// region over processes.
    pub fn own_block(&self, count: usize) -> Range<usize> {
        self.block_of(self.rank_block(count))
    }

    /// Bring the planes just below and above this process's block of `v` (a grid of `nz`
    /// planes of `plane` values, periodic along z) from the processes that own them, after
    /// every thread has written its own planes; a barrier in a region of one process.
    /// Every thread of every process calls it.
    pub fn halo(&self, v: &Shared, plane: usize, nz: usize) {
        self.barrier();
        if let (Some(s), 0) = (self.spread, self.index) {
            // SAFETY: the other threads wait at the barrier below, and everything they wrote
            // before the barrier above is visible
            halo_planes(s.comm, unsafe { v.write(0..v.len) }, plane, nz);
        }
        self.barrier();
    }

    /// Every process's block of `v` (a grid of `nz` planes of `plane` values) on every
    /// process, after every thread has written its own planes; a barrier in a region of
    /// one process. Every thread of every process calls it.
    pub fn gather_planes(&self, v: &Shared, plane: usize, nz: usize) {
        self.barrier();
        if let (Some(s), 0) = (self.spread, self.index) {
            // SAFETY: as in `halo`
            gather_slabs(s.comm, unsafe { v.write(0..v.len) }, plane, nz);
        }
        self.barrier();
    }

    /// Sums over the planes 0..planes of K values per plane: `mine(k)` gives plane k's
    /// values for this thread's block of planes; every thread returns the same totals,
    /// added in plane order. Ends with a barrier, so whatever `mine` wrote is visible.
    pub fn sum_planes<const K: usize>(&self, planes: usize, mut mine: impl FnMut(usize) -> [f64; K]) -> [f64; K] {
        assert!(K <= MAX_SUMS);
        let round = self.round.get();
        self.round.set(round + 1);
        let buf = &self.partials[round % 2].0;
        assert!(planes <= buf.len());
        for k in self.own_block(planes) {
            let v = mine(k);
            // SAFETY: plane k belongs to this thread's block: no other thread writes this
            // slot, and nobody reads it before the barrier below
            let slot = unsafe { &mut *buf[k].get() };
            slot[..K].copy_from_slice(&v);
        }
        self.barrier();
        if let Some(s) = self.spread {
            // every process's plane sums on every process, so that all add every plane in
            // plane order: the bits of a region of one process
            if self.index == 0 {
                let mine = self.rank_block(planes);
                // SAFETY: the slots of this round are complete (the barrier above) and the
                // other threads wait at the barrier below
                let part: Vec<f64> = mine.clone().flat_map(|k| unsafe { (&*buf[k].get())[..K].to_vec() }).collect();
                let n = s.comm.size();
                let counts: Vec<usize> = (0..n).map(|r| slab(planes, r, n).len() * K).collect();
                let mut values = vec![0.0; planes * K];
                s.comm.all_gather_f64_into(&part, &counts, &mut values);
                for (k, v) in values.chunks_exact(K).enumerate() {
                    let slot = unsafe { &mut *buf[k].get() };
                    slot[..K].copy_from_slice(v);
                }
            }
            self.barrier();
        }
        let mut total = [0.0; K];
        for cell in &buf[..planes] {
            // SAFETY: all writes of this round happened before the barrier; the next writes
            // to this buffer come two rounds later, after another barrier that this thread
            // must reach first
            let slot = unsafe { &*cell.get() };
            for (t, v) in total.iter_mut().zip(slot) {
                *t += v;
            }
        }
        total
    }
}

/// Run `f` on every thread of the current rayon pool at once, each with its `Team`
/// handle; `planes` bounds the planes any reduction inside sums over.
pub fn run(planes: usize, f: impl Fn(&Team) + Sync) {
    run_spread(planes, None, f)
}

/// As [`run`], over the processes of `comm` as well when it spans more than one: each
/// process runs `f` on its threads, and the reductions and [`Team::halo`] /
/// [`Team::gather_planes`] reach across processes. Every process calls it.
pub fn run_spread(planes: usize, comm: Option<&dyn Communicator>, f: impl Fn(&Team) + Sync) {
    let spread = comm.filter(|c| c.size() > 1).map(|comm| Spread { comm });
    let spread = spread.as_ref();
    let size = rayon::current_num_threads().max(1);
    let barrier = SpinBarrier { arrived: AtomicUsize::new(0), generation: AtomicUsize::new(0), size };
    let partials = [
        Partials((0..planes).map(|_| UnsafeCell::new([0.0; MAX_SUMS])).collect()),
        Partials((0..planes).map(|_| UnsafeCell::new([0.0; MAX_SUMS])).collect()),
    ];
    let handle =
        |index: usize| Team { index, size, barrier: &barrier, partials: &partials, round: Cell::new(0), spread };
    if size == 1 {
        f(&handle(0));
    } else {
        rayon::broadcast(|ctx| {
            debug_assert_eq!(ctx.num_threads(), size);
            f(&handle(ctx.index()))
        });
    }
}

/// A vector that the team's threads read and write in parts. Creating one borrows the
/// vector mutably for the region; the accessors are unsafe because the caller must keep
/// to the team discipline: between two barriers an element is either written by one
/// thread and read by no other, or only read.
#[derive(Clone, Copy)]
pub struct Shared<'a> {
    ptr: *mut f64,
    len: usize,
    _borrow: PhantomData<&'a mut [f64]>,
}

// SAFETY: access goes through the unsafe accessors, whose contract rules out data races
unsafe impl Send for Shared<'_> {}
unsafe impl Sync for Shared<'_> {}

impl<'a> Shared<'a> {
    pub fn new(v: &'a mut [f64]) -> Self {
        Self { ptr: v.as_mut_ptr(), len: v.len(), _borrow: PhantomData }
    }

    /// # Safety
    /// No thread writes any element while the returned slice is in use.
    pub unsafe fn read(&self) -> &'a [f64] {
        std::slice::from_raw_parts(self.ptr, self.len)
    }

    /// Part of the vector: what a thread reads of its own block while the others may still
    /// be writing theirs (`read` would cover elements being written).
    /// # Safety
    /// No thread writes any element of `range` while the returned slice is in use.
    pub unsafe fn read_part(&self, range: Range<usize>) -> &'a [f64] {
        assert!(range.start <= range.end && range.end <= self.len);
        std::slice::from_raw_parts(self.ptr.add(range.start), range.end - range.start)
    }

    /// # Safety
    /// No other thread reads or writes `range` while the returned slice is in use.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn write(&self, range: Range<usize>) -> &'a mut [f64] {
        assert!(range.start <= range.end && range.end <= self.len);
        std::slice::from_raw_parts_mut(self.ptr.add(range.start), range.end - range.start)
    }

    /// The raw base pointer, for kernels (the red-black smoother) whose reads and writes
    /// interleave within one vector.
    pub fn ptr(&self) -> *mut f64 {
        self.ptr
    }
}

/// An array of `len` values that the team's threads write in parts before anyone reads
/// it: storage of its own, with no zeroing pass (a serial `vec![0; len]` before a region is
/// time the other threads wait through: 1.2 MB per neighbour rebuild at 50k particles),
/// handed over as a `Vec` when complete. The accessors are unsafe for the reasons of
/// [`Shared`]'s, and because nothing may be read before it is written.
pub struct Uninit<T> {
    storage: Vec<T>,
    /// the storage's base, taken once, so that no reference to it exists meanwhile
    ptr: *mut T,
    len: usize,
}

// SAFETY: the writes through `ptr` are to disjoint parts (the accessors' contracts)
unsafe impl<T: Send> Send for Uninit<T> {}
unsafe impl<T: Send + Sync> Sync for Uninit<T> {}

impl<T: Copy> Uninit<T> {
    pub fn new(len: usize) -> Self {
        Self::reusing(Vec::new(), len)
    }

    /// Room for `len` values in `storage`, whose old contents are of no use.
    pub fn reusing(mut storage: Vec<T>, len: usize) -> Self {
        storage.clear();
        storage.reserve_exact(len);
        let ptr = storage.as_mut_ptr();
        Self { storage, ptr, len }
    }

    /// A block to write.
    /// # Safety
    /// No other thread reads or writes `range` while the returned slice is in use.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn write(&self, range: Range<usize>) -> &mut [MaybeUninit<T>] {
        assert!(range.start <= range.end && range.end <= self.len);
        std::slice::from_raw_parts_mut(self.ptr.add(range.start) as *mut MaybeUninit<T>, range.end - range.start)
    }

    /// A block set to `value`, to work on as values.
    /// # Safety
    /// As for [`Self::write`].
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn fill(&self, range: Range<usize>, value: T) -> &mut [T] {
        let block = self.write(range);
        for v in block.iter_mut() {
            v.write(value);
        }
        std::slice::from_raw_parts_mut(block.as_mut_ptr() as *mut T, block.len())
    }

    /// Write element k (the scattered writes of a sort).
    /// # Safety
    /// No other thread reads or writes element k while this runs.
    #[inline(always)]
    pub unsafe fn set(&self, k: usize, value: T) {
        assert!(k < self.len);
        self.ptr.add(k).write(value)
    }

    /// Elements base..base + order.len() taken from `source` at `order` (a block of a
    /// permutation).
    /// # Safety
    /// As for [`Self::write`] on that block.
    #[inline]
    pub unsafe fn gather(&self, source: &[T], order: &[u32], base: usize) {
        assert!(base + order.len() <= self.len);
        for (k, &o) in order.iter().enumerate() {
            self.ptr.add(base + k).write(source[o as usize]);
        }
    }

    /// The whole array, once every element has been written.
    /// # Safety
    /// Every element was written (and the writes made visible by a barrier), and no thread
    /// writes any while the returned slice is in use.
    pub unsafe fn read(&self) -> &[T] {
        std::slice::from_raw_parts(self.ptr, self.len)
    }

    /// The complete array.
    /// # Safety
    /// As for [`Self::read`].
    pub unsafe fn into_vec(mut self) -> Vec<T> {
        self.storage.set_len(self.len);
        self.storage
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plane sums over 37 planes of known values on 1, 2 and 3 threads: the same bits, and
    /// the exact total (integers below 2^53 add exactly).
    #[test]
    fn plane_sums_do_not_depend_on_the_thread_count() {
        let planes = 37;
        let mut results = Vec::new();
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let out = std::sync::Mutex::new(Vec::new());
            pool.install(|| {
                run(planes, |team| {
                    let mut seen = Vec::new();
                    for round in 0..5 {
                        let [a, b] = team.sum_planes(planes, |k| [(k * k + round) as f64, 0.1 * k as f64]);
                        seen.push((a, b));
                    }
                    if team.index == 0 {
                        *out.lock().unwrap() = seen;
                    }
                })
            });
            results.push(out.into_inner().unwrap());
        }
        // sum of k^2 for k < 37 = 36 * 37 * 73 / 6 = 16206
        for (round, &(a, _)) in results[0].iter().enumerate() {
            assert_eq!(a, 16206.0 + (37 * round) as f64);
        }
        for r in &results[1..] {
            for (x, y) in r.iter().zip(&results[0]) {
                assert_eq!(x.0.to_bits(), y.0.to_bits());
                assert_eq!(x.1.to_bits(), y.1.to_bits());
            }
        }
    }

    /// A hand-over through a progress count: the waiting thread sees what the publishing
    /// thread wrote before it published, for every count of a sequence, even when the
    /// publisher is slow (a wait that returned early would read the previous round's value).
    #[test]
    fn progress_hands_over_what_was_written_before() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let progress = Progress::new(2);
        let value = AtomicU64::new(0);
        let seen = std::sync::Mutex::new(Vec::new());
        pool.install(|| {
            run(0, |team| {
                for round in 1..=20u64 {
                    if team.index == 0 {
                        if round % 5 == 0 {
                            std::thread::sleep(std::time::Duration::from_millis(5));
                        }
                        value.store(round * round, Ordering::Relaxed);
                        progress.publish(0, round);
                    } else {
                        progress.wait_for(0, round);
                        seen.lock().unwrap().push(value.load(Ordering::Relaxed));
                    }
                    team.barrier();
                }
            })
        });
        let want: Vec<u64> = (1..=20u64).map(|r| r * r).collect();
        assert_eq!(seen.into_inner().unwrap(), want);
    }
}
