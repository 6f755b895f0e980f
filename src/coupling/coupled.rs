//! The four-way coupled CFD-DEM loop (docs/physics.md sections 2-5). One loop owns time:
//! per fluid step, map the particles to eps, K and S, advance the gas, then run the DEM
//! substeps the fluid step spans, each interpolating u and grad p to the particles,
//! re-evaluating beta at the current slip and applying the implicit drag update.

use crate::dem::{Dem, FluidForces, GasPull, GasRefresh, ParticlesAt};
use crate::drag::{DragLaw, Fluid};
use crate::fluid::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::{self, Grid, Kernel, ParticleSample};
use nalgebra::Vector3;

/// What a scene couples; only the stages it needs are run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum CouplingMode {
    /// particles feel the gas; the gas does not feel the particles; no collisions
    OneWay,
    /// both ways, no collisions
    TwoWay,
    /// both ways and collisions
    FourWay,
}

impl CouplingMode {
    pub fn feeds_back(self) -> bool {
        !matches!(self, CouplingMode::OneWay)
    }
    pub fn collisions(self) -> bool {
        matches!(self, CouplingMode::FourWay)
    }
}

/// Domain averages reported every fluid step.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct CoupledSample {
    pub time: f64,
    /// fluid-phase-weighted mean gas velocity minus mean particle velocity (m/s)
    pub slip: Vector3<f64>,
    pub particle_velocity: Vector3<f64>,
    pub gas_velocity: Vector3<f64>,
    pub void_fraction_variance: f64,
    /// gas + particle momentum change over the particle momentum scale M_p u_t
    pub momentum_drift: f64,
    /// |sum of the momentum corrections returned to the gas so far| over M_p u_t: about
    /// the drift the run would show without them (0 when the correction is off)
    pub momentum_correction: f64,
    pub fluid: StepReport,
}

/// DEM substeps between evaluations of the gas at the particles and beta when a scene does
/// not set `coupling.drag_update_interval`: an interval whose developed-state slip and
/// void-fraction variance stay within the statistical errors of the every-substep run
/// (docs/study.md, "Drag update interval", which says why 50, cheaper and as accurate, is
/// not the default yet).
pub const DEFAULT_DRAG_UPDATE_INTERVAL: usize = 10;

pub struct CoupledSimulation {
    pub dem: Dem,
    pub fluid: Box<dyn FluidSolver>,
    pub kernel: Box<dyn Kernel>,
    pub law: Box<dyn DragLaw>,
    pub gas: Fluid,
    pub mode: CouplingMode,
    pub substeps: usize,
    /// rho_mix of the periodic-box pressure split (kg/m^3)
    pub mixture_density: f64,
    /// per particle, slot order: gas velocity, pressure gradient, beta, local phi
    fluid_velocity: Vec<Vector3<f64>>,
    pressure_gradient: Vec<Vector3<f64>>,
    beta: Vec<f64>,
    /// the same values as the substep reads them (derived: rebuilt with the three above)
    gas_pull: Vec<GasPull>,
    /// whether the three above are those of the last evaluation (not skipped by one that
    /// wrote only `gas_pull`)
    gas_values_current: bool,
    state: FluidState,
    void_fraction: Vec<f64>,
    /// u, grad p and eps packed per trilinear stencil, rebuilt when the gas changes
    gas_table: mapping::CornerTable,
    gas_table_stale: bool,
    momentum0: Vector3<f64>,
    momentum_scale: f64,
    /// optional: hydrodynamic torque from the gas vorticity (off by default)
    pub hydrodynamic_torque: bool,
    /// Return each step's momentum imbalance to the gas (fully periodic, two/four-way;
    /// on by default). The gas sees K (v - u) with the particle velocities at the start of
    /// the fluid step, while the particles feel the drag at every substep with their
    /// current velocity and beta, and the pressure force through trilinear weights while
    /// eps comes from the deposition kernel: the two sides differ by a small amount every
    /// step, and in a periodic box nothing else takes it away. The difference (the change
    /// of gas plus particle momentum) is added to the next step's explicit source S,
    /// weighted by K so that it acts where the particles are. Only where nothing outside
    /// holds the box (not with walls or a frozen bed; a caller imposing an extra mean
    /// pressure gradient on the gas must switch it off).
    pub momentum_correction: bool,
    /// the corrections returned so far (kg m/s)
    correction_impulse: Vector3<f64>,
    /// The run stops (naming the cell) when the mapped void fraction of a cell falls below
    /// this: the volume-averaged equations and the drag laws lose their meaning as eps
    /// goes to zero (the particles overlap there, or are larger than the cells), and a floor
    /// would break the volume balance silently. Default 0.2, below the void fraction of the
    /// densest packing of equal spheres (1 - 0.74 = 0.26): a cell under it holds overlapping
    /// particles or more particle volume than the kernel should put there.
    pub min_void_fraction: f64,
    /// u, grad p and eps at the particles and beta are re-evaluated every this many DEM
    /// substeps (and after every neighbour rebuild), as CFDEM's coupling interval; the
    /// implicit drag update uses them at every substep with the particle's current
    /// velocity. 1: every substep
    pub drag_update_interval: usize,
    /// the substeps between two gas updates run in place on one thread team
    /// ([`Dem::advance_with_gas`]); false: one double-buffered substep at a time, the
    /// reference that the in-place runs equal bitwise (tests/coupled.rs)
    pub in_place_substeps: bool,
    /// optional: Ornstein-Uhlenbeck fluctuating drag (off by default)
    pub fluctuating_drag: Option<crate::drag::forces::FluctuatingDrag>,
    /// fluctuating force per slot (N), and its state per particle id
    fluctuation: Vec<Vector3<f64>>,
    fluctuation_by_id: Vec<Vector3<f64>>,
    torque: Vec<Vector3<f64>>,
    vorticity: Vec<Vector3<f64>>,
    substep_count: u64,
    /// wall time per stage (s)
    pub timing: CoupledTiming,
}

/// Where a coupled run spends its time (s).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct CoupledTiming {
    /// particle-to-grid deposit of eps, K, S
    pub mapping: f64,
    /// the gas solver
    pub fluid: f64,
    /// interpolation of u, grad p, eps to the particles and beta, every substep
    pub interpolation_and_drag: f64,
    /// contacts, implicit drag update and drift (the DEM stage)
    pub dem: f64,
    /// the optional hydrodynamic torque and fluctuating drag (0 when both are off)
    pub optional_forces: f64,
    /// how many times the gas was interpolated to the particles and beta evaluated (the
    /// first substep of each fluid step and every drag_update_interval substeps)
    pub gas_evaluations: u64,
}

impl CoupledSimulation {
    /// `velocity_scale` (m/s, e.g. u_t) sets the momentum scale M_p u_t of the drift.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        dem: Dem,
        fluid: Box<dyn FluidSolver>,
        kernel: Box<dyn Kernel>,
        law: Box<dyn DragLaw>,
        gas: Fluid,
        mode: CouplingMode,
        substeps: usize,
        mixture_density: f64,
        velocity_scale: f64,
    ) -> Self {
        let n = dem.particles.len();
        let cells = fluid.grid().n_cells();
        let mut dem = dem;
        dem.collisions = mode.collisions();
        let particle_mass: f64 = dem.particles.inv_mass.iter().map(|im| 1.0 / im).sum();
        let mut sim = Self {
            state: fluid.state(),
            fluid,
            kernel,
            law,
            gas,
            mode,
            substeps: substeps.max(1),
            mixture_density,
            fluid_velocity: vec![Vector3::zeros(); n],
            pressure_gradient: vec![Vector3::zeros(); n],
            beta: vec![0.0; n],
            gas_pull: vec![GasPull::default(); n],
            gas_values_current: true,
            void_fraction: vec![1.0; cells],
            gas_table: mapping::CornerTable::default(),
            gas_table_stale: true,
            momentum0: Vector3::zeros(),
            momentum_scale: particle_mass * velocity_scale,
            hydrodynamic_torque: false,
            momentum_correction: true,
            correction_impulse: Vector3::zeros(),
            min_void_fraction: 0.2,
            drag_update_interval: DEFAULT_DRAG_UPDATE_INTERVAL,
            in_place_substeps: true,
            fluctuating_drag: None,
            // allocated on first use, only when the fluctuating drag is on
            fluctuation: Vec::new(),
            fluctuation_by_id: Vec::new(),
            torque: Vec::new(),
            vorticity: Vec::new(),
            substep_count: 0,
            timing: CoupledTiming::default(),
            dem,
        };
        // the gas starts from the particles' void fraction
        let grid = sim.fluid.grid().clone();
        let p = &sim.dem.particles;
        let fields = mapping::deposit(
            &grid,
            sim.kernel.as_ref(),
            &ParticleSample { position: &p.position_next, radius: &p.radius, beta: &[], slip: &[] },
        );
        if sim.mode.feeds_back() {
            sim.fluid.initialize_void_fraction(&fields.void_fraction);
        }
        sim.void_fraction = fields.void_fraction;
        sim.gas_table_stale = true;
        // the first half kick of the leapfrog with the drag in it, at x^0 and v^0
        sim.dem.rewind_to_start();
        sim.evaluate_gas(true, 0.5 * sim.dem.dt);
        let forces = FluidForces { pull: &sim.gas_pull, extra_force: None, torque: None };
        sim.dem.restart_leapfrog(&forces);
        sim.gas_at_particles();
        sim.momentum0 = sim.total_momentum();
        sim
    }

    pub fn grid(&self) -> &Grid {
        self.fluid.grid()
    }

    pub fn fluid_state(&self) -> &FluidState {
        &self.state
    }

    pub fn void_fraction(&self) -> &[f64] {
        &self.void_fraction
    }

    /// The first NaN or infinity in the state, named: which particle (slot and id) or cell
    /// (i, j, k), which quantity, its value. `None` when everything is finite.
    pub fn first_non_finite(&self) -> Option<String> {
        let p = &self.dem.particles;
        let vec_bad = |v: &Vector3<f64>| !v.iter().all(|x| x.is_finite());
        for (what, field) in
            [("position", &p.position), ("velocity", &p.velocity), ("angular velocity", &p.angular_velocity)]
        {
            if let Some(i) = field.iter().position(vec_bad) {
                return Some(format!("particle {} (slot {i}): {what} = {:?}", p.id[i], field[i].as_slice()));
            }
        }
        if let Some(i) = self.beta.iter().position(|b| !b.is_finite()) {
            return Some(format!("particle {} (slot {i}): beta = {}", p.id[i], self.beta[i]));
        }
        let grid = self.fluid.grid();
        let cell = |c: usize| {
            let [nx, ny, _] = grid.dims;
            (c % nx, (c / nx) % ny, c / (nx * ny))
        };
        if let Some(c) = self.void_fraction.iter().position(|e| !e.is_finite()) {
            return Some(format!("cell {:?}: void fraction = {}", cell(c), self.void_fraction[c]));
        }
        for (what, field) in
            [("gas velocity", &self.state.velocity), ("pressure gradient", &self.state.pressure_gradient)]
        {
            if let Some(c) = field.iter().position(vec_bad) {
                return Some(format!("cell {:?}: {what} = {:?}", cell(c), field[c].as_slice()));
            }
        }
        if let Some(c) = self.state.pressure.iter().position(|x| !x.is_finite()) {
            return Some(format!("cell {:?}: p_dyn = {}", cell(c), self.state.pressure[c]));
        }
        None
    }

    /// What the momentum correction has returned to the gas so far, over M_p u_t.
    pub fn momentum_returned(&self) -> f64 {
        self.correction_impulse.norm() / self.momentum_scale.max(f64::MIN_POSITIVE)
    }

    pub fn total_momentum(&self) -> Vector3<f64> {
        self.dem.momentum() + self.fluid.momentum()
    }

    /// The state the filtered statistics need (synchronized particle velocities).
    pub fn snapshot(&self, terminal_velocity: f64) -> crate::io::snapshot::Snapshot {
        let p = &self.dem.particles;
        let grid = self.fluid.grid();
        let n = p.len();
        crate::io::snapshot::Snapshot {
            time: self.dem.time,
            dims: grid.dims,
            cell: [grid.cell.x, grid.cell.y, grid.cell.z],
            gravity: [self.dem.gravity.x, self.dem.gravity.y, self.dem.gravity.z],
            terminal_velocity,
            particle_density: 1.0
                / (p.inv_mass.first().copied().unwrap_or(1.0)
                    * p.radius.first().map(|&r| crate::dem::particles::sphere_volume(r)).unwrap_or(1.0)),
            gas_density: self.gas.density,
            gas_viscosity: self.gas.viscosity,
            // periodic central differences of p_dyn sum to zero: the cell mean is the uniform part
            uniform_pressure_gradient: {
                let m = self.state.pressure_gradient.iter().sum::<Vector3<f64>>()
                    / self.state.pressure_gradient.len().max(1) as f64;
                Some([m.x, m.y, m.z])
            },
            drag_law: Some(self.law.microscopic_name().to_string()),
            position: p.position.clone(),
            velocity: (0..n).map(|i| self.dem.synchronized_velocity(i)).collect(),
            diameter: p.radius.iter().map(|r| 2.0 * r).collect(),
            beta: self.beta.clone(),
            gas_velocity_at_particle: self.fluid_velocity.clone(),
            pressure_gradient_at_particle: self.pressure_gradient.clone(),
            void_fraction: self.void_fraction.clone(),
            gas_velocity: self.state.velocity.clone(),
            pressure: self.state.pressure.clone(),
        }
    }

    /// Everything needed to continue exactly where the run stopped.
    pub fn checkpoint(&mut self) -> Result<CoupledCheckpoint, String> {
        Ok(CoupledCheckpoint {
            dem: self.dem.checkpoint(),
            fluid: self.fluid.checkpoint()?,
            state: self.state.clone(),
            fluid_velocity: self.fluid_velocity.clone(),
            pressure_gradient: self.pressure_gradient.clone(),
            beta: self.beta.clone(),
            void_fraction: self.void_fraction.clone(),
            fluctuation: self.fluctuation.clone(),
            fluctuation_by_id: self.fluctuation_by_id.clone(),
            substep_count: self.substep_count,
            momentum0: self.momentum0,
            correction_impulse: self.correction_impulse,
        })
    }

    pub fn restore(&mut self, c: CoupledCheckpoint) -> Result<(), String> {
        if c.dem.particles.len() != self.dem.particles.len() {
            return Err(format!(
                "checkpoint has {} particles, the scene {}",
                c.dem.particles.len(),
                self.dem.particles.len()
            ));
        }
        self.dem.restore(c.dem);
        self.fluid.restore(&c.fluid)?;
        self.state = c.state;
        self.fluid_velocity = c.fluid_velocity;
        self.pressure_gradient = c.pressure_gradient;
        self.beta = c.beta;
        self.gas_values_current = true;
        self.refresh_gas_pull();
        self.void_fraction = c.void_fraction;
        self.gas_table_stale = true;
        self.fluctuation = c.fluctuation;
        self.fluctuation_by_id = c.fluctuation_by_id;
        self.substep_count = c.substep_count;
        self.momentum0 = c.momentum0;
        self.correction_impulse = c.correction_impulse;
        Ok(())
    }

    /// Interpolate the gas to the particles at the next force evaluation and evaluate beta,
    /// in one parallel pass (one trilinear stencil per particle for u, grad p and eps, read
    /// from the packed corner table of the current gas).
    fn gas_at_particles(&mut self) {
        self.evaluate_gas(true, self.dem.dt);
    }

    /// The gas at the particles and beta: with `values` into the per-particle u, grad p and
    /// beta that the momentum exchange, snapshots and checkpoints read, as well as into the
    /// substeps' view of them; without, only into the latter (the evaluations inside a
    /// fluid step that a later one overwrites before anything else reads them).
    /// `kick` is the velocity step the pulls are formed for (the DEM step but for the first
    /// half kick).
    fn evaluate_gas(&mut self, values: bool, kick: f64) {
        use rayon::prelude::*;
        let grid = self.fluid.grid();
        if self.gas_table_stale {
            self.gas_table.fill(grid, &self.state.velocity, &self.state.pressure_gradient, &self.void_fraction);
            self.gas_table_stale = false;
        }
        let p = &self.dem.particles;
        let n = p.len();
        self.fluid_velocity.resize(n, Vector3::zeros());
        self.pressure_gradient.resize(n, Vector3::zeros());
        self.beta.resize(n, 0.0);
        self.gas_pull.resize(n, GasPull::default());
        self.gas_values_current = values;
        self.timing.gas_evaluations += 1;
        let (table, law, gas) = (&self.gas_table, self.law.as_ref(), &self.gas);
        // blocks of particles, so the drag law runs over many at once
        let blocks = self.gas_pull.par_chunks_mut(GAS_BLOCK).enumerate().with_min_len(16);
        let range = |b: usize, len: usize| b * GAS_BLOCK..b * GAS_BLOCK + len;
        if values {
            blocks
                .zip(self.fluid_velocity.par_chunks_mut(GAS_BLOCK))
                .zip(self.pressure_gradient.par_chunks_mut(GAS_BLOCK))
                .zip(self.beta.par_chunks_mut(GAS_BLOCK))
                .for_each(|((((b, pull), u), gp), beta)| {
                    let at = particles_at(p, range(b, pull.len()));
                    let out = GasAtParticles { values: Some((u, gp, beta)), pull };
                    evaluate_block::<GAS_BLOCK>(&at, out, table, grid, law, gas, kick)
                });
        } else {
            blocks.for_each(|(b, pull)| {
                let at = particles_at(p, range(b, pull.len()));
                evaluate_block::<GAS_BLOCK>(&at, GasAtParticles { values: None, pull }, table, grid, law, gas, kick)
            });
        }
    }

    /// The substeps from `k` on up to `end` with the gas re-evaluated every
    /// `drag_update_interval` substeps inside the run (only the substeps' view of it); the
    /// number taken.
    fn substeps_refreshing(&mut self, k: usize, end: usize) -> usize {
        let grid = self.fluid.grid();
        let (table, law, gas, kick) = (&self.gas_table, self.law.as_ref(), &self.gas, self.dem.dt);
        // thread-seconds spent evaluating, for the time split
        let nanos = std::sync::atomic::AtomicU64::new(0);
        let evaluate = |at: &ParticlesAt, pull: &mut [GasPull]| {
            let t = std::time::Instant::now();
            for (b, pull) in pull.chunks_mut(GAS_BLOCK).enumerate() {
                let r = b * GAS_BLOCK..b * GAS_BLOCK + pull.len();
                let block = ParticlesAt {
                    position: &at.position[r.clone()],
                    velocity: &at.velocity[r.clone()],
                    radius: &at.radius[r.clone()],
                    inv_mass: &at.inv_mass[r],
                };
                evaluate_block::<GAS_BLOCK>(&block, GasAtParticles { values: None, pull }, table, grid, law, gas, kick);
            }
            nanos.fetch_add(t.elapsed().as_nanos() as u64, std::sync::atomic::Ordering::Relaxed);
        };
        let refresh = GasRefresh { every: self.drag_update_interval, phase: k, evaluate: &evaluate };
        let done = self.dem.advance_refreshing((end - k) as u64, &mut self.gas_pull, &refresh) as usize;
        // evaluations inside the run, counted, and their time moved from the DEM's to
        // theirs (the threads evaluate side by side: their mean time)
        let inside = (k + 1..k + done).filter(|s| s % self.drag_update_interval == 0).count();
        self.timing.gas_evaluations += inside as u64;
        let seconds = nanos.into_inner() as f64 * 1e-9 / rayon::current_num_threads().max(1) as f64;
        self.timing.interpolation_and_drag += seconds;
        self.timing.dem -= seconds;
        if inside > 0 {
            self.gas_values_current = false;
        }
        done
    }

    /// The substeps' view of the gas values, from the values themselves (after a restore).
    fn refresh_gas_pull(&mut self) {
        let p = &self.dem.particles;
        self.gas_pull = (0..self.beta.len())
            .map(|i| {
                GasPull::new(
                    self.fluid_velocity[i],
                    self.pressure_gradient[i],
                    self.beta[i],
                    p.radius[i],
                    p.inv_mass[i],
                    self.dem.dt,
                )
            })
            .collect();
    }

    /// The gas values at the particles after a re-sort (`order[new slot] = old slot`),
    /// moved to their particles' new slots.
    fn carry_gas_values(&mut self, order: &[u32]) {
        use rayon::prelude::*;
        fn follow<T: Copy + Send + Sync>(values: &mut Vec<T>, order: &[u32]) {
            *values = order.par_iter().with_min_len(4096).map(|&old| values[old as usize]).collect();
        }
        if self.gas_values_current {
            follow(&mut self.fluid_velocity, order);
            follow(&mut self.pressure_gradient, order);
            follow(&mut self.beta, order);
        }
        follow(&mut self.gas_pull, order);
    }

    /// The optional torque and fluctuating drag at the particles (slot order). The OU state
    /// is kept per particle id, so re-sorting does not scramble it.
    fn optional_forces(&mut self) {
        let p = &self.dem.particles;
        let n = p.len();
        if let Some(fd) = self.fluctuating_drag {
            self.fluctuation_by_id.resize(n, Vector3::zeros());
            self.fluctuation.resize(n, Vector3::zeros());
            for i in 0..n {
                let id = p.id[i] as usize;
                let v = 4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3);
                let mean = v * self.beta[i] * (self.fluid_velocity[i] - p.velocity[i]).norm();
                let f = fd.advance(self.fluctuation_by_id[id], mean, id as u64, self.substep_count, self.dem.dt);
                self.fluctuation_by_id[id] = f;
                self.fluctuation[i] = f;
            }
        }
        if self.hydrodynamic_torque {
            self.torque = hydrodynamic_torques(self.fluid.grid(), &self.vorticity, p, &self.gas);
        }
    }

    /// One fluid step and its DEM substeps.
    pub fn step(&mut self) -> CoupledSample {
        let dt_f = self.dem.dt * self.substeps as f64;
        let n = self.dem.particles.len();
        if self.beta.len() != n || self.dem.step_count == 0 && self.beta.iter().all(|&b| b == 0.0) {
            self.gas_at_particles();
        }
        // map particles to the grid: eps, K and S from the same weights
        let t0 = std::time::Instant::now();
        let p = &self.dem.particles;
        // the gas receives the reaction of the fluctuating drag too: V beta slip' = V beta (v - u) - F'
        // one-way: the gas gets no feedback, so only eps is mapped (the drag law needs phi)
        let slip: Vec<Vector3<f64>> = if self.mode.feeds_back() {
            (0..n)
                .map(|i| {
                    let base = p.velocity[i] - self.fluid_velocity[i];
                    if self.fluctuating_drag.is_some() && self.beta[i] > 0.0 {
                        let v = 4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3);
                        // no fluctuation yet before the first substep
                        base - self.fluctuation.get(i).copied().unwrap_or_else(Vector3::zeros) / (v * self.beta[i])
                    } else {
                        base
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        let grid = self.fluid.grid().clone();
        let beta: &[f64] = if self.mode.feeds_back() { &self.beta } else { &[] };
        let fields = mapping::deposit(
            &grid,
            self.kernel.as_ref(),
            &ParticleSample { position: &p.position_next, radius: &p.radius, beta, slip: &slip },
        );
        self.void_fraction = fields.void_fraction.clone();
        self.gas_table_stale = true;
        if let Some(report) = void_fraction_failure(&grid, &fields.void_fraction, self.min_void_fraction) {
            return self.sample(report);
        }
        let t1 = std::time::Instant::now();
        self.timing.mapping += (t1 - t0).as_secs_f64();
        let owed = (self.mode.feeds_back()
            && self.momentum_correction
            && !self.dem.frozen
            && grid.periodic.iter().all(|&p| p))
        .then(|| self.momentum0 - self.total_momentum());
        self.correction_impulse += owed.unwrap_or_else(Vector3::zeros);
        let owed = owed.map(|m| (m, fields.implicit.iter().sum()));
        let report =
            advance_gas(self.fluid.as_mut(), &fields, &self.state.velocity, self.mode.feeds_back(), owed, dt_f);
        self.state = self.fluid.state();
        self.gas_table_stale = true;
        self.timing.fluid += t1.elapsed().as_secs_f64();
        if self.hydrodynamic_torque {
            self.vorticity = vorticity(&grid, &self.state.velocity);
        }
        let mut report = report;
        let one_at_a_time = !self.in_place_substeps || self.hydrodynamic_torque || self.fluctuating_drag.is_some();
        let mut k = 0;
        while k < self.substeps {
            // a co-simulation peer that died meanwhile ends the step now, not at the next exchange
            if let Some(why) = self.fluid.peer_failure() {
                report.failure = Some(why);
                break;
            }
            let t2 = std::time::Instant::now();
            let reordered = self.dem.update_neighbors_reordered();
            let t3 = std::time::Instant::now();
            // the gas at the particles and beta at the first substep of the fluid step (the
            // gas has just changed) and every drag_update_interval substeps after it; the
            // implicit drag update uses them at every substep with the current velocity. A
            // rebuild in between re-sorts the particles: their values follow them to their
            // new slots (a copy, not a new evaluation)
            if k % self.drag_update_interval == 0 {
                // the values the step's end reads are the last evaluation's; the optional
                // forces read them at every substep
                self.evaluate_gas(one_at_a_time || k + self.drag_update_interval >= self.substeps, self.dem.dt);
            } else if let Some(order) = reordered {
                self.carry_gas_values(&order);
            }
            self.timing.interpolation_and_drag += t3.elapsed().as_secs_f64();
            // a stage that is off is not entered, so it leaves no time in the breakdown
            if one_at_a_time {
                let t = std::time::Instant::now();
                self.optional_forces();
                self.timing.optional_forces += t.elapsed().as_secs_f64();
            }
            let t4 = std::time::Instant::now();
            self.timing.dem += (t3 - t2).as_secs_f64();
            let done = if one_at_a_time {
                // the optional forces change every substep: one at a time
                let forces = FluidForces {
                    pull: &self.gas_pull,
                    extra_force: self.fluctuating_drag.map(|_| self.fluctuation.as_slice()),
                    torque: if self.hydrodynamic_torque { Some(self.torque.as_slice()) } else { None },
                };
                self.dem.advance_with_gas(1, &forces) as usize
            } else {
                // in place up to the fluid step's last evaluation (which also writes the
                // values that the step's end reads) or its end, re-evaluating inside
                let last_evaluation = (self.substeps - 1) / self.drag_update_interval * self.drag_update_interval;
                let end = if k < last_evaluation { last_evaluation } else { self.substeps };
                self.substeps_refreshing(k, end)
            };
            self.timing.dem += t4.elapsed().as_secs_f64();
            self.substep_count += done as u64;
            k += done;
        }
        self.sample(report)
    }

    fn sample(&self, fluid: StepReport) -> CoupledSample {
        let n = self.dem.particles.len().max(1);
        let vp = (0..self.dem.particles.len()).fold(Vector3::zeros(), |a, i| a + self.dem.synchronized_velocity(i))
            / n as f64;
        let (ug, var) = gas_averages(&self.void_fraction, &self.state.velocity);
        // periodic box: the mixture split makes the net external force zero; with walls the
        // walls hold the weight and take momentum, so there is no balance to report (NaN)
        let drift = if self.fluid.grid().periodic.iter().all(|&p| p) {
            (self.total_momentum() - self.momentum0).norm() / self.momentum_scale.max(f64::MIN_POSITIVE)
        } else {
            f64::NAN
        };
        CoupledSample {
            time: self.dem.time,
            slip: ug - vp,
            particle_velocity: vp,
            gas_velocity: ug,
            void_fraction_variance: var,
            momentum_drift: drift,
            momentum_correction: self.momentum_returned(),
            fluid,
        }
    }
}

/// The failure a cell whose mapped void fraction is below `min` (or NaN) makes, naming the
/// cell with the lowest.
pub(crate) fn void_fraction_failure(grid: &Grid, void_fraction: &[f64], min: f64) -> Option<StepReport> {
    let (c, e) =
        void_fraction.iter().enumerate().filter(|(_, e)| e.is_nan() || **e < min).min_by(|a, b| a.1.total_cmp(b.1))?;
    Some(void_fraction_report(grid, c, *e, min))
}

/// The failure of a step whose deposit left void fraction `e` below `min` in cell `c`.
pub(crate) fn void_fraction_report(grid: &Grid, c: usize, e: f64, min: f64) -> StepReport {
    let [nx, ny, _] = grid.dims;
    StepReport {
        failure: Some(format!(
            "cell ({}, {}, {}): mapped void fraction {e:.4} is below coupling.min_void_fraction = {min} (particles \
             overlap there or are larger than the cells; use larger cells, a wider kernel or a softer packing)",
            c % nx,
            (c / nx) % ny,
            c / (nx * ny),
        )),
        ..Default::default()
    }
}

/// One gas step over `dt_f` from the deposited `fields`: with feedback, the explicit source
/// at the gas velocity `velocity` plus the momentum `owed` of the correction, spread where
/// the particles are (weighted by K, whose sum over the grid is `owed.1`); one-way, the
/// gas alone (eps 1, no sources).
pub(crate) fn advance_gas(
    fluid: &mut dyn FluidSolver,
    fields: &mapping::CouplingFields,
    velocity: &[Vector3<f64>],
    feeds_back: bool,
    owed: Option<(Vector3<f64>, f64)>,
    dt_f: f64,
) -> StepReport {
    let cells = fluid.grid().n_cells();
    if feeds_back {
        let mut source = fields.explicit_source(velocity);
        if let Some((owed, k_sum)) = owed {
            let cell_volume = fluid.grid().cell_volume();
            add_distributed_force_with(&mut source, &fields.implicit, k_sum, owed / (cell_volume * dt_f));
        }
        fluid.advance(
            &FluidInput { void_fraction: &fields.void_fraction, implicit: &fields.implicit, explicit: &source },
            dt_f,
        )
    } else {
        let ones = vec![1.0; cells];
        fluid.advance(
            &FluidInput { void_fraction: &ones, implicit: &vec![0.0; cells], explicit: &vec![Vector3::zeros(); cells] },
            dt_f,
        )
    }
}

/// The fluid-phase-weighted mean gas velocity (m/s) and the void-fraction variance over
/// the cells.
pub(crate) fn gas_averages(void_fraction: &[f64], velocity: &[Vector3<f64>]) -> (Vector3<f64>, f64) {
    let eps_sum: f64 = void_fraction.iter().sum();
    let ug = velocity.iter().zip(void_fraction).fold(Vector3::zeros(), |a, (u, e)| a + u * *e) / eps_sum;
    let mean_eps = eps_sum / void_fraction.len() as f64;
    let var = void_fraction.iter().map(|e| (e - mean_eps).powi(2)).sum::<f64>() / void_fraction.len() as f64;
    (ug, var)
}

/// One block's slices of the per-particle gas values; without the first three only the
/// substeps' view of them is written.
pub(crate) struct GasAtParticles<'a> {
    pub(crate) values: Option<GasValues<'a>>,
    pub(crate) pull: &'a mut [GasPull],
}

/// u, grad p and beta of a block of particles.
pub(crate) type GasValues<'a> = (&'a mut [Vector3<f64>], &'a mut [Vector3<f64>], &'a mut [f64]);

/// The gas at the particles `at` and their beta, the drag law run over the whole block at
/// once (at most `BLOCK` particles).
#[inline(never)]
pub(crate) fn evaluate_block<const BLOCK: usize>(
    at: &ParticlesAt,
    out: GasAtParticles,
    table: &mapping::CornerTable,
    grid: &Grid,
    law: &dyn DragLaw,
    gas: &Fluid,
    kick: f64,
) {
    let m = out.pull.len();
    debug_assert!(m <= BLOCK && at.position.len() == m);
    let (mut u, mut gp) = ([Vector3::zeros(); BLOCK], [Vector3::zeros(); BLOCK]);
    let (mut phi, mut slip, mut diameter, mut beta) = ([0.0; BLOCK], [0.0; BLOCK], [0.0; BLOCK], [0.0; BLOCK]);
    for k in 0..m {
        let e;
        (u[k], gp[k], e) = table.sample(grid, &at.position[k]);
        phi[k] = 1.0 - e;
        // beta at the slip of the previous step (the leapfrog velocity)
        slip[k] = (u[k] - at.velocity[k]).norm();
        diameter[k] = 2.0 * at.radius[k];
    }
    law.beta_many(&phi[..m], &slip[..m], &diameter[..m], gas, &mut beta[..m]);
    for k in 0..m {
        out.pull[k] = GasPull::new(u[k], gp[k], beta[k], at.radius[k], at.inv_mass[k], kick);
    }
    if let Some((u_out, gp_out, beta_out)) = out.values {
        u_out.copy_from_slice(&u[..m]);
        gp_out.copy_from_slice(&gp[..m]);
        beta_out.copy_from_slice(&beta[..m]);
    }
}

/// The particles `range` of `p` as an evaluation reads them.
pub(crate) fn particles_at<'a>(p: &'a crate::dem::Particles, range: std::ops::Range<usize>) -> ParticlesAt<'a> {
    ParticlesAt {
        position: &p.position_next[range.clone()],
        velocity: &p.velocity[range.clone()],
        radius: &p.radius[range.clone()],
        inv_mass: &p.inv_mass[range],
    }
}

/// Particles per block of an evaluation.
pub(crate) const GAS_BLOCK: usize = 64;

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CoupledCheckpoint {
    pub dem: crate::dem::DemCheckpoint,
    pub fluid: Vec<u8>,
    pub state: FluidState,
    pub fluid_velocity: Vec<Vector3<f64>>,
    pub pressure_gradient: Vec<Vector3<f64>>,
    pub beta: Vec<f64>,
    pub void_fraction: Vec<f64>,
    pub fluctuation: Vec<Vector3<f64>>,
    pub fluctuation_by_id: Vec<Vector3<f64>>,
    pub substep_count: u64,
    pub momentum0: Vector3<f64>,
    pub correction_impulse: Vector3<f64>,
}

/// Add a total force density `total` (N/m^3 summed over the cells, i.e. the force over
/// the cell volume) to `source`, shared in proportion to K (uniformly where K is zero
/// everywhere), so that the cell sum of what is added is exactly `total` up to round-off.
pub fn add_distributed_force(source: &mut [Vector3<f64>], implicit: &[f64], total: Vector3<f64>) {
    add_distributed_force_with(source, implicit, implicit.iter().sum(), total)
}

/// [`add_distributed_force`] given the sum of K over the whole grid, `k_sum` (a process
/// of a split gas holds only its planes' K, and is given the sum over the processes).
pub fn add_distributed_force_with(source: &mut [Vector3<f64>], implicit: &[f64], k_sum: f64, total: Vector3<f64>) {
    if k_sum > 0.0 {
        for (s, k) in source.iter_mut().zip(implicit) {
            *s += total * (k / k_sum);
        }
    } else {
        let share = total / source.len().max(1) as f64;
        for s in source.iter_mut() {
            *s += share;
        }
    }
}

/// rho_mix = (rho_f V_gas + sum m_p) / V_box.
pub fn mixture_density(dem: &Dem, gas: &Fluid, box_volume: f64) -> f64 {
    let solid = dem.particles.solid_volume();
    let particle_mass: f64 = dem.particles.inv_mass.iter().map(|im| 1.0 / im).sum();
    (gas.density * (box_volume - solid) + particle_mass) / box_volume
}

/// The hydrodynamic torque on each particle of `p` (N m, slot order) from the cell-centred
/// `vorticity` (1/s) interpolated at its centre and its spin.
pub(super) fn hydrodynamic_torques(
    grid: &Grid,
    vorticity: &[Vector3<f64>],
    p: &crate::dem::Particles,
    gas: &Fluid,
) -> Vec<Vector3<f64>> {
    let vort = mapping::interpolate_vectors(grid, vorticity, &p.position_next);
    (0..p.len())
        .map(|i| crate::drag::forces::hydrodynamic_torque(2.0 * p.radius[i], p.angular_velocity[i], vort[i], gas))
        .collect()
}

/// Cell-centred vorticity curl u by central differences on the periodic grid (1/s).
pub fn vorticity(grid: &Grid, u: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let [nx, ny, nz] = grid.dims;
    let mut out = vec![Vector3::zeros(); grid.n_cells()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let at = |di: i64, dj: i64, dk: i64| {
                    u[grid.index(grid.fold(0, i as i64 + di), grid.fold(1, j as i64 + dj), grid.fold(2, k as i64 + dk))]
                };
                let d = |a: usize, comp: usize| -> f64 {
                    let mut o = [0i64; 3];
                    o[a] = 1;
                    let p = at(o[0], o[1], o[2])[comp];
                    let m = at(-o[0], -o[1], -o[2])[comp];
                    (p - m) / (2.0 * grid.cell[a])
                };
                out[grid.index(i, j, k)] = Vector3::new(d(1, 2) - d(2, 1), d(2, 0) - d(0, 2), d(0, 1) - d(1, 0));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::{insertion, ContactParams, Domain, Particles};
    use crate::fluid::native::{NativeSettings, NativeSolver};

    /// After a re-sort the carried gas values are, particle by particle, what a new
    /// evaluation at the same state gives (bitwise: the same positions, velocities and gas),
    /// and the re-sort did move particles to other slots.
    #[test]
    fn carried_gas_values_follow_their_particles() {
        let d = 75e-6;
        let gas = Fluid { density: 1.3, viscosity: 1.8e-5 };
        let h = 3.33 * d;
        let cells = [4usize, 8, 4];
        let length = Vector3::new(4.0 * h, 8.0 * h, 4.0 * h);
        let domain = Domain::new(length, [true; 3]);
        let radii = vec![d / 2.0; 150];
        let positions = insertion::random_positions(&domain, &radii, 3).unwrap();
        let mut p = Particles::new(positions, radii, 1500.0);
        // about 1 m/s: over the step they cross cells, so the final re-sort moves some
        p.velocity = insertion::thermal_velocities(p.len(), 1.0 / 3.0, 4);
        let g = Vector3::new(0.0, -9.81, 0.0);
        let dem = Dem::new(
            p,
            domain.clone(),
            ContactParams { normal_stiffness: 6.0, ..Default::default() },
            3e-7,
            g,
            0.1 * d,
        );
        let rho_mix = mixture_density(&dem, &gas, domain.volume());
        let grid = Grid::new(length, cells, [true; 3]);
        let settings = NativeSettings {
            density: gas.density,
            viscosity: gas.viscosity,
            gravity: g,
            mixture_density: Some(rho_mix),
            ..Default::default()
        };
        let law = crate::drag::law_by_name("beetstra").unwrap();
        let mut sim = CoupledSimulation::new(
            dem,
            Box::new(NativeSolver::new(grid, settings)),
            Box::new(mapping::Quartic),
            law,
            gas,
            CouplingMode::FourWay,
            500,
            rho_mix,
            0.23,
        );
        sim.drag_update_interval = 1;
        sim.step(); // a developed gas field, values fresh at the last substep
        sim.gas_at_particles();
        let ids_before = sim.dem.particles.id.clone();
        let before: Vec<_> =
            (0..ids_before.len()).map(|i| (sim.fluid_velocity[i], sim.pressure_gradient[i], sim.beta[i])).collect();
        let dem = &mut sim.dem;
        let order = dem.neighbors.rebuild_live(&mut dem.particles, &dem.domain, false);
        let moved = order.iter().enumerate().filter(|(new, &old)| *new != old as usize).count();
        assert!(moved > 0, "the re-sort should move particles");
        sim.carry_gas_values(&order);
        for (i, &id) in sim.dem.particles.id.iter().enumerate() {
            let was = ids_before.iter().position(|&x| x == id).unwrap();
            assert_eq!((sim.fluid_velocity[i], sim.pressure_gradient[i], sim.beta[i]), before[was], "slot {i}");
        }
        let carried = (sim.fluid_velocity.clone(), sim.pressure_gradient.clone(), sim.beta.clone());
        sim.gas_at_particles();
        assert!(carried == (sim.fluid_velocity.clone(), sim.pressure_gradient.clone(), sim.beta.clone()));
        println!("{moved} of {} particles changed slot", order.len());
    }
}
