//! The coupled loop of [`super::coupled`] over the processes of a communicator: the DEM
//! decomposed into slabs ([`DecomposedDem`]). Every process deposits its own particles.
//! With the native gas split over the processes (`FluidSolver::held_planes`), each
//! plane's owner sums every process's part of it, each process advances its own planes of
//! the gas and takes from their owners the planes its particles read
//! (`parallel::planes`); the domain averages are sums in plane order. With a gas held
//! whole (foamdemFoam through rank 0) the deposits are summed over the processes along a
//! fixed tree, so every process holds the same eps, K and S to the bit, advances the same
//! gas, and gets the same gas back. Each process interpolates the gas to its own
//! particles. The sums (the deposit, the particle momenta, the gas averages) are the only
//! places where the result differs from the serial loop's (by the order of the parts, at
//! round-off); the schedule of gas evaluations, the implicit drag update, the momentum
//! correction and the per-step sample are the serial loop's.
//!
//! The native gas's outer correctors and linear solvers are split over the processes in
//! slabs of y-planes, as the DEM is cut (`fluid::native::spread`, bitwise the same on any
//! number of processes). foamdemFoam is driven
//! from rank 0 (`coupling::root_fluid`). The optional hydrodynamic torque and
//! fluctuating drag are the serial loop's: each process computes them for its particles
//! (the fluctuating drag's random numbers are drawn by particle id and substep, and its
//! state travels with the particle).

use super::coupled::{
    advance_gas, evaluate_block, gas_averages, particles_at, void_fraction_failure, void_fraction_report,
    CoupledSample, CoupledTiming, CouplingMode, GasAtParticles, DEFAULT_DRAG_UPDATE_INTERVAL, GAS_BLOCK,
};
use crate::dem::{FluidForces, GasPull};
use crate::drag::forces::FluctuatingDrag;
use crate::drag::{DragLaw, Fluid};
use crate::fluid::{FluidSolver, FluidState, StepReport};
use crate::mapping::{self, CouplingFields, Kernel, ParticleSample};
use crate::parallel::planes::{self, plane_cells, PlaneLayout, Window};
use crate::parallel::Group;
use crate::parallel::{Carried, Communicator, DecomposedDem, DecomposedState, DemSettings};
use nalgebra::Vector3;

/// The coupling fields of a summed deposit: eps = 1 - solid fraction.
fn fields_of(solid: Vec<f64>, implicit: Vec<f64>, explicit_slip: Vec<Vector3<f64>>) -> CouplingFields {
    CouplingFields {
        void_fraction: solid.iter().map(|s| 1.0 - s).collect(),
        solid_fraction: solid,
        implicit,
        explicit_slip,
    }
}

/// Doubles per particle that follow it through a rebuild: u, grad p, beta, the pull
/// (acceleration, damping), and the fluctuating drag's state (N; zero when it is off).
const CARRIED_WIDTH: usize = 14;
/// Doubles per particle of a snapshot's rows (`DecomposedCoupled::own_snapshot_rows`).
const SNAPSHOT_ROW: usize = 17;

/// The coupled loop's state, whatever the number of processes that held it (gathered on
/// rank 0 by [`DecomposedCoupled::state`], or the index of a checkpoint in pieces with
/// the particles of the pieces a process read, [`Self::with_pieces`]); any number of
/// processes continues it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DecomposedCoupledState {
    pub dem: DecomposedState,
    /// per particle of `dem.particles`, in their order (id order): u, grad p, beta at the
    /// last evaluation, the pull (acceleration, damping) the substeps read and the
    /// fluctuating drag's state, 14 values each
    pub gas_at_particles: Vec<f64>,
    /// the gas solver's own checkpoint (the same on every process)
    pub fluid: Vec<u8>,
    pub fluid_state: FluidState,
    pub void_fraction: Vec<f64>,
    pub momentum0: Vector3<f64>,
    pub correction_impulse: Vector3<f64>,
    /// substeps taken (the fluctuating drag's random numbers are drawn by particle id and
    /// substep)
    pub substep_count: u64,
}

/// One process's particles with the gas values they carry: its piece of a checkpoint.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CoupledPiece {
    pub dem: DecomposedState,
    /// per particle of `dem.particles`, in their order, as
    /// [`DecomposedCoupledState::gas_at_particles`]
    pub gas_at_particles: Vec<f64>,
}

impl DecomposedCoupledState {
    /// The state of an index (whose particles are in the pieces) with the particles of
    /// `pieces`, merged in id order with their gas values.
    pub fn with_pieces(mut self, pieces: Vec<CoupledPiece>) -> Result<Self, String> {
        let mut gas: std::collections::HashMap<u32, &[f64]> = std::collections::HashMap::new();
        for piece in &pieces {
            let n = piece.dem.particles.len();
            if piece.gas_at_particles.len() != n * CARRIED_WIDTH {
                return Err(format!("{} gas values for {n} particles", piece.gas_at_particles.len() / CARRIED_WIDTH));
            }
            for (k, &id) in piece.dem.particles.id.iter().enumerate() {
                gas.insert(id, &piece.gas_at_particles[k * CARRIED_WIDTH..(k + 1) * CARRIED_WIDTH]);
            }
        }
        let dems: Vec<DecomposedState> = pieces.iter().map(|p| p.dem.clone()).collect();
        let dem = if dems.is_empty() {
            DecomposedState { particles: Default::default(), springs: vec![], ..self.dem.clone() }
        } else {
            DecomposedState::merge(dems)?
        };
        if dem.step_count != self.dem.step_count || dem.global_count != self.dem.global_count {
            return Err(format!(
                "pieces of step {} with {} particles for an index of step {} with {}",
                dem.step_count, dem.global_count, self.dem.step_count, self.dem.global_count
            ));
        }
        self.gas_at_particles = dem.particles.id.iter().flat_map(|id| gas[id].iter().copied()).collect();
        self.dem = dem;
        Ok(self)
    }
}

pub struct DecomposedCoupled<'c, C: Communicator> {
    pub dd: DecomposedDem<'c, C>,
    pub fluid: Box<dyn FluidSolver + 'c>,
    pub kernel: Box<dyn Kernel>,
    pub law: Box<dyn DragLaw>,
    pub gas: Fluid,
    pub mode: CouplingMode,
    pub substeps: usize,
    /// as [`super::coupled::CoupledSimulation::drag_update_interval`]
    pub drag_update_interval: usize,
    /// as [`super::coupled::CoupledSimulation::momentum_correction`]
    pub momentum_correction: bool,
    /// as [`super::coupled::CoupledSimulation::min_void_fraction`]
    pub min_void_fraction: f64,
    /// as [`super::coupled::CoupledSimulation::hydrodynamic_torque`]
    pub hydrodynamic_torque: bool,
    /// as [`super::coupled::CoupledSimulation::fluctuating_drag`]
    pub fluctuating_drag: Option<FluctuatingDrag>,
    /// per slot: the fluctuating force (N), also its state (it travels with the particle)
    fluctuation: Vec<Vector3<f64>>,
    /// per slot: the hydrodynamic torque (N m)
    torque: Vec<Vector3<f64>>,
    /// cell-centred curl u of the gas (1/s), when the torque is on
    vorticity: Vec<Vector3<f64>>,
    substep_count: u64,
    /// per slot (owned and ghost; a ghost's values are never summed): gas velocity,
    /// pressure gradient and beta at the last evaluation, and the substeps' pull
    fluid_velocity: Vec<Vector3<f64>>,
    pressure_gradient: Vec<Vector3<f64>>,
    beta: Vec<f64>,
    gas_pull: Vec<GasPull>,
    /// the gas at the cells: whole, or with a split gas (`planes`) valid on this
    /// process's planes and the planes its particles read (`gas_whole` after
    /// [`Self::gather_gas`])
    state: FluidState,
    void_fraction: Vec<f64>,
    /// the y-planes over the processes, when the gas is split and each process holds its
    /// own (`FluidSolver::held_planes`)
    planes: Option<SplitGas<'c>>,
    gas_whole: bool,
    gas_table: mapping::CornerTable,
    gas_table_stale: bool,
    momentum0: Vector3<f64>,
    momentum_scale: f64,
    correction_impulse: Vector3<f64>,
    pub timing: CoupledTiming,
}

/// How a split gas lies over the processes: its planes over the members of this
/// process's group (all the processes, or, with more processes than the gas has pairs of
/// planes, each group its own copy of the gas), and the deposit summed into the first
/// group's planes over every process.
#[derive(Clone, Copy)]
struct SplitGas<'c> {
    layout: PlaneLayout,
    group: Group<'c>,
    /// the first group's planes, owners among the ranks from 0: every process's deposit
    /// is summed there, and each process takes its planes of it from there
    deposit: PlaneLayout,
}

impl SplitGas<'_> {
    /// This process's planes of the gas.
    fn own(&self) -> std::ops::Range<usize> {
        self.layout.own(self.group.rank())
    }
}

impl<'c, C: Communicator> DecomposedCoupled<'c, C> {
    /// The serial loop's start on every process: the gas from the summed void fraction,
    /// the first half kick with the drag in it. `velocity_scale` (m/s, e.g. u_t) sets the
    /// momentum scale M_p u_t of the drift.
    /// `gas_groups`: how many copies of a split gas the processes compute
    /// ([`crate::fluid::native::spread::gas_groups`]; 1: one, split over all of them).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        dd: DecomposedDem<'c, C>,
        fluid: Box<dyn FluidSolver + 'c>,
        gas_groups: usize,
        kernel: Box<dyn Kernel>,
        law: Box<dyn DragLaw>,
        gas: Fluid,
        mode: CouplingMode,
        velocity_scale: f64,
    ) -> Self {
        let cells = fluid.grid().n_cells();
        let mut dd = dd;
        dd.dem.collisions = mode.collisions();
        let own_mass: f64 = {
            let p = &dd.dem.particles;
            let owned = dd.owned();
            (0..p.len()).filter(|&i| owned[i]).map(|i| 1.0 / p.inv_mass[i]).sum()
        };
        let particle_mass = dd.comm().sum(&[own_mass])[0];
        let comm: &'c dyn Communicator = dd.comm();
        let planes = fluid.held_planes().map(|_| {
            let (dims, group) = (fluid.grid().dims, Group::of(comm, gas_groups));
            let first = Group::members(comm.size(), gas_groups, 0).len();
            SplitGas {
                layout: PlaneLayout { dims, ranks: group.size() },
                group,
                deposit: PlaneLayout { dims, ranks: first },
            }
        });
        let mut sim = Self {
            planes,
            gas_whole: true,
            state: fluid.state(),
            fluid,
            kernel,
            law,
            gas,
            mode,
            substeps: 1,
            drag_update_interval: DEFAULT_DRAG_UPDATE_INTERVAL,
            momentum_correction: true,
            min_void_fraction: 0.2,
            hydrodynamic_torque: false,
            fluctuating_drag: None,
            fluctuation: Vec::new(),
            torque: Vec::new(),
            vorticity: Vec::new(),
            substep_count: 0,
            fluid_velocity: Vec::new(),
            pressure_gradient: Vec::new(),
            beta: Vec::new(),
            gas_pull: Vec::new(),
            void_fraction: vec![1.0; cells],
            gas_table: mapping::CornerTable::default(),
            gas_table_stale: true,
            momentum0: Vector3::zeros(),
            momentum_scale: particle_mass * velocity_scale,
            correction_impulse: Vector3::zeros(),
            timing: CoupledTiming::default(),
            dd,
        };
        let fields = sim.deposit(false);
        if sim.mode.feeds_back() {
            sim.fluid.initialize_void_fraction(&fields.void_fraction);
        }
        sim.void_fraction = fields.void_fraction;
        sim.fill_gas_halo();
        // the first half kick with the drag in it, at x^0 and v^0, as the serial loop; the
        // ghosts take their owners' rewound state before any force reads them
        sim.dd.dem.rewind_to_start();
        sim.dd.refresh_ghosts();
        sim.evaluate_gas(0.5 * sim.dd.dem.dt);
        let forces = FluidForces { pull: &sim.gas_pull, extra_force: None, torque: None };
        sim.dd.dem.restart_leapfrog(&forces);
        sim.dd.refresh_ghosts();
        sim.evaluate_gas(sim.dd.dem.dt);
        sim.momentum0 = sim.total_momentum();
        sim
    }

    /// The whole gas: after [`Self::gather_gas`] when the gas is split.
    pub fn fluid_state(&self) -> &FluidState {
        assert!(self.gas_whole, "the split gas is read whole only after DecomposedCoupled::gather_gas");
        &self.state
    }

    /// The whole void fraction: after [`Self::gather_gas`] when the gas is split.
    pub fn void_fraction(&self) -> &[f64] {
        assert!(self.gas_whole, "the split gas is read whole only after DecomposedCoupled::gather_gas");
        &self.void_fraction
    }

    /// The whole gas on every process, for the outputs, when it is split (each process
    /// gives its own planes); until the next step. Every process calls it.
    pub fn gather_gas(&mut self) {
        let Some(split) = self.planes else { return };
        if self.gas_whole {
            return;
        }
        self.state = self.fluid.state();
        crate::parallel::planes::gather_planes(&split.group, &split.layout, &mut self.void_fraction, 1);
        self.gas_whole = true;
    }

    /// The box's y-planes of the gas this process computes (`None`: the gas is not split).
    pub fn held_planes(&self) -> Option<std::ops::Range<usize>> {
        self.fluid.held_planes()
    }

    /// The largest gas speed over the cells (m/s), over every process.
    pub fn max_gas_speed(&self) -> f64 {
        let speed = |c: usize| self.state.velocity[c].norm();
        match (self.planes, self.gas_whole) {
            (Some(split), false) => {
                let own = split.own();
                let local = own.flat_map(|j| plane_cells(split.layout.dims, j)).map(speed).fold(0.0f64, f64::max);
                self.dd.comm().max(&[local])[0]
            }
            _ => (0..self.state.velocity.len()).map(speed).fold(0.0f64, f64::max),
        }
    }

    /// With a split gas, the planes this process's particles read (the gas at the
    /// particles, and the vorticity there, one plane further) from their owners:
    /// velocity, pressure gradient and void fraction.
    fn fill_gas_halo(&mut self) {
        let Some(split) = self.planes else { return };
        let p = &self.dd.dem.particles;
        let grid = self.fluid.grid();
        let (h, ny, periodic) = (grid.cell.y, split.layout.ny() as i64, grid.periodic[1]);
        let own = split.own();
        // each particle's plane as an offset from the slab's first, the short way round a
        // periodic axis from the slab's middle (a ghost from across the wrap sits at the
        // far end of the box)
        let middle = (own.start + own.len() / 2) as i64;
        let offset = |y: f64| {
            let d = (y / h).floor() as i64 - middle;
            let d = if periodic { (d + ny / 2).rem_euclid(ny) - ny / 2 } else { d };
            d + middle - own.start as i64
        };
        let (lo, hi) = p
            .position
            .iter()
            .chain(&p.position_next)
            .fold((0, own.len() as i64 - 1), |(lo, hi), x| (lo.min(offset(x.y)), hi.max(offset(x.y))));
        // trilinear weights reach the centres either side, the vorticity one more
        let start = own.start as i64;
        let needed = Window::spanning(start + lo - 2, start + hi + 2, split.layout.ny());
        const W: usize = 7;
        let n = self.void_fraction.len();
        let mut flat = Vec::with_capacity(n * W);
        for c in 0..n {
            let (u, g) = (self.state.velocity[c], self.state.pressure_gradient[c]);
            flat.extend_from_slice(&[u.x, u.y, u.z, g.x, g.y, g.z, self.void_fraction[c]]);
        }
        // from the owners of this process's copy of the gas
        crate::parallel::planes::fill_from_owners(&split.group, &split.layout, &mut flat, W, needed);
        for (c, v) in flat.chunks_exact(W).enumerate() {
            self.state.velocity[c] = Vector3::new(v[0], v[1], v[2]);
            self.state.pressure_gradient[c] = Vector3::new(v[3], v[4], v[5]);
            self.void_fraction[c] = v[6];
        }
        self.gas_whole = false;
    }

    /// What the momentum correction has returned to the gas so far, over M_p u_t.
    pub fn momentum_returned(&self) -> f64 {
        self.correction_impulse.norm() / self.momentum_scale.max(f64::MIN_POSITIVE)
    }

    /// Gas plus particle momentum over every process (kg m/s).
    pub fn total_momentum(&self) -> Vector3<f64> {
        let m = self.own_sum(|d, i| d.dem.synchronized_velocity(i) * d.dem.particles.mass(i));
        m + self.fluid.momentum()
    }

    /// The sum over every process's owned particles of `f`.
    fn own_sum(&self, f: impl Fn(&DecomposedDem<'c, C>, usize) -> Vector3<f64>) -> Vector3<f64> {
        let owned = self.dd.owned();
        let local = (0..owned.len()).filter(|&i| owned[i]).fold(Vector3::zeros(), |a, i| a + f(&self.dd, i));
        Vector3::from_column_slice(&self.dd.comm().sum(local.as_slice()))
    }

    /// This process's owned particles with their gas values, and the rest of the state
    /// with no particles in it (the index of a checkpoint in pieces; the gas is the same
    /// on every process, and rank 0's is the one written). Every process takes part. Call
    /// it between fluid steps.
    pub fn state_in_pieces(&mut self) -> Result<(CoupledPiece, DecomposedCoupledState), String> {
        self.gather_gas();
        let carried = self.pack();
        let dem = self.dd.state_piece();
        let p = &self.dd.dem.particles;
        let owned = self.dd.owned();
        // the piece's particles are in id order
        let mut slots: Vec<usize> = (0..p.len()).filter(|&i| owned[i]).collect();
        slots.sort_by_key(|&i| p.id[i]);
        let gas_at_particles = slots
            .iter()
            .flat_map(|&i| carried.values[i * CARRIED_WIDTH..(i + 1) * CARRIED_WIDTH].iter().copied())
            .collect();
        let fluid = self.fluid.checkpoint()?;
        let index = DecomposedCoupledState {
            dem: DecomposedState { particles: Default::default(), springs: vec![], ..dem.clone() },
            gas_at_particles: vec![],
            fluid,
            fluid_state: self.state.clone(),
            void_fraction: self.void_fraction.clone(),
            momentum0: self.momentum0,
            correction_impulse: self.correction_impulse,
            substep_count: self.substep_count,
        };
        Ok((CoupledPiece { dem, gas_at_particles }, index))
    }

    /// Everything needed to continue exactly where the loop is, on rank 0 (`None`
    /// elsewhere; every process takes part): [`Self::state_in_pieces`] gathered. Call it
    /// between fluid steps.
    pub fn state(&mut self) -> Result<Option<DecomposedCoupledState>, String> {
        let (piece, index) = self.state_in_pieces()?;
        let bytes = bincode::serialize(&piece).expect("a piece serialises");
        let Some(parts) = self.dd.comm().gather(bytes) else { return Ok(None) };
        let pieces = parts.iter().map(|b| bincode::deserialize(b).expect("a piece from this build")).collect();
        index.with_pieces(pieces).map(Some)
    }

    /// Continue `c` (from [`Self::state`], or an index with the pieces this process needs,
    /// on any number of processes): each process takes its slab's particles with their
    /// gas values, and every process the gas.
    pub fn restore(&mut self, c: &DecomposedCoupledState, settings: DemSettings) -> Result<(), String> {
        let n = c.dem.particles.len();
        if c.gas_at_particles.len() != n * CARRIED_WIDTH {
            return Err(format!("{} gas values for {n} particles", c.gas_at_particles.len() / CARRIED_WIDTH));
        }
        let comm = self.dd.comm();
        let mut dd = DecomposedDem::from_state(comm, &c.dem, settings)?;
        dd.dem.collisions = self.mode.collisions();
        // the state's particles are in id order: find each of this process's there
        let ids = &c.dem.particles.id;
        let p = &dd.dem.particles;
        let mut values = Vec::with_capacity(p.len() * CARRIED_WIDTH);
        for id in &p.id {
            let k = ids.binary_search(id).map_err(|_| format!("particle {id} is in no piece this process read"))?;
            values.extend_from_slice(&c.gas_at_particles[k * CARRIED_WIDTH..(k + 1) * CARRIED_WIDTH]);
        }
        self.dd = dd;
        self.unpack(&Carried { width: CARRIED_WIDTH, values });
        self.fluid.restore(&c.fluid)?;
        self.state = c.fluid_state.clone();
        self.void_fraction = c.void_fraction.clone();
        self.gas_whole = true;
        self.gas_table_stale = true;
        self.momentum0 = c.momentum0;
        self.correction_impulse = c.correction_impulse;
        self.substep_count = c.substep_count;
        if self.hydrodynamic_torque {
            self.vorticity = super::coupled::vorticity(self.fluid.grid(), &self.state.velocity);
        }
        Ok(())
    }

    /// The state the filtered statistics need, as the serial loop's
    /// [`super::coupled::CoupledSimulation::snapshot`] with the particles in id order, on
    /// rank 0 (`None` elsewhere; every process takes part).
    pub fn snapshot(&mut self, terminal_velocity: f64) -> Option<crate::io::snapshot::Snapshot> {
        self.gather_gas();
        let rows = self.own_snapshot_rows();
        let parts = self.dd.comm().gather(crate::parallel::bytes_of(&rows))?;
        let all: Vec<f64> = parts.iter().flat_map(|b| crate::parallel::f64s_of(b).collect::<Vec<_>>()).collect();
        let (_, snapshot) = self.snapshot_of_rows(&all, terminal_velocity, None);
        Some(snapshot)
    }

    /// [`Self::snapshot`] written in pieces, nothing gathered: every process writes its
    /// particles to `dir/STEM_pRANK.fdsnap-piece`, then rank 0 the index `dir/STEM.fdsnap`
    /// with the header, the gas and the pieces (`io::snapshot::read` merges them into the
    /// gathered snapshot, bitwise). Every process takes part.
    pub fn write_snapshot_pieces(
        &mut self,
        dir: &std::path::Path,
        stem: &str,
        terminal_velocity: f64,
    ) -> std::io::Result<()> {
        self.gather_gas();
        let comm = self.dd.comm();
        let rows = self.own_snapshot_rows();
        let density = self.global_density(&rows);
        let (id, piece) = self.snapshot_of_rows(&rows, terminal_velocity, density);
        let name = crate::io::snapshot::piece_name(stem, comm.rank());
        let written = crate::io::snapshot::write_piece(&dir.join(&name), &id, &piece);
        let failed = comm.max(&[written.is_err() as u8 as f64])[0] > 0.0;
        written?;
        if failed {
            return Err(std::io::Error::other("another process could not write its snapshot piece"));
        }
        let Some(counts) = comm.gather((id.len() as u64).to_le_bytes().to_vec()) else { return Ok(()) };
        let pieces: Vec<(String, usize)> = counts
            .iter()
            .enumerate()
            .map(|(r, b)| {
                (crate::io::snapshot::piece_name(stem, r), u64::from_le_bytes(b[..8].try_into().unwrap()) as usize)
            })
            .collect();
        crate::io::snapshot::write_index(&dir.join(format!("{stem}.fdsnap")), &piece, &pieces)
    }

    /// The particle density of the lowest id over every process (the gathered
    /// snapshot's header has it), from this process's [`Self::own_snapshot_rows`];
    /// `None` with no particles anywhere. Every process takes part.
    fn global_density(&self, rows: &[f64]) -> Option<f64> {
        const W: usize = SNAPSHOT_ROW;
        let comm = self.dd.comm();
        let lowest = rows.chunks_exact(W).map(|r| r[0]).fold(f64::INFINITY, f64::min);
        let global_lowest = -comm.max(&[-lowest])[0];
        let density = rows
            .chunks_exact(W)
            .find(|r| r[0] == global_lowest)
            .map_or(f64::NEG_INFINITY, |r| 1.0 / (r[15] * crate::dem::particles::sphere_volume(r[16])));
        let density = comm.max(&[density])[0];
        density.is_finite().then_some(density)
    }

    /// This process's part of an in-run filtered-statistics sample, nothing gathered: its
    /// particles with the whole gas as a snapshot (the header of the gathered one), their
    /// filtered values binned, and over every process the particles' mean diameter (m)
    /// and solid volume (m^3). Every process takes part.
    pub fn filter_part(
        &mut self,
        settings: &crate::post::FilterSettings,
        terminal_velocity: f64,
    ) -> Result<(crate::io::snapshot::Snapshot, crate::post::SamplePart, f64, f64), String> {
        self.gather_gas();
        let rows = self.own_snapshot_rows();
        let density = self.global_density(&rows);
        let (_, own) = self.snapshot_of_rows(&rows, terminal_velocity, density);
        let d_sum: f64 = own.diameter.iter().sum();
        let solid: f64 = own.diameter.iter().map(|d| std::f64::consts::PI / 6.0 * d * d * d).sum();
        let sums = self.dd.comm().sum(&[d_sum, own.diameter.len() as f64, solid]);
        let mean_diameter = sums[0] / sums[1].max(1.0);
        let part = crate::post::SamplePart::of(&own, settings, mean_diameter)?;
        Ok((own, part, mean_diameter, sums[2]))
    }

    /// Per owned particle, [`SNAPSHOT_ROW`] values: id, position, velocity (at the
    /// positions' time), diameter, beta, u and grad p at the particle, 1/m, radius.
    fn own_snapshot_rows(&self) -> Vec<f64> {
        let p = &self.dd.dem.particles;
        let owned = self.dd.owned();
        let mut rows: Vec<f64> = Vec::new();
        for i in (0..p.len()).filter(|&i| owned[i]) {
            let (x, v, u, gp) = (
                p.position[i],
                self.dd.dem.synchronized_velocity(i),
                self.fluid_velocity[i],
                self.pressure_gradient[i],
            );
            rows.push(p.id[i] as f64);
            rows.extend_from_slice(&[x.x, x.y, x.z, v.x, v.y, v.z, 2.0 * p.radius[i], self.beta[i]]);
            rows.extend_from_slice(&[u.x, u.y, u.z, gp.x, gp.y, gp.z, p.inv_mass[i]]);
            rows.push(p.radius[i]);
        }
        rows
    }

    /// The snapshot of the particles of `all` (rows of [`Self::own_snapshot_rows`] from
    /// any processes) in id order, with the gas, and their ids. The header's particle
    /// density is `density`, or the lowest id's of `all`.
    fn snapshot_of_rows(
        &self,
        all: &[f64],
        terminal_velocity: f64,
        density: Option<f64>,
    ) -> (Vec<u32>, crate::io::snapshot::Snapshot) {
        const W: usize = SNAPSHOT_ROW;
        let mut order: Vec<usize> = (0..all.len() / W).collect();
        order.sort_by(|&a, &b| all[a * W].total_cmp(&all[b * W]));
        let row = |k: usize| &all[order[k] * W..order[k] * W + W];
        let n = order.len();
        let v3 = |r: &[f64], o: usize| Vector3::new(r[o], r[o + 1], r[o + 2]);
        let grid = self.fluid.grid();
        let density = density.or_else(|| {
            (n > 0).then(|| {
                let r = row(0);
                1.0 / (r[15] * crate::dem::particles::sphere_volume(r[16]))
            })
        });
        let snapshot = crate::io::snapshot::Snapshot {
            time: self.dd.dem.time,
            dims: grid.dims,
            cell: [grid.cell.x, grid.cell.y, grid.cell.z],
            gravity: [self.dd.dem.gravity.x, self.dd.dem.gravity.y, self.dd.dem.gravity.z],
            terminal_velocity,
            particle_density: density.unwrap_or(1.0),
            gas_density: self.gas.density,
            gas_viscosity: self.gas.viscosity,
            uniform_pressure_gradient: {
                let m = self.state.pressure_gradient.iter().sum::<Vector3<f64>>()
                    / self.state.pressure_gradient.len().max(1) as f64;
                Some([m.x, m.y, m.z])
            },
            drag_law: Some(self.law.microscopic_name().to_string()),
            position: (0..n).map(|k| v3(row(k), 1)).collect(),
            velocity: (0..n).map(|k| v3(row(k), 4)).collect(),
            diameter: (0..n).map(|k| row(k)[7]).collect(),
            beta: (0..n).map(|k| row(k)[8]).collect(),
            gas_velocity_at_particle: (0..n).map(|k| v3(row(k), 9)).collect(),
            pressure_gradient_at_particle: (0..n).map(|k| v3(row(k), 12)).collect(),
            void_fraction: self.void_fraction.clone(),
            gas_velocity: self.state.velocity.clone(),
            pressure: self.state.pressure.clone(),
        };
        ((0..n).map(|k| row(k)[0] as u32).collect(), snapshot)
    }

    /// The name of the first non-finite particle value on any process, if one is.
    pub fn first_non_finite(&self) -> Option<String> {
        let p = &self.dd.dem.particles;
        let owned = self.dd.owned();
        let bad = (0..p.len())
            .find(|&i| owned[i] && !(p.position[i].iter().chain(p.velocity[i].iter()).all(|v| v.is_finite())));
        let id = bad.map_or(-1.0, |i| p.id[i] as f64);
        let worst = self.dd.comm().max(&[id])[0];
        (worst >= 0.0).then(|| format!("particle {worst} (position or velocity)"))
    }

    /// eps, K and A of every process's owned particles, summed over the processes in rank
    /// order (`with_drag`: K and A too, from the last evaluation's beta and slip).
    fn deposit(&self, with_drag: bool) -> CouplingFields {
        let p = &self.dd.dem.particles;
        let owned = self.dd.owned();
        let mine: Vec<usize> = (0..p.len()).filter(|&i| owned[i]).collect();
        let position: Vec<Vector3<f64>> = mine.iter().map(|&i| p.position_next[i]).collect();
        let radius: Vec<f64> = mine.iter().map(|&i| p.radius[i]).collect();
        // the gas receives the reaction of the fluctuating drag too, as in the serial loop:
        // V beta slip' = V beta (v - u) - F'
        let fluctuating = self.fluctuating_drag.is_some();
        let (beta, slip): (Vec<f64>, Vec<Vector3<f64>>) = if with_drag {
            mine.iter()
                .map(|&i| {
                    let base = p.velocity[i] - self.fluid_velocity[i];
                    let slip = if fluctuating && self.beta[i] > 0.0 {
                        let v = 4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3);
                        base - self.fluctuation.get(i).copied().unwrap_or_else(Vector3::zeros) / (v * self.beta[i])
                    } else {
                        base
                    };
                    (self.beta[i], slip)
                })
                .unzip()
        } else {
            (Vec::new(), Vec::new())
        };
        let grid = self.fluid.grid();
        let local = mapping::deposit(
            grid,
            self.kernel.as_ref(),
            &ParticleSample { position: &position, radius: &radius, beta: &beta, slip: &slip },
        );
        if let Some(split) = self.planes {
            return self.sum_split_deposit(&split, local, &position, &radius, with_drag);
        }
        // one message: solid fraction, then K and A per cell
        let cells = grid.n_cells();
        let mut flat = local.solid_fraction;
        if with_drag {
            flat.extend_from_slice(&local.implicit);
            flat.extend(local.explicit_slip.iter().flat_map(|a| [a.x, a.y, a.z]));
        }
        let total = self.dd.comm().sum(&flat);
        let solid = total[..cells].to_vec();
        let (implicit, explicit_slip) = if with_drag {
            let a = &total[2 * cells..];
            (
                total[cells..2 * cells].to_vec(),
                (0..cells).map(|c| Vector3::new(a[3 * c], a[3 * c + 1], a[3 * c + 2])).collect(),
            )
        } else {
            (Vec::new(), Vec::new())
        };
        fields_of(solid, implicit, explicit_slip)
    }

    /// A split gas's deposit: each plane's owner in the first group adds every process's
    /// part of it, then each process takes its own planes of the gas (those of the first
    /// group are its own already) and the planes next to them that the gas step reads
    /// ([`crate::fluid::INPUT_HALO`]). `local` is this process's particles' deposit, at
    /// `position` with `radius`; its planes are found from them and the kernel's reach.
    fn sum_split_deposit(
        &self,
        split: &SplitGas,
        local: CouplingFields,
        position: &[Vector3<f64>],
        radius: &[f64],
        with_drag: bool,
    ) -> CouplingFields {
        let grid = self.fluid.grid();
        let (comm, h, ny) = (self.dd.comm(), grid.cell.y, split.layout.ny());
        let own = split.own();
        let touched = if position.is_empty() {
            Window { start: 0, len: 0 }
        } else {
            let (lo, hi, r_max) = position
                .iter()
                .zip(radius)
                .fold((f64::INFINITY, f64::NEG_INFINITY, 0.0f64), |(lo, hi, r), (x, &ri)| {
                    (lo.min(x.y), hi.max(x.y), r.max(ri))
                });
            // the kernel reaches `reach` cells beyond a particle's own, the particle's own
            // cell by its radius; one plane more for the rounding
            let reach = self.kernel.reach(r_max, h) as i64 + 1;
            Window::spanning(((lo - r_max) / h).floor() as i64 - reach, ((hi + r_max) / h).floor() as i64 + reach, ny)
        };
        let width = if with_drag { 5 } else { 1 };
        let cells = grid.n_cells();
        let mut flat = Vec::with_capacity(cells * width);
        for c in 0..cells {
            flat.push(local.solid_fraction[c]);
            if with_drag {
                let a = local.explicit_slip[c];
                flat.extend_from_slice(&[local.implicit[c], a.x, a.y, a.z]);
            }
        }
        planes::sum_into_owners(comm, &split.deposit, &mut flat, width, touched);
        let needed = Window::around(own, crate::fluid::INPUT_HALO, ny);
        planes::fill_from_owners(comm, &split.deposit, &mut flat, width, needed);
        let rows = flat.chunks_exact(width);
        let solid: Vec<f64> = rows.clone().map(|r| r[0]).collect();
        let (implicit, explicit_slip) = if with_drag {
            (rows.clone().map(|r| r[1]).collect(), rows.map(|r| Vector3::new(r[2], r[3], r[4])).collect())
        } else {
            (Vec::new(), Vec::new())
        };
        fields_of(solid, implicit, explicit_slip)
    }

    /// The gas at every slot's particle and its beta, with the pulls for velocity steps
    /// of `kick` (what the serial loop's evaluation computes, particle by particle).
    fn evaluate_gas(&mut self, kick: f64) {
        use rayon::prelude::*;
        let t = std::time::Instant::now();
        let grid = self.fluid.grid();
        if self.gas_table_stale {
            self.gas_table.fill(grid, &self.state.velocity, &self.state.pressure_gradient, &self.void_fraction);
            self.gas_table_stale = false;
        }
        let p = &self.dd.dem.particles;
        let n = p.len();
        self.fluid_velocity.resize(n, Vector3::zeros());
        self.pressure_gradient.resize(n, Vector3::zeros());
        self.beta.resize(n, 0.0);
        self.gas_pull.resize(n, GasPull::NONE);
        let (table, law, gas) = (&self.gas_table, self.law.as_ref(), &self.gas);
        self.gas_pull
            .par_chunks_mut(GAS_BLOCK)
            .enumerate()
            .with_min_len(16)
            .zip(self.fluid_velocity.par_chunks_mut(GAS_BLOCK))
            .zip(self.pressure_gradient.par_chunks_mut(GAS_BLOCK))
            .zip(self.beta.par_chunks_mut(GAS_BLOCK))
            .for_each(|((((b, pull), u), gp), beta)| {
                let at = particles_at(p, b * GAS_BLOCK..b * GAS_BLOCK + pull.len());
                let out = GasAtParticles { values: Some((u, gp, beta)), pull };
                evaluate_block::<GAS_BLOCK>(&at, out, table, grid, law, gas, kick)
            });
        self.timing.gas_evaluations += 1;
        self.timing.interpolation_and_drag += t.elapsed().as_secs_f64();
    }

    /// The optional torque and fluctuating drag at this process's particles (slot order),
    /// as the serial loop computes them: the fluctuating force advanced from the state the
    /// particle carries, drawn by its id and the substep; the torque from the vorticity at
    /// its centre. A ghost's are computed too and never used (its owner's state replaces it).
    fn optional_forces(&mut self) {
        let p = &self.dd.dem.particles;
        let n = p.len();
        if let Some(fd) = self.fluctuating_drag {
            self.fluctuation.resize(n, Vector3::zeros());
            for i in 0..n {
                let v = 4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3);
                let mean = v * self.beta[i] * (self.fluid_velocity[i] - p.velocity[i]).norm();
                self.fluctuation[i] =
                    fd.advance(self.fluctuation[i], mean, p.id[i] as u64, self.substep_count, self.dd.dem.dt);
            }
        }
        if self.hydrodynamic_torque {
            self.torque = super::coupled::hydrodynamic_torques(self.fluid.grid(), &self.vorticity, p, &self.gas);
        }
    }

    /// The per-slot gas values as one carried block, and back after a rebuild.
    fn pack(&self) -> Carried {
        let mut values = Vec::with_capacity(self.beta.len() * CARRIED_WIDTH);
        for i in 0..self.beta.len() {
            let (u, gp, pull) = (self.fluid_velocity[i], self.pressure_gradient[i], self.gas_pull[i]);
            values.extend_from_slice(&[u.x, u.y, u.z, gp.x, gp.y, gp.z, self.beta[i]]);
            values.extend_from_slice(&[pull.acceleration.x, pull.acceleration.y, pull.acceleration.z, pull.damping]);
            let f = self.fluctuation.get(i).copied().unwrap_or_else(Vector3::zeros);
            values.extend_from_slice(&[f.x, f.y, f.z]);
        }
        Carried { width: CARRIED_WIDTH, values }
    }

    fn unpack(&mut self, c: &Carried) {
        let n = c.values.len() / CARRIED_WIDTH;
        let rows = c.values.chunks_exact(CARRIED_WIDTH);
        self.fluid_velocity = rows.clone().map(|r| Vector3::new(r[0], r[1], r[2])).collect();
        self.pressure_gradient = rows.clone().map(|r| Vector3::new(r[3], r[4], r[5])).collect();
        self.beta = rows.clone().map(|r| r[6]).collect();
        self.fluctuation = rows.clone().map(|r| Vector3::new(r[11], r[12], r[13])).collect();
        // a ghost's row is zero: no pull (its state comes from its owner after the step)
        self.gas_pull = rows
            .map(|r| {
                if r[10] == 0.0 {
                    GasPull::NONE
                } else {
                    GasPull { acceleration: Vector3::new(r[7], r[8], r[9]), damping: r[10] }
                }
            })
            .collect();
        debug_assert_eq!(self.beta.len(), n);
    }

    /// One fluid step and its DEM substeps (the serial loop's, one substep at a time).
    pub fn step(&mut self) -> CoupledSample {
        let dt_f = self.dd.dem.dt * self.substeps as f64;
        let t0 = std::time::Instant::now();
        let fields = self.deposit(self.mode.feeds_back());
        self.void_fraction = fields.void_fraction.clone();
        self.gas_whole = self.planes.is_none();
        self.gas_table_stale = true;
        let grid = self.fluid.grid().clone();
        if let Some(report) = self.void_fraction_failure(&fields.void_fraction) {
            return self.sample(report);
        }
        let t1 = std::time::Instant::now();
        self.timing.mapping += (t1 - t0).as_secs_f64();
        let owed = (self.mode.feeds_back()
            && self.momentum_correction
            && !self.dd.dem.frozen
            && grid.periodic.iter().all(|&p| p))
        .then(|| self.momentum0 - self.total_momentum());
        self.correction_impulse += owed.unwrap_or_else(Vector3::zeros);
        let owed = owed.map(|m| (m, self.implicit_sum(&fields.implicit)));
        let report =
            advance_gas(self.fluid.as_mut(), &fields, &self.state.velocity, self.mode.feeds_back(), owed, dt_f);
        self.state = self.fluid.local_state();
        self.fill_gas_halo();
        self.gas_table_stale = true;
        self.timing.fluid += t1.elapsed().as_secs_f64();
        if self.hydrodynamic_torque {
            self.vorticity = super::coupled::vorticity(&grid, &self.state.velocity);
        }
        let optional = self.hydrodynamic_torque || self.fluctuating_drag.is_some();
        for k in 0..self.substeps {
            let t2 = std::time::Instant::now();
            if self.dd.rebuild_due() {
                let mut carried = self.pack();
                self.dd.rebuild_carrying(Some(&mut carried));
                self.unpack(&carried);
            }
            self.timing.dem += t2.elapsed().as_secs_f64();
            if k % self.drag_update_interval == 0 {
                self.evaluate_gas(self.dd.dem.dt);
            }
            if optional {
                let t = std::time::Instant::now();
                self.optional_forces();
                self.timing.optional_forces += t.elapsed().as_secs_f64();
            }
            let t3 = std::time::Instant::now();
            let forces = FluidForces {
                pull: &self.gas_pull,
                extra_force: self.fluctuating_drag.map(|_| self.fluctuation.as_slice()),
                torque: if self.hydrodynamic_torque { Some(self.torque.as_slice()) } else { None },
            };
            // in place but for the last substep, after which the fluid step's sample and the
            // next deposit read the whole state (the same bits either way)
            if k + 1 == self.substeps {
                self.dd.advance(Some(&forces));
            } else {
                self.dd.advance_in_place(Some(&forces));
            }
            self.timing.dem += t3.elapsed().as_secs_f64();
            self.substep_count += 1;
        }
        self.sample(report)
    }

    /// The sum of K over the grid (over every process's planes when the gas is split).
    fn implicit_sum(&self, implicit: &[f64]) -> f64 {
        match self.planes {
            Some(split) => {
                let [s] = planes::sum_over_planes(&split.group, split.layout.ny(), |j| {
                    [plane_cells(split.layout.dims, j).map(|c| implicit[c]).sum()]
                });
                s
            }
            None => implicit.iter().sum(),
        }
    }

    /// The serial loop's check of the deposited void fraction; with a split gas, each
    /// process checks its own planes and every process reports the lowest cell.
    fn void_fraction_failure(&self, eps: &[f64]) -> Option<StepReport> {
        let grid = self.fluid.grid();
        let Some(split) = self.planes else { return void_fraction_failure(grid, eps, self.min_void_fraction) };
        let comm = self.dd.comm();
        let own: Vec<usize> = split.own().flat_map(|j| plane_cells(split.layout.dims, j)).collect();
        let worst = own
            .iter()
            .copied()
            .filter(|&c| eps[c].is_nan() || eps[c] < self.min_void_fraction)
            .min_by(|&a, &b| eps[a].total_cmp(&eps[b]));
        // worse is larger: the lowest value, as the serial check picks it, and NaN only
        // where no value is below the limit
        let key = |c: usize| if eps[c].is_nan() { f64::MIN } else { -eps[c] };
        let mine = worst.map_or(f64::NEG_INFINITY, key);
        let top = comm.max(&[mine])[0];
        if top == f64::NEG_INFINITY {
            return None;
        }
        // the report of the first process (in rank order) with the worst cell, on every one
        let report = worst
            .filter(|_| mine == top)
            .and_then(|c| void_fraction_report(grid, c, eps[c], self.min_void_fraction).failure)
            .unwrap_or_default();
        let reports = comm.all_gather(report.into_bytes());
        let why = reports.iter().find(|r| !r.is_empty()).map(|r| String::from_utf8_lossy(r).into_owned());
        Some(StepReport { failure: why, ..Default::default() })
    }

    /// The serial loop's fluid-weighted gas velocity and void-fraction variance; with a
    /// split gas, summed plane by plane over the processes' planes.
    fn gas_averages(&self) -> (Vector3<f64>, f64) {
        let Some(split) = self.planes else { return gas_averages(&self.void_fraction, &self.state.velocity) };
        let (comm, ny, layout) = (&split.group, split.layout.ny(), split.layout);
        let (eps, u) = (&self.void_fraction, &self.state.velocity);
        let [e, ux, uy, uz] = planes::sum_over_planes(comm, ny, |j| {
            plane_cells(layout.dims, j).fold([0.0; 4], |[e, x, y, z], c| {
                let w = u[c] * eps[c];
                [e + eps[c], x + w.x, y + w.y, z + w.z]
            })
        });
        let cells = eps.len() as f64;
        let mean = e / cells;
        let [sq] =
            planes::sum_over_planes(comm, ny, |j| [plane_cells(layout.dims, j).map(|c| (eps[c] - mean).powi(2)).sum()]);
        (Vector3::new(ux, uy, uz) / e, sq / cells)
    }

    /// The serial loop's domain averages, over every process.
    fn sample(&self, fluid: StepReport) -> CoupledSample {
        let n = self.dd.global_count.max(1);
        let vp = self.own_sum(|d, i| d.dem.synchronized_velocity(i)) / n as f64;
        let (ug, var) = self.gas_averages();
        let drift = if self.fluid.grid().periodic.iter().all(|&p| p) {
            (self.total_momentum() - self.momentum0).norm() / self.momentum_scale.max(f64::MIN_POSITIVE)
        } else {
            f64::NAN
        };
        CoupledSample {
            time: self.dd.dem.time,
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
