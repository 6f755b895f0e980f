//! The particle phase: soft-sphere DEM with a half Verlet neighbour list, per-contact
//! tangential history and velocity-Verlet (kick-drift-kick) time integration.
//!
//! Public face: [`Dem`] (the stage that owns particles and advances them), [`Particles`],
//! [`Domain`], the contact laws in [`contact`], insertion in [`insertion`].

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

mod cells;
mod checkpoint;
pub mod contact;
pub mod domain;
pub mod insertion;
pub mod neighbor;
pub mod particles;
mod passes;
mod schedule;
mod stats;

pub use checkpoint::DemCheckpoint;
pub use contact::{ContactLaw, ContactParams, RollingResistance};
pub use domain::Domain;
pub use neighbor::NeighborList;
pub use particles::Particles;
pub use stats::ContactStats;

use passes::*;
use schedule::BlockSchedule;
use stats::ChunkTally;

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
    /// the drag rate and gas acceleration of each particle, from its last gas evaluation
    pub pull: &'a [GasPull],
    /// optional explicit extra force (N), e.g. the fluctuating drag
    pub extra_force: Option<&'a [Vector3<f64>]>,
    /// optional hydrodynamic torque (N m)
    pub torque: Option<&'a [Vector3<f64>]>,
}

/// What the frozen gas does to one particle over the substeps up to its next evaluation,
/// for the velocity step `kick` it was formed for (the DEM step; half of it for the first
/// half kick of [`Dem::restart_leapfrog`]): the gas acceleration
/// beta u/rho_p - grad p/rho_p (m/s^2) and the implicit drag's damping factor
/// 1/(1 + kick beta/rho_p). The substep reads 32 bytes per particle instead of u, grad p,
/// beta, radius and mass (72), and multiplies by the damping instead of dividing (a
/// division per coordinate was the substep's costliest instruction): the update differs
/// from the division by at most one rounding of the velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(32))]
pub struct GasPull {
    /// beta u/rho_p - grad p/rho_p (m/s^2)
    pub acceleration: Vector3<f64>,
    /// 1/(1 + kick beta/rho_p)
    pub damping: f64,
}

impl GasPull {
    /// From the gas velocity `u` (m/s), the pressure gradient `grad_p` (Pa/m) and beta
    /// (kg m^-3 s^-1) at a particle of radius `radius` (m) and inverse mass `inv_mass`, for
    /// velocity steps of `kick` (s).
    #[inline]
    pub fn new(u: Vector3<f64>, grad_p: Vector3<f64>, beta: f64, radius: f64, inv_mass: f64, kick: f64) -> Self {
        // 1/rho_p = V/m
        let volume_over_mass = 4.0 / 3.0 * std::f64::consts::PI * radius * radius * radius * inv_mass;
        let rate = beta * volume_over_mass;
        Self { acceleration: u * rate - grad_p * volume_over_mass, damping: 1.0 / (1.0 + kick * rate) }
    }

    /// No gas: no acceleration, no damping.
    pub const NONE: GasPull = GasPull { acceleration: Vector3::new(0.0, 0.0, 0.0), damping: 1.0 };
}

impl Default for GasPull {
    fn default() -> Self {
        Self::NONE
    }
}

/// The particles a gas evaluation reads (a run of slots), at the positions where the next
/// forces act and with their leapfrog velocities.
pub struct ParticlesAt<'a> {
    pub position: &'a [Vector3<f64>],
    pub velocity: &'a [Vector3<f64>],
    pub radius: &'a [f64],
    pub inv_mass: &'a [f64],
}

/// The gas's pull refreshed inside a run of substeps ([`Dem::advance_refreshing`]): before
/// every substep whose index `phase + s` (s = 1, 2, ... within the run) is a multiple of
/// `every`, `evaluate` writes the pulls of the particles it is given from their current
/// state. Each particle's value may depend on its own state alone (the run hands each
/// thread its own particles).
pub struct GasRefresh<'a> {
    pub every: usize,
    pub phase: usize,
    pub evaluate: &'a (dyn Fn(&ParticlesAt, &mut [GasPull]) + Sync),
}

impl GasRefresh<'_> {
    fn due(&self, s: u64) -> bool {
        (self.phase as u64 + s).is_multiple_of(self.every.max(1) as u64)
    }
}

/// The gas forces as the passes read them: the pulls of a chunk from a shared slice, or,
/// in an in-place run that refreshes them, from cells that only the chunk's thread touches
/// (module `cells`).
pub(super) struct GasView<'a> {
    pull: Pulls<'a>,
    extra_force: Option<&'a [Vector3<f64>]>,
    torque: Option<&'a [Vector3<f64>]>,
}

enum Pulls<'a> {
    Shared(&'a [GasPull]),
    Cells(&'a [ChunkCell<GasPull>]),
}

impl<'a> GasView<'a> {
    fn of(f: &FluidForces<'a>) -> Self {
        Self { pull: Pulls::Shared(f.pull), extra_force: f.extra_force, torque: f.torque }
    }

    /// The pulls of the particles `own` (one chunk's, integrated by the thread that owns them).
    #[inline]
    fn pulls(&self, own: std::ops::Range<usize>) -> &[GasPull] {
        match self.pull {
            Pulls::Shared(p) => &p[own],
            // SAFETY: only the thread integrating these particles writes their pulls (a
            // refresh between its steps), never while it integrates them
            Pulls::Cells(c) => unsafe { cells::values(&c[own]) },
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
    /// Under a domain decomposition (`crate::parallel`): which slots this process owns (the
    /// others are ghost copies of particles owned elsewhere); the contact statistics then
    /// count only this process's share. Slot order: set again after every rebuild.
    pub owned: Option<Vec<bool>>,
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
            owned: None,
            previous_stale: false,
        };
        let p = &mut dem.particles;
        for i in 0..p.len() {
            p.position[i] = dem.domain.wrap(p.position[i]);
        }
        p.position_next.clone_from(&p.position);
        // the previous step's buffers are written by the first half kick before anything
        // reads them, so the re-sort leaves them stale and reuses their storage: 72 bytes
        // per particle less at the peak of a run's memory
        dem.neighbors.rebuild_live(&mut dem.particles, &dem.domain, true);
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
        let gas = fluid.map(GasView::of);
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
            gas.as_ref(),
            self.collisions,
            in_place,
            self.owned.as_deref(),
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

    /// Rebuild the neighbour lists if a particle may have moved half a skin; true when it
    /// did. A rebuild re-sorts the particles by cell: call it before reading slot-ordered
    /// arrays for `advance` (or use [`Self::update_neighbors_reordered`] to carry them).
    pub fn update_neighbors(&mut self) -> bool {
        self.update_neighbors_reordered().is_some()
    }

    /// [`Self::update_neighbors`], returning the re-sort of a rebuild (`order[new slot] =
    /// old slot`), so that a caller's per-slot arrays can follow their particles.
    pub fn update_neighbors_reordered(&mut self) -> Option<Vec<u32>> {
        if self.collisions && self.neighbors.needs_rebuild() {
            assert!(self.owned.is_none(), "a decomposed DEM is rebuilt by crate::parallel, which knows the ghosts");
            let t0 = std::time::Instant::now();
            let order = self.neighbors.rebuild_live(&mut self.particles, &self.domain, self.previous_stale);
            self.timing.neighbor_rebuild += t0.elapsed().as_secs_f64();
            return Some(order);
        }
        None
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

    /// One step as [`Self::advance`], written in place: the forces at `position_next`
    /// kick `velocity` and `angular_velocity` and drift `position_next` where they are,
    /// so the step streams half the state of a double-buffered one; the same bits. The
    /// previous leapfrog level (`position`, the `_prev` velocities) goes stale until the
    /// next [`Self::advance`], which is what anything reading the whole state (the
    /// synchronized velocities, outputs, checkpoints) must follow. For a decomposed DEM
    /// stepped one step at a time (ghost exchange); frozen particles step as `advance`.
    pub fn advance_in_place(&mut self, fluid: Option<&FluidForces>) {
        if self.frozen {
            return self.advance(fluid);
        }
        let t1 = std::time::Instant::now();
        self.force_kick(self.dt, self.dt, fluid, true);
        self.timing.contact_forces += t1.elapsed().as_secs_f64();
        self.previous_stale = true;
        self.time += self.dt;
        self.step_count += 1;
    }

    /// Whether both leapfrog levels hold the state (false after in-place steps, until a
    /// double-buffered one).
    pub fn state_complete(&self) -> bool {
        !self.previous_stale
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
        assert!(self.owned.is_none(), "a decomposed DEM steps one double-buffered step at a time (ghost exchange)");
        let mut k = 0;
        while k < steps {
            self.update_neighbors();
            if k + 1 == steps || self.frozen {
                self.advance(None);
            } else if self.collisions && !self.neighbors.chunks.is_empty() {
                // up to the last step, which must be double-buffered
                k += self.in_place_steps(steps - 1 - k, None, None, &mut observe);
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
    fn in_place_steps(
        &mut self,
        max_steps: u64,
        fluid: Option<&GasView>,
        refresh: Option<(&[ChunkCell<GasPull>], &GasRefresh)>,
        observe: &mut dyn FnMut(&ContactStats),
    ) -> u64 {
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
        let state = State { position, velocity, spin, radius, inv_mass, counted: None };
        let out = Out { velocity, spin, position };
        let n_chunks = neighbors.chunks.len();
        let n_particles = position.len();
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
                    (ci, out.chunk(ci), Some(chunk), source, scratch, &state, domain, step, fluid)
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
                if let Some((pulls, refresh)) = refresh.filter(|(_, r)| r.due(done)) {
                    // the gas at this thread's own particles, which only its own
                    // integrations read and write (the others only read their positions
                    // and velocities, in their contact stages)
                    let block = team.block(n_chunks);
                    let own = (block.start * CHUNK).min(n_particles)..(block.end * CHUNK).min(n_particles);
                    // SAFETY: as said; the step's integrations are past the barrier above
                    let at = unsafe {
                        ParticlesAt {
                            position: cells::values(&position[own.clone()]),
                            velocity: cells::values(&velocity[own.clone()]),
                            radius: &radius[own.clone()],
                            inv_mass: &inv_mass[own.clone()],
                        }
                    };
                    (refresh.evaluate)(&at, unsafe { cells::values_mut(&pulls[own]) });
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

    /// Up to `max_steps` (>= 1) steps with the gas forces `fluid` (per slot, held fixed),
    /// while the neighbour list stays valid; returns how many. As in
    /// [`Self::run_steps_observing`], all but the last step run in place on one team of
    /// threads, and the last is double-buffered: when all `max_steps` are taken, the state
    /// is bitwise that of as many [`Self::advance`] calls. Fewer are taken when the
    /// particles have moved half a skin: the buffers of the previous step are then stale
    /// until [`Self::update_neighbors`] rebuilds (which it then does) and the next step.
    pub fn advance_with_gas(&mut self, max_steps: u64, fluid: &FluidForces) -> u64 {
        assert!(self.owned.is_none(), "a decomposed DEM steps one double-buffered step at a time (ghost exchange)");
        if max_steps <= 1 || self.frozen || !self.collisions || self.neighbors.chunks.is_empty() {
            self.advance(Some(fluid));
            return 1;
        }
        let done = self.in_place_steps(max_steps - 1, Some(&GasView::of(fluid)), None, &mut |_| {});
        if done < max_steps - 1 || self.neighbors.needs_rebuild() {
            return done;
        }
        self.advance(Some(fluid));
        done + 1
    }

    /// [`Self::advance_with_gas`] with the pulls refreshed by `refresh` inside the run (no
    /// extra force or torque), so the run is not cut into one in-place run per gas
    /// evaluation, each ending on a double-buffered step. The evaluations read what they
    /// would read between separate runs, so the results are the same, bitwise.
    pub fn advance_refreshing(&mut self, max_steps: u64, pull: &mut [GasPull], refresh: &GasRefresh) -> u64 {
        assert!(self.owned.is_none(), "a decomposed DEM steps one double-buffered step at a time (ghost exchange)");
        let simple = max_steps <= 1 || self.frozen || !self.collisions || self.neighbors.chunks.is_empty();
        let done = if simple {
            0
        } else {
            let cells = ChunkCell::from_mut(pull);
            let view = GasView { pull: Pulls::Cells(cells), extra_force: None, torque: None };
            let done = self.in_place_steps(max_steps - 1, Some(&view), Some((cells, refresh)), &mut |_| {});
            if done < max_steps - 1 || self.neighbors.needs_rebuild() {
                return done;
            }
            done
        };
        // the last step double-buffered, after the gas if it is due there
        if done > 0 && refresh.due(done) {
            let p = &self.particles;
            pull.par_chunks_mut(4096).enumerate().for_each(|(b, pull)| {
                let own = b * 4096..b * 4096 + pull.len();
                let at = ParticlesAt {
                    position: &p.position_next[own.clone()],
                    velocity: &p.velocity[own.clone()],
                    radius: &p.radius[own.clone()],
                    inv_mass: &p.inv_mass[own],
                };
                (refresh.evaluate)(&at, pull)
            });
        }
        self.advance(Some(&FluidForces { pull, extra_force: None, torque: None }));
        done + 1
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
