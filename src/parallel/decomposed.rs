//! The DEM stage over a communicator: each process steps its own particles and ghost
//! copies of its neighbours' particles near its sub-box's faces, edges and corners
//! ([`ProcessGrid`]: slabs along y by default) with the serial [`Dem`].
//!
//! Messages go in stages, one per cut axis (x, then y, then z), each to the process below
//! and the one above along it ([`ProcessGrid::stages`]): what crosses an edge or a corner
//! is relayed by the processes across the faces, one stage after another, as LAMMPS
//! does. A 3-D grid then needs six messages a step where a message per neighbouring
//! process is 26: at many processes the exchange is bound by the latency of its messages
//! (docs/scaling.md).
//!
//! Between rebuilds the set of particles a process holds is fixed; after every step the
//! ghosts' new state (what the next force evaluation reads) goes out from their owners
//! through the stages, so the forces on owned particles are those of the serial run, to
//! round-off (the order in which a particle's contact forces are summed follows its
//! process's slots). At a rebuild, which every process makes when any one's list needs it:
//! 1. particles whose `position_next` left the sub-box move to their new owner (a
//!    neighbour: a particle moves less than half a skin between rebuilds, a sub-box is at
//!    least two reaches across every cut axis), with the springs of their contacts, stage
//!    by stage: at each, those outside the sub-box along its axis;
//! 2. every particle a process holds (owned, or a ghost of an earlier stage) within the
//!    reach (contact distance plus skin) of a face along the stage's axis goes as a ghost
//!    to the process across it, with the springs of its contacts;
//! 3. each process rebuilds its list over its owned particles and ghosts, the springs
//!    taken from the owner of the pair's lower id where both owners sent one.
//!
//! A spring is exact on every process that holds both its particles since the contact
//! began; the owner of a particle always does (its contact partners lie within the reach),
//! which is why springs start only from owners (and a relay passes on what it received).

use super::wire::{self, Parcel, SpringRecord};
use super::{Communicator, GhostRoute, ProcessGrid, Tag};
use crate::dem::{ContactParams, ContactStats, Dem, Domain, FluidForces, NeighborList, Particles};
use nalgebra::Vector3;

/// Bytes a process sent, by kind (docs/parallel.md).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Traffic {
    /// ghost state, every step
    pub halo_bytes: u64,
    pub halo_exchanges: u64,
    /// migrants and ghosts with their springs, at rebuilds
    pub rebuild_bytes: u64,
    /// list builds, the start's included as the serial DEM counts them (the start's
    /// sends nothing: every process finds its ghosts in the whole state)
    pub rebuilds: u64,
    /// ghosts held now
    pub ghosts: usize,
}

pub struct DecomposedDem<'c, C: Communicator> {
    pub dem: Dem,
    comm: &'c C,
    pub grid: ProcessGrid,
    /// the stages of the exchange, with the ghost slots of their messages
    stages: Vec<Stage>,
    /// particles over all processes
    pub global_count: usize,
    pub traffic: Traffic,
    /// whether the next step rebuilds, decided after the last one while its ghosts' state
    /// travelled (`None`: decide when asked)
    decided: Option<bool>,
}

/// Values a caller keeps per slot (`width` per slot, slot order) that must follow their
/// particles through a rebuild, migrations included: the coupling's gas values at the
/// particles. An owned particle's values are carried to its new slot, on its new process
/// if it migrates; a ghost's are zero (its owner's are the ones that count).
#[derive(Clone, Debug, Default)]
pub struct Carried {
    pub width: usize,
    pub values: Vec<f64>,
}

/// One stage of the exchange (a cut axis) and the ghosts sent and received in it every
/// step, on each side: 0 below, 1 above (`None` beyond a wall).
#[derive(Clone, Debug, Default)]
struct Stage {
    sides: [Option<Side<usize>>; 2],
}

/// The process on one side of a stage, and the ghosts exchanged with it: slots (or ids)
/// sent to it in the order sent, which may be ghosts of earlier stages passed on, and
/// those received from it in the order received.
#[derive(Clone, Debug, Default)]
struct Side<T> {
    rank: usize,
    send: Vec<T>,
    recv: Vec<T>,
}

impl<T> Side<T> {
    /// The same side with its lists turned into others (ids into slots, slots into ids).
    fn map<U>(&self, f: impl Fn(&[T]) -> Vec<U>) -> Side<U> {
        Side { rank: self.rank, send: f(&self.send), recv: f(&self.recv) }
    }
}

/// Messages to send: (rank, tag, bytes).
type Outgoing = Vec<(usize, Tag, Vec<u8>)>;

/// The messages of one stage: `(rank, tag, bytes)` to each side with a process, and what
/// is expected back, `(rank, tag)`, in side order. A side's message carries the tag of its
/// direction; the one from it, the other (what the process below sends goes up).
fn stage_messages(
    ranks: [Option<usize>; 2],
    tags: (Tag, Tag),
    mut payload: impl FnMut(usize) -> Vec<u8>,
) -> (Outgoing, Vec<(usize, Tag)>) {
    let mut outgoing = Vec::new();
    let mut incoming = Vec::new();
    for side in 0..2 {
        if let Some(r) = ranks[side] {
            outgoing.push((r, Tag::towards(side, tags), payload(side)));
            incoming.push((r, Tag::towards(1 - side, tags)));
        }
    }
    (outgoing, incoming)
}

/// The received messages of a stage by side (`None` for a side without a process).
fn by_side(ranks: [Option<usize>; 2], got: Vec<Vec<u8>>) -> [Option<Vec<u8>>; 2] {
    let mut got = got.into_iter();
    ranks.map(|r| r.map(|_| got.next().expect("one message per side")))
}

/// Particles on the move at a rebuild, with the values a caller carries (`width` per
/// particle, in the same order).
#[derive(Default)]
struct Moving {
    records: Vec<wire::ParticleRecord>,
    values: Vec<f64>,
    width: usize,
}

impl Moving {
    fn new(width: usize) -> Self {
        Self { records: vec![], values: vec![], width }
    }
}

/// The ids sent and received per stage and side (what [`DecomposedDem::index`] turns into
/// slots).
type StageIds = Vec<[Option<Side<u32>>; 2]>;

/// What every process's DEM is built with (the resolved scene's, the same on every rank).
#[derive(Clone, Debug)]
pub struct DemSettings {
    pub domain: Domain,
    pub contact: ContactParams,
    /// DEM step (s)
    pub dt: f64,
    pub gravity: Vector3<f64>,
    /// Verlet skin (m)
    pub skin: f64,
    /// processes along x, y, z (`domain.process_grid`); `None`: slabs along y
    pub process_grid: Option<[usize; 3]>,
}

impl<'c, C: Communicator> DecomposedDem<'c, C> {
    /// Every process passes the same `all` particles (the scene builds them identically
    /// everywhere) and keeps those of its sub-box.
    pub fn new(comm: &'c C, mut all: Particles, settings: DemSettings) -> Result<Self, String> {
        let DemSettings { domain, contact: params, dt, gravity, skin, process_grid } = settings;
        let r_max = all.radius.iter().cloned().fold(0.0, f64::max);
        let grid = ProcessGrid::new(&domain, comm.size(), process_grid, 2.0 * r_max + skin)?;
        for x in all.position.iter_mut() {
            *x = domain.wrap(*x);
        }
        let bands = Bands::of(&grid, comm.rank(), all.len(), |i| all.position[i]);
        let local = bands.particles(&all);
        let mut dem = Dem::new(local, domain.clone(), params, dt, gravity, skin);
        // one list reach on every process, whatever sizes its own particles have
        let mut list = NeighborList::new(&domain, r_max, skin);
        list.skip_distant = dem.neighbors.skip_distant;
        let drift = dem.neighbors.drift;
        dem.neighbors = list;
        dem.neighbors.rebuild(&mut dem.particles, &domain);
        // the start's half step counts towards the next rebuild, as in the serial DEM
        dem.neighbors.drift = drift;
        let traffic = Traffic { rebuilds: 1, ..Traffic::default() };
        let mut d = Self::assemble(comm, grid, dem, &bands, &all, all.len(), traffic);
        // the start's half kick gave the ghosts wrong velocities: take the owners'
        d.halo();
        Ok(d)
    }

    /// The decomposition around a built `dem` holding `bands` of `all`: the owned mask and
    /// the slots of the ghost messages.
    /// `all` holds `global_count` particles or, when resuming from pieces, some of them.
    fn assemble(
        comm: &'c C,
        grid: ProcessGrid,
        dem: Dem,
        bands: &Bands,
        all: &Particles,
        global_count: usize,
        traffic: Traffic,
    ) -> Self {
        let mut d = Self { dem, comm, grid, stages: vec![], global_count, traffic, decided: None };
        let ids = |slots: &[usize]| -> Vec<u32> { slots.iter().map(|&i| all.id[i]).collect() };
        let owned_ids = IdSet::of(global_count, ids(&bands.mine).into_iter());
        let stages: StageIds =
            bands.stages.iter().map(|sides| sides.each_ref().map(|side| side.as_ref().map(|s| s.map(ids)))).collect();
        d.index(&owned_ids, &stages);
        d
    }

    /// After a list build: the owned mask and the slots of the ghost messages, from the
    /// ids sent to and received from each side of each stage.
    fn index(&mut self, owned: &IdSet, stages: &StageIds) {
        let p = &self.dem.particles;
        let mut slot = vec![u32::MAX; self.global_count];
        for (s, &id) in p.id.iter().enumerate() {
            slot[id as usize] = s as u32;
        }
        let slots = |ids: &[u32]| -> Vec<usize> { ids.iter().map(|&id| slot[id as usize] as usize).collect() };
        self.dem.owned = Some(p.id.iter().map(|&id| owned.contains(id)).collect());
        self.stages = stages
            .iter()
            .map(|sides| Stage { sides: sides.each_ref().map(|side| side.as_ref().map(|s| s.map(slots))) })
            .collect();
        self.traffic.ghosts = stages.iter().flatten().flatten().map(|s| s.recv.len()).sum();
    }

    /// Which slots this process owns (the others are ghosts).
    pub fn owned(&self) -> &[bool] {
        self.dem.owned.as_deref().expect("set at every build")
    }

    /// The ghosts' state from their owners, stage by stage: a stage passes on the state
    /// that the earlier ones brought.
    fn halo(&mut self) {
        if self.stages.is_empty() {
            return;
        }
        for stage in &self.stages {
            let ranks = stage.sides.each_ref().map(|s| s.as_ref().map(|s| s.rank));
            let p = &self.dem.particles;
            let sides = &stage.sides;
            let (outgoing, incoming) = stage_messages(ranks, (Tag::HaloDown, Tag::HaloUp), |side| {
                wire::pack_halo(p, &sides[side].as_ref().expect("a side with a process").send)
            });
            self.traffic.halo_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
            let got = by_side(ranks, self.comm.exchange(outgoing, &incoming));
            let p = &mut self.dem.particles;
            for (side, bytes) in stage.sides.iter().zip(&got) {
                if let (Some(side), Some(bytes)) = (side, bytes) {
                    wire::unpack_halo(p, &side.recv, bytes);
                }
            }
        }
        self.traffic.halo_exchanges += 1;
    }

    /// One step of every process: a rebuild where any list needs one, the forces and the
    /// kick-drift (`Dem::advance`), the ghosts' new state.
    pub fn step(&mut self) {
        self.update_neighbors(None);
        self.advance(None);
    }

    /// As [`Self::step`] with the particles' state written in place
    /// (`Dem::advance_in_place`: the same bits, half the memory traffic). The previous
    /// leapfrog level goes stale: the step before anything reads the whole state
    /// ([`Self::totals`], [`Self::gather`], [`Self::state_piece`], the VTK pieces) must be
    /// a [`Self::step`].
    pub fn step_in_place(&mut self) {
        self.update_neighbors(None);
        self.advance_in_place(None);
    }

    /// The distributed rebuild where any process's list needs one (every process takes
    /// part); true when it ran. `carried` values follow their particles.
    pub fn update_neighbors(&mut self, carried: Option<&mut Carried>) -> bool {
        let due = self.rebuild_due();
        if due {
            self.rebuild(carried);
        }
        due
    }

    /// Whether any process's list needs a rebuild now (every process takes part, and each
    /// takes the largest drift as its own so they agree on the next one too).
    /// After a step the decision was taken while the ghosts' state travelled
    /// ([`Self::advance`]); otherwise it is taken now.
    pub fn rebuild_due(&mut self) -> bool {
        if let Some(due) = self.decided.take() {
            return due;
        }
        let m = self.comm.max(&self.decision_values());
        self.decide(&m)
    }

    /// What the processes' rebuild decision reduces: this process's drift bound and
    /// whether its list needs a rebuild.
    fn decision_values(&self) -> [f64; 2] {
        [self.dem.neighbors.drift, (self.dem.collisions && self.dem.neighbors.needs_rebuild()) as u8 as f64]
    }

    fn decide(&mut self, maxima: &[f64]) -> bool {
        self.dem.neighbors.drift = maxima[0];
        self.dem.collisions && (maxima[1] > 0.0 || self.dem.neighbors.needs_rebuild())
    }

    /// The ghosts' new state after a step, with the next step's rebuild decision reduced
    /// meanwhile (`Communicator::max_while`): the allreduce and the halo's messages wait
    /// out their latencies together. The decision reads only the drift, which the halo
    /// leaves alone, so it is the one the next step would take.
    fn halo_deciding(&mut self) {
        let values = self.decision_values();
        let comm = self.comm;
        let maxima = comm.max_while(&values, &mut || self.halo());
        self.decided = Some(self.decide(&maxima));
    }

    /// The distributed rebuild, now, on every process (after [`Self::rebuild_due`] said so
    /// on every one); `carried` values follow their particles.
    pub fn rebuild_carrying(&mut self, carried: Option<&mut Carried>) {
        self.rebuild(carried);
    }

    /// The forces and the kick-drift of every slot (`Dem::advance`, with the gas's if
    /// given, in slot order), then the ghosts' new state from their owners.
    pub fn advance(&mut self, fluid: Option<&FluidForces>) {
        self.dem.advance(fluid);
        self.halo_deciding();
    }

    /// [`Self::advance`] written in place ([`Self::step_in_place`] says what that asks).
    pub fn advance_in_place(&mut self, fluid: Option<&FluidForces>) {
        self.dem.advance_in_place(fluid);
        self.halo_deciding();
    }

    /// The ghosts' state (position_next, velocity, angular velocity) from their owners,
    /// after a caller changed the owned particles' (the coupling's rewind to the start).
    pub fn refresh_ghosts(&mut self) {
        self.decided = None;
        self.halo();
    }

    /// The distributed rebuild (module docs).
    fn rebuild(&mut self, carried: Option<&mut Carried>) {
        self.decided = None;
        let domain = self.dem.domain.clone();
        let p = &self.dem.particles;
        let owned = self.owned();
        let n = self.global_count;
        let owned_ids = IdSet::of(n, (0..p.len()).filter(|&i| owned[i]).map(|i| p.id[i]));
        // springs this process is an owner for
        let mut pool: Vec<SpringRecord> = self
            .dem
            .neighbors
            .springs(p)
            .into_iter()
            .filter_map(|(key, spring)| {
                let (lo, hi) = ((key >> 32) as u32, key as u32);
                let lo_owned = owned_ids.contains(lo);
                (lo_owned || owned_ids.contains(hi)).then_some(SpringRecord { key, spring, from_lower_owner: lo_owned })
            })
            .collect();
        // 1. migration, stage by stage, the particles in slot order (a process alone
        //    re-sorts exactly as the serial DEM does)
        let width = carried.as_ref().map_or(0, |c| c.width);
        let values_of = |i: usize| carried.as_ref().map_or(&[][..], |c| &c.values[i * width..(i + 1) * width]);
        let mut moving = Moving::new(width);
        for i in (0..p.len()).filter(|&i| owned[i]) {
            moving.records.push(wire::record(p, i));
            moving.values.extend_from_slice(values_of(i));
        }
        let Moving { records: kept, values: kept_values, .. } = self.migrate(moving, &mut pool);
        let kept_count = kept.len();
        let owned_ids = IdSet::of(n, kept.iter().map(|r| r.id));
        // 2. ghosts, stage by stage
        let (local, sent_and_got) = self.send_ghosts(kept, &mut pool);

        // 3. the list, springs from the lower id's owner where there is a choice
        pool.sort_by_key(|s| (s.key, !s.from_lower_owner));
        pool.dedup_by_key(|s| s.key);
        let springs: Vec<(u64, Vector3<f64>)> = pool.iter().map(|s| (s.key, s.spring)).collect();
        self.dem.particles = wire::particles_of(&local);
        self.dem.owned = None;
        self.dem.neighbors.rebuild_with_springs(&mut self.dem.particles, &domain, &springs);
        self.index(&owned_ids, &sent_and_got);
        self.traffic.rebuilds += 1;
        // the carried values to the particles' new slots (the list build re-sorted them)
        if let Some(c) = carried {
            let mut kept_at = vec![u32::MAX; n];
            for (k, r) in local[..kept_count].iter().enumerate() {
                kept_at[r.id as usize] = k as u32;
            }
            let p = &self.dem.particles;
            c.values.clear();
            c.values.resize(p.len() * width, 0.0);
            for (slot, &id) in p.id.iter().enumerate() {
                let k = kept_at[id as usize];
                if k != u32::MAX {
                    let k = k as usize;
                    c.values[slot * width..(slot + 1) * width]
                        .copy_from_slice(&kept_values[k * width..(k + 1) * width]);
                }
            }
        }
    }

    /// Step 1 of a rebuild: the owned particles (with their carried values) to their new
    /// owners, stage by stage: at each, those outside the sub-box along its axis go to the
    /// side they left by, with the springs of `pool` they take part in; what arrives (a
    /// migrant that crossed an edge passed on) joins `pool` and the particles. Returns this
    /// process's particles after the move.
    fn migrate(&mut self, mut kept: Moving, pool: &mut Vec<SpringRecord>) -> Moving {
        let (rank, n, width) = (self.comm.rank(), self.global_count, kept.width);
        for (k, ranks) in self.grid.stages(rank) {
            let mut staying = Moving::new(width);
            let mut leaving: [Moving; 2] = std::array::from_fn(|_| Moving::new(width));
            for (m, r) in kept.records.into_iter().enumerate() {
                let values = &kept.values[m * width..(m + 1) * width];
                let to = match self.grid.leaving_side(rank, &self.dem.domain.wrap(r.position_next), k) {
                    None => &mut staying,
                    Some(side) => {
                        assert!(ranks[side].is_some(), "particle {} crossed a wall of the box", r.id);
                        &mut leaving[side]
                    }
                };
                to.records.push(r);
                to.values.extend_from_slice(values);
            }
            let (outgoing, incoming) = stage_messages(ranks, (Tag::MigrateDown, Tag::MigrateUp), |side| {
                let Moving { records: particles, values: carried, .. } = std::mem::take(&mut leaving[side]);
                let springs = springs_of(pool, particles.iter().map(|r| r.id), n);
                Parcel { particles, springs, carried }.encode()
            });
            self.traffic.rebuild_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
            for bytes in self.comm.exchange(outgoing, &incoming) {
                let parcel = Parcel::decode(&bytes);
                staying.records.extend(parcel.particles);
                pool.extend(parcel.springs);
                staying.values.extend(parcel.carried);
            }
            kept = staying;
        }
        kept
    }

    /// Step 2 of a rebuild: ghosts, stage by stage: what this process holds (its `owned`
    /// particles and the ghosts of the earlier stages) within reach of a face along the
    /// stage's axis goes to the process across it, with the springs of `pool` it takes part
    /// in; what arrives joins `pool`. Returns the particles held (owned first, then the
    /// ghosts in the order received) and the ids sent and received per stage and side.
    fn send_ghosts(
        &mut self,
        owned: Vec<wire::ParticleRecord>,
        pool: &mut Vec<SpringRecord>,
    ) -> (Vec<wire::ParticleRecord>, StageIds) {
        let (rank, n) = (self.comm.rank(), self.global_count);
        let mut local = owned;
        let mut sent_and_got: StageIds = Vec::new();
        let ids = |parcel: &Parcel| -> Vec<u32> { parcel.particles.iter().map(|r| r.id).collect() };
        for (k, ranks) in self.grid.stages(rank) {
            let mut parcels: [Parcel; 2] = Default::default();
            for r in &local {
                let near = self.grid.ghost_sides(rank, &self.dem.domain.wrap(r.position_next), k);
                for side in (0..2).filter(|&side| near[side]) {
                    parcels[side].particles.push(r.clone());
                }
            }
            for parcel in &mut parcels {
                parcel.springs = springs_of(pool, parcel.particles.iter().map(|r| r.id), n);
            }
            let sent = parcels.each_ref().map(ids);
            let (outgoing, incoming) =
                stage_messages(ranks, (Tag::GhostsDown, Tag::GhostsUp), |side| parcels[side].encode());
            self.traffic.rebuild_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
            let got = by_side(ranks, self.comm.exchange(outgoing, &incoming));
            let mut sides: [Option<Side<u32>>; 2] = [None, None];
            for (side, bytes) in got.into_iter().enumerate() {
                let (Some(r), Some(bytes)) = (ranks[side], bytes) else { continue };
                let parcel = Parcel::decode(&bytes);
                sides[side] = Some(Side { rank: r, send: sent[side].clone(), recv: ids(&parcel) });
                local.extend(parcel.particles);
                pool.extend(parcel.springs);
            }
            sent_and_got.push(sides);
        }
        (local, sent_and_got)
    }

    /// Sums over the processes of the owned particles' kinetic and rotational energy (J),
    /// momentum (kg m/s), mass (kg), and the contact statistics of this process's share.
    pub fn totals(&self) -> Totals {
        assert!(self.dem.state_complete(), "the state after in-place steps: end with a double-buffered step");
        let p = &self.dem.particles;
        let owned = self.owned();
        let (mut ke, mut re, mut mom, mut mass, mut scale) = (0.0, 0.0, Vector3::zeros(), 0.0, 0.0);
        for i in (0..p.len()).filter(|&i| owned[i]) {
            let (v, w, m) = (self.dem.synchronized_velocity(i), self.dem.synchronized_angular_velocity(i), p.mass(i));
            ke += 0.5 * m * v.norm_squared();
            re += 0.5 * w.norm_squared() / p.inv_inertia(i);
            mom += v * m;
            mass += m;
            scale += m * v.norm();
        }
        let s = &self.dem.stats;
        let contacts = (s.pair_contacts + s.wall_contacts) as f64;
        let sums = self.comm.sum(&[
            ke,
            re,
            mom.x,
            mom.y,
            mom.z,
            mass,
            scale,
            s.pair_contacts as f64,
            s.wall_contacts as f64,
            s.sliding_contacts as f64,
            s.elastic_energy,
            s.mean_relative_overlap * contacts,
        ]);
        let max_overlap = self.comm.max(&[s.max_relative_overlap])[0];
        let all_contacts = sums[7] + sums[8];
        Totals {
            kinetic_energy: sums[0],
            rotational_energy: sums[1],
            momentum: Vector3::new(sums[2], sums[3], sums[4]),
            mass: sums[5],
            momentum_scale: sums[6],
            stats: ContactStats {
                pair_contacts: sums[7].round() as usize,
                wall_contacts: sums[8].round() as usize,
                sliding_contacts: sums[9].round() as usize,
                max_relative_overlap: max_overlap,
                mean_relative_overlap: if all_contacts > 0.0 { sums[11] / all_contacts } else { 0.0 },
                elastic_energy: sums[10],
            },
        }
    }

    /// Every owned particle with its velocities at the positions' time, sorted by id, on
    /// rank 0 (`None` elsewhere): for the VTK output and the tests.
    pub fn gather(&self) -> Option<Particles> {
        assert!(self.dem.state_complete(), "the state after in-place steps: end with a double-buffered step");
        let sync = self.dem.synchronized_particles();
        let owned = self.owned();
        let records: Vec<wire::ParticleRecord> =
            (0..sync.len()).filter(|&i| owned[i]).map(|i| wire::record(&sync, i)).collect();
        let parts = self.comm.gather(Parcel { particles: records, ..Parcel::default() }.encode())?;
        let all: Vec<wire::ParticleRecord> = parts.iter().flat_map(|b| Parcel::decode(b).particles).collect();
        Some(wire::particles_of(&all).sorted_by_id())
    }

    /// The particles as ParaView's parallel format: each process writes its owned
    /// particles (velocities at the positions' time) to `dir/STEM_pRANK.vtu`, then rank 0,
    /// once every piece is written, the index `dir/STEM.pvtu` naming them, whose file name
    /// it returns (`None` elsewhere). Nothing is gathered.
    pub fn write_vtk_pieces(&self, dir: &std::path::Path, stem: &str) -> std::io::Result<Option<String>> {
        assert!(self.dem.state_complete(), "the state after in-place steps: end with a double-buffered step");
        let sync = self.dem.synchronized_particles();
        let owned = self.owned();
        let records: Vec<wire::ParticleRecord> =
            (0..sync.len()).filter(|&i| owned[i]).map(|i| wire::record(&sync, i)).collect();
        let piece = |r: usize| format!("{stem}_p{r:04}.vtu");
        let written =
            crate::io::vtk::write_particles(&dir.join(piece(self.comm.rank())), &wire::particles_of(&records));
        // every process says whether its piece is there before the index names it
        let failed = self.comm.max(&[written.is_err() as u8 as f64])[0] > 0.0;
        written?;
        if failed {
            return Err(std::io::Error::other("another process could not write its VTK piece"));
        }
        if self.comm.rank() != 0 {
            return Ok(None);
        }
        let pieces: Vec<String> = (0..self.comm.size()).map(piece).collect();
        let name = format!("{stem}.pvtu");
        crate::io::atomic::write(&dir.join(&name), crate::io::vtk::particles_pvtu(&pieces).as_bytes())?;
        Ok(Some(name))
    }

    /// This process's part of the state: the particles it owns in id order with both
    /// leapfrog levels, and the springs of the pairs whose lower id it owns (so that the
    /// parts of all the processes hold every spring once). Nothing is sent.
    pub fn state_piece(&self) -> DecomposedState {
        assert!(self.dem.state_complete(), "the state after in-place steps: end with a double-buffered step");
        let p = &self.dem.particles;
        let owned = self.owned();
        let records: Vec<wire::ParticleRecord> =
            (0..p.len()).filter(|&i| owned[i]).map(|i| wire::record(p, i)).collect();
        let owned_ids = IdSet::of(self.global_count, records.iter().map(|r| r.id));
        let mut springs: Vec<(u64, Vector3<f64>)> = self
            .dem
            .neighbors
            .springs(p)
            .into_iter()
            .filter(|(key, _)| owned_ids.contains((key >> 32) as u32))
            .collect();
        springs.sort_by_key(|s| s.0);
        DecomposedState {
            particles: wire::particles_of(&records).sorted_by_id(),
            springs,
            global_count: self.global_count,
            time: self.dem.time,
            step_count: self.dem.step_count,
            rebuilds: self.traffic.rebuilds,
        }
    }

    /// Where this process's owned particles lie along x, y and z, as
    /// [`super::pieces::span`] gives it for the index of a checkpoint in pieces (`None` for
    /// no particles).
    pub fn owned_spans(&self) -> Option<[(f64, f64); 3]> {
        let p = &self.dem.particles;
        let owned = self.owned();
        let (domain, rank, g) = (&self.dem.domain, self.comm.rank(), &self.grid);
        let span = |k: usize| {
            let xs = (0..p.len()).filter(|&i| owned[i]).map(|i| domain.wrap(p.position_next[i])[k]);
            super::pieces::span(xs, g.bounds(rank, k), g.length[k], g.periodic[k])
        };
        Some([span(0)?, span(1)?, span(2)?])
    }

    /// The whole state, on rank 0 (`None` elsewhere): every process's
    /// [`Self::state_piece`] gathered and merged, so that any number of processes can
    /// continue it ([`Self::from_state`]).
    pub fn state(&self) -> Option<DecomposedState> {
        let piece = bincode::serialize(&self.state_piece()).expect("a state serialises");
        let parts = self.comm.gather(piece)?;
        let parts = parts.iter().map(|b| bincode::deserialize(b).expect("a state from this build")).collect();
        Some(DecomposedState::merge(parts).expect("the processes' parts of one state"))
    }

    /// Continue `state` (from [`Self::state`], written by any number of processes) on the
    /// processes of `comm`: each keeps the particles of its sub-box, takes its ghosts, and
    /// builds its list with the springs of the state. `state` may hold only some of the
    /// particles ([`DecomposedState::global_count`] says how many there are): it must hold
    /// every particle of this process's sub-box and of its neighbours' (the pieces
    /// [`super::pieces::wanted`] picks).
    #[allow(clippy::too_many_arguments)]
    pub fn from_state(comm: &'c C, state: &DecomposedState, settings: DemSettings) -> Result<Self, String> {
        let DemSettings { domain, contact: params, dt, gravity, skin, process_grid } = settings;
        let all = &state.particles;
        // one list reach on every process, whichever pieces of a state each holds
        let r_max = comm.max(&[all.radius.iter().cloned().fold(0.0, f64::max)])[0];
        let grid = ProcessGrid::new(&domain, comm.size(), process_grid, 2.0 * r_max + skin)?;
        let bands = Bands::of(&grid, comm.rank(), all.len(), |i| domain.wrap(all.position_next[i]));
        let local = bands.particles(all);
        // a Dem of these particles, then their state as it was (not the start of a run)
        let mut dem = Dem::new(local.clone(), domain.clone(), params, dt, gravity, skin);
        dem.restore(crate::dem::DemCheckpoint {
            particles: local,
            chunks: vec![],
            drift: 0.0,
            builds: 0,
            time: state.time,
            step_count: state.step_count,
            stats: ContactStats::default(),
        });
        let mut list = NeighborList::new(&domain, r_max, skin);
        list.skip_distant = dem.neighbors.skip_distant;
        dem.neighbors = list;
        dem.neighbors.rebuild_with_springs(&mut dem.particles, &domain, &state.springs);
        let traffic = Traffic { rebuilds: state.rebuilds, ..Traffic::default() };
        Ok(Self::assemble(comm, grid, dem, &bands, all, state.global_count, traffic))
    }

    /// Owned particles on this process.
    pub fn owned_count(&self) -> usize {
        self.owned().iter().filter(|&&o| o).count()
    }

    pub fn comm(&self) -> &'c C {
        self.comm
    }
}

/// A decomposed run's state, whatever the number of processes that held it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DecomposedState {
    /// every particle, in id order, both leapfrog levels
    pub particles: Particles,
    /// every contact spring once: (key, spring seen from the lower id), sorted by key
    pub springs: Vec<(u64, Vector3<f64>)>,
    /// particles in the run (`particles` holds them all, or one process's part of them)
    pub global_count: usize,
    pub time: f64,
    pub step_count: u64,
    pub rebuilds: u64,
}

impl DecomposedState {
    /// One state of the parts of several processes (or pieces of a checkpoint) taken at
    /// the same step: their particles in id order, their springs by key.
    pub fn merge(parts: Vec<DecomposedState>) -> Result<DecomposedState, String> {
        let first = parts.first().ok_or("no parts to merge")?;
        let (time, step_count, rebuilds, global_count) =
            (first.time, first.step_count, first.rebuilds, first.global_count);
        if let Some(p) = parts.iter().find(|p| p.step_count != step_count || p.global_count != global_count) {
            return Err(format!(
                "parts of different states: step {} of {} particles and step {} of {}",
                step_count, global_count, p.step_count, p.global_count
            ));
        }
        let mut records = Vec::new();
        let mut springs = Vec::new();
        for part in parts {
            records.extend((0..part.particles.len()).map(|i| wire::record(&part.particles, i)));
            springs.extend(part.springs);
        }
        springs.sort_by_key(|s| s.0);
        Ok(DecomposedState {
            particles: wire::particles_of(&records).sorted_by_id(),
            springs,
            global_count,
            time,
            step_count,
            rebuilds,
        })
    }
}

/// The sums [`DecomposedDem::totals`] gives.
#[derive(Clone, Copy, Debug)]
pub struct Totals {
    pub kinetic_energy: f64,
    pub rotational_energy: f64,
    pub momentum: Vector3<f64>,
    pub mass: f64,
    pub momentum_scale: f64,
    pub stats: ContactStats,
}

/// Which particles of a whole state (slots of `all`, in id order on every process) a
/// process owns, and the ghosts it sends and receives in each stage of the exchange: the
/// particles in its own sub-box, and what reaches it from its neighbours' by the routes
/// of [`ProcessGrid::ghost_routes`].
struct Bands {
    mine: Vec<usize>,
    /// per stage, per side (0 below, 1 above): the process there, the slots sent to it and
    /// those received from it
    stages: Vec<[Option<Side<usize>>; 2]>,
}

impl Bands {
    fn of(grid: &ProcessGrid, rank: usize, n: usize, x: impl Fn(usize) -> Vector3<f64>) -> Self {
        let neighbours = grid.neighbours(rank);
        let plan = grid.stages(rank);
        let mut stages: Vec<[Option<Side<usize>>; 2]> = plan
            .iter()
            .map(|(_, ranks)| ranks.map(|r| r.map(|rank| Side { rank, send: vec![], recv: vec![] })))
            .collect();
        let stage_of = |axis: usize| plan.iter().position(|&(k, _)| k == axis).expect("a stage per cut axis");
        let mut mine = Vec::new();
        let mut routes: Vec<GhostRoute> = Vec::new();
        for i in 0..n {
            let xi = x(i);
            let owner = grid.owner(&xi);
            if owner == rank {
                mine.push(i);
            } else if neighbours.binary_search(&owner).is_err() {
                continue;
            }
            grid.ghost_routes(owner, &xi, &mut routes);
            for route in &routes {
                let stage = &mut stages[stage_of(route.axis)];
                if route.sender == rank {
                    stage[route.side].as_mut().expect("a side with a process").send.push(i);
                }
                if route.holder == rank {
                    // the sender's side below is this process's above
                    stage[1 - route.side].as_mut().expect("a side with a process").recv.push(i);
                }
            }
        }
        Self { mine, stages }
    }

    /// This process's particles: its own, then the ghosts of each stage and side.
    fn particles(&self, all: &Particles) -> Particles {
        let ghosts = self.stages.iter().flatten().flatten().flat_map(|s| &s.recv);
        let records: Vec<wire::ParticleRecord> =
            self.mine.iter().chain(ghosts).map(|&i| wire::record(all, i)).collect();
        wire::particles_of(&records)
    }
}

/// The springs of `pool` that involve any of `ids` (of `n` particles), each once.
fn springs_of(pool: &[SpringRecord], ids: impl Iterator<Item = u32>, n: usize) -> Vec<SpringRecord> {
    let ids = IdSet::of(n, ids);
    pool.iter().filter(|s| ids.contains((s.key >> 32) as u32) || ids.contains(s.key as u32)).copied().collect()
}

/// A set of particle ids 0..n as flags (the sets here hold most of a process's particles;
/// a wall code, above every id, is in none).
struct IdSet(Vec<bool>);

impl IdSet {
    fn of(n: usize, ids: impl Iterator<Item = u32>) -> Self {
        let mut flags = vec![false; n];
        for id in ids {
            flags[id as usize] = true;
        }
        Self(flags)
    }

    fn contains(&self, id: u32) -> bool {
        self.0.get(id as usize).copied().unwrap_or(false)
    }
}
