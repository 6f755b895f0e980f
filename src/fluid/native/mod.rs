//! The native finite-volume solver for the volume-averaged gas equations (docs/physics.md
//! section 4, model A) on a uniform Cartesian grid, periodic or bounded by no-slip walls
//! on each axis.
//!
//! Staggered (MAC) grid: pressure, eps, K and S at cell centres, each velocity component
//! on the faces normal to it. On a uniform Cartesian grid this gives the exact discrete
//! compatibility of divergence and gradient, hence no pressure-velocity decoupling and no
//! Rhie-Chow interpolation (whose momentum-interpolation terms interact badly with the
//! steep K and eps gradients of CFD-DEM), and convective and pressure fluxes that
//! telescope exactly, so the discrete momentum balance holds to round-off.
//! Cell-centred results are face averages.
//!
//! Time: BDF2 with variable step (Euler on the first step or on request). PIMPLE: each
//! step runs `outer_correctors` outer iterations (momentum predictor with convection
//! lagged at the previous iterate, then `pressure_correctors` pressure solves), with
//! under-relaxation of momentum and pressure on all but the last. The pressure equation
//! carries eps_f^2 / (a_P + K)_f and the d(eps)/dt term (switchable).
//! Viscous term: div(eps mu grad u) (the div(eps mu grad u^T) part is neglected, as is usual
//! in CFD-DEM codes).
//!
//! Walls: on a walled axis a the low face of the first cell is the wall (the high face of
//! the last cell is the same stored face, as on a periodic axis, so the storage does not
//! change): its normal velocity is held at 0, the pressure equation has no coefficient
//! there (a zero-flux, Neumann boundary, so the constant null space remains), and the
//! tangential components, whose nodes lie half a cell from the wall, see the no-slip
//! condition as the viscous flux mu eps (0 - u) / (h/2) (a mirrored ghost node). Convective
//! fluxes through a wall vanish because they are carried by the wall-normal velocity.

pub mod par;
pub mod pressure;
pub mod spread;
pub mod stencil;

use super::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::Grid;
use crate::parallel::Communicator;
use nalgebra::Vector3;
use pressure::PressureSolver;
use rayon::prelude::*;

#[derive(Clone, Debug)]
pub struct NativeSettings {
    /// rho_f (kg/m^3)
    pub density: f64,
    /// mu_f (Pa s)
    pub viscosity: f64,
    /// m/s^2
    pub gravity: Vector3<f64>,
    /// rho_mix for the periodic-box split p = p_dyn + rho_mix g.x (None: plain gravity)
    pub mixture_density: Option<f64>,
    /// an imposed mean pressure gradient (Pa/m) on top of p_dyn, e.g. to drive gas
    /// through a fixed bed: the gas feels -eps grad p_mean, the particles -V grad p_mean
    pub mean_pressure_gradient: Vector3<f64>,
    pub outer_correctors: usize,
    pub pressure_correctors: usize,
    pub velocity_relaxation: f64,
    pub pressure_relaxation: f64,
    /// false: first-order Euler every step
    pub bdf2: bool,
    /// include d(eps)/dt in the pressure equation
    pub void_fraction_time_derivative: bool,
    /// relative residual of the final pressure solve of a step
    pub pressure_tolerance: f64,
    /// non-final pressure solves stop once the residual fell by this factor (relTol)
    pub pressure_relative_tolerance: f64,
    pub momentum_tolerance: f64,
}

impl Default for NativeSettings {
    fn default() -> Self {
        Self {
            density: 1.3,
            viscosity: 1.8e-5,
            gravity: Vector3::new(0.0, -9.81, 0.0),
            mixture_density: None,
            mean_pressure_gradient: Vector3::zeros(),
            outer_correctors: 6,
            pressure_correctors: 2,
            velocity_relaxation: 0.6,
            pressure_relaxation: 0.3,
            bdf2: true,
            void_fraction_time_derivative: true,
            pressure_tolerance: 1e-10,
            pressure_relative_tolerance: 0.01,
            momentum_tolerance: 1e-10,
        }
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct NativeCheckpoint {
    /// face velocities (m/s) of this and the two previous steps, u[d][c] on the low face of
    /// cell c along d
    pub u: [Vec<f64>; 3],
    pub u_old: [Vec<f64>; 3],
    pub u_old2: [Vec<f64>; 3],
    /// eps, eps^o, eps^oo
    pub eps: [Vec<f64>; 3],
    /// p_dyn (Pa)
    pub p: Vec<f64>,
    pub time: f64,
    pub dt_old: f64,
    pub steps: u64,
}

impl NativeCheckpoint {
    /// A native solver's gas state from [`FluidSolver::checkpoint`]'s bytes (another solver
    /// continues from it: foamdemFoam's "staggered" load).
    pub(crate) fn read(bytes: &[u8]) -> Result<Self, String> {
        // a co-simulation peer's state with its native form beside it: that form
        let bytes = crate::fluid::split_with_native(bytes).map_or(bytes, |(_, native)| native);
        bincode::deserialize(bytes).map_err(|e| e.to_string())
    }
}

pub struct NativeSolver {
    grid: Grid,
    pub settings: NativeSettings,
    /// face velocities per component: u[d][c] on the low face of cell c along d
    pub u: [Vec<f64>; 3],
    u_old: [Vec<f64>; 3],
    u_old2: [Vec<f64>; 3],
    eps: Vec<f64>,
    eps_old: Vec<f64>,
    eps_old2: Vec<f64>,
    /// p_dyn at cell centres
    pub p: Vec<f64>,
    plus: [Vec<u32>; 3],
    minus: [Vec<u32>; 3],
    /// per cell: bit a set when the cell touches the low wall of walled axis a, bit 3 + a
    /// when it touches the high wall (0 everywhere in a periodic box)
    boundary: Vec<u8>,
    time: f64,
    dt_old: f64,
    steps: u64,
    pressure: PressureSolver,
    h: [f64; 3],
    work: Workspace,
    /// wall-clock seconds spent per part of the step, summed over steps
    pub timing: NativeTiming,
}

/// Where a step's time goes (s, summed over steps; `foamdem bench fluid` reports it).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct NativeTiming {
    /// face eps, K, sources, time terms and viscous links (once per step)
    pub setup: f64,
    /// convection and the momentum matrix and right-hand side
    pub momentum_assembly: f64,
    /// the stacked momentum CG
    pub momentum_solve: f64,
    /// pressure coefficients, multigrid levels, HbyA, the right-hand side, the correction
    pub pressure_assembly: f64,
    /// the multigrid-preconditioned CG
    pub pressure_solve: f64,
}

impl NativeTiming {
    /// Every part times `factor` (per step: 1 / steps).
    pub fn scaled(self, factor: f64) -> Self {
        Self {
            setup: self.setup * factor,
            momentum_assembly: self.momentum_assembly * factor,
            momentum_solve: self.momentum_solve * factor,
            pressure_assembly: self.pressure_assembly * factor,
            pressure_solve: self.pressure_solve * factor,
        }
    }
}

/// Work arrays of a step, kept between steps (not state: never checkpointed), so a step
/// allocates no per-cell arrays.
#[derive(Default)]
struct Workspace {
    deps_dt: Vec<f64>,
    eps_f: [Vec<f64>; 3],
    /// the part of a_P that does not change within a step: rho a0 eps_f + K_f + viscous
    ap_base: [Vec<f64>; 3],
    /// the part of b that does not change within a step: sources, body force, old time levels
    b_base: [Vec<f64>; 3],
    visc: [[Vec<f64>; 3]; 3],
    a_p: [Vec<f64>; 3],
    inv_ap: [Vec<f64>; 3],
    b: [Vec<f64>; 3],
    coef: [Vec<f64>; 3],
    e_over_ap: [Vec<f64>; 3],
    hbya: [Vec<f64>; 3],
    p_rhs: Vec<f64>,
    p_prev: Vec<f64>,
    conv: [Vec<f64>; 3],
    flux: Vec<f64>,
    rhs: [Vec<f64>; 3],
    cg: Vec<stencil::CgWork>,
    groups: Vec<std::ops::Range<usize>>,
}

impl Workspace {
    fn resize(&mut self, n: usize) {
        let mut all: Vec<&mut Vec<f64>> = vec![&mut self.deps_dt, &mut self.p_rhs, &mut self.p_prev, &mut self.flux];
        for arr in [
            &mut self.eps_f,
            &mut self.ap_base,
            &mut self.b_base,
            &mut self.a_p,
            &mut self.inv_ap,
            &mut self.b,
            &mut self.coef,
            &mut self.e_over_ap,
            &mut self.hbya,
            &mut self.conv,
            &mut self.rhs,
        ] {
            all.extend(arr.iter_mut());
        }
        for arr in self.visc.iter_mut() {
            all.extend(arr.iter_mut());
        }
        for v in all {
            v.resize(n, 0.0);
        }
        self.cg.resize(3, stencil::CgWork::default());
    }
}

/// The cells a step computes: all of them alone; over the processes of a spread step, the
/// z-slab of this process (`team::slab`), whose results the next reader needs brought
/// (`halo`: the planes next to the slab; `gather`: all of it).
struct Part<'c> {
    comm: Option<&'c dyn Communicator>,
    /// this process's cells
    own: std::ops::Range<usize>,
    /// the cells of the parts fixed over a step (face eps, old levels, viscous links):
    /// the slab and the plane either side of it, which its stencils read
    setup: Vec<std::ops::Range<usize>>,
    /// the plane just below the slab, when it is not the slab's own
    below: Option<std::ops::Range<usize>>,
    /// `own` in groups of whole planes of about `par::CHUNK` cells
    groups: Vec<std::ops::Range<usize>>,
    plane: usize,
    nz: usize,
}

impl<'c> Part<'c> {
    fn new(grid: &Grid, spread: Option<&'c dyn Communicator>) -> Self {
        let (plane, nz) = (grid.dims[0] * grid.dims[1], grid.dims[2]);
        let comm = spread.filter(|c| crate::team::spreads(nz, c.size()));
        let planes = comm.map_or(0..nz, |c| crate::team::slab(nz, c.rank(), c.size()));
        let below = comm.map(|_| {
            let k = (planes.start + nz - 1) % nz;
            k * plane..(k + 1) * plane
        });
        let per = (par::CHUNK / plane).max(1);
        let groups = planes.clone().step_by(per).map(|k| k * plane..(k + per).min(planes.end) * plane).collect();
        let setup = match comm {
            None => std::iter::once(0..nz * plane).collect(),
            Some(_) => {
                let window = crate::parallel::planes::Window::around(planes.clone(), 1, nz);
                window.planes(nz).map(|k| k * plane..(k + 1) * plane).collect()
            }
        };
        Self { comm, own: planes.start * plane..planes.end * plane, setup, below, groups, plane, nz }
    }

    /// `out[c] = f(c)` over the setup cells.
    fn fill_setup(&self, out: &mut [f64], f: impl Fn(usize) -> f64 + Sync) {
        for range in &self.setup {
            par::fill_range(out, range.clone(), &f);
        }
    }

    /// The sum over the grid of `per_plane(k)` (K sums), the planes' partials added in
    /// plane order, over the processes of a spread step as alone: the same bits on any
    /// number of processes.
    fn sum<const K: usize>(&self, per_plane: impl Fn(usize) -> [f64; K]) -> [f64; K] {
        let comm = self.comm.unwrap_or(&crate::parallel::Single);
        crate::parallel::planes::sum_over_planes(comm, self.nz, per_plane)
    }

    fn halo(&self, v: &mut [f64]) {
        if let Some(c) = self.comm {
            crate::team::halo_planes(c, v, self.plane, self.nz);
        }
    }

    fn gather(&self, v: &mut [f64]) {
        if let Some(c) = self.comm {
            crate::team::gather_slabs(c, v, self.plane, self.nz);
        }
    }
}

fn shifted(grid: &Grid, a: usize, s: i64) -> Vec<u32> {
    let [nx, ny, nz] = grid.dims;
    let mut out = vec![0u32; grid.n_cells()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let mut ijk = [i as i64, j as i64, k as i64];
                ijk[a] = (ijk[a] + s).rem_euclid(grid.dims[a] as i64);
                out[grid.index(i, j, k)] = grid.index(ijk[0] as usize, ijk[1] as usize, ijk[2] as usize) as u32;
            }
        }
    }
    out
}

impl NativeSolver {
    pub fn new(grid: Grid, settings: NativeSettings) -> Self {
        let n = grid.n_cells();
        let h = [grid.cell.x, grid.cell.y, grid.cell.z];
        let [nx, ny, _] = grid.dims;
        let boundary = (0..n)
            .map(|c| {
                let ijk = [c % nx, (c / nx) % ny, c / (nx * ny)];
                (0..3).fold(0u8, |m, a| {
                    if grid.periodic[a] {
                        m
                    } else {
                        m | (u8::from(ijk[a] == 0) << a) | (u8::from(ijk[a] + 1 == grid.dims[a]) << (3 + a))
                    }
                })
            })
            .collect();
        let groups = stencil::plane_groups(grid.dims, par::CHUNK);
        Self {
            plus: std::array::from_fn(|a| shifted(&grid, a, 1)),
            minus: std::array::from_fn(|a| shifted(&grid, a, -1)),
            boundary,
            pressure: PressureSolver::with_walls(grid.dims, h, grid.periodic),
            u: std::array::from_fn(|_| vec![0.0; n]),
            u_old: std::array::from_fn(|_| vec![0.0; n]),
            u_old2: std::array::from_fn(|_| vec![0.0; n]),
            eps: vec![1.0; n],
            eps_old: vec![1.0; n],
            eps_old2: vec![1.0; n],
            p: vec![0.0; n],
            grid,
            settings,
            time: 0.0,
            dt_old: 0.0,
            steps: 0,
            h,
            work: Workspace { groups, ..Default::default() },
            timing: NativeTiming::default(),
        }
    }

    /// A fresh solver on the same grid and settings (at rest, eps = 1).
    pub fn boxed_like(other: &NativeSolver) -> Box<NativeSolver> {
        Box::new(NativeSolver::new(other.grid.clone(), other.settings.clone()))
    }

    /// Initial face velocities from a function of (component, face position).
    pub fn set_face_velocity(&mut self, f: impl Fn(usize, Vector3<f64>) -> f64) {
        let [nx, ny, nz] = self.grid.dims;
        for d in 0..3 {
            for k in 0..nz {
                for j in 0..ny {
                    for i in 0..nx {
                        let mut x = self.grid.centre(i, j, k);
                        x[d] -= 0.5 * self.h[d];
                        let c = self.grid.index(i, j, k);
                        self.u[d][c] = f(d, x);
                    }
                }
            }
            self.u_old[d].clone_from(&self.u[d]);
            self.u_old2[d].clone_from(&self.u[d]);
        }
    }

    /// Initial void fraction (all time levels).
    pub fn set_void_fraction(&mut self, eps: &[f64]) {
        self.eps.copy_from_slice(eps);
        self.eps_old.copy_from_slice(eps);
        self.eps_old2.copy_from_slice(eps);
    }

    /// Fluid momentum sum rho eps_f u_f V (kg m/s), on the faces.
    pub fn face_momentum(&self) -> Vector3<f64> {
        let v = self.grid.cell_volume() * self.settings.density;
        Vector3::from_fn(|d, _| {
            (0..self.grid.n_cells()).map(|c| self.face_eps(&self.eps, d, c) * self.u[d][c]).sum::<f64>() * v
        })
    }

    /// The cell-centred gas of face velocities `u` and pressure `p` at `cells` (zero
    /// elsewhere; the pressure is `p` everywhere).
    pub(crate) fn state_of(&self, u: &[Vec<f64>; 3], p: &[f64], cells: std::ops::Range<usize>) -> FluidState {
        let n = self.grid.n_cells();
        let rho_mix_g = self.settings.mixture_density.map(|r| self.settings.gravity * r).unwrap_or_else(Vector3::zeros)
            + self.settings.mean_pressure_gradient;
        let mut st = FluidState {
            velocity: vec![Vector3::zeros(); n],
            pressure_gradient: vec![Vector3::zeros(); n],
            pressure: p.to_vec(),
        };
        for c in cells {
            for d in 0..3 {
                let (cp, cm) = (self.plus[d][c] as usize, self.minus[d][c] as usize);
                st.velocity[c][d] = 0.5 * (u[d][c] + u[d][cp]);
                // next to a wall the one-sided difference of the interior face
                let (hi, lo, span) = if self.is_wall_face(d, c) {
                    (cp, c, 1.0)
                } else if self.link_crosses_wall(d, c) {
                    (c, cm, 1.0)
                } else {
                    (cp, cm, 2.0)
                };
                st.pressure_gradient[c][d] = (p[hi] - p[lo]) / (span * self.h[d]) + rho_mix_g[d];
            }
        }
        st
    }

    /// sum eps_f u over the faces of `cells` (m/s; [`Self::face_momentum`] over the grid,
    /// times rho_f V), for sums plane by plane.
    pub(crate) fn face_flux_sum(&self, cells: std::ops::Range<usize>) -> [f64; 3] {
        std::array::from_fn(|d| cells.clone().map(|c| self.face_eps(&self.eps, d, c) * self.u[d][c]).sum::<f64>())
    }

    /// Every process's slab of the state (velocities, void fractions and pressure of
    /// every stored time level) on every process, after steps spread over `comm`, which
    /// leave each process its slab and the planes next to it. Every process calls it.
    pub fn gather_state(&mut self, comm: &dyn Communicator) {
        let (plane, nz) = (self.grid.dims[0] * self.grid.dims[1], self.grid.dims[2]);
        if !crate::team::spreads(nz, comm.size()) {
            return;
        }
        let mut fields: Vec<&mut Vec<f64>> = vec![&mut self.eps, &mut self.eps_old, &mut self.eps_old2, &mut self.p];
        for level in [&mut self.u, &mut self.u_old, &mut self.u_old2] {
            fields.extend(level.iter_mut());
        }
        for v in fields {
            crate::team::gather_slabs(comm, v, plane, nz);
        }
    }

    /// The low face of cell c along a is a wall (its normal velocity is 0).
    #[inline(always)]
    fn is_wall_face(&self, a: usize, c: usize) -> bool {
        self.boundary[c] & (1 << a) != 0
    }

    /// The link between face node (d, c) and (d, c + e_a) crosses the wall of axis a (c
    /// touches the high wall, c + e_a the low one: the wrap of a periodic axis).
    #[inline(always)]
    fn link_crosses_wall(&self, a: usize, c: usize) -> bool {
        self.boundary[c] & (1 << (3 + a)) != 0
    }

    #[inline(always)]
    fn face_eps(&self, eps: &[f64], d: usize, c: usize) -> f64 {
        0.5 * (eps[c] + eps[self.minus[d][c] as usize])
    }

    /// eps between face (d, c) and face (d, c + e_a)
    #[inline(always)]
    fn eps_between(&self, d: usize, a: usize, c: usize) -> f64 {
        let cm = self.minus[d][c] as usize;
        if a == d {
            self.eps[c]
        } else {
            let cp = self.plus[a][c] as usize;
            let cpm = self.minus[d][cp] as usize;
            0.25 * (self.eps[c] + self.eps[cm] + self.eps[cp] + self.eps[cpm])
        }
    }

    /// div(eps u u_d) at every face of component d, from the current iterate (`flux` is
    /// scratch). On a slab, the cells of the slab; u must hold the planes next to it.
    fn convection(&self, d: usize, flux: &mut [f64], out: &mut [f64], part: &Part) {
        let u = &self.u;
        for a in 0..3 {
            // G_a(c): flux through the +a side of the control volume of face (d, c), once per
            // side (each side is shared by two control volumes)
            let (plus_a, minus_d) = (&self.plus[a], &self.minus[d]);
            let flux_at = |c: usize| {
                let cp = plus_a[c] as usize;
                let transport = if a == d {
                    0.5 * (u[d][c] + u[d][cp])
                } else {
                    let cpm = minus_d[cp] as usize;
                    0.5 * (u[a][cp] + u[a][cpm])
                };
                self.eps_between(d, a, c) * transport * 0.5 * (u[d][c] + u[d][cp])
            };
            par::fill_range(flux, part.own.clone(), flux_at);
            if let (2, Some(below)) = (a, &part.below) {
                // the divergence along z of the slab's first plane reads the plane below
                par::fill_range(flux, below.clone(), flux_at);
            }
            let (minus_a, inv_h, g) = (&self.minus[a], 1.0 / self.h[a], &*flux);
            let base = part.own.start;
            out[part.own.clone()].par_chunks_mut(par::CHUNK).enumerate().for_each(|(k, chunk)| {
                for (o, v) in chunk.iter_mut().enumerate() {
                    let c = base + k * par::CHUNK + o;
                    let div = (g[c] - g[minus_a[c] as usize]) * inv_h;
                    *v = if a == 0 { div } else { *v + div };
                }
            });
        }
    }

    /// Over `cells`: the sums of |div(eps u) + d eps/dt| V, of the face fluxes |eps u| A
    /// and |eps u*| A (u* the predicted velocities) and of |d eps/dt| V, whose ratio is
    /// [`continuity_error`].
    fn continuity_sums(&self, deps_dt: &[f64], predicted: &[Vec<f64>; 3], cells: std::ops::Range<usize>) -> [f64; 4] {
        let mut err = 0.0;
        let (mut flux, mut flux_predicted, mut deps_sum) = (0.0, 0.0, 0.0);
        let vol = self.grid.cell_volume();
        for c in cells {
            let mut div = deps_dt[c];
            for d in 0..3 {
                let cp = self.plus[d][c] as usize;
                let e_lo = self.face_eps(&self.eps, d, c);
                let f_lo = e_lo * self.u[d][c];
                let f_hi = self.face_eps(&self.eps, d, cp) * self.u[d][cp];
                div += (f_hi - f_lo) / self.h[d];
                flux += f_lo.abs() * vol / self.h[d];
                flux_predicted += (e_lo * predicted[d][c]).abs() * vol / self.h[d];
            }
            deps_sum += deps_dt[c].abs() * vol;
            err += div.abs() * vol;
        }
        [err, flux, flux_predicted, deps_sum]
    }

    /// Largest face Courant number |u| dt / h.
    pub fn courant(&self, dt: f64) -> f64 {
        self.courant_on(dt, 0..self.grid.n_cells())
    }

    /// Largest face Courant number |u| dt / h over the faces of `cells`.
    fn courant_on(&self, dt: f64, cells: std::ops::Range<usize>) -> f64 {
        (0..3)
            .map(|d| self.u[d][cells.clone()].iter().fold(0.0f64, |m, v| m.max(v.abs())) * dt / self.h[d])
            .fold(0.0, f64::max)
    }
}

/// Relative continuity error from [`NativeSolver::continuity_sums`]: sum |div(eps u) +
/// d eps/dt| V over the flux scale, the largest of sum |eps_f u_f| A after the step, sum
/// |eps_f HbyA_f| A (the flux the momentum predictor gave before the last projection: what
/// the pressure had to correct) and sum |d eps/dt| V. The second matters in a walled box
/// whose gas is at rest between eps changes: the pressure then holds a body force, the
/// flux after the step is solver noise (~1e-13), and a ratio to it alone says nothing.
fn continuity_error([err, flux, flux_predicted, deps_sum]: [f64; 4]) -> f64 {
    let scale = flux.max(flux_predicted).max(deps_sum);
    if scale > 0.0 {
        err / scale
    } else {
        err
    }
}

/// Adds the wall time since the last lap to a timing slot.
struct Lap(std::time::Instant);

impl Lap {
    fn add(&mut self, slot: &mut f64) {
        let now = std::time::Instant::now();
        *slot += (now - self.0).as_secs_f64();
        self.0 = now;
    }
}

/// The largest growth of the fluid step that BDF2 takes: 2, inside the zero-stability
/// bound 1 + sqrt(2) of the variable-step scheme with a margin.
pub const BDF2_MAX_STEP_RATIO: f64 = 2.0;

/// The steps of [`FluidSolver::advance`].
impl NativeSolver {
    /// Rotate the time levels, take the new eps and its time derivative; returns the BDF2
    /// (or Euler) coefficients of d/dt: a0 x^(n+1) + a1 x^n + a2 x^(n-1).
    fn begin_step(&mut self, input: &FluidInput, dt: f64, w: &mut Workspace, part: &Part) -> (f64, f64, f64) {
        let s = &self.settings;
        // rotate time levels
        std::mem::swap(&mut self.eps_old2, &mut self.eps_old);
        std::mem::swap(&mut self.eps_old, &mut self.eps);
        self.eps.copy_from_slice(input.void_fraction);
        for d in 0..3 {
            std::mem::swap(&mut self.u_old2[d], &mut self.u_old[d]);
            self.u_old[d].clone_from(&self.u[d]);
        }
        // d/dt coefficients: a0 x^(n+1) + a1 x^n + a2 x^(n-1)
        // variable-step BDF2 is zero-stable only while the step grows by less than
        // 1 + sqrt(2) per step; a longer jump (a run extended after its shortened last
        // step) takes one Euler step instead, which is always stable
        let r = if self.steps > 0 { dt / self.dt_old } else { f64::INFINITY };
        let (a0, a1, a2) = if s.bdf2 && r <= BDF2_MAX_STEP_RATIO {
            ((1.0 + 2.0 * r) / ((1.0 + r) * dt), -(1.0 + r) / dt, r * r / ((1.0 + r) * dt))
        } else {
            (1.0 / dt, -1.0 / dt, 0.0)
        };
        if s.void_fraction_time_derivative {
            let (e0, e1, e2) = (&self.eps, &self.eps_old, &self.eps_old2);
            part.fill_setup(&mut w.deps_dt, |c| a0 * e0[c] + a1 * e1[c] + a2 * e2[c]);
        } else {
            w.deps_dt.iter_mut().for_each(|v| *v = 0.0);
        }
        (a0, a1, a2)
    }

    /// The parts of the momentum equation that the outer correctors do not change: face
    /// eps, the old time levels, the coupling force and the body force (b_base), the
    /// viscous links and the diagonal without relaxation (ap_base), with the wall rows.
    fn assemble_fixed(&mut self, input: &FluidInput, (a0, a1, a2): (f64, f64, f64), w: &mut Workspace, part: &Part) {
        let n = self.grid.n_cells();
        let s = &self.settings;
        let rho = s.density;
        let body = match s.mixture_density {
            Some(rho_mix) => s.gravity * (rho - rho_mix),
            None => s.gravity * rho,
        } - s.mean_pressure_gradient;
        // face data per component: one parallel region per component and array, each
        // ~10^5 operations on a 16 x 64 x 16 grid, enough to pay for waking the pool
        for d in 0..3 {
            let minus = &self.minus[d];
            part.fill_setup(&mut w.eps_f[d], |c| 0.5 * (self.eps[c] + self.eps[minus[c] as usize]));
            let e = &w.eps_f[d];
            part.fill_setup(&mut w.b_base[d], |c| {
                let m = minus[c] as usize;
                let e1 = 0.5 * (self.eps_old[c] + self.eps_old[m]);
                let e2 = 0.5 * (self.eps_old2[c] + self.eps_old2[m]);
                let old_levels = -rho * (a1 * e1 * self.u_old[d][c] + a2 * e2 * self.u_old2[d][c]);
                old_levels + (0.5 * (input.explicit[c][d] + input.explicit[m][d]) + e[c] * body[d])
            });
            for a in 0..3 {
                let scale = s.viscosity / (self.h[a] * self.h[a]);
                part.fill_setup(&mut w.visc[d][a], |c| scale * self.eps_between(d, a, c));
            }
        }
        // viscous diagonal per face row; with walls the off-diagonal couplings to wall
        // nodes (d == a) and across walls (d != a) are removed: a wall-normal wall node is a
        // Dirichlet 0 at distance h (its coefficient stays on the diagonal), a tangential
        // node sees the wall at h/2 (coefficient 2 mu eps / h^2 on the diagonal)
        for d in 0..3 {
            let (visc, minus, e, k) = (&w.visc[d], &self.minus, &w.eps_f[d], input.implicit);
            part.fill_setup(&mut w.ap_base[d], |c| {
                let k_f = 0.5 * (k[c] + k[minus[d][c] as usize]);
                let viscous: f64 = (0..3).map(|a| visc[a][c] + visc[a][minus[a][c] as usize]).sum();
                rho * a0 * e[c] + k_f + viscous
            });
        }
        if self.grid.periodic.iter().any(|p| !p) {
            for d in 0..3 {
                for a in (0..3).filter(|&a| !self.grid.periodic[a]) {
                    for c in 0..n {
                        if !self.link_crosses_wall(a, c) {
                            continue;
                        }
                        let cp = self.plus[a][c] as usize;
                        if d != a {
                            for row in [c, cp] {
                                let wall =
                                    2.0 * s.viscosity * self.face_eps(&self.eps, d, row) / (self.h[a] * self.h[a]);
                                w.ap_base[d][row] += wall - w.visc[d][a][c];
                            }
                        }
                        w.visc[d][a][c] = 0.0;
                        if d == a {
                            // the wall face cp: no link to its interior neighbour either
                            w.visc[d][a][cp] = 0.0;
                        }
                    }
                }
            }
        }
    }

    /// One PIMPLE step (docs/fluid.md): the parts of the momentum equation fixed over the
    /// step, then per outer corrector the momentum predictor (UEqn.H in foamdemFoam) and the
    /// pressure correctors (pEqn.H). With `spread` (every process holds the whole gas and
    /// calls this with the same input), each process computes the outer correctors on its
    /// z-slab, with the two linear solvers split over the processes as well; the parts
    /// fixed over the step are computed whole on every process, and every process ends the
    /// step with the whole gas, bitwise what one process alone computes.
    pub fn step(&mut self, input: &FluidInput, dt: f64, spread: Option<&dyn Communicator>) -> StepReport {
        let part = Part::new(&self.grid, spread);
        let s = self.settings.clone();
        let mut w = std::mem::take(&mut self.work);
        w.resize(self.grid.n_cells());
        let mut lap = Lap(std::time::Instant::now());
        let mut timing = self.timing;
        let a = self.begin_step(input, dt, &mut w, &part);
        self.assemble_fixed(input, a, &mut w, &part);
        let courant = match part.comm {
            Some(c) => c.max(&[self.courant_on(dt, part.own.clone())])[0],
            None => self.courant(dt),
        };
        let mut report = StepReport { time: self.time + dt, dt, courant, ..Default::default() };
        lap.add(&mut timing.setup);
        for outer in 0..s.outer_correctors {
            let last = outer + 1 == s.outer_correctors;
            w.p_prev.copy_from_slice(&self.p);
            self.momentum_predictor(
                &mut w,
                if last { 1.0 } else { s.velocity_relaxation },
                &mut report,
                &mut lap,
                &mut timing,
                &part,
            );
            self.set_pressure_coefficients(&mut w, &part);
            for corrector in 0..s.pressure_correctors {
                let final_solve = last && corrector + 1 == s.pressure_correctors;
                self.pressure_corrector(&mut w, last, final_solve, &mut report, &mut lap, &mut timing, &part);
            }
            report.outer_iterations += 1;
            lap.add(&mut timing.pressure_assembly);
        }
        // a spread step ends with the slab and the planes next to it (the state and the
        // next step read no further; `gather_state` brings the whole gas)
        part.halo(&mut self.p);
        lap.add(&mut timing.pressure_assembly);
        self.timing = timing;
        report.continuity_error = {
            let plane = part.plane;
            let sums = part.sum(|k| self.continuity_sums(&w.deps_dt, &w.hbya, k * plane..(k + 1) * plane));
            continuity_error(sums)
        };
        self.work = w;
        self.time += dt;
        self.dt_old = dt;
        self.steps += 1;
        report
    }

    /// Momentum predictor: the three components are independent; their CG runs as one
    /// stacked solve so that the work balances over any number of threads.
    #[allow(clippy::too_many_arguments)]
    fn momentum_predictor(
        &mut self,
        w: &mut Workspace,
        alpha_u: f64,
        report: &mut StepReport,
        lap: &mut Lap,
        timing: &mut NativeTiming,
        part: &Part,
    ) {
        let n = self.grid.n_cells();
        let (rho, dims) = (self.settings.density, self.grid.dims);
        let inv_h = self.h.map(|h| 1.0 / h);
        for d in 0..3 {
            self.convection(d, &mut w.flux, &mut w.conv[d], part);
        }
        for d in 0..3 {
            let (conv, rhs) = (&w.conv[d], &mut w.rhs[d]);
            let (u, p, minus, boundary) = (&self.u[d], &self.p, &self.minus[d], &self.boundary);
            let (e, ap_base, b_base) = (&w.eps_f[d], &w.ap_base[d], &w.b_base[d]);
            let (ih, own, base) = (inv_h[d], part.own.clone(), part.own.start);
            (
                w.a_p[d][own.clone()].par_chunks_mut(par::CHUNK),
                w.b[d][own.clone()].par_chunks_mut(par::CHUNK),
                rhs[own.clone()].par_chunks_mut(par::CHUNK),
                w.inv_ap[d][own].par_chunks_mut(par::CHUNK),
            )
                .into_par_iter()
                .enumerate()
                .for_each(|(chunk, (ap_d, b_d, rhs, inv_ap))| {
                    for o in 0..ap_d.len() {
                        let c = base + chunk * par::CHUNK + o;
                        if boundary[c] & (1 << d) != 0 {
                            // an identity row: u = 0 on the wall
                            (ap_d[o], b_d[o], rhs[o], inv_ap[o]) = (1.0, 0.0, 0.0, 1.0);
                            continue;
                        }
                        let ap = ap_base[c];
                        ap_d[o] = ap / alpha_u;
                        inv_ap[o] = alpha_u / ap;
                        b_d[o] = b_base[c] - rho * conv[c] + (1.0 - alpha_u) / alpha_u * ap * u[c];
                        let grad_p = (p[c] - p[minus[c] as usize]) * ih;
                        rhs[o] = b_d[o] - e[c] * grad_p;
                    }
                });
            for c in (0..n).filter(|&c| self.boundary[c] & (1 << d) != 0) {
                self.u[d][c] = 0.0;
            }
        }
        lap.add(&mut timing.momentum_assembly);
        {
            let ops: Vec<stencil::LowLinks> = (0..3)
                .map(|d| stencil::LowLinks {
                    dims,
                    diag: &w.a_p[d],
                    link: [&w.visc[d][0], &w.visc[d][1], &w.visc[d][2]],
                })
                .collect();
            let rhs: Vec<&[f64]> = w.rhs.iter().map(|v| v.as_slice()).collect();
            let [u0, u1, u2] = &mut self.u;
            let its = stencil::solve_jacobi_cg(
                &ops,
                &rhs,
                &mut [u0, u1, u2],
                &mut w.cg,
                self.settings.momentum_tolerance,
                500,
                part.comm,
            );
            report.momentum_iterations.extend(its);
        }
        lap.add(&mut timing.momentum_solve);
    }

    /// The pressure equation's coefficients for this outer corrector: eps_f^2 / a_P, and
    /// eps_f / a_P for the velocity correction (0 on wall faces).
    /// On a slab the slab's.
    fn set_pressure_coefficients(&mut self, w: &mut Workspace, part: &Part) {
        for d in 0..3 {
            let (e, inv_ap, boundary) = (&w.eps_f[d], &w.inv_ap[d], &self.boundary);
            par::fill_range(&mut w.coef[d], part.own.clone(), |c| {
                if boundary[c] & (1 << d) != 0 {
                    0.0
                } else {
                    e[c] * e[c] * inv_ap[c]
                }
            });
            par::fill_range(&mut w.e_over_ap[d], part.own.clone(), |c| {
                if boundary[c] & (1 << d) != 0 {
                    0.0
                } else {
                    e[c] * inv_ap[c]
                }
            });
            // a split pressure solve sets up its levels on the slab: the coefficients'
            // planes next to it are enough (the links read the plane above, the diagonal
            // the plane below); a solve run whole needs all of them
            match part.comm {
                Some(c) if self.pressure.splits_over(c.size()) => part.halo(&mut w.coef[d]),
                _ => part.gather(&mut w.coef[d]),
            }
        }
        self.pressure.set_coefficients_spread([&w.coef[0], &w.coef[1], &w.coef[2]], part.comm);
    }

    /// One pressure corrector: HbyA from the current velocity, the pressure equation
    /// A p = -(div(eps HbyA) + d eps/dt), the relaxed pressure (not on the last outer
    /// corrector) and the corrected face velocities.
    #[allow(clippy::too_many_arguments)]
    fn pressure_corrector(
        &mut self,
        w: &mut Workspace,
        last: bool,
        final_solve: bool,
        report: &mut StepReport,
        lap: &mut Lap,
        timing: &mut NativeTiming,
        part: &Part,
    ) {
        let (s, dims) = (self.settings.clone(), self.grid.dims);
        let inv_h = self.h.map(|h| 1.0 / h);
        for d in 0..3 {
            let op = stencil::LowLinks { dims, diag: &w.a_p[d], link: [&w.visc[d][0], &w.visc[d][1], &w.visc[d][2]] };
            // HbyA = (b + sum of links x neighbours) / a_P; 0 on a wall face: b = 0 there,
            // its links to interior nodes are removed, and the nodes it still links to
            // are wall faces too, held at u = 0
            let (u, bd, inv_ap) = (&self.u[d], &w.b[d], &w.inv_ap[d]);
            let groups = if part.comm.is_some() { &part.groups } else { &w.groups };
            let mut parts = Vec::with_capacity(groups.len());
            let mut rest = &mut w.hbya[d][part.own.clone()];
            for g in groups {
                let (head, tail) = rest.split_at_mut(g.len());
                parts.push((g.clone(), head));
                rest = tail;
            }
            parts.into_par_iter().for_each(|(g, out)| {
                op.map_range(u, g, out, |c, _, links| (bd[c] + links) * inv_ap[c]);
            });
        }
        // A p = -(div(eps HbyA) + d eps/dt), A = -div(coef grad): the divergence along z
        // reads the plane above
        part.halo(&mut w.hbya[2]);
        {
            let (eps_f, hbya, plus, deps_dt) = (&w.eps_f, &w.hbya, &self.plus, &w.deps_dt);
            par::fill_range(&mut w.p_rhs, part.own.clone(), |c| {
                let mut div = deps_dt[c];
                for d in 0..3 {
                    let cp = plus[d][c] as usize;
                    div += (eps_f[d][cp] * hbya[d][cp] - eps_f[d][c] * hbya[d][c]) * inv_h[d];
                }
                -div
            });
        }
        self.pressure.relative_tolerance = s.pressure_tolerance;
        let rel = if final_solve { 0.0 } else { s.pressure_relative_tolerance };
        lap.add(&mut timing.pressure_assembly);
        if part.comm.is_some_and(|c| !self.pressure.splits_over(c.size())) {
            // a pressure solve run whole reads all of the right-hand side
            part.gather(&mut w.p_rhs);
        }
        let (it, res, mean) = self.pressure.solve_spread(&w.p_rhs, &mut self.p, rel, part.comm);
        lap.add(&mut timing.pressure_solve);
        report.pressure_iterations.push(it);
        report.pressure_residuals.push(res);
        report.pressure_rhs_mean = report.pressure_rhs_mean.max(mean.abs());
        if !last {
            let (p_prev, alpha_p) = (&w.p_prev, s.pressure_relaxation);
            self.p.par_chunks_mut(par::CHUNK).enumerate().for_each(|(k, part)| {
                for (o, p) in part.iter_mut().enumerate() {
                    let pp = p_prev[k * par::CHUNK + o];
                    *p = pp + alpha_p * (*p - pp);
                }
            });
        }
        for d in 0..3 {
            let (p, minus, ih) = (&self.p, &self.minus[d], inv_h[d]);
            let (hb, eap) = (&w.hbya[d], &w.e_over_ap[d]);
            // e_over_ap and hbya are 0 on wall faces
            par::fill_range(&mut self.u[d], part.own.clone(), |c| {
                hb[c] - eap[c] * ((p[c] - p[minus[c] as usize]) * ih)
            });
            // the next HbyA and convection read the planes next to the slab
            part.halo(&mut self.u[d]);
        }
    }
}

impl FluidSolver for NativeSolver {
    fn grid(&self) -> &Grid {
        &self.grid
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn previous_step(&self) -> Option<f64> {
        (self.steps > 0).then_some(self.dt_old)
    }

    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport {
        self.step(input, dt, None)
    }

    fn momentum(&self) -> Vector3<f64> {
        self.face_momentum()
    }

    fn initialize_void_fraction(&mut self, eps: &[f64]) {
        self.set_void_fraction(eps);
    }

    fn checkpoint(&mut self) -> Result<Vec<u8>, String> {
        let c = NativeCheckpoint {
            u: self.u.clone(),
            u_old: self.u_old.clone(),
            u_old2: self.u_old2.clone(),
            eps: [self.eps.clone(), self.eps_old.clone(), self.eps_old2.clone()],
            p: self.p.clone(),
            time: self.time,
            dt_old: self.dt_old,
            steps: self.steps,
        };
        bincode::serialize(&c).map_err(|e| e.to_string())
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let c = NativeCheckpoint::read(bytes)?;
        if c.p.len() != self.p.len() {
            return Err(format!("checkpoint has {} cells, the scene {}", c.p.len(), self.p.len()));
        }
        let [e0, e1, e2] = c.eps;
        (self.u, self.u_old, self.u_old2, self.eps, self.eps_old, self.eps_old2, self.p) =
            (c.u, c.u_old, c.u_old2, e0, e1, e2, c.p);
        (self.time, self.dt_old, self.steps) = (c.time, c.dt_old, c.steps);
        Ok(())
    }

    fn state(&self) -> FluidState {
        self.state_of(&self.u, &self.p, 0..self.grid.n_cells())
    }
}
