//! The OpenFOAM co-simulation against the native solver, and its failure handling.
//! Needs the solver built by scripts/install-openfoam.sh; scripts/test builds it and sets
//! FOAMDEM_REQUIRE_OPENFOAM=1, so there a missing solver fails the suite instead of
//! skipping these tests.

use foamdem::coupling::coupled::{mixture_density, CoupledSimulation, CouplingMode};
use foamdem::dem::{ContactParams, Dem, Domain, Particles};
use foamdem::drag::{self, DragLaw, Fluid};
use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::openfoam::exchange::Transport;
use foamdem::fluid::openfoam::{find_installation, OpenFoamOptions, OpenFoamSolver};
use foamdem::fluid::{FluidInput, FluidSolver};
use foamdem::mapping::{Grid, Quartic};
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::path::Path;
use std::time::Duration;

const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
const D: f64 = 75e-6;
const RHO_P: f64 = 1500.0;

/// The installation, or None (test skipped) unless FOAMDEM_REQUIRE_OPENFOAM is set.
fn installed() -> Option<foamdem::fluid::openfoam::Installation> {
    match find_installation() {
        Ok(i) => Some(i),
        Err(e) if std::env::var_os("FOAMDEM_REQUIRE_OPENFOAM").is_some() => panic!("{e}"),
        Err(e) => {
            eprintln!("SKIPPED (OpenFOAM): {e}");
            None
        }
    }
}

fn openfoam(grid: &Grid, settings: &NativeSettings, dir: &Path, transport: Transport) -> OpenFoamSolver {
    let o = OpenFoamOptions {
        transport,
        case_dir: dir.to_path_buf(),
        timeout: Duration::from_secs(60),
        write_interval: 1e9,
        installation: installed().unwrap(),
    };
    OpenFoamSolver::new(grid.clone(), settings.clone(), o).unwrap()
}

/// Uniform eps = 0.8 and K, and a force S_y that varies with x and z only (so it is
/// divergence-free and the pressure stays zero): both solvers integrate
/// d(eps u)/dt = S - K u + div(eps mu grad u) from rest. The pattern differs in every cell,
/// so a different cell numbering on the OpenFOAM side could not agree: per-cell velocities
/// agree to 1e-6 of the Darcy velocity S/K, and the steady state is S/K with viscous
/// smoothing.
#[test]
fn cell_order_and_darcy_flow_match_the_native_solver() {
    let Some(_) = installed() else { return };
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [6usize, 4, 5];
    let grid = Grid::new(Vector3::new(6.0 * h, 4.0 * h, 5.0 * h), cells, [true; 3]);
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity: Vector3::zeros(),
        ..Default::default()
    };
    let n = grid.n_cells();
    let eps = vec![0.8; n];
    let k = vec![2000.0; n];
    let mut s = vec![Vector3::zeros(); n];
    for kk in 0..cells[2] {
        for j in 0..cells[1] {
            for i in 0..cells[0] {
                // distinct per (i, k): a permutation of cells would show
                s[grid.index(i, j, kk)] = Vector3::new(0.0, 100.0 + 10.0 * i as f64 + 37.0 * kk as f64, 0.0);
            }
        }
    }
    let mut native = NativeSolver::new(grid.clone(), settings.clone());
    let mut of = openfoam(&grid, &settings, &dir.path().join("case"), Transport::File);
    native.initialize_void_fraction(&eps);
    of.initialize_void_fraction(&eps);
    let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &s };
    let dt = 2e-4;
    let mut worst = 0.0f64;
    for step in 0..60 {
        let a = native.advance(&input, dt);
        let b = of.advance(&input, dt);
        assert!(b.failure.is_none(), "{:?}", b.failure);
        let (ua, ub) = (native.state().velocity, of.state().velocity);
        for c in 0..n {
            let scale = s[c].y / k[c];
            worst = worst.max((ua[c] - ub[c]).norm() / scale);
        }
        if step == 59 {
            println!(
                "native continuity {:.2e}, OpenFOAM {:.2e}; worst per-cell difference {worst:.2e} of S/K",
                a.continuity_error, b.continuity_error
            );
            // after 60 steps (24 relaxation times eps rho_f / K) the flow is steady; the
            // viscous term only moves momentum between cells, so the mean velocity is
            // mean(S)/K exactly
            let mean_u = ub.iter().map(|u| u.y).sum::<f64>() / n as f64;
            let mean_darcy = s.iter().map(|f| f.y).sum::<f64>() / n as f64 / k[0];
            println!("mean u_y {mean_u:.12} vs mean S/K {mean_darcy:.12}");
            assert!((mean_u - mean_darcy).abs() < 1e-9 * mean_darcy);
        }
    }
    assert!(worst < 1e-6, "per-cell difference {worst:.3e} of S/K");
}
