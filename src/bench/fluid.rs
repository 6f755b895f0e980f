//! `foamdem bench fluid`: the native gas solver on a fully periodic box of cells 3.33 d
//! (250 um) wide, the reference gas (rho 1.3 kg/m^3, mu 1.8e-5 Pa s), eps = 1, K = 0, with
//! the reference PIMPLE settings (6 outer, 2 pressure correctors, relaxation 0.6/0.3,
//! BDF2, pressure tolerance 1e-10 relative), from a Taylor-Green-like field of 0.1 m/s
//! amplitude, fixed step at Courant 0.3. scripts/bench-pimplefoam.sh runs the same case.

use crate::fluid::native::spread::SpreadNative;
use crate::fluid::native::{NativeSettings, NativeSolver};
use crate::fluid::{FluidInput, FluidSolver};
use crate::mapping::Grid;
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::time::Instant;

pub const CELL: f64 = 250e-6;
pub const AMPLITUDE: f64 = 0.1;

#[derive(Clone, Debug, serde::Serialize)]
pub struct FluidBenchResult {
    pub benchmark: &'static str,
    pub cells: [usize; 3],
    pub steps: usize,
    pub threads: usize,
    /// processes the run had (`mpirun -np N foamdem bench fluid`)
    pub processes: usize,
    /// processes the step was split over: `processes`, or 1 when the grid has fewer than 2
    /// y-planes per process and every process computed the whole step
    pub split_over_processes: usize,
    pub dt: f64,
    pub seconds_per_step: f64,
    pub microseconds_per_cell_step: f64,
    pub mean_pressure_iterations: f64,
    /// CG iterations per momentum component and outer corrector
    pub mean_momentum_iterations: f64,
    pub max_continuity_error: f64,
    pub kinetic_energy_ratio: f64,
    /// seconds per step in each part of the solver
    pub timing: crate::fluid::native::NativeTiming,
}

/// The initial field, also written by the pimpleFoam script: u = A sin(2 pi y/Ly) cos(2 pi z/Lz),
/// v = A sin(2 pi x/Lx), w = 0 (divergence-free, periodic).
pub fn initial_velocity(d: usize, x: Vector3<f64>, l: Vector3<f64>) -> f64 {
    match d {
        0 => AMPLITUDE * (2.0 * PI * x.y / l.y).sin() * (2.0 * PI * x.z / l.z).cos(),
        1 => AMPLITUDE * (2.0 * PI * x.x / l.x).sin(),
        _ => 0.0,
    }
}

pub fn run(cells: [usize; 3], steps: usize, threads: usize) -> FluidBenchResult {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
    pool.install(|| run_spread(cells, steps, None))
}

/// As `run` on the current rayon pool, or with the step split over the processes of
/// `spread` as a run over processes splits it (`fluid::native::spread::SpreadNative`:
/// along y, on the grid with y and z exchanged); every process returns the same figures
/// but its own timing.
pub fn run_spread(
    cells: [usize; 3],
    steps: usize,
    spread: Option<&dyn crate::parallel::Communicator>,
) -> FluidBenchResult {
    let threads = rayon::current_num_threads();
    let l = Vector3::new(cells[0] as f64 * CELL, cells[1] as f64 * CELL, cells[2] as f64 * CELL);
    let grid = Grid::new(l, cells, [true; 3]);
    let n = grid.n_cells();
    let settings = NativeSettings { gravity: Vector3::zeros(), ..Default::default() };
    let mut gas = match spread {
        None => {
            let mut s = NativeSolver::new(grid, settings);
            s.set_face_velocity(|d, x| initial_velocity(d, x, l));
            Gas::Alone(s)
        }
        Some(comm) => {
            let mut s = SpreadNative::new(grid, settings, comm);
            // the exchanged grid's axis d at x is the box's axis [0, 2, 1][d] at (x, z, y)
            s.solver.set_face_velocity(|d, x| initial_velocity([0, 2, 1][d], Vector3::new(x.x, x.z, x.y), l));
            Gas::Spread(s)
        }
    };
    let ke = |s: &NativeSolver| -> f64 { (0..3).map(|d| s.u[d].iter().map(|v| v * v).sum::<f64>()).sum() };
    let ke0 = ke(gas.solver());
    let (eps, k, src) = (vec![1.0; n], vec![0.0; n], vec![Vector3::zeros(); n]);
    let dt = 0.3 * CELL / AMPLITUDE;
    let mut iterations = 0usize;
    let mut solves = 0usize;
    let (mut m_iterations, mut m_solves) = (0usize, 0usize);
    let mut cont: f64 = 0.0;
    let t0 = Instant::now();
    for _ in 0..steps {
        let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &src };
        let r = match &mut gas {
            Gas::Alone(s) => s.step(&input, dt, None),
            Gas::Spread(s) => s.advance(&input, dt),
        };
        iterations += r.pressure_iterations.iter().sum::<usize>();
        solves += r.pressure_iterations.len();
        m_iterations += r.momentum_iterations.iter().sum::<usize>();
        m_solves += r.momentum_iterations.len();
        cont = cont.max(r.continuity_error);
    }
    let wall = t0.elapsed().as_secs_f64();
    if let (Gas::Spread(s), Some(comm)) = (&mut gas, spread) {
        // a split step leaves each process its own planes
        s.solver.gather_state(comm);
    }
    FluidBenchResult {
        benchmark: "fluid",
        cells,
        steps,
        threads,
        processes: spread.map_or(1, |c| c.size()),
        split_over_processes: match &gas {
            Gas::Spread(s) if s.splits() => spread.map_or(1, |c| c.size()),
            _ => 1,
        },
        dt,
        seconds_per_step: wall / steps as f64,
        microseconds_per_cell_step: wall * 1e6 / (steps * n) as f64,
        mean_pressure_iterations: iterations as f64 / solves.max(1) as f64,
        mean_momentum_iterations: m_iterations as f64 / m_solves.max(1) as f64,
        max_continuity_error: cont,
        kinetic_energy_ratio: ke(gas.solver()) / ke0,
        timing: gas.solver().timing.scaled(1.0 / steps as f64),
    }
}

/// The solver alone, or split over processes as a run splits it.
enum Gas<'c> {
    Alone(NativeSolver),
    Spread(SpreadNative<'c>),
}

impl Gas<'_> {
    fn solver(&self) -> &NativeSolver {
        match self {
            Gas::Alone(s) => s,
            Gas::Spread(s) => &s.solver,
        }
    }
}
