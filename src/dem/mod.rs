//! The particle phase: soft-sphere DEM with a half Verlet neighbour list, per-contact
//! tangential history and velocity-Verlet (kick-drift-kick) time integration.
//!
//! Public face: [`Dem`] (the stage that owns particles and advances them), [`Particles`],
//! [`Domain`], the contact laws in [`contact`], insertion in [`insertion`].

mod cells;
pub mod contact;
pub mod domain;
pub mod insertion;
pub mod neighbor;
pub mod particles;

pub use contact::{ContactLaw, ContactParams, RollingResistance};
pub use domain::Domain;
pub use neighbor::NeighborList;
pub use particles::Particles;

use cells::ChunkCell;
use contact::PairKinematics;
use nalgebra::Vector3;
use neighbor::{Chunk, Contribution, CHUNK, IMAGE, NO_HISTORY, WALL_BASE};
use rayon::prelude::*;

/// The gas acting on each particle (slot order), for the implicit drag update of
/// docs/physics.md section 2: v^new = (v + dt [beta u / rho_p - grad p / rho_p + g + F_c/m])
/// / (1 + dt beta / rho_p).
#[derive(Clone, Copy, Debug)]
pub struct FluidForces<'a> {
    /// u at the particle (m/s)
    pub fluid_velocity: &'a [Vector3<f64>],
    /// grad p at the particle, total (Pa/m)
    pub pressure_gradient: &'a [Vector3<f64>],
    /// beta_p (kg m^-3 s^-1)
    pub beta: &'a [f64],
    /// optional explicit extra force (N), e.g. the fluctuating drag
    pub extra_force: Option<&'a [Vector3<f64>]>,
    /// optional hydrodynamic torque (N m)
    pub torque: Option<&'a [Vector3<f64>]>,
}

/// Per-step contact statistics, reduced in chunk order (deterministic).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContactStats {
    /// particle-particle contacts (each pair once)
    pub pair_contacts: usize,
    pub wall_contacts: usize,
    pub sliding_contacts: usize,
    /// largest overlap over particle radius
    pub max_relative_overlap: f64,
    /// mean overlap over radius, over the contacts
    pub mean_relative_overlap: f64,
    /// energy stored in the springs (J)
    pub elastic_energy: f64,
}

impl ContactStats {
    /// Mean number of particle contacts per particle.
    pub fn coordination_number(&self, n: usize) -> f64 {
        if n == 0 {
            0.0
        } else {
            2.0 * self.pair_contacts as f64 / n as f64
        }
    }
}

/// The DEM stage.
///
/// Time integration is velocity Verlet in its leapfrog form: per chunk of the neighbour
/// list, the contact stage evaluates the contact forces at x^n from the velocities
/// v^(n-1/2), and the integration stage kicks v^(n+1/2) = v^(n-1/2) + dt a^n into a second
/// buffer and drifts x^(n+1) = x^n + dt v^(n+1/2) into another. The synchronized velocity
/// v^n = (v^(n-1/2) + v^(n+1/2))/2 is exactly the one of the kick-drift-kick form. Forces
/// live only in the chunks' per-step records, never per particle. Between outputs,
/// [`Dem::run_steps`] writes over the state in place instead (same results, half the
/// memory traffic), leaving the buffers double at its end.
#[derive(Clone, Debug)]
pub struct Dem {
    pub particles: Particles,
    pub domain: Domain,
    pub law: ContactLaw,
    pub rolling: Option<RollingResistance>,
    pub neighbors: NeighborList,
    /// s
    pub dt: f64,
    /// m/s^2
    pub gravity: Vector3<f64>,
    /// time of the positions (s)
    pub time: f64,
    pub step_count: u64,
    /// contact statistics at the positions' time
    pub stats: ContactStats,
    /// wall time per stage of `step` (s), for the run's timing breakdown
    pub timing: StageTiming,
    /// false: particles pass through each other (no contact forces, no neighbour lists)
    pub collisions: bool,
    /// true: a fixed bed; particles keep their positions and zero velocity
    pub frozen: bool,
    /// true inside [`Dem::run_steps`] after an in-place step: `position`, `velocity_prev`
    /// and `angular_velocity_prev` hold nothing meaningful until the closing step
    previous_stale: bool,
}

#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct StageTiming {
    pub neighbor_rebuild: f64,
    /// the contact and integration stages (contacts, kick, drift)
    pub contact_forces: f64,
}

impl Dem {
    /// `skin` (m) is the Verlet skin added to the contact distance. The particles'
    /// velocities are taken as the velocities at t = 0.
    pub fn new(
        particles: Particles,
        domain: Domain,
        params: ContactParams,
        dt: f64,
        gravity: Vector3<f64>,
        skin: f64,
    ) -> Self {
        let max_radius = particles.radius.iter().cloned().fold(0.0, f64::max);
        let neighbors = NeighborList::new(&domain, max_radius, skin);
        let rolling =
            (params.rolling_friction > 0.0).then_some(RollingResistance { coefficient: params.rolling_friction });
        let mut dem = Self {
            particles,
            domain,
            law: ContactLaw::new(params),
            rolling,
            neighbors,
            dt,
            gravity,
            time: 0.0,
            step_count: 0,
            stats: ContactStats::default(),
            timing: StageTiming::default(),
            collisions: true,
            frozen: false,
            previous_stale: false,
        };
        let p = &mut dem.particles;
        for i in 0..p.len() {
            p.position[i] = dem.domain.wrap(p.position[i]);
        }
        p.position_next.clone_from(&p.position);
        dem.neighbors.rebuild(&mut dem.particles, &dem.domain);
        dem.start_leapfrog(None);
        dem
    }

    /// Start the leapfrog from x^0 (in `position_next`) and v^0 (in `velocity`):
    /// v^(1/2) = v^0 + dt/2 a^0 (springs not advanced), and v^(-1/2) = 2 v^0 - v^(1/2) so
    /// that the synchronized velocity at t = 0 is v^0.
    fn start_leapfrog(&mut self, fluid: Option<&FluidForces>) {
        self.force_kick(0.5 * self.dt, 0.0, fluid, false);
        let p = &mut self.particles;
        for i in 0..p.len() {
            let (v_half, w_half) = (p.velocity_prev[i], p.angular_velocity_prev[i]);
            p.velocity_prev[i] = p.velocity[i] * 2.0 - v_half;
            p.angular_velocity_prev[i] = p.angular_velocity[i] * 2.0 - w_half;
            p.velocity[i] = v_half;
            p.angular_velocity[i] = w_half;
        }
        std::mem::swap(&mut self.particles.position, &mut self.particles.position_next);
    }

    /// Before the first step only: put x^0 into `position_next` and v^0 into `velocity`,
    /// where the gas forces of the first half kick are evaluated ([`Self::restart_leapfrog`]).
    pub fn rewind_to_start(&mut self) {
        assert_eq!(self.step_count, 0, "only a simulation that has not stepped can be rewound");
        let p = &mut self.particles;
        for i in 0..p.len() {
            p.velocity[i] = (p.velocity[i] + p.velocity_prev[i]) * 0.5;
            p.angular_velocity[i] = (p.angular_velocity[i] + p.angular_velocity_prev[i]) * 0.5;
        }
        p.position_next.clone_from(&p.position);
    }

    /// Redo the first half kick with the gas forces (after [`Self::rewind_to_start`]): without
    /// the drag in it, particles whose drag relaxation time is far shorter than the step
    /// would start at the free-fall speed of half a step, many times their terminal velocity.
    pub fn restart_leapfrog(&mut self, fluid: &FluidForces) {
        assert_eq!(self.step_count, 0, "only a simulation that has not stepped can be restarted");
        self.start_leapfrog(Some(fluid));
    }

    /// Forces at `position_next`, kicked into the `_prev` velocity buffers with step
    /// `kick` and drifted into the `position` buffer (`in_place`: into `velocity` and
    /// `position_next` themselves); `history_dt` advances the tangential springs.
    /// Double buffers are swapped by the caller.
    fn force_kick(&mut self, kick: f64, history_dt: f64, fluid: Option<&FluidForces>, in_place: bool) {
        let (stats, max_speed) = force_kick(
            &mut self.particles,
            &mut self.neighbors,
            &self.domain,
            &self.law,
            self.rolling.as_ref(),
            self.gravity,
            kick,
            history_dt,
            self.dt,
            fluid,
            self.collisions,
            in_place,
        );
        self.stats = stats;
        self.neighbors.drift += max_speed * self.dt;
    }

    /// One step, t^n -> t^(n+1): rebuild the neighbour list if needed, then one fused pass
    /// computes the forces at x^(n+1), kicks v^(n+1/2) -> v^(n+3/2) and drifts
    /// x^(n+2) = x^(n+1) + dt v^(n+3/2). Afterwards `position` holds x^(n+1).
    pub fn step(&mut self) {
        self.update_neighbors();
        self.advance(None);
    }

    /// Rebuild the neighbour list if the particles may have moved half a skin (this
    /// re-sorts the particles: call it before reading slot-ordered arrays for `advance`).
    /// Rebuild the neighbour lists if a particle may have moved a skin; true when it did
    /// (the rebuild may re-sort the particles, so per-slot arrays of the caller are stale).
    pub fn update_neighbors(&mut self) -> bool {
        if self.collisions && self.neighbors.needs_rebuild() {
            let t0 = std::time::Instant::now();
            self.neighbors.rebuild_live(&mut self.particles, &self.domain, self.previous_stale);
            self.timing.neighbor_rebuild += t0.elapsed().as_secs_f64();
            return true;
        }
        false
    }

    /// The contact and integration stages and the buffer swap, with the gas forces if
    /// given (slot order, at `position_next`).
    pub fn advance(&mut self, fluid: Option<&FluidForces>) {
        let t1 = std::time::Instant::now();
        if self.frozen {
            // a fixed bed: forces act on the gas only
            let p = &mut self.particles;
            p.velocity.iter_mut().chain(p.velocity_prev.iter_mut()).for_each(|v| *v = Vector3::zeros());
            p.angular_velocity.iter_mut().chain(p.angular_velocity_prev.iter_mut()).for_each(|v| *v = Vector3::zeros());
            p.position_next.clone_from(&p.position);
        } else {
            self.force_kick(self.dt, self.dt, fluid, false);
        }
        self.timing.contact_forces += t1.elapsed().as_secs_f64();
        // the step wrote every buffer (or, frozen, set both)
        self.previous_stale = false;
        let p = &mut self.particles;
        std::mem::swap(&mut p.velocity, &mut p.velocity_prev);
        std::mem::swap(&mut p.angular_velocity, &mut p.angular_velocity_prev);
        std::mem::swap(&mut p.position, &mut p.position_next);
        self.time += self.dt;
        self.step_count += 1;
    }

    /// `steps` steps without gas forces; `observe` sees the contact statistics after each.
    ///
    /// All but the last step update the particles in place: the velocities v^(n+3/2) are
    /// written over v^(n+1/2) and the positions x^(n+2) over x^(n+1), so the step streams
    /// half the particle state of a double-buffered one, and the other buffers go stale
    /// (nothing can read them while this runs). The last step is double-buffered, which
    /// writes both again: afterwards the state is the one of `steps` calls to [`Self::step`],
    /// bitwise.
    ///
    /// The in-place steps between two rebuilds of the list run on one team of threads
    /// ([`crate::team`]) that meets at barriers, not in one rayon region per pass.
    pub fn run_steps_observing(&mut self, steps: u64, mut observe: impl FnMut(&ContactStats)) {
        let mut k = 0;
        while k < steps {
            self.update_neighbors();
            if k + 1 == steps || self.frozen {
                self.advance(None);
            } else if self.collisions && !self.neighbors.chunks.is_empty() {
                // up to the last step, which must be double-buffered
                k += self.in_place_steps(steps - 1 - k, &mut observe);
                continue;
            } else {
                // no contacts: one in-place pass of the integration
                let t1 = std::time::Instant::now();
                self.force_kick(self.dt, self.dt, None, true);
                self.previous_stale = true;
                self.timing.contact_forces += t1.elapsed().as_secs_f64();
                self.time += self.dt;
                self.step_count += 1;
            }
            observe(&self.stats);
            k += 1;
        }
    }

    /// In-place steps on a team of threads while the list stays valid, at most
    /// `max_steps` (>= 1); returns how many. Each thread owns a block of chunks and works
    /// through it in the order of its [`BlockSchedule`]: first the contact stages of the
    /// chunks that higher blocks gather reactions from (then it says so through a
    /// [`crate::team::Progress`] count), then the others, each chunk integrated as soon as
    /// it and its sources are done; last the block's leftovers (chunks with sources in
    /// lower blocks), once the lower threads have said so. One barrier per step, where every
    /// thread reduces the largest speed, so all advance the same drift and stop together
    /// at the same step. The per-chunk results are the ones of [`force_kick`], bitwise.
    fn in_place_steps(&mut self, max_steps: u64, observe: &mut dyn FnMut(&ContactStats)) -> u64 {
        let t1 = std::time::Instant::now();
        let dt = self.dt;
        let (skip, skin, max_radius) =
            (self.neighbors.skip_distant, self.neighbors.skin(), self.neighbors.max_radius());
        let drift0 = self.neighbors.drift;
        let Dem { particles, neighbors, domain, law, rolling, gravity, .. } = self;
        let (domain, law, rolling, gravity) = (&*domain, &*law, rolling.as_ref(), *gravity);
        let Particles { position_next, velocity, angular_velocity, radius, inv_mass, .. } = particles;
        let (position, velocity, spin) =
            (ChunkCell::from_mut(position_next), ChunkCell::from_mut(velocity), ChunkCell::from_mut(angular_velocity));
        let state = State { position, velocity, spin, radius, inv_mass };
        let out = Out { velocity, spin, position };
        let n_chunks = neighbors.chunks.len();
        let threads = rayon::current_num_threads().max(1);
        let chunks = ChunkCell::from_mut(&mut neighbors.chunks[..]);
        // per chunk, one set for even and one for odd steps: a thread may write the next
        // step's while another still reads this step's
        let tallies: [Vec<ChunkCell<ChunkTally>>; 2] =
            std::array::from_fn(|_| (0..n_chunks).map(|_| ChunkCell::new(ChunkTally::default())).collect());
        let speeds: [Vec<ChunkCell<f64>>; 2] =
            std::array::from_fn(|_| (0..threads).map(|_| ChunkCell::new(0.0)).collect());
        let result = ChunkCell::new((0u64, drift0));
        // the statistics of every step, observed after the team is done
        let seen = ChunkCell::new(Vec::new());

        let progress = crate::team::Progress::new(threads);

        crate::team::run(0, |team| {
            let schedule = BlockSchedule::of_block(team.block(n_chunks), n_chunks, |ci| {
                // SAFETY: nothing writes `sources` (a rebuild does) and no `as_mut` is in use
                // until the barrier below
                unsafe { chunks[ci].as_ref() }.sources.as_slice()
            });
            // no thread takes a chunk `as_mut` before every thread has read the sources
            team.barrier();
            let mut hits = Vec::new();
            let mut scratch = Scratch::new();
            let mut drift = drift0;
            let mut done = 0u64;
            // the integration of chunk ci; callers make sure that ci and its sources are
            // past their contact stage and that nobody changes them until the barrier
            let integrate = |ci: usize, scratch: &mut Scratch, step: &Kick| {
                // SAFETY: as the callers make sure
                let chunk = unsafe { chunks[ci].as_ref() };
                let source = |src: usize| unsafe { chunks[src].as_ref() };
                for_periodic!(
                    domain.periodic,
                    integrate_pass,
                    [_],
                    (ci, out.chunk(ci), Some(chunk), source, scratch, &state, domain, step, None)
                )
            };
            loop {
                let parity = (done % 2) as usize;
                let gate = neighbor::Gate::at_drift(skip, skin, max_radius, drift);
                let step = Kick { gravity, kick: dt, drift_dt: dt, dt, gate, in_place: true, skin };
                let mut max_speed2 = 0.0f64;
                let mut ready = schedule.fused.iter().peekable();
                if schedule.boundary == 0 {
                    progress.publish(team.index, done + 1);
                }
                for (k, &ci) in schedule.order.iter().enumerate() {
                    // SAFETY: chunk ci belongs to this thread's block: other threads read a
                    // boundary chunk only once it is published and until the barrier, and
                    // never touch the others
                    let chunk = unsafe { chunks[ci].as_mut() };
                    let t = for_periodic!(
                        domain.periodic,
                        contact_pass,
                        [],
                        (chunk, &mut hits, &state, domain, law, rolling, &step)
                    );
                    tallies[parity][ci].set(t);
                    if k + 1 == schedule.boundary {
                        // the chunks that higher blocks' leftovers gather from are done
                        progress.publish(team.index, done + 1);
                    }
                    while let Some(&(_, c)) = ready.next_if(|&&(at, _)| at == k) {
                        // c and every chunk reading it are this block's, all done
                        max_speed2 = max_speed2.max(integrate(c, &mut scratch, &step));
                    }
                }
                if !schedule.leftovers.is_empty() {
                    // their sources in lower blocks are among those blocks' boundary chunks
                    for lower in 0..team.index {
                        progress.wait_for(lower, done + 1);
                    }
                    for &ci in &schedule.leftovers {
                        max_speed2 = max_speed2.max(integrate(ci, &mut scratch, &step));
                    }
                }
                speeds[parity][team.index].set(max_speed2);
                team.barrier();
                let max_speed2 = speeds[parity].iter().map(ChunkCell::get).fold(0.0, f64::max);
                drift += max_speed2.sqrt() * dt;
                done += 1;
                let last = done == max_steps || 2.0 * drift > skin;
                if team.index == 0 {
                    let mut t = ChunkTally::default();
                    for c in &tallies[parity] {
                        t.merge(&c.get());
                    }
                    // SAFETY: only thread 0 touches `seen` and `result` until the team is done
                    unsafe { seen.as_mut() }.push(t.stats());
                    if last {
                        result.set((done, drift));
                    }
                }
                if last {
                    break;
                }
            }
        });
        let (done, drift) = result.get();
        self.previous_stale = true;
        let seen = seen.into_inner();
        for stats in &seen {
            observe(stats);
        }
        self.neighbors.drift = drift;
        self.stats = *seen.last().expect("at least one step");
        for _ in 0..done {
            self.time += self.dt;
        }
        self.step_count += done;
        self.timing.contact_forces += t1.elapsed().as_secs_f64();
        done
    }

    /// `steps` steps without gas forces ([`Self::run_steps_observing`]).
    pub fn run_steps(&mut self, steps: u64) {
        self.run_steps_observing(steps, |_| {});
    }

    /// Velocity of particle slot i at the positions' time.
    #[inline]
    pub fn synchronized_velocity(&self, i: usize) -> Vector3<f64> {
        (self.particles.velocity[i] + self.particles.velocity_prev[i]) * 0.5
    }

    #[inline]
    pub fn synchronized_angular_velocity(&self, i: usize) -> Vector3<f64> {
        (self.particles.angular_velocity[i] + self.particles.angular_velocity_prev[i]) * 0.5
    }

    /// A copy of the particles with velocities at the positions' time, for output.
    pub fn synchronized_particles(&self) -> Particles {
        let mut p = self.particles.clone();
        for i in 0..p.len() {
            p.velocity[i] = self.synchronized_velocity(i);
            p.angular_velocity[i] = self.synchronized_angular_velocity(i);
        }
        p
    }

    /// Translational kinetic energy at the positions' time (J).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.particles.len())
            .map(|i| 0.5 * self.particles.mass(i) * self.synchronized_velocity(i).norm_squared())
            .sum()
    }

    pub fn rotational_energy(&self) -> f64 {
        (0..self.particles.len())
            .map(|i| 0.5 * self.synchronized_angular_velocity(i).norm_squared() / self.particles.inv_inertia(i))
            .sum()
    }

    /// Total momentum at the positions' time (kg m/s).
    pub fn momentum(&self) -> Vector3<f64> {
        (0..self.particles.len())
            .fold(Vector3::zeros(), |acc, i| acc + self.synchronized_velocity(i) * self.particles.mass(i))
    }

    /// Kinetic (translational + rotational) plus elastic energy (J).
    pub fn total_energy(&self) -> f64 {
        self.kinetic_energy() + self.rotational_energy() + self.stats.elastic_energy
    }

    /// Contact force and torque on particle slot `i` from the other particles in the
    /// current state (diagnostic: re-evaluates its contacts with the stored springs,
    /// changing nothing; walls are left out). With a half list the pairs of i sit under
    /// i and under its lower partners, so every chunk is searched.
    pub fn contact_force(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let p = &self.particles;
        let mut f = Vector3::zeros();
        let mut t = Vector3::zeros();
        for chunk in &self.neighbors.chunks {
            for local in 0..chunk.len() {
                let owner = chunk.start + local;
                for e in chunk.entries(local) {
                    let Some(j) = neighbor::partner(chunk.neighbors[e]) else {
                        continue;
                    };
                    let other = if owner == i {
                        j
                    } else if j == i {
                        owner
                    } else {
                        continue;
                    };
                    let kin = PairKinematics {
                        separation: self.domain.min_image(p.position[i] - p.position[other]),
                        radius_i: p.radius[i],
                        radius_j: p.radius[other],
                        inv_mass_i: p.inv_mass[i],
                        inv_mass_j: p.inv_mass[other],
                        velocity_i: self.synchronized_velocity(i),
                        velocity_j: self.synchronized_velocity(other),
                        spin_i: self.synchronized_angular_velocity(i),
                        spin_j: self.synchronized_angular_velocity(other),
                    };
                    let dist = kin.separation.norm();
                    if dist >= kin.radius_i + kin.radius_j {
                        continue;
                    }
                    let slot = chunk.history_slot[e];
                    // the stored spring is seen from the owner of the entry
                    let stored = if slot == NO_HISTORY { Vector3::zeros() } else { chunk.history[slot as usize] };
                    let mut xi = if owner == i { stored } else { -stored };
                    let r = self.law.force(&kin, dist, &mut xi, 0.0);
                    f += r.force_on_i;
                    t += r.torque_on_i;
                }
            }
        }
        (f, t)
    }

    /// Heap bytes of the DEM stage (particles, neighbour list, histories, cells).
    pub fn heap_bytes(&self) -> usize {
        self.particles.heap_bytes() + self.neighbors.heap_bytes()
    }
}

/// Everything needed to continue a DEM run exactly where it stopped.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DemCheckpoint {
    pub particles: Particles,
    pub chunks: Vec<neighbor::Chunk>,
    pub drift: f64,
    pub builds: u64,
    pub time: f64,
    pub step_count: u64,
    pub stats: ContactStats,
}

impl Dem {
    pub fn checkpoint(&self) -> DemCheckpoint {
        let (chunks, drift, builds) = self.neighbors.checkpoint();
        DemCheckpoint {
            particles: self.particles.clone(),
            chunks,
            drift,
            builds,
            time: self.time,
            step_count: self.step_count,
            stats: self.stats,
        }
    }

    /// Restore into a Dem built from the same scene.
    pub fn restore(&mut self, c: DemCheckpoint) {
        self.particles = c.particles;
        self.neighbors.restore(c.chunks, c.drift, c.builds);
        self.time = c.time;
        self.step_count = c.step_count;
        self.stats = c.stats;
    }
}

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
struct BlockSchedule {
    /// the block's chunks in the order of their contact stages: boundary chunks first
    order: Vec<usize>,
    /// how many of `order` are boundary chunks
    boundary: usize,
    /// (k, chunk): integrate the chunk once the contact stage `order[k]` is done, by k
    fused: Vec<(usize, usize)>,
    /// the block's chunks integrated after the lower blocks' boundary stages
    leftovers: Vec<usize>,
}

impl BlockSchedule {
    /// The schedule of the chunks `mine` out of `n_chunks` (blocks ascend with the thread
    /// index, and sources are lower chunks, so only higher blocks read this one).
    fn of_block<'s>(mine: std::ops::Range<usize>, n_chunks: usize, sources: impl Fn(usize) -> &'s [u32]) -> Self {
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

/// The step's particle update, in two stages per neighbour-list chunk: [`contact_pass`]
/// evaluates every contact once (half list) and records the forces on both particles in
/// the owning chunk; [`integrate_pass`] gathers each particle's forces, kicks its velocity
/// into the `_prev` buffers and drifts it. Both read everyone's current state and write
/// only their own chunk's data; [`passes`] runs them per block of chunks, in parallel.
#[allow(clippy::too_many_arguments)]
fn force_kick(
    particles: &mut Particles,
    neighbors: &mut neighbor::NeighborList,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    gravity: Vector3<f64>,
    kick: f64,
    dt: f64,
    drift_dt: f64,
    fluid: Option<&FluidForces>,
    collisions: bool,
    in_place: bool,
) -> (ContactStats, f64) {
    let Particles {
        position: x_other,
        position_next: position,
        velocity,
        angular_velocity,
        velocity_prev,
        angular_velocity_prev,
        radius,
        inv_mass,
        ..
    } = particles;
    let (position, velocity, spin) =
        (ChunkCell::from_mut(position), ChunkCell::from_mut(velocity), ChunkCell::from_mut(angular_velocity));
    let out = if in_place {
        Out { velocity, spin, position }
    } else {
        Out {
            velocity: ChunkCell::from_mut(velocity_prev),
            spin: ChunkCell::from_mut(angular_velocity_prev),
            position: ChunkCell::from_mut(x_other),
        }
    };
    let state = State { position, velocity, spin, radius, inv_mass };
    let step =
        Kick { gravity, kick, drift_dt, dt, gate: neighbor::Gate::new(neighbors), in_place, skin: neighbors.skin() };
    let chunks = &mut neighbors.chunks;
    let (t, max_speed2) = for_periodic!(
        domain.periodic,
        passes,
        [],
        (chunks, &state, out, domain, law, rolling, &step, fluid, collisions)
    );
    (t.stats(), max_speed2.sqrt())
}

/// Where the integration stage writes (slot order): the `_prev` velocity buffers and the
/// other position buffer, or the state itself in place (see [`cells`]).
#[derive(Clone, Copy)]
struct Out<'a> {
    velocity: &'a [Cell3],
    spin: &'a [Cell3],
    position: &'a [Cell3],
}

type Cell3 = ChunkCell<Vector3<f64>>;

impl<'a> Out<'a> {
    /// The part of chunk `ci`.
    fn chunk(&self, ci: usize) -> ChunkOut<'a> {
        let n = self.velocity.len();
        let range = (ci * CHUNK).min(n)..((ci + 1) * CHUNK).min(n);
        ChunkOut {
            velocity: &self.velocity[range.clone()],
            spin: &self.spin[range.clone()],
            position: &self.position[range],
        }
    }
}

/// Call `$f::<PX, PY, PZ, extra generics>(args)` with the periodic axes `$periodic` as
/// compile-time flags: the passes are compiled once per combination of periodic axes, so
/// the hot loops test no flags.
macro_rules! for_periodic {
    ($periodic:expr, $f:ident, [$($extra:ty),*], ($($arg:expr),* $(,)?)) => {
        match $periodic {
            [true, true, true] => $f::<true, true, true $(, $extra)*>($($arg),*),
            [true, true, false] => $f::<true, true, false $(, $extra)*>($($arg),*),
            [true, false, true] => $f::<true, false, true $(, $extra)*>($($arg),*),
            [false, true, true] => $f::<false, true, true $(, $extra)*>($($arg),*),
            [true, false, false] => $f::<true, false, false $(, $extra)*>($($arg),*),
            [false, true, false] => $f::<false, true, false $(, $extra)*>($($arg),*),
            [false, false, true] => $f::<false, false, true $(, $extra)*>($($arg),*),
            [false, false, false] => $f::<false, false, false $(, $extra)*>($($arg),*),
        }
    };
}
use for_periodic;

/// Both passes for one combination of periodic axes: the merged contact tally and the
/// largest new speed squared.
#[allow(clippy::too_many_arguments)]
fn passes<const PX: bool, const PY: bool, const PZ: bool>(
    chunks: &mut [Chunk],
    state: &State,
    out: Out,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    step: &Kick,
    fluid: Option<&FluidForces>,
    collisions: bool,
) -> (ChunkTally, f64) {
    let mut t = ChunkTally::default();
    if !collisions {
        return (t, integrate_selected::<PX, PY, PZ>(out, None, |_| true, state, domain, step, fluid));
    }
    // Blocks of consecutive chunks, one task each: a chunk is integrated right after its
    // contacts while its particles are in cache, if every chunk that sends it reactions
    // (all lower) is in the same block, hence done; the others wait for a second pass.
    // Either way a chunk's result depends only on the records, not on the blocks, so the
    // blocks may follow the thread count.
    let n_chunks = chunks.len();
    let n_blocks = (rayon::current_num_threads() * BLOCKS_PER_THREAD).clamp(1, n_chunks.max(1));
    let per_block = n_chunks.div_ceil(n_blocks).max(1);
    let blocks: Vec<(Vec<ChunkTally>, Vec<usize>, f64)> = chunks
        .par_chunks_mut(per_block)
        .enumerate()
        .map_init(
            || (Vec::new(), Scratch::new()),
            |(hits, scratch), (b, block)| {
                let base = b * per_block;
                let mut tallies = Vec::with_capacity(block.len());
                let mut deferred = Vec::new();
                let mut max_speed2 = 0.0f64;
                for k in 0..block.len() {
                    let (done, rest) = block.split_at_mut(k);
                    let chunk = &mut rest[0];
                    tallies.push(contact_pass::<PX, PY, PZ>(chunk, hits, state, domain, law, rolling, step));
                    let chunk = &*chunk;
                    if chunk.sources.iter().all(|&src| src as usize >= base) {
                        let done = &*done;
                        let source = |src: usize| &done[src - base];
                        let m = integrate_pass::<PX, PY, PZ, _>(
                            base + k,
                            out.chunk(base + k),
                            Some(chunk),
                            source,
                            scratch,
                            state,
                            domain,
                            step,
                            fluid,
                        );
                        max_speed2 = max_speed2.max(m);
                    } else {
                        deferred.push(base + k);
                    }
                }
                (tallies, deferred, max_speed2)
            },
        )
        .collect();
    let mut is_deferred = vec![false; n_chunks];
    let mut max_speed2 = 0.0f64;
    for (tallies, deferred, m) in &blocks {
        for c in tallies {
            t.merge(c);
        }
        for &d in deferred {
            is_deferred[d] = true;
        }
        max_speed2 = max_speed2.max(*m);
    }
    if is_deferred.contains(&true) {
        let selected = |ci: usize| is_deferred[ci];
        let m = integrate_selected::<PX, PY, PZ>(out, Some(chunks), selected, state, domain, step, fluid);
        max_speed2 = max_speed2.max(m);
    }
    (t, max_speed2)
}

/// [`integrate_pass`] of the chunks `selected` picks, in parallel, their records read from
/// `chunks` (`None`: no contacts); the largest new speed squared.
#[allow(clippy::too_many_arguments)]
fn integrate_selected<const PX: bool, const PY: bool, const PZ: bool>(
    out: Out,
    chunks: Option<&[Chunk]>,
    selected: impl Fn(usize) -> bool + Sync + Send,
    state: &State,
    domain: &Domain,
    step: &Kick,
    fluid: Option<&FluidForces>,
) -> f64 {
    (0..out.velocity.len().div_ceil(CHUNK))
        .into_par_iter()
        .filter(|&ci| selected(ci))
        .map_init(Scratch::new, |scratch, ci| {
            let (chunk, all) = match chunks {
                Some(all) => (Some(&all[ci]), all),
                None => (None, &[][..]),
            };
            let out = out.chunk(ci);
            integrate_pass::<PX, PY, PZ, _>(ci, out, chunk, |src| &all[src], scratch, state, domain, step, fluid)
        })
        .reduce(|| 0.0, f64::max)
}

/// Everyone's state at the force evaluation (slot order), read by both passes.
struct State<'a> {
    position: &'a [Cell3],
    velocity: &'a [Cell3],
    spin: &'a [Cell3],
    radius: &'a [f64],
    inv_mass: &'a [f64],
}

/// What the integrate pass writes: one chunk's new velocities, spins and positions.
struct ChunkOut<'a> {
    velocity: &'a [Cell3],
    spin: &'a [Cell3],
    position: &'a [Cell3],
}

struct Kick {
    gravity: Vector3<f64>,
    /// velocity step (s)
    kick: f64,
    /// position step (s)
    drift_dt: f64,
    /// spring step (s)
    dt: f64,
    /// which entries the contact stage may skip
    gate: neighbor::Gate,
    /// the integration writes over the state it reads
    in_place: bool,
    /// the list's skin (m): particles farther than this from every periodic face at the
    /// build stay inside the box while the drift stays below it
    skin: f64,
}

/// One chunk's summed contact forces and torques while it is integrated; entries are
/// zero unless listed in `touched` (in the order of their first contribution), and reset
/// after use, so the buffer is never cleared whole.
struct Scratch {
    force: Vec<Vector3<f64>>,
    torque: Vec<Vector3<f64>>,
    is_touched: Vec<bool>,
    touched: Vec<u16>,
}

impl Scratch {
    fn new() -> Self {
        Self {
            force: vec![Vector3::zeros(); CHUNK],
            torque: vec![Vector3::zeros(); CHUNK],
            is_touched: vec![false; CHUNK],
            touched: Vec::with_capacity(CHUNK),
        }
    }

    #[inline(always)]
    fn add(&mut self, local: usize, c: &Contribution) {
        self.force[local] += c.force;
        self.torque[local] += c.torque;
        if !self.is_touched[local] {
            self.is_touched[local] = true;
            self.touched.push(local as u16);
        }
    }
}

/// A list entry found in contact by the detection phase of [`contact_pass`]. The particle
/// and the entry follow from `index` (through the offsets and the list), but looking them
/// up again in the contact loop measured slower than carrying them here.
#[derive(Clone, Copy, Debug, Default)]
struct Hit {
    /// the entry's particle, local to the chunk
    local: u32,
    /// the entry's index in the chunk's list
    index: u32,
    /// the entry
    entry: u32,
    /// the entry's spring slot before the step
    slot: u32,
}

/// Blocks of chunks per thread in the fused contact-and-integrate pass: more balance the
/// load, fewer leave fewer chunks to the second pass.
const BLOCKS_PER_THREAD: usize = 1;

/// How many contacts ahead the contact loop prefetches the partner's velocity and spin.
const PREFETCH_AHEAD: usize = 4;

/// A hint to bring the cache line holding `value` into cache; no effect on the result.
#[inline(always)]
fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and changes no state the program can observe
    #[allow(unused_unsafe)]
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(value as *const T as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}

/// The signed separation from wall entry `entry` along its axis: x (low wall) or x - L
/// (high wall); the particle touches it when its magnitude is below the radius.
#[inline(always)]
fn wall_gap(domain: &Domain, entry: u32, x: &Vector3<f64>) -> f64 {
    let w = (entry - WALL_BASE) as usize;
    let axis = w / 2;
    if w.is_multiple_of(2) {
        x[axis]
    } else {
        x[axis] - domain.length[axis]
    }
}

/// Every contact of the chunk's entries, evaluated once: the force and torque on each of
/// its particles (one record per touching particle, after the reactions of the lower
/// partners in the chunk) and the reactions on the partners, into the chunk's `own` and
/// `outgoing` records; the springs advance by `dt`.
///
/// Two phases: detection runs over every entry without a data-dependent branch (an entry
/// in contact is appended by writing it and advancing the count by the test's result),
/// and the contact laws then run over the few entries in contact, the partner's state
/// prefetched a few contacts ahead. Most entries are not in contact, so a branch on the
/// test would be mispredicted at every contact, and the partner's velocity and spin are
/// rarely in cache.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn contact_pass<const PX: bool, const PY: bool, const PZ: bool>(
    chunk: &mut Chunk,
    hits: &mut Vec<Hit>,
    s: &State,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    step: &Kick,
) -> ChunkTally {
    let dt = step.dt;
    let gate = step.gate;
    let mut tally = ChunkTally::default();
    let Chunk { start, offsets, neighbors, history_slot, history, history_next, own, outgoing, gate: gates, .. } =
        chunk;
    if gates.len() + 1 != offsets.len() {
        // after a restore: test everything once
        gates.clear();
        gates.resize(offsets.len().saturating_sub(1), 0);
    }
    let start = *start;
    let n_local = offsets.len().saturating_sub(1);
    let end = start + n_local;
    own.clear();
    outgoing.clear();
    history_next.clear();

    // detection
    // the buffer only grows: every slot below the count is written before it is read
    if hits.len() < neighbors.len() {
        hits.resize(neighbors.len(), Hit::default());
    }
    let mut n_hits = 0usize;
    let (position, radius) = (s.position, s.radius);
    // The particles due for a test, gathered branch-free first: the others (most of them)
    // have no pair that can touch yet, and their spring slots are NO_HISTORY since their
    // last test. Which particles are due is random, so a branch per particle mispredicts
    // often; at phi 0.1 this pass took a third of the step with that branch.
    assert!(n_local <= CHUNK);
    let mut due = [0u16; CHUNK];
    let mut n_due = 0usize;
    for (local, &g) in gates[..n_local].iter().enumerate() {
        // n_due <= local < CHUNK
        due[n_due] = local as u16;
        n_due += (g <= gate.now) as usize;
    }
    for &local in &due[..n_due] {
        let local = local as usize;
        let i = start + local;
        let (e0, e1) = (offsets[local] as usize, offsets[local + 1] as usize);
        let (xi, ri) = (position[i].get(), radius[i]);
        let mut next = u16::MAX;
        let entries = neighbors[e0..e1].iter().zip(history_slot[e0..e1].iter_mut());
        for (e, (&entry, slot)) in entries.enumerate() {
            let (d2, reach) = if entry < IMAGE {
                let j = entry as usize;
                ((xi - position[j].get()).norm_squared(), ri + radius[j])
            } else if entry < WALL_BASE {
                let j = (entry - IMAGE) as usize;
                (domain.min_image_fixed::<PX, PY, PZ>(xi - position[j].get()).norm_squared(), ri + radius[j])
            } else {
                let gap = wall_gap(domain, entry, &xi);
                (gap * gap, ri)
            };
            // n_hits <= entries seen so far < hits.len()
            hits[n_hits] = Hit { local: local as u32, index: (e0 + e) as u32, entry, slot: *slot };
            n_hits += (d2 < reach * reach) as usize;
            *slot = NO_HISTORY;
            next = next.min(gate.threshold(d2, reach));
        }
        gates[local] = next;
    }
    let hits = &hits[..n_hits];

    // the contact laws
    let friction = law.params.friction > 0.0;
    let mut current = u32::MAX;
    let (mut f, mut t) = (Vector3::zeros(), Vector3::zeros());
    for h in 0..hits.len() {
        if let Some(ahead) = hits.get(h + PREFETCH_AHEAD) {
            if let Some(j) = neighbor::partner(ahead.entry) {
                prefetch(&s.velocity[j]);
                prefetch(&s.spin[j]);
            }
        }
        let Hit { local, index, entry, slot } = hits[h];
        if local != current {
            if current != u32::MAX {
                own.push(Contribution { slot: start as u32 + current, force: f, torque: t });
            }
            current = local;
            (f, t) = (Vector3::zeros(), Vector3::zeros());
        }
        let i = start + local as usize;
        let (xi, ri, vi, wi, mi) =
            (s.position[i].get(), s.radius[i], s.velocity[i].get(), s.spin[i].get(), s.inv_mass[i]);
        let partner = neighbor::partner(entry);
        let kin = match partner {
            Some(j) => PairKinematics {
                separation: if entry < IMAGE {
                    xi - s.position[j].get()
                } else {
                    domain.min_image_fixed::<PX, PY, PZ>(xi - s.position[j].get())
                },
                radius_i: ri,
                radius_j: s.radius[j],
                inv_mass_i: mi,
                inv_mass_j: s.inv_mass[j],
                velocity_i: vi,
                velocity_j: s.velocity[j].get(),
                spin_i: wi,
                spin_j: s.spin[j].get(),
            },
            None => {
                let w = (entry - WALL_BASE) as usize;
                let mut separation = Vector3::zeros();
                separation[w / 2] = wall_gap(domain, entry, &xi);
                PairKinematics {
                    separation,
                    radius_i: ri,
                    radius_j: 0.0,
                    inv_mass_i: mi,
                    inv_mass_j: 0.0,
                    velocity_i: vi,
                    velocity_j: Vector3::zeros(),
                    spin_i: wi,
                    spin_j: Vector3::zeros(),
                }
            }
        };
        let dist = kin.separation.norm_squared().sqrt();
        let mut spring = if slot == NO_HISTORY { Vector3::zeros() } else { history[slot as usize] };
        let r = law.force(&kin, dist, &mut spring, dt);
        f += r.force_on_i;
        t += r.torque_on_i;
        let mut torque_j = r.torque_on_j;
        if let Some(roll) = rolling {
            let inv_ii = 2.5 * mi / (ri * ri);
            let inv_ij = if partner.is_none() { 0.0 } else { 2.5 * kin.inv_mass_j / (kin.radius_j * kin.radius_j) };
            // a couple opposing the relative spin: equal and opposite on the two
            let couple = roll.torque(ri, kin.radius_j, inv_ii, inv_ij, wi, kin.spin_j, r.normal_force, dt);
            t += couple;
            torque_j -= couple;
        }
        if friction {
            history_slot[index as usize] = history_next.len() as u32;
            history_next.push(spring);
        }
        let elastic = law.elastic_energy(r.overlap, &spring);
        match partner {
            None => tally.add_wall(r.overlap / ri, r.sliding, elastic),
            Some(j) => {
                tally.add_pair(r.overlap, ri, kin.radius_j, r.sliding, elastic);
                let c = Contribution { slot: j as u32, force: -r.force_on_i, torque: torque_j };
                if j < end {
                    own.push(c);
                } else {
                    outgoing.push(c);
                }
            }
        }
    }
    if current != u32::MAX {
        own.push(Contribution { slot: start as u32 + current, force: f, torque: t });
    }
    std::mem::swap(history, history_next);
    // the buffers for the next pass: push growth doubles, so keep what the contacts need
    // plus a margin rather than the largest count ever seen (memory per particle,
    // docs/benchmarks.md)
    neighbor::trim(history_next, history.len());
    let (n_own, n_out) = (own.len(), outgoing.len());
    neighbor::trim(own, n_own);
    neighbor::trim(outgoing, n_out);
    tally
}

/// Chunk `ci`: gather its particles' contact forces (the reactions sent by its source
/// chunks in ascending chunk order, then its own records, so the sums do not depend on
/// the threads), then kick (gravity, contacts, the gas) and drift. Returns the largest
/// new speed squared.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn integrate_pass<'c, const PX: bool, const PY: bool, const PZ: bool, F: Fn(usize) -> &'c Chunk>(
    ci: usize,
    out: ChunkOut,
    chunk: Option<&Chunk>,
    source: F,
    scratch: &mut Scratch,
    s: &State,
    domain: &Domain,
    step: &Kick,
    fluid: Option<&FluidForces>,
) -> f64 {
    let n_local = out.velocity.len();
    let start = ci * CHUNK;
    let own = start..start + n_local;
    if let Some(chunk) = chunk {
        debug_assert_eq!(chunk.start, start);
        for &src in &chunk.sources {
            for c in &source(src as usize).outgoing {
                if own.contains(&(c.slot as usize)) {
                    scratch.add(c.slot as usize - start, c);
                }
            }
        }
        for c in &chunk.own {
            scratch.add(c.slot as usize - start, c);
        }
    }
    // every array cut to the chunk's length, so the loops need no bounds checks
    let (pos_c, vel_c, spin_c) = (&s.position[own.clone()], &s.velocity[own.clone()], &s.spin[own.clone()]);
    let (rad_c, im_c) = (&s.radius[own.clone()], &s.inv_mass[own.clone()]);
    let (v_out, w_out, x_out) = (&out.velocity[..n_local], &out.spin[..n_local], &out.position[..n_local]);
    let kick = step.kick;
    let gravity_kick = step.gravity * kick;
    // with the gas the drift bound is the same, but a coupled step is dominated by the gas
    // and every position is simply wrapped
    let faces = if fluid.is_none() { chunk.and_then(|c| c.near_face.as_deref()) } else { None };

    // the contact kicks of the touched particles, in place of their summed force and
    // torque: dv = F m^-1 dt, dw = T I^-1 dt; zero for everyone else
    for &local in &scratch.touched {
        let local = local as usize;
        let (ri, mi) = (rad_c[local], im_c[local]);
        scratch.force[local] *= mi * kick;
        scratch.torque[local] *= 2.5 * mi / (ri * ri) * kick;
    }
    let (dv, dw) = (&scratch.force[..n_local], &scratch.torque[..n_local]);
    let mut max_speed2 = 0.0f64;
    if let Some(fl) = fluid {
        for local in 0..n_local {
            v_out[local].set(vel_c[local].get() + dv[local] + gravity_kick);
            w_out[local].set(spin_c[local].get() + dw[local]);
        }
        // the gas: implicit drag, pressure gradient, extra force and torque
        let (u_c, gp_c, beta_c) =
            (&fl.fluid_velocity[own.clone()], &fl.pressure_gradient[own.clone()], &fl.beta[own.clone()]);
        let extra_c = fl.extra_force.map(|e| &e[own.clone()]);
        let torque_c = fl.torque.map(|t| &t[own]);
        for local in 0..n_local {
            // 1/rho_p = V / m: the drag relaxation rate beta/rho_p and the buoyancy
            let (ri, mi) = (rad_c[local], im_c[local]);
            let volume_over_mass = 4.0 / 3.0 * std::f64::consts::PI * ri * ri * ri * mi;
            let rate = beta_c[local] * volume_over_mass;
            let extra = extra_c.map(|e| e[local] * mi).unwrap_or_else(Vector3::zeros);
            let v = v_out[local].get();
            v_out[local]
                .set((v + (u_c[local] * rate - gp_c[local] * volume_over_mass + extra) * kick) / (1.0 + kick * rate));
            if let Some(tq) = torque_c {
                w_out[local].set(w_out[local].get() + tq[local] * (2.5 * mi / (ri * ri) * kick));
            }
        }
        for ((x, xi), v) in x_out.iter().zip(pos_c).zip(v_out.iter()) {
            let v = v.get();
            x.set(xi.get() + v * step.drift_dt);
            max_speed2 = max_speed2.max(v.norm_squared());
        }
    } else if step.in_place {
        // Only the touched particles change spin, and, without gravity, velocity: the
        // others' are left where they are, not read and written back. Bitwise the same as
        // the full sweep below (w + 0 = w, but for the sign of a zero).
        for &local in &scratch.touched {
            let local = local as usize;
            w_out[local].set(spin_c[local].get() + dw[local]);
            if gravity_kick == Vector3::zeros() {
                v_out[local].set(vel_c[local].get() + dv[local]);
            }
        }
        if gravity_kick != Vector3::zeros() {
            for local in 0..n_local {
                v_out[local].set(vel_c[local].get() + dv[local] + gravity_kick);
            }
        }
        // x += v dt coordinate by coordinate, one flat loop that vectorizes (the same
        // operations as the vector form, so the same bits); then the speeds
        debug_assert!(std::ptr::eq(x_out, pos_c) && std::ptr::eq(v_out, vel_c));
        // SAFETY: in place, the chunk's positions are written by this pass alone, and its
        // velocities are not written meanwhile (the spins and touched velocities are done
        // above); no other reference to the position cells is alive here
        let (x, v) = unsafe { (cells::coordinates_mut(x_out), cells::coordinates(v_out)) };
        let drift_dt = step.drift_dt;
        for (x, v) in x.iter_mut().zip(v) {
            *x += v * drift_dt;
        }
        for v in v_out {
            let speed2 = v.get().norm_squared();
            if speed2 > max_speed2 {
                max_speed2 = speed2;
            }
        }
    } else {
        // kick and drift in one sweep
        for local in 0..n_local {
            let v = vel_c[local].get() + dv[local] + gravity_kick;
            v_out[local].set(v);
            w_out[local].set(spin_c[local].get() + dw[local]);
            x_out[local].set(pos_c[local].get() + v * step.drift_dt);
            // a NaN speed is caught by the run's checks, not here
            let speed2 = v.norm_squared();
            if speed2 > max_speed2 {
                max_speed2 = speed2;
            }
        }
    }
    // The drifted positions, left unwrapped above, back into the box (bitwise what wrapping
    // each in the loop gives). Only those of the particles near a face at the build need
    // it: the others were a skin from every face and have moved at most the drift - unless
    // a step moved some particle so far that the drift nears the skin (a quarter of it to
    // spare for rounding), or the chunk has no such list (no neighbour list, a restored
    // one), or the gas moves everyone, when every one is wrapped.
    let wrap = |local: usize| x_out[local].set(domain.wrap_fixed::<PX, PY, PZ>(x_out[local].get()));
    match faces {
        Some(faces) if step.gate.drift + max_speed2.sqrt() * step.drift_dt <= 0.75 * step.skin => {
            faces.iter().for_each(|&local| wrap(local as usize))
        }
        _ => (0..n_local).for_each(wrap),
    }
    for &local in &scratch.touched {
        let local = local as usize;
        scratch.force[local] = Vector3::zeros();
        scratch.torque[local] = Vector3::zeros();
        scratch.is_touched[local] = false;
    }
    scratch.touched.clear();
    max_speed2
}

/// Per-chunk sums, merged in chunk order so the totals do not depend on the threads.
#[derive(Clone, Copy, Debug, Default)]
struct ChunkTally {
    pairs: usize,
    wall: usize,
    sliding_pairs: usize,
    sliding_wall: usize,
    max_overlap: f64,
    /// sum over pairs of the mean of delta/r_i and delta/r_j
    overlap_pairs: f64,
    overlap_wall: f64,
    elastic_pairs: f64,
    elastic_wall: f64,
}

impl ChunkTally {
    #[inline]
    fn add_pair(&mut self, overlap: f64, radius_i: f64, radius_j: f64, sliding: bool, elastic: f64) {
        let (rel_i, rel_j) = (overlap / radius_i, overlap / radius_j);
        self.max_overlap = self.max_overlap.max(rel_i.max(rel_j));
        self.pairs += 1;
        self.sliding_pairs += sliding as usize;
        self.overlap_pairs += 0.5 * (rel_i + rel_j);
        self.elastic_pairs += elastic;
    }

    #[inline]
    fn add_wall(&mut self, relative_overlap: f64, sliding: bool, elastic: f64) {
        self.max_overlap = self.max_overlap.max(relative_overlap);
        self.wall += 1;
        self.sliding_wall += sliding as usize;
        self.overlap_wall += relative_overlap;
        self.elastic_wall += elastic;
    }

    fn stats(&self) -> ContactStats {
        let contacts = self.pairs + self.wall;
        ContactStats {
            pair_contacts: self.pairs,
            wall_contacts: self.wall,
            sliding_contacts: self.sliding_pairs + self.sliding_wall,
            max_relative_overlap: self.max_overlap,
            mean_relative_overlap: if contacts > 0 {
                (self.overlap_pairs + self.overlap_wall) / contacts as f64
            } else {
                0.0
            },
            elastic_energy: self.elastic_pairs + self.elastic_wall,
        }
    }

    fn merge(&mut self, o: &ChunkTally) {
        self.pairs += o.pairs;
        self.wall += o.wall;
        self.sliding_pairs += o.sliding_pairs;
        self.sliding_wall += o.sliding_wall;
        self.max_overlap = self.max_overlap.max(o.max_overlap);
        self.overlap_pairs += o.overlap_pairs;
        self.overlap_wall += o.overlap_wall;
        self.elastic_pairs += o.elastic_pairs;
        self.elastic_wall += o.elastic_wall;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sources of a toy list of 12 chunks: each chunk gathers from the two below it, and
    /// the two highest also from chunk 0 (a periodic wrap).
    fn toy_sources() -> Vec<Vec<u32>> {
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
    fn block_schedules_integrate_after_every_reader() {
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
