//! Neighbour search: a cell list with a Verlet skin, rebuilt when the particles may have
//! moved half a skin since the last build, with the particles re-sorted by cell at each
//! rebuild so that neighbours sit close in memory.
//!
//! The list is a *half* list: pair i-j (slots i < j) appears once, under i, so the
//! distance test of every candidate pair and the contact law of every contact run once.
//! The list is split into fixed-size chunks of consecutive particles. A chunk owns its
//! particles' entries and the contact histories of those entries; the reaction on the
//! partner j is written into the chunk's own force records ([`Contribution`]), which the
//! partner's chunk gathers in a second pass from the chunks listed in its `sources`. So
//! both passes run in parallel over chunks with no locks and no write outside the chunk,
//! and since chunk boundaries do not depend on the thread count, neither does any sum:
//! results are bitwise identical for any number of threads.
//!
//! Contact history (the tangential spring, seen from the lower slot i) is stored only
//! for pairs in contact: an entry carries a slot into its chunk's history array, or
//! `NO_HISTORY`. Across a rebuild the histories are carried by the permanent particle ids
//! (oriented from the lower id, negated when the owner changes side), so they survive
//! re-sorting.

use super::cells::ChunkCell;
use super::domain::Domain;
use super::particles::{Particles, Resorted};
use crate::team::Uninit;
use nalgebra::Vector3;

/// Entries at or above this index are walls: `WALL_BASE + 2 * axis + side` (side 0 = low).
pub const WALL_BASE: u32 = u32::MAX - 8;
/// A particle entry `IMAGE + j` (below `WALL_BASE`) needs the minimum image; a plain entry
/// `j < IMAGE` is a pair that no periodic face can separate before the next rebuild (both
/// particles at least a skin from every periodic face, so neither wraps, and closer than
/// half a box), whose separation is the plain difference.
pub const IMAGE: u32 = 1 << 31;

/// The partner slot of a particle entry, or `None` for a wall.
#[inline(always)]
pub fn partner(entry: u32) -> Option<usize> {
    if entry < IMAGE {
        Some(entry as usize)
    } else if entry < WALL_BASE {
        Some((entry - IMAGE) as usize)
    } else {
        None
    }
}
pub const NO_HISTORY: u32 = u32::MAX;

/// Particles per chunk: fixed, so that the work split never depends on the thread count.
pub const CHUNK: usize = 512;

/// Force and torque of one contact on one particle, recorded by the chunk that owns the
/// contact and gathered by the chunk that owns the particle.
#[derive(Clone, Copy, Debug, Default)]
pub struct Contribution {
    pub slot: u32,
    /// N
    pub force: Vector3<f64>,
    /// N m
    pub torque: Vector3<f64>,
}

#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Chunk {
    /// first particle slot of the chunk
    pub start: usize,
    /// local CSR offsets, len = particles in chunk + 1
    pub offsets: Vec<u32>,
    /// partners j > i (slots) and walls (`WALL_BASE + ..`) of each particle
    pub neighbors: Vec<u32>,
    pub history_slot: Vec<u32>,
    /// tangential displacement per active contact, seen from the entry's particle (m)
    pub history: Vec<Vector3<f64>>,
    /// the step's new histories; swapped with `history` after each contact stage
    pub history_next: Vec<Vector3<f64>>,
    /// per particle, the displacement bound (`NeighborList::drift`, in [`Gate`] units)
    /// below which none of its pairs can touch: the contact stage skips the particle's
    /// tests until the bound reaches it (0: test every step)
    #[serde(skip)]
    pub gate: Vec<u16>,
    /// the lower chunks with entries whose partner is in this chunk, ascending
    pub sources: Vec<u32>,
    /// the chunk's particles (local index) within a skin of a periodic face at the build:
    /// the others cannot cross a face before the next rebuild (they move under half a
    /// skin), so the integration wraps only these; `None` (new, or restored from a
    /// checkpoint): wrap every particle
    #[serde(skip)]
    pub near_face: Option<Vec<u16>>,
    /// the step's forces on this chunk's own particles, in the order they were computed
    #[serde(skip)]
    pub own: Vec<Contribution>,
    /// the step's reactions on particles of higher chunks
    #[serde(skip)]
    pub outgoing: Vec<Contribution>,
}

impl Chunk {
    fn heap_bytes(&self) -> usize {
        let c = std::mem::size_of::<Contribution>();
        self.offsets.capacity() * 4
            + self.near_face.as_ref().map_or(0, |v| v.capacity() * 2)
            + self.neighbors.capacity() * 4
            + self.history_slot.capacity() * 4
            + (self.history.capacity() + self.history_next.capacity()) * 24
            + self.gate.capacity() * 2
            + self.sources.capacity() * 4
            + (self.own.capacity() + self.outgoing.capacity()) * c
    }

    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Entry range of local particle `local`.
    #[inline(always)]
    pub fn entries(&self, local: usize) -> std::ops::Range<usize> {
        self.offsets[local] as usize..self.offsets[local + 1] as usize
    }
}

/// Give back the capacity of `v` beyond what `need` elements and a margin of 1/8 (at least
/// 8) take, when it holds more than 1/4 beyond: a vector refilled every step or rebuild keeps
/// the largest size it ever reached otherwise, up to twice that after push growth. The
/// margins keep a contact count that wanders by a few from reallocating every step.
pub fn trim<T>(v: &mut Vec<T>, need: usize) {
    let keep = need + need / 8 + 8;
    if v.capacity() > need + need / 4 + 16 {
        v.shrink_to(keep);
    } else if v.capacity() < need {
        v.reserve(keep - v.len().min(keep));
    }
}

/// When an entry needs testing again. Every particle moves at most `drift(t2) -
/// drift(t1)` between two contact tests, so a pair whose gap (centre distance minus the
/// sum of radii) is g at drift D cannot touch while the drift stays below D + g/2.
/// The gap is bounded from below without a square root, g >= (d^2 - reach^2) / span
/// (span = 4 r_max + 2 skin bounds d + reach for any listed pair), and thresholds are
/// stored rounded down in units of (skin/2) / 65535 (the drift never exceeds skin/2
/// between rebuilds), so a skipped test is always one that would have found no contact:
/// the results are those of testing every entry every step.
#[derive(Clone, Copy, Debug)]
pub struct Gate {
    /// the drift now, in units, rounded up
    pub now: u16,
    /// the drift now (m)
    pub drift: f64,
    /// units per m
    pub per_m: f64,
    /// 1 / span (1/m)
    pub per_span: f64,
}

impl Gate {
    pub fn new(list: &NeighborList) -> Self {
        Self::at_drift(list.skip_distant, list.skin, list.max_radius, list.drift)
    }

    /// The gate of a list with these settings at drift `drift` (m).
    pub fn at_drift(skip_distant: bool, skin: f64, max_radius: f64, drift: f64) -> Self {
        let half_skin = 0.5 * skin;
        // NaN-safe: a NaN skin or drift also turns the gate off
        let usable = half_skin > 0.0 && drift <= half_skin;
        if !skip_distant || !usable {
            // off, no skin, or a drift past the rebuild point: test every entry (a
            // threshold never exceeds u16::MAX)
            return Self { now: u16::MAX, drift, per_m: 0.0, per_span: 0.0 };
        }
        let per_m = f64::from(u16::MAX) / half_skin;
        Self {
            now: (drift * per_m).ceil().min(f64::from(u16::MAX)) as u16,
            drift,
            per_m,
            per_span: 1.0 / (4.0 * max_radius + 2.0 * skin),
        }
    }

    /// The threshold of an entry tested now at squared distance `d2` and reach `reach`
    /// (a contact, d2 < reach^2, gives a threshold <= now: tested again next step).
    #[inline(always)]
    pub fn threshold(&self, d2: f64, reach: f64) -> u16 {
        // `as` saturates: negative -> 0, beyond the range -> u16::MAX
        ((self.drift + 0.5 * (d2 - reach * reach) * self.per_span) * self.per_m) as u16
    }
}

/// Uniform grid of cells no smaller than the interaction cutoff. After a re-sort by cell
/// the particles of cell c are the slots `cell_start[c]..cell_start[c + 1]`, an array
/// held only while the lists are built.
#[derive(Clone, Copy, Debug, Default)]
pub struct CellGrid {
    pub dims: [usize; 3],
    pub width: Vector3<f64>,
    pub inv_width: Vector3<f64>,
}

impl CellGrid {
    fn new(domain: &Domain, cutoff: f64) -> Self {
        let mut dims = [1usize; 3];
        let mut width = Vector3::zeros();
        for k in 0..3 {
            dims[k] = ((domain.length[k] / cutoff).floor() as usize).max(1);
            width[k] = domain.length[k] / dims[k] as f64;
        }
        Self { dims, width, inv_width: width.map(|w| 1.0 / w) }
    }

    #[inline(always)]
    fn coord(&self, x: &Vector3<f64>) -> [usize; 3] {
        let mut c = [0usize; 3];
        for k in 0..3 {
            // clamped first, as a float: positions slightly outside a wall (overlapping it)
            // land in the edge cell, and so does a NaN (f64::max takes the number, 0); then
            // truncation toward zero = floor, to a signed integer (on x86-64 one
            // instruction, to an unsigned one several) of a value within 0..=dims - 1
            let v = (x[k] * self.inv_width[k]).max(0.0).min((self.dims[k] - 1) as f64);
            c[k] = v as i64 as usize;
        }
        c
    }

    #[inline(always)]
    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    fn n_cells(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Slot ranges holding every particle of the 27 cells around `c`, as at most
    /// 9 rows x 2 pieces: the three x-neighbours of a row are consecutive cells, hence one
    /// consecutive range of sorted particles unless the row wraps. Needs dims >= 3 on
    /// periodic axes (smaller grids use [`Self::stencil`]).
    #[inline(always)]
    fn row_ranges(&self, cell_start: &[u32], c: [usize; 3], periodic: &[bool; 3], out: &mut [(u32, u32); 18]) -> usize {
        let [nx, ny, nz] = self.dims;
        let mut count = 0;
        let neighbours = |v: usize, n: usize, p: bool| -> ([usize; 3], usize) {
            let mut a = [0usize; 3];
            let mut k = 0;
            for off in [n - 1, 0, 1] {
                let w = v + off;
                // wall axes: no neighbour below cell 0 or above the last cell
                if p || ((off != n - 1 || v > 0) && (off != 1 || v + 1 < n)) {
                    // w < 2n: one subtraction, not an integer division (a few tens of
                    // cycles, six per particle on the faces of the box)
                    a[k] = if w >= n { w - n } else { w };
                    k += 1;
                }
            }
            (a, k)
        };
        let (zs, zk) = neighbours(c[2], nz, periodic[2]);
        let (ys, yk) = neighbours(c[1], ny, periodic[1]);
        // x pieces: [lo, hi] inclusive cell ranges of the row
        let x = c[0];
        let mut pieces = [(0usize, 0usize); 2];
        let np;
        if x > 0 && x + 1 < nx {
            pieces[0] = (x - 1, x + 1);
            np = 1;
        } else if periodic[0] {
            if x == 0 {
                pieces[0] = (0, 1.min(nx - 1));
                pieces[1] = (nx - 1, nx - 1);
            } else {
                pieces[0] = (x - 1, x);
                pieces[1] = (0, 0);
            }
            np = 2;
        } else {
            pieces[0] = (x.saturating_sub(1), (x + 1).min(nx - 1));
            np = 1;
        }
        for &z in &zs[..zk] {
            for &y in &ys[..yk] {
                let row = nx * (y + ny * z);
                for &(lo, hi) in &pieces[..np] {
                    out[count] = (cell_start[row + lo], cell_start[row + hi + 1]);
                    count += 1;
                }
            }
        }
        count
    }

    /// Distinct cells around `c` (periodic axes wrap; small grids are de-duplicated).
    fn stencil(&self, c: [usize; 3], periodic: &[bool; 3], out: &mut Vec<usize>) {
        out.clear();
        let mut axis: [[usize; 3]; 3] = [[0; 3]; 3];
        let mut count = [0usize; 3];
        for k in 0..3 {
            let n = self.dims[k] as isize;
            for off in -1isize..=1 {
                let mut v = c[k] as isize + off;
                if periodic[k] {
                    v = v.rem_euclid(n);
                } else if v < 0 || v >= n {
                    continue;
                }
                let v = v as usize;
                if !axis[k][..count[k]].contains(&v) {
                    axis[k][count[k]] = v;
                    count[k] += 1;
                }
            }
        }
        for &z in &axis[2][..count[2]] {
            for &y in &axis[1][..count[1]] {
                for &x in &axis[0][..count[0]] {
                    out.push(self.index([x, y, z]));
                }
            }
        }
    }
}

#[derive(Clone, Debug)]
pub struct NeighborList {
    skin: f64,
    pub chunks: Vec<Chunk>,
    pub grid: CellGrid,
    /// upper bound of any particle's displacement since the last build (m)
    pub drift: f64,
    pub builds: u64,
    max_radius: f64,
    /// skip the tests of particles whose pairs cannot touch yet ([`Gate`]); off, every
    /// entry is tested every step (the same results, more work)
    pub skip_distant: bool,
}

impl NeighborList {
    pub fn new(domain: &Domain, max_radius: f64, skin: f64) -> Self {
        Self {
            skin,
            chunks: Vec::new(),
            grid: CellGrid::new(domain, 2.0 * max_radius + skin),
            drift: 0.0,
            builds: 0,
            max_radius,
            skip_distant: true,
        }
    }

    /// The largest particle radius the list was made for (m).
    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    pub fn skin(&self) -> f64 {
        self.skin
    }

    /// The state a checkpoint must keep to continue bitwise: chunks (lists and springs),
    /// the displacement bound and the rebuild count.
    pub fn checkpoint(&self) -> (Vec<Chunk>, f64, u64) {
        (self.chunks.clone(), self.drift, self.builds)
    }

    pub fn restore(&mut self, chunks: Vec<Chunk>, drift: f64, builds: u64) {
        self.chunks = chunks;
        self.drift = drift;
        self.builds = builds;
    }

    /// Change the skin; the cell grid follows and the next step rebuilds.
    pub fn set_skin(&mut self, domain: &Domain, skin: f64) {
        let chunks = std::mem::take(&mut self.chunks);
        let skip_distant = self.skip_distant;
        *self = Self { chunks, skip_distant, ..Self::new(domain, self.max_radius, skin) };
        self.drift = f64::INFINITY;
    }

    /// The list stays valid while no pair can have closed in by more than the skin.
    pub fn needs_rebuild(&self) -> bool {
        self.chunks.is_empty() || 2.0 * self.drift > self.skin
    }

    pub fn heap_bytes(&self) -> usize {
        self.chunks.iter().map(Chunk::heap_bytes).sum::<usize>() + self.chunks.capacity() * std::mem::size_of::<Chunk>()
    }

    pub fn contact_count(&self) -> usize {
        self.chunks.iter().map(|c| c.history.len()).sum()
    }

    /// Re-sort the particles by cell, rebuild the list, and carry the contact histories
    /// over by particle id.
    pub fn rebuild(&mut self, particles: &mut Particles, domain: &Domain) {
        self.rebuild_live(particles, domain, false);
    }

    /// [`Self::rebuild`], not re-sorting the previous step's buffers when they are stale
    /// ([`Resorted`]).
    ///
    /// The whole rebuild is one region of a team of threads ([`crate::team`]) in four
    /// phases parted by barriers, each split so that no result depends on the thread count:
    /// 1. each thread collects the contact springs of its block of the old chunks, keyed by
    ///    (lower id, higher id or wall) and seen from the lower id, and sorts them (keys
    ///    are unique: any split finds the same spring); and the cells of its block of
    ///    particles;
    /// 2. a stable counting sort by cell: each thread counts the particles of its block
    ///    of cells, and after a barrier scatters them (every thread scans all particles,
    ///    in slot order, so the order is the serial one);
    /// 3. the re-sort, each thread gathering the new slots of its block of chunks;
    /// 4. the half lists (j > i only) of those chunks, straight into them, with their
    ///    springs: particles are sorted by cell, so clamping each candidate range at i + 1
    ///    skips half the scan. (Fixed blocks, not chunks handed to whichever thread is
    ///    free: the lists read what the thread has just gathered, and 2 threads took
    ///    0.25 s for what fixed blocks do in 0.21, 50k particles, phi 0.1.)
    ///
    /// Returns the re-sort: `order[new slot] = old slot`.
    pub fn rebuild_live(&mut self, particles: &mut Particles, domain: &Domain, previous_stale: bool) -> Vec<u32> {
        self.rebuild_carrying(particles, domain, previous_stale, None)
    }

    /// The springs of the contacts in the list, keyed by particle ids: ((lower id << 32) |
    /// higher id or wall code, the spring seen from the lower id), sorted by key. What a
    /// rebuild carries over; a domain decomposition moves them with their particles.
    pub fn springs(&self, particles: &Particles) -> Vec<(u64, Vector3<f64>)> {
        let mut all = Vec::new();
        for chunk in &self.chunks {
            for local in 0..chunk.len() {
                let id_i = particles.id[chunk.start + local];
                for e in chunk.entries(local) {
                    let slot = chunk.history_slot[e];
                    if slot != NO_HISTORY {
                        let entry = chunk.neighbors[e];
                        let id_j = partner(entry).map_or(entry, |j| particles.id[j]);
                        let (key, flip) = spring_key(id_i, id_j);
                        let spring = chunk.history[slot as usize];
                        all.push((key, if flip { -spring } else { spring }));
                    }
                }
            }
        }
        all.sort_unstable_by_key(|c| c.0);
        all
    }

    /// A rebuild for a new set of particles (a decomposed DEM's owned and ghost particles
    /// after a migration) whose contacts take their springs from `springs` (keyed and
    /// sorted as [`Self::springs`] gives them), not from the old list.
    pub fn rebuild_with_springs(
        &mut self,
        particles: &mut Particles,
        domain: &Domain,
        springs: &[(u64, Vector3<f64>)],
    ) {
        debug_assert!(springs.windows(2).all(|w| w[0].0 < w[1].0), "springs sorted by key, one per key");
        self.rebuild_carrying(particles, domain, false, Some(springs));
    }

    fn rebuild_carrying(
        &mut self,
        particles: &mut Particles,
        domain: &Domain,
        previous_stale: bool,
        given: Option<&[Carried]>,
    ) -> Vec<u32> {
        let n = particles.len();
        debug_assert!(particles.radius.iter().all(|&r| r <= self.max_radius));
        assert!(n < IMAGE as usize, "at most 2^31 particles");
        let n_cells = self.grid.n_cells();
        let n_chunks = n.div_ceil(CHUNK);
        let old_chunks = self.chunks.len();
        if old_chunks < n_chunks {
            self.chunks.resize_with(n_chunks, Chunk::default);
        }
        let threads = rayon::current_num_threads().max(1);
        let carried: Vec<ChunkCell<Vec<Carried>>> = (0..threads).map(|_| ChunkCell::new(Vec::new())).collect();
        let totals: Vec<ChunkCell<u32>> = (0..threads).map(|_| ChunkCell::new(0)).collect();
        // every element of these is written in the region before it is read
        let (cell_of, order_w, start_w) = (Uninit::new(n), Uninit::new(n), Uninit::new(n_cells + 1));
        let resorted = Resorted::new(particles, previous_stale);
        let targets: Vec<ChunkCell<Vec<u32>>> = (0..n_chunks).map(|_| ChunkCell::new(Vec::new())).collect();
        let chunks = ChunkCell::from_mut(&mut self.chunks[..]);
        let (skin, p) = (self.skin, &*particles);
        let grid = self.grid;

        // a thread's slots are those of its block of chunks, where it builds the lists and
        // where the steps that follow run it (`Dem::in_place_steps`): what it writes stays
        // in its own cache
        let my_slots = |team: &crate::team::Team| {
            let chunks = team.block(n_chunks);
            (chunks.start * CHUNK).min(n)..(chunks.end * CHUNK).min(n)
        };
        crate::team::run(0, |team| {
            // 1. springs and cells
            let mut mine = Vec::new();
            // given springs: the old chunks may list other particles; only their memory is reused
            let old = if given.is_some() { 0 } else { old_chunks };
            for ci in team.block(old) {
                // SAFETY: the old chunks are only read until phase 4, after three barriers
                let chunk = unsafe { chunks[ci].as_ref() };
                for local in 0..chunk.len() {
                    let id_i = p.id[chunk.start + local];
                    for e in chunk.entries(local) {
                        let slot = chunk.history_slot[e];
                        if slot != NO_HISTORY {
                            let entry = chunk.neighbors[e];
                            let id_j = partner(entry).map_or(entry, |j| p.id[j]);
                            let (key, flip) = spring_key(id_i, id_j);
                            let spring = chunk.history[slot as usize];
                            mine.push((key, if flip { -spring } else { spring }));
                        }
                    }
                }
            }
            mine.sort_unstable_by_key(|c| c.0);
            // SAFETY: entry `index` is this thread's; read by all only after the barriers
            unsafe { *carried[team.index].as_mut() = mine };
            let block = my_slots(team);
            // SAFETY: this thread's block of cell_of, read by all only after the barrier
            let cells = unsafe { cell_of.write(block.clone()) };
            for (c, x) in cells.iter_mut().zip(&p.position_next[block]) {
                c.write(grid.index(grid.coord(x)) as u32);
            }
            team.barrier();

            // 2. counting sort: counts and their inclusive prefix sum over this thread's
            //    block of cells, the running total in a register
            // SAFETY: every block of cell_of is written (barrier) and none is written again
            let cell_of = unsafe { cell_of.read() };
            let my_cells = team.block(n_cells);
            let (lo, hi) = (my_cells.start as u32, my_cells.end as u32);
            // SAFETY: this thread's block of the starts; nobody else touches it in phase 2
            let start = unsafe { start_w.fill(my_cells.clone(), 0) };
            for &c in cell_of {
                if c >= lo && c < hi {
                    start[(c - lo) as usize] += 1;
                }
            }
            let mut total = 0u32;
            for s in start.iter_mut() {
                total += *s;
                *s = total;
            }
            totals[team.index].set(total);
            team.barrier();
            // every end shifted by the particles of the lower blocks, then a backward scatter
            // that turns each end into the start (and keeps equal cells in slot order)
            let offset: u32 = totals[..team.index].iter().map(ChunkCell::get).sum();
            for s in start.iter_mut() {
                *s += offset;
            }
            for (i, &c) in cell_of.iter().enumerate().rev() {
                if c >= lo && c < hi {
                    let s = &mut start[(c - lo) as usize];
                    *s -= 1;
                    // SAFETY: slot *s of the order lies in this block of cells' range,
                    // written once
                    unsafe { order_w.set(*s as usize, i as u32) };
                }
            }
            if team.index + 1 == team.size {
                // SAFETY: the sentinel belongs to no block of cells
                unsafe { start_w.set(n_cells, n as u32) };
            }
            team.barrier();

            // 3. the re-sort
            // SAFETY: the order is complete (every slot written once, barrier) and not
            // written again
            let order = unsafe { order_w.read() };
            let block = my_slots(team);
            // SAFETY: this thread's block of new slots
            unsafe { resorted.gather(p, &order[block.clone()], block.start) };
            team.barrier();

            // 4. the lists
            // SAFETY: every slot gathered and every start final (barriers); only read now
            let (position, radius, id) = unsafe { resorted.sorted() };
            let sorted = Sorted { position, radius, id };
            // SAFETY: as above
            let cell_start = unsafe { start_w.read() };
            let carried: Vec<&[Carried]> = match given {
                Some(g) => vec![g],
                None => carried.iter().map(|c| unsafe { c.as_ref() }.as_slice()).collect(),
            };
            for ci in team.block(n_chunks) {
                // SAFETY: chunk ci is in this thread's block alone, and no thread reads the
                // old chunks any more (phase 1 is three barriers back)
                let chunk = unsafe { chunks[ci].as_mut() };
                let (start, end) = (ci * CHUNK, ((ci + 1) * CHUNK).min(n));
                half_list(chunk, start, end, &sorted, domain, &grid, cell_start, skin);
                carry_springs(chunk, &sorted, domain, &carried);
                // the higher chunks this one sends reactions to
                let mut t: Vec<u32> = chunk
                    .neighbors
                    .iter()
                    .filter_map(|&e| partner(e))
                    .filter(|&j| j >= end)
                    .map(|j| (j / CHUNK) as u32)
                    .collect();
                t.sort_unstable();
                t.dedup();
                // SAFETY: target list ci belongs to the thread of chunk ci
                unsafe { *targets[ci].as_mut() = t };
            }
        });
        // SAFETY: the team is done: every slot was gathered
        unsafe { resorted.install(particles) };
        self.chunks.truncate(n_chunks);

        // the sources of each chunk, ascending by construction
        for chunk in &mut self.chunks {
            chunk.sources.clear();
        }
        for (ci, t) in targets.into_iter().enumerate() {
            for tc in t.into_inner() {
                self.chunks[tc as usize].sources.push(ci as u32);
            }
        }
        for chunk in &mut self.chunks {
            let s = chunk.sources.len();
            trim(&mut chunk.sources, s);
        }
        // the cells are only needed while building: do not hold their memory between builds
        drop((cell_of, start_w));
        self.drift = 0.0;
        self.builds += 1;
        // SAFETY: every slot of the order was written in phase 2
        unsafe { order_w.into_vec() }
    }
}

/// A spring carried over a rebuild: its key ([`spring_key`]) and the spring seen from the
/// lower id (m).
type Carried = (u64, Vector3<f64>);

/// The particle arrays a list is built from, in the new slot order.
#[derive(Clone, Copy)]
struct Sorted<'a> {
    /// m, where the next force evaluation happens (`position_next`)
    position: &'a [Vector3<f64>],
    radius: &'a [f64],
    id: &'a [u32],
}

/// The carried-spring key of entry (i, j): (lower id, higher id or wall; a wall's code
/// is above every id), and whether i is the higher id, whose view of the spring is the
/// negated one (the law's spring negates exactly under i <-> j: see `contact`).
#[inline]
fn spring_key(id_i: u32, id_j: u32) -> (u64, bool) {
    if id_i < id_j {
        (((id_i as u64) << 32) | id_j as u64, false)
    } else {
        (((id_j as u64) << 32) | id_i as u64, true)
    }
}

/// Give the chunk's entries in contact now their spring from before the rebuild, by id
/// (so re-sorting is harmless), oriented from the entry's particle.
fn carry_springs(chunk: &mut Chunk, p: &Sorted, domain: &Domain, carried: &[&[Carried]]) {
    chunk.history.clear();
    chunk.history_next.clear();
    for local in 0..chunk.len() {
        let i = chunk.start + local;
        let (xi, ri) = (p.position[i], p.radius[i]);
        for e in chunk.entries(local) {
            let entry = chunk.neighbors[e];
            let (touching, id_j) = if let Some(j) = partner(entry) {
                let reach = ri + p.radius[j];
                (domain.min_image(xi - p.position[j]).norm_squared() < reach * reach, p.id[j])
            } else {
                let w = entry - WALL_BASE;
                let j = entry;
                let k = (w / 2) as usize;
                let gap = if w.is_multiple_of(2) { xi[k] - ri } else { domain.length[k] - xi[k] - ri };
                (gap < 0.0, j)
            };
            if touching {
                let (key, flip) = spring_key(p.id[i], id_j);
                // keys are unique: at most one of the sorted parts holds it
                if let Some(spring) =
                    carried.iter().find_map(|part| part.binary_search_by_key(&key, |c| c.0).ok().map(|k| part[k].1))
                {
                    chunk.history_slot[e] = chunk.history.len() as u32;
                    chunk.history.push(if flip { -spring } else { spring });
                }
            }
        }
    }
    let h = chunk.history.len();
    trim(&mut chunk.history, h);
    trim(&mut chunk.history_next, h);
}

/// Cell c has a neighbour cell on both sides along every axis without wrapping, and every
/// axis has at least five cells (so two cells are under half the box).
#[inline(always)]
fn interior_fast_path(grid: &CellGrid, c: [usize; 3]) -> bool {
    // 1 <= c <= dims - 2 as one unsigned comparison each, no branch between the axes
    let [nx, ny, nz] = grid.dims;
    (nx.min(ny).min(nz) >= 5)
        & (c[0].wrapping_sub(1) < nx.wrapping_sub(2))
        & (c[1].wrapping_sub(1) < ny.wrapping_sub(2))
        & (c[2].wrapping_sub(1) < nz.wrapping_sub(2))
}

/// Push the entries of the slots j of a..b above i within reach of particle i at xi of
/// radius ri (r_i + r_j + skin), the separation taken through `image`; `entry` encodes
/// slot j (plain or [`IMAGE`]).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scan_slots(
    list: &mut Vec<u32>,
    (i, xi, ri): (usize, Vector3<f64>, f64),
    a: u32,
    b: u32,
    p: &Sorted,
    skin: f64,
    image: impl Fn(Vector3<f64>) -> Vector3<f64>,
    entry: impl Fn(usize) -> u32,
) {
    for j in (a as usize).max(i + 1)..b as usize {
        let d = image(xi - p.position[j]);
        let reach = ri + p.radius[j] + skin;
        if d.norm_squared() < reach * reach {
            list.push(entry(j));
        }
    }
}

/// The chunk's lists: forward neighbours (slot j > i, within the cutoff plus skin) and
/// nearby walls of the particles start..end, as local CSR, with no springs yet.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn half_list(
    out: &mut Chunk,
    start: usize,
    end: usize,
    p: &Sorted,
    domain: &Domain,
    grid: &CellGrid,
    cell_start: &[u32],
    skin: f64,
) {
    out.start = start;
    out.offsets.clear();
    out.offsets.reserve_exact(end - start + 1);
    out.offsets.push(0);
    // keep the capacity of the last build: the entry count changes little between builds
    out.neighbors.clear();
    let mut stencil = Vec::with_capacity(27);
    let mut ranges = [(0u32, 0u32); 27];
    let mut candidates: Vec<u32> = vec![0; 64];
    // from the first cell (x - 1) of the row of a cell (x, y, z) to those of its forward
    // rows (y, z), (y + 1, z), (y - 1, z + 1), (y, z + 1), (y + 1, z + 1): the rows
    // that can hold slots above the cell's, in the order of the general path
    let (nx, nxy) = (grid.dims[0], grid.dims[0] * grid.dims[1]);
    let forward_rows = [0, nx, nxy - nx, nxy, nxy + nx];
    let small = (0..3).any(|k| domain.periodic[k] && grid.dims[k] < 3);
    // an interior particle is at least a cell (more than a skin) from every face, so a pair
    // with it stays plain if the partner cannot wrap before the next rebuild: it moves
    // under half a skin, so a skin from every periodic face is enough
    let clear_of_faces =
        |x: &Vector3<f64>| (0..3).all(|k| !domain.periodic[k] || (x[k] >= skin && x[k] <= domain.length[k] - skin));
    let plain_or_image = |j: usize| {
        if clear_of_faces(&p.position[j]) {
            j as u32
        } else {
            IMAGE + j as u32
        }
    };
    for i in start..end {
        let xi = p.position[i];
        let ri = p.radius[i];
        let c = grid.coord(&xi);
        if interior_fast_path(grid, c) {
            // an interior cell (the common case): only the five forward rows of the 27-cell
            // block can hold slots above i (cells are numbered x fastest, and slots follow
            // cells), visited in the general path's order, so the list is the same; no pair
            // of the block is farther apart than two cells, under half a box on any axis of
            // five cells or more, so the minimum image is the plain difference
            //
            // The rows hold a few particles each, a number that varies from particle to
            // particle: looping over each row would mispredict its exit every time. So the
            // candidates are gathered first, each row copying a fixed four slots and
            // advancing by its true count (a longer row finishes in a loop), then tested in
            // one loop that keeps them branch-free (written, then counted if within reach).
            let [x, y, z] = c;
            // the five forward rows, each from its cell x - 1 to x + 1: where their
            // particles start and end (read first, so that the buffer is sized once)
            let first = grid.index([x - 1, y, z]);
            // (first slot above i, how many), slots below 2^31
            let mut rows = [(0u32, 0usize); 5];
            let mut total = 0usize;
            let above = i as u32 + 1;
            for (row, &offset) in rows.iter_mut().zip(&forward_rows) {
                let ends = &cell_start[first + offset..first + offset + 4];
                let a = ends[0].max(above);
                let count = ends[3].saturating_sub(a) as usize;
                *row = (a, count);
                total += count;
            }
            if candidates.len() < total + 4 {
                candidates.resize(2 * (total + 4), 0);
            }
            let mut n_cand = 0usize;
            for &(a32, count) in &rows {
                let slots = &mut candidates[n_cand..];
                let first_four: &mut [u32; 4] = (&mut slots[..4]).try_into().expect("four slots");
                *first_four = [a32, a32 + 1, a32 + 2, a32 + 3];
                if count > 4 {
                    for (k, slot) in (4..).zip(&mut slots[4..count]) {
                        *slot = a32 + k;
                    }
                }
                n_cand += count;
            }
            let mut n_found = 0usize;
            for k in 0..n_cand {
                let j = candidates[k] as usize;
                let d2 = (xi - p.position[j]).norm_squared();
                let reach = ri + p.radius[j] + skin;
                candidates[n_found] = j as u32;
                n_found += (d2 < reach * reach) as usize;
            }
            for &j in &candidates[..n_found] {
                out.neighbors.push(plain_or_image(j as usize));
            }
            // interior cells are at least one cell (the cutoff) away from any wall
            out.offsets.push(out.neighbors.len() as u32);
            continue;
        }
        let n_ranges = if small {
            // tiny periodic grids: explicit, de-duplicated cell list
            grid.stencil(c, &domain.periodic, &mut stencil);
            for (k, &cell) in stencil.iter().enumerate() {
                ranges[k] = (cell_start[cell], cell_start[cell + 1]);
            }
            stencil.len()
        } else {
            let mut r18 = [(0u32, 0u32); 18];
            let m = grid.row_ranges(cell_start, c, &domain.periodic, &mut r18);
            ranges[..m].copy_from_slice(&r18[..m]);
            m
        };
        for &(a, b) in &ranges[..n_ranges] {
            scan_slots(&mut out.neighbors, (i, xi, ri), a, b, p, skin, |d| domain.min_image(d), |j| IMAGE + j as u32);
        }
        for k in 0..3 {
            if !domain.periodic[k] {
                let wall = WALL_BASE + 2 * k as u32;
                if xi[k] - ri < skin {
                    out.neighbors.push(wall);
                }
                if domain.length[k] - xi[k] - ri < skin {
                    out.neighbors.push(wall + 1);
                }
            }
        }
        out.offsets.push(out.neighbors.len() as u32);
    }
    let mut near_face = out.near_face.take().unwrap_or_default();
    near_face.clear();
    for (local, x) in p.position[start..end].iter().enumerate() {
        if !clear_of_faces(x) {
            near_face.push(local as u16);
        }
    }
    let n_near = near_face.len();
    trim(&mut near_face, n_near);
    out.near_face = Some(near_face);
    let total = out.neighbors.len();
    trim(&mut out.neighbors, total);
    out.history_slot.clear();
    out.history_slot.resize(total, NO_HISTORY);
    trim(&mut out.history_slot, total);
    out.gate.clear();
    out.gate.resize(end - start, 0);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A threshold never promises more than the gap allows: at drift D, a pair at
    /// distance d >= R (its reach) gets T units with T * unit <= D + (d - R) / 2, up to
    /// the far edge of the list (d = R + 2 skin); an overlapping pair is tested again at
    /// the next step (T <= now); and the bound
    /// it is not far below for equal spheres of the largest size (the benchmark's case).
    #[test]
    fn gate_thresholds_are_conservative() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(11);
        let domain = Domain::new(Vector3::repeat(10.0), [true; 3]);
        let (skin, max_radius) = (0.1, 0.5);
        let mut list = NeighborList::new(&domain, max_radius, skin);
        let mut checked = 0;
        for _ in 0..100_000 {
            list.drift = rng.gen_range(0.0..0.5 * skin);
            let gate = Gate::new(&list);
            let unit = 0.5 * skin / f64::from(u16::MAX);
            assert!(f64::from(gate.now) * unit >= list.drift, "now is rounded up");
            let reach = rng.gen_range(0.4..2.0 * max_radius);
            let d = rng.gen_range(0.5 * reach..reach + 2.0 * skin);
            let t = gate.threshold(d * d, reach);
            let allowed = list.drift + 0.5 * (d - reach);
            if d >= reach {
                assert!(f64::from(t) * unit <= allowed + 1e-15, "d {d} reach {reach}: {t} units");
            }
            if d > reach && allowed < 0.5 * skin && reach > 1.9 * max_radius {
                // equal spheres of the largest size: d + R >= 2 R is within 10% of the
                // span 4 r_max + 2 skin, so the bound keeps over 80% of the gap
                let half_gap = 0.5 * (d - reach);
                assert!(f64::from(t) * unit >= list.drift + 0.8 * half_gap - unit, "too cautious: {t}");
                checked += 1;
            }
            if d <= reach {
                assert!(t <= gate.now, "a contact is tested again next step");
            }
        }
        assert!(checked > 300, "{checked} tightness checks");
        list.skip_distant = false;
        assert_eq!(Gate::new(&list).now, u16::MAX, "off: every test runs");
    }

    /// Every particle's list equals the brute-force set of higher-slot partners within
    /// r_i + r_j + skin (minimum image on periodic axes) and of walls within the skin, and
    /// every plain entry is one the minimum image leaves alone, for a polydisperse
    /// random packing whose cell grid has both interior cells (the five-row path) and cells
    /// on the faces (the general path), fully periodic and with walls on y.
    #[test]
    fn lists_equal_brute_force_pairs() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
        for periodic in [[true; 3], [true, false, true]] {
            let domain = Domain::new(Vector3::new(9.0, 11.0, 10.0), periodic);
            let (skin, max_radius) = (0.15, 0.5);
            let n = 1500;
            let x: Vec<Vector3<f64>> =
                (0..n).map(|_| Vector3::from_fn(|k, _| rng.gen_range(0.0..domain.length[k]))).collect();
            let r: Vec<f64> = (0..n).map(|_| rng.gen_range(0.3..max_radius)).collect();
            let mut p = Particles::new(x, r, 1000.0);
            let mut list = NeighborList::new(&domain, max_radius, skin);
            list.rebuild(&mut p, &domain);
            let interior =
                (0..n).filter(|&i| interior_fast_path(&list.grid, list.grid.coord(&p.position_next[i]))).count();
            assert!(interior > n / 4 && interior < n, "both paths must be exercised: {interior} of {n} interior");
            let (mut pairs, mut walls, mut plain) = (0, 0, 0);
            for i in 0..n {
                let chunk = &list.chunks[i / CHUNK];
                let local = i - chunk.start;
                let (xi, ri) = (p.position_next[i], p.radius[i]);
                let entries = &chunk.neighbors[chunk.entries(local)];
                for &e in entries.iter().filter(|&&e| e < IMAGE) {
                    // a plain entry: both a skin from every periodic face, and the plain
                    // difference is the minimum image
                    let d = xi - p.position_next[e as usize];
                    assert_eq!(d, domain.min_image(d), "plain entry {i}-{e}");
                    for x in [xi, p.position_next[e as usize]] {
                        assert!((0..3).all(|k| !periodic[k] || (x[k] >= skin && x[k] <= domain.length[k] - skin)));
                    }
                    plain += 1;
                }
                let mut got: Vec<u32> = entries.iter().map(|&e| partner(e).map_or(e, |j| j as u32)).collect();
                got.sort_unstable();
                let mut want: Vec<u32> = (0..n)
                    .filter(|&j| {
                        let reach = ri + p.radius[j] + skin;
                        j > i && domain.min_image(xi - p.position_next[j]).norm_squared() < reach * reach
                    })
                    .map(|j| j as u32)
                    .collect();
                pairs += want.len();
                for k in (0..3).filter(|&k| !periodic[k]) {
                    if xi[k] - ri < skin {
                        want.push(WALL_BASE + 2 * k as u32);
                    }
                    if domain.length[k] - xi[k] - ri < skin {
                        want.push(WALL_BASE + 2 * k as u32 + 1);
                    }
                }
                walls += want.iter().filter(|&&j| j >= WALL_BASE).count();
                want.sort_unstable();
                assert_eq!(got, want, "particle {i} at {xi:?}, periodic {periodic:?}");
            }
            assert!(pairs > n, "a dense enough packing: {pairs} pairs");
            // many pairs plain, not all
            assert!(plain > pairs / 4 && plain < pairs, "{plain} plain of {pairs} pairs");
            assert_eq!(walls > 0, !periodic[1], "wall entries only with walls: {walls}");
        }
    }
}
