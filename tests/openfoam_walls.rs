//! foamdemFoam with no-slip walls against the native solver and the analytic solutions of
//! tests/fluid_walls.rs: plane Poiseuille, Brinkman flow between walls, gas at rest under
//! gravity towards a wall, and the closed settling column of scenes/settling_column.toml.
//! Needs the solver built by scripts/install-openfoam.sh (the tests are #[ignore]d;
//! scripts/test runs them with `--ignored`).

use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::openfoam::exchange::Transport;
use foamdem::fluid::openfoam::OpenFoamSolver;
use foamdem::fluid::{FluidInput, FluidSolver, FluidState};
use foamdem::mapping::Grid;
mod common;
use common::installed;
use nalgebra::Vector3;
use std::path::Path;

fn openfoam(grid: &Grid, settings: &NativeSettings, dir: &Path) -> OpenFoamSolver {
    common::openfoam_solver(grid, settings, dir, Transport::Shm, Default::default())
}

/// `steps` steps of `dt` on frozen fields; the continuity error (relative to the flux
/// through the faces) checked when there is a flow to measure it against.
fn steady(solver: &mut dyn FluidSolver, eps: &[f64], k: &[f64], steps: usize, dt: f64, flow: bool) -> FluidState {
    solver.initialize_void_fraction(eps);
    let src = vec![Vector3::zeros(); eps.len()];
    for step in 0..steps {
        let r = solver.advance(&FluidInput { void_fraction: eps, implicit: k, explicit: &src }, dt);
        assert!(r.failure.is_none(), "{:?}", r.failure);
        assert!(!flow || r.continuity_error < 1e-8, "step {step}: continuity {}", r.continuity_error);
    }
    solver.state()
}

/// Walls on x (periodic y, z), the flow along y driven by an imposed mean pressure gradient
/// G (the body force a periodic axis allows), uniform K: the profile u_y(x) of one column of
/// cells from both solvers, and the native solver's.
fn channel(dir: &Path, n: usize, nu: f64, drive: f64, k: f64) -> (Vec<f64>, Vec<f64>) {
    let w = 1.0;
    let grid = Grid::new(Vector3::new(w, 0.25, 0.25), [n, 4, 4], [false, true, true]);
    let settings = NativeSettings {
        density: 1.0,
        viscosity: nu,
        gravity: Vector3::zeros(),
        mean_pressure_gradient: Vector3::new(0.0, -drive, 0.0),
        ..Default::default()
    };
    let cells = grid.n_cells();
    let (eps, kk) = (vec![1.0; cells], vec![k; cells]);
    // large steps to the steady state: foamdemFoam iterates the viscous coupling of its face
    // equation within the PIMPLE passes instead of solving it implicitly, so at a viscous
    // number nu dt / h^2 of 200 (32 cells) it needs about 1000 steps where the native
    // solver needs 200 (in a CFD-DEM box the number is below 0.1)
    let dt = 0.2 * w * w / nu;
    let native = steady(&mut NativeSolver::new(grid.clone(), settings.clone()), &eps, &kk, 200, dt, true);
    let dir = dir.join(format!("channel{n}_{k}"));
    let of = steady(&mut openfoam(&grid, &settings, &dir), &eps, &kk, 1000, dt, true);
    let column = |s: &FluidState| (0..n).map(|i| s.velocity[grid.index(i, 0, 0)].y).collect::<Vec<f64>>();
    // nothing moves across the walls or spanwise
    for s in [&native, &of] {
        let m = s.velocity.iter().map(|u| u.x.abs().max(u.z.abs())).fold(0.0, f64::max);
        assert!(m < 1e-9 * drive / nu, "cross-flow {m:.3e}");
    }
    (column(&native), column(&of))
}

/// u = G/(2 mu) x (W - x). The native solver's wall treatment gives the parabola plus
/// exactly G h^2 / (8 mu) (tests/fluid_walls.rs shows the arithmetic); foamdemFoam takes the
/// viscous term on the cell velocities and interpolates it to the faces, so its wall error
/// is its own: both must fall at second order, and they must agree to within that error.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn plane_poiseuille_between_walls_matches_the_native_solver() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let (nu, drive) = (0.1, 1.0);
    let peak = drive / (8.0 * nu);
    let mut errors = vec![];
    for n in [8usize, 16, 32] {
        let (native, of) = channel(dir.path(), n, nu, drive, 0.0);
        let h = 1.0 / n as f64;
        let exact = |i: usize| {
            let x = (i as f64 + 0.5) * h;
            drive / (2.0 * nu) * x * (1.0 - x)
        };
        let err_of = (0..n).map(|i| (of[i] - exact(i)).abs()).fold(0.0, f64::max) / peak;
        let err_native = (0..n).map(|i| (native[i] - exact(i)).abs()).fold(0.0, f64::max) / peak;
        let diff = (0..n).map(|i| (of[i] - native[i]).abs()).fold(0.0, f64::max) / peak;
        println!(
            "n = {n}: max error of the peak: OpenFOAM {err_of:.4e}, native {err_native:.4e} (= (h/W)^2 = {:.4e}); \
             difference {diff:.4e}",
            h * h
        );
        assert!(diff <= 2.0 * h * h, "n = {n}: the solvers differ by {diff:.3e} of the peak");
        errors.push(err_of);
    }
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(order > 1.8, "OpenFOAM's observed order {order:.2}");
    }
}

/// mu u'' - K u + G = 0 between no-slip walls: u = (G / K) (1 - cosh(lambda (x - W/2)) /
/// cosh(lambda W / 2)), lambda = sqrt(K / mu), boundary layers of a tenth of the width.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn brinkman_flow_between_walls_matches_the_native_solver() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let (nu, drive) = (0.01, 1.0);
    let lambda = 10.0;
    let k = lambda * lambda * nu;
    let exact = |x: f64| drive / k * (1.0 - (lambda * (x - 0.5)).cosh() / (0.5 * lambda).cosh());
    let mut errors = vec![];
    for n in [32usize, 64] {
        let (native, of) = channel(dir.path(), n, nu, drive, k);
        let h = 1.0 / n as f64;
        let err = (0..n).map(|i| (of[i] - exact((i as f64 + 0.5) * h)).abs()).fold(0.0, f64::max) / (drive / k);
        let diff = (0..n).map(|i| (of[i] - native[i]).abs()).fold(0.0, f64::max) / (drive / k);
        println!("n = {n}: OpenFOAM max error {err:.4e} of G/K, difference from native {diff:.4e}");
        errors.push((err, diff));
    }
    // the native solver's error at 64 cells is the same 2.7e-3 (lambda h = 0.16)
    assert!(errors[1].0 < 4e-3, "error at 64 cells {:?}", errors[1]);
    assert!(errors[0].1 < 1e-5 && errors[1].1 < 1e-5, "the solvers differ by {errors:?}");
    let order = (errors[0].0 / errors[1].0).log2();
    assert!(order > 1.5, "observed order {order:.2}");
}

/// Gravity towards a wall, eps and K varying along it, with and without the mixture-weight
/// split: the gas stays at rest and the reported gradient is rho g in every cell, the cells
/// next to the walls included (a zero-gradient wall value in a Gauss gradient would halve
/// the one-sided part there).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn gas_at_rest_under_gravity_between_walls_in_openfoam() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    for mixture in [None, Some(40.0)] {
        let (grid, settings, eps, kk) = common::resting_gas_between_walls(mixture);
        let g = settings.gravity;
        let dir = dir.path().join(format!("rest{}", mixture.is_some()));
        // at rest the flux is zero and the relative continuity error has no scale: the speed
        // check below is the test of continuity and momentum together
        let st = steady(&mut openfoam(&grid, &settings, &dir), &eps, &kk, 5, 1e-3, false);
        let umax = st.velocity.iter().map(|u| u.norm()).fold(0.0, f64::max);
        let scale = (1.3 - mixture.unwrap_or(1.3)).abs().max(1.3) / 1.3 * 9.81 * 1e-3;
        println!("rho_mix {mixture:?}: largest gas speed {umax:.3e} m/s = {:.3e} of a step's free fall", umax / scale);
        assert!(umax < 1e-7 * scale, "gas moved: {umax:.3e} m/s ({mixture:?})");
        let worst = st.pressure_gradient.iter().map(|gp| (gp - g * 1.3).norm()).fold(0.0, f64::max);
        println!("  worst |grad p - rho g| {worst:.3e} Pa/m of {:.3e}", 9.81 * 1.3);
        assert!(worst < 1e-6 * 9.81 * 40.0, "grad p differs from rho g by {worst:.3e} Pa/m ({mixture:?})");
    }
}

/// The closed settling column (scenes/settling_column.toml: walls on y, 20 x 200 x 20 d,
/// four-way, <phi> 0.05) from one initial state with both solvers: the slip histories agree
/// within 2% over 0.3 t* (the particles fall from rest and the gas returns upwards).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn closed_settling_column_agrees_with_the_native_solver() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/settling_column.toml"));
    let text = std::fs::read_to_string(path).unwrap();
    let sets = [
        "time.duration_tstar=0.3".to_string(),
        format!("output.directory=\"{}\"", dir.path().display()),
        "output.vtk_interval=1.0".into(),
        "coupling.fluid_solver=\"openfoam\"".into(),
        "coupling.exchange=\"shm\"".into(),
    ];
    let s = foamdem::scene::from_str(&text, path, &sets).unwrap();
    let r = foamdem::pipeline::compare::compare(&s, 0.005, None, false).unwrap();
    println!("{r}");
    assert!(r.rows.len() >= 5, "{} rows", r.rows.len());
    assert!(r.max_slip_difference < 0.02, "slip histories differ by {:.2}%", 100.0 * r.max_slip_difference);
}
