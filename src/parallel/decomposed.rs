//! The DEM stage over a communicator: each process steps its own particles and ghost
//! copies of its neighbours' particles near its sub-box's faces, edges and corners
//! ([`ProcessGrid`]: slabs along y by default) with the serial [`Dem`].
//!
//! Between rebuilds the set of particles a process holds is fixed; after every step the
//! owners send the ghosts' new state (what the next force evaluation reads), so the forces
//! on owned particles are those of the serial run, to round-off (the order in which a
//! particle's contact forces are summed follows its process's slots). At a rebuild, which
//! every process makes when any one's list needs it:
//! 1. particles whose `position_next` left the sub-box move to their new owner (a
//!    neighbour: a particle moves less than half a skin between rebuilds, a sub-box is at
//!    least two reaches across every cut axis), with the springs of their contacts;
//! 2. every owned particle within the reach of a face (contact distance plus skin) goes
//!    as a ghost to the process across it, and across the edge or corner where it is
//!    within reach of two or three faces, with the springs of its contacts; one message
//!    per neighbouring process;
//! 3. each process rebuilds its list over its owned particles and ghosts, the springs
//!    taken from the owner of the pair's lower id where both owners sent one.
//!
//! A spring is exact on every process that holds both its particles since the contact
//! began; the owner of a particle always does (its contact partners lie within the reach),
//! which is why springs travel only from owners.

use super::wire::{self, Parcel, SpringRecord};
use super::{Communicator, ProcessGrid, Tag};
use crate::dem::{ContactParams, ContactStats, Dem, Domain, FluidForces, NeighborList, Particles};
use nalgebra::Vector3;
use std::collections::HashMap;

/// Bytes a process sent, by kind (docs/parallel.md).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Traffic {
    /// ghost state, every step
    pub halo_bytes: u64,
    pub halo_exchanges: u64,
    /// migrants and ghosts with their springs, at rebuilds
    pub rebuild_bytes: u64,
    pub rebuilds: u64,
    /// ghosts held now
    pub ghosts: usize,
}

pub struct DecomposedDem<'c, C: Communicator> {
    pub dem: Dem,
    comm: &'c C,
    pub grid: ProcessGrid,
    /// the neighbouring processes, in rank order, with the ghost slots of their messages
    links: Vec<Link>,
    /// particles over all processes
    pub global_count: usize,
    pub traffic: Traffic,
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

/// A neighbouring process and the ghosts exchanged with it every step.
#[derive(Clone, Debug, Default)]
struct Link {
    rank: usize,
    /// slots sent to it as ghosts, in the order sent
    send: Vec<usize>,
    /// slots of the ghosts from it, in the order received
    recv: Vec<usize>,
}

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
        let mut d = Self::assemble(comm, grid, dem, &bands, &all, all.len(), Traffic::default());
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
        let mut d = Self { dem, comm, grid, links: vec![], global_count, traffic };
        let ids = |slots: &[usize]| -> Vec<u32> { slots.iter().map(|&i| all.id[i]).collect() };
        let owned_ids = IdSet::of(global_count, ids(&bands.mine).into_iter());
        let links: Vec<(usize, Vec<u32>, Vec<u32>)> =
            bands.links.iter().map(|(r, to, from)| (*r, ids(to), ids(from))).collect();
        d.index(&owned_ids, &links);
        d
    }

    /// After a list build: the owned mask and the slots of the ghost messages, from the
    /// ids sent to and received from each neighbour (rank, sent, received).
    fn index(&mut self, owned: &IdSet, links: &[(usize, Vec<u32>, Vec<u32>)]) {
        let p = &self.dem.particles;
        let mut slot = vec![u32::MAX; self.global_count];
        for (s, &id) in p.id.iter().enumerate() {
            slot[id as usize] = s as u32;
        }
        let slots = |ids: &[u32]| -> Vec<usize> { ids.iter().map(|&id| slot[id as usize] as usize).collect() };
        self.dem.owned = Some(p.id.iter().map(|&id| owned.contains(id)).collect());
        self.links =
            links.iter().map(|(rank, sent, got)| Link { rank: *rank, send: slots(sent), recv: slots(got) }).collect();
        self.traffic.ghosts = links.iter().map(|l| l.2.len()).sum();
    }

    /// Which slots this process owns (the others are ghosts).
    pub fn owned(&self) -> &[bool] {
        self.dem.owned.as_deref().expect("set at every build")
    }

    /// The ghosts' state from their owners.
    fn halo(&mut self) {
        if self.links.is_empty() {
            return;
        }
        let p = &self.dem.particles;
        let outgoing: Vec<(usize, Tag, Vec<u8>)> =
            self.links.iter().map(|l| (l.rank, Tag::Halo, wire::pack_halo(p, &l.send))).collect();
        let incoming: Vec<(usize, Tag)> = self.links.iter().map(|l| (l.rank, Tag::Halo)).collect();
        self.traffic.halo_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
        self.traffic.halo_exchanges += 1;
        let got = self.comm.exchange(outgoing, &incoming);
        let p = &mut self.dem.particles;
        for (link, bytes) in self.links.iter().zip(&got) {
            wire::unpack_halo(p, &link.recv, bytes);
        }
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
    pub fn rebuild_due(&mut self) -> bool {
        let need = (self.dem.collisions && self.dem.neighbors.needs_rebuild()) as u8 as f64;
        let m = self.comm.max(&[self.dem.neighbors.drift, need]);
        self.dem.neighbors.drift = m[0];
        self.dem.collisions && (m[1] > 0.0 || self.dem.neighbors.needs_rebuild())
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
        self.halo();
    }

    /// [`Self::advance`] written in place ([`Self::step_in_place`] says what that asks).
    pub fn advance_in_place(&mut self, fluid: Option<&FluidForces>) {
        self.dem.advance_in_place(fluid);
        self.halo();
    }

    /// The ghosts' state (position_next, velocity, angular velocity) from their owners,
    /// after a caller changed the owned particles' (the coupling's rewind to the start).
    pub fn refresh_ghosts(&mut self) {
        self.halo();
    }

    /// The distributed rebuild (module docs).
    fn rebuild(&mut self, carried: Option<&mut Carried>) {
        let rank = self.comm.rank();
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
        // 1. migration, particles in slot order (a process alone re-sorts exactly as the
        //    serial DEM does)
        let neighbours = self.grid.neighbours(rank);
        let mut kept = Vec::new();
        let mut leaving: HashMap<usize, Vec<wire::ParticleRecord>> = HashMap::new();
        let width = carried.as_ref().map_or(0, |c| c.width);
        let values_of = |i: usize| carried.as_ref().map_or(&[][..], |c| &c.values[i * width..(i + 1) * width]);
        let mut kept_values: Vec<f64> = Vec::new();
        let mut leaving_values: HashMap<usize, Vec<f64>> = HashMap::new();
        for i in (0..p.len()).filter(|&i| owned[i]) {
            let to = self.grid.owner(&domain.wrap(p.position_next[i]));
            if to == rank {
                kept.push(wire::record(p, i));
                kept_values.extend_from_slice(values_of(i));
            } else {
                assert!(
                    neighbours.contains(&to),
                    "particle {} moved from the sub-box of process {rank} to that of {to}, beyond its neighbours",
                    p.id[i]
                );
                leaving.entry(to).or_default().push(wire::record(p, i));
                leaving_values.entry(to).or_default().extend_from_slice(values_of(i));
            }
        }
        let outgoing: Vec<(usize, Tag, Vec<u8>)> = neighbours
            .iter()
            .map(|&to| {
                let particles = leaving.remove(&to).unwrap_or_default();
                let springs = springs_of(&pool, particles.iter().map(|r| r.id), n);
                let carried = leaving_values.remove(&to).unwrap_or_default();
                (to, Tag::Migrate, Parcel { particles, springs, carried }.encode())
            })
            .collect();
        self.traffic.rebuild_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
        let incoming: Vec<(usize, Tag)> = neighbours.iter().map(|&r| (r, Tag::Migrate)).collect();
        for bytes in self.comm.exchange(outgoing, &incoming) {
            let parcel = Parcel::decode(&bytes);
            kept.extend(parcel.particles);
            pool.extend(parcel.springs);
            kept_values.extend(parcel.carried);
        }
        let kept_count = kept.len();
        let owned_ids = IdSet::of(n, kept.iter().map(|r| r.id));

        // 2. ghosts, one parcel per neighbour (in the order of `neighbours`)
        let mut parcels: Vec<Parcel> = neighbours.iter().map(|_| Parcel::default()).collect();
        let mut targets = Vec::new();
        for r in &kept {
            self.grid.ghost_targets(rank, &domain.wrap(r.position_next), &mut targets);
            for t in &targets {
                let k = neighbours.binary_search(t).expect("a ghost goes to a neighbour");
                parcels[k].particles.push(r.clone());
            }
        }
        for parcel in &mut parcels {
            parcel.springs = springs_of(&pool, parcel.particles.iter().map(|r| r.id), n);
        }
        let ids = |parcel: &Parcel| -> Vec<u32> { parcel.particles.iter().map(|r| r.id).collect() };
        let sent: Vec<Vec<u32>> = parcels.iter().map(ids).collect();
        let outgoing: Vec<(usize, Tag, Vec<u8>)> =
            neighbours.iter().zip(&parcels).map(|(&to, parcel)| (to, Tag::Ghosts, parcel.encode())).collect();
        let incoming: Vec<(usize, Tag)> = neighbours.iter().map(|&r| (r, Tag::Ghosts)).collect();
        self.traffic.rebuild_bytes += outgoing.iter().map(|m| m.2.len() as u64).sum::<u64>();
        let got: Vec<Parcel> = self.comm.exchange(outgoing, &incoming).iter().map(|b| Parcel::decode(b)).collect();
        let links: Vec<(usize, Vec<u32>, Vec<u32>)> =
            neighbours.iter().zip(sent).zip(&got).map(|((&r, sent), parcel)| (r, sent, ids(parcel))).collect();
        let mut local = kept;
        for parcel in got {
            local.extend(parcel.particles);
            pool.extend(parcel.springs);
        }

        // 3. the list, springs from the lower id's owner where there is a choice
        pool.sort_by_key(|s| (s.key, !s.from_lower_owner));
        pool.dedup_by_key(|s| s.key);
        let springs: Vec<(u64, Vector3<f64>)> = pool.iter().map(|s| (s.key, s.spring)).collect();
        self.dem.particles = wire::particles_of(&local);
        self.dem.owned = None;
        self.dem.neighbors.rebuild_with_springs(&mut self.dem.particles, &domain, &springs);
        self.index(&owned_ids, &links);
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
/// process owns, and the ghosts it sends to and receives from each neighbour: the
/// particles in its own sub-box, and those of each neighbour's within reach of it.
struct Bands {
    mine: Vec<usize>,
    /// per neighbour in rank order: (rank, slots sent to it, slots received from it)
    links: Vec<(usize, Vec<usize>, Vec<usize>)>,
}

impl Bands {
    fn of(grid: &ProcessGrid, rank: usize, n: usize, x: impl Fn(usize) -> Vector3<f64>) -> Self {
        let neighbours = grid.neighbours(rank);
        let mut links: Vec<(usize, Vec<usize>, Vec<usize>)> = neighbours.iter().map(|&r| (r, vec![], vec![])).collect();
        let mut mine = Vec::new();
        let mut targets = Vec::new();
        for i in 0..n {
            let xi = x(i);
            let owner = grid.owner(&xi);
            if owner == rank {
                mine.push(i);
                grid.ghost_targets(rank, &xi, &mut targets);
                for t in &targets {
                    let k = neighbours.binary_search(t).expect("a ghost goes to a neighbour");
                    links[k].1.push(i);
                }
            } else if let Ok(k) = neighbours.binary_search(&owner) {
                grid.ghost_targets(owner, &xi, &mut targets);
                if targets.contains(&rank) {
                    links[k].2.push(i);
                }
            }
        }
        Self { mine, links }
    }

    /// This process's particles: its own, then the ghosts from each neighbour in rank order.
    fn particles(&self, all: &Particles) -> Particles {
        let ghosts = self.links.iter().flat_map(|l| &l.2);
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
