#![allow(clippy::needless_range_loop)]
//! The native gas solver with no-slip walls: plane Poiseuille flow (with the exact discrete
//! error of the half-cell wall treatment), Brinkman flow through a uniform K between walls,
//! a fluid at rest under gravity against a wall with non-uniform eps and K, and the flux a
//! moving void fraction drives against a wall.

mod common;

use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::{FluidInput, FluidSolver};
use foamdem::mapping::Grid;
use nalgebra::Vector3;
use std::f64::consts::PI;

fn settings(nu: f64, gravity: Vector3<f64>) -> NativeSettings {
    NativeSettings { density: 1.0, viscosity: nu, gravity, ..Default::default() }
}

/// Steady state between walls on x (periodic y, z) driven by a body force g along y:
/// many large implicit steps (the slowest mode decays as exp(-nu pi^2 t / W^2)).
fn steady_channel(n: usize, nu: f64, g: f64, k: f64) -> (NativeSolver, Vec<f64>) {
    let w = 1.0;
    let grid = Grid::new(Vector3::new(w, 0.25, 0.25), [n, 4, 4], [false, true, true]);
    let cells = grid.n_cells();
    let mut s = NativeSolver::new(grid.clone(), settings(nu, Vector3::new(0.0, g, 0.0)));
    let eps = vec![1.0; cells];
    let kk = vec![k; cells];
    let src = vec![Vector3::zeros(); cells];
    let dt = 0.2 * w * w / nu;
    for _ in 0..200 {
        let r = s.advance(&FluidInput { void_fraction: &eps, implicit: &kk, explicit: &src }, dt);
        assert!(r.continuity_error < 1e-10, "continuity {}", r.continuity_error);
    }
    // the profile u_y(x) on the cells of the first y-z column
    let profile = (0..n).map(|i| s.u[1][grid.index(i, 0, 0)]).collect();
    (s, profile)
}

/// u = g/(2 nu) x (W - x). With nodes half a cell from the walls and the mirrored ghost
/// node u_ghost = -u_0, the interior rows (nu (u_{i+1} - 2 u_i + u_{i-1}) / h^2 + g = 0) are
/// exact for a parabola, while the wall row nu (u_1 - 3 u_0) / h^2 + g = 0 misses it by
/// g/4: u_1 - 3 u_0 = -(3/4) g h^2 / nu for the parabola. A constant c added to every node
/// leaves the interior rows alone and changes the wall row by -2 c nu / h^2, so the discrete
/// solution is the parabola plus c = g h^2 / (8 nu): an error of exactly (h/W)^2 of the peak
/// g W^2 / (8 nu), second order.
#[test]
fn plane_poiseuille_is_the_parabola_plus_the_known_wall_error() {
    let (nu, g) = (0.1, 1.0);
    let peak = g / (8.0 * nu);
    let mut errors = Vec::new();
    for n in [8usize, 16, 32] {
        let (s, profile) = steady_channel(n, nu, g, 0.0);
        let h = 1.0 / n as f64;
        let offset = g * h * h / (8.0 * nu);
        let mut max_err: f64 = 0.0;
        for (i, u) in profile.iter().enumerate() {
            let x = (i as f64 + 0.5) * h;
            let exact = g / (2.0 * nu) * x * (1.0 - x);
            assert!(
                (u - exact - offset).abs() < 1e-9 * peak,
                "n = {n}, cell {i}: u = {u}, parabola + g h^2/(8 nu) = {}",
                exact + offset
            );
            max_err = max_err.max((u - exact).abs());
        }
        // wall-normal and spanwise velocity stay zero
        for d in [0, 2] {
            let m = s.u[d].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(m < 1e-12 * peak, "component {d}: {m}");
        }
        println!(
            "n = {n}: max error {max_err:.4e} = {:.4e} of the peak (expected (1/n)^2 = {:.4e})",
            max_err / peak,
            h * h
        );
        errors.push(max_err);
    }
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((order - 2.0).abs() < 0.01, "observed order {order}");
    }
}

/// mu u'' - K u + rho g = 0 between no-slip walls at x = 0, W:
/// u = (rho g / K) (1 - cosh(lambda (x - W/2)) / cosh(lambda W / 2)), lambda = sqrt(K / mu).
#[test]
fn brinkman_flow_between_walls_converges_at_second_order() {
    let (nu, g) = (0.01, 1.0);
    let lambda = 10.0; // boundary layers of a tenth of the width
    let k = lambda * lambda * nu;
    let exact = |x: f64| g / k * (1.0 - (lambda * (x - 0.5)).cosh() / (0.5 * lambda).cosh());
    let mut errors = Vec::new();
    for n in [32usize, 64, 128] {
        let (_, profile) = steady_channel(n, nu, g, k);
        let h = 1.0 / n as f64;
        let err =
            profile.iter().enumerate().map(|(i, u)| (u - exact((i as f64 + 0.5) * h)).abs()).fold(0.0f64, f64::max);
        println!("n = {n}: max error {err:.4e} of the core velocity g/K = {:.4e}", g / k);
        errors.push(err / (g / k));
    }
    // lambda h = 0.31, 0.16, 0.08: the order approaches 2 from below as the layers resolve
    assert!(errors[2] < 1e-3, "error at 128 cells {}", errors[2]);
    let orders = [(errors[0] / errors[1]).log2(), (errors[1] / errors[2]).log2()];
    println!("observed orders {orders:?}");
    assert!(orders[1] > orders[0] && (1.85..2.1).contains(&orders[1]), "observed orders {orders:?}");
}

/// Gravity towards a wall, eps and K varying along it: the gas stays at rest and carries
/// the hydrostatic gradient grad p = rho g exactly (-eps grad p + eps rho g = 0 on every
/// face), in the cell-centred pressure gradient next to the walls too; the same with the
/// mixture-weight split, which only moves rho_mix g from p_dyn into the reported gradient.
#[test]
fn gas_at_rest_under_gravity_between_walls() {
    for mixture in [None, Some(40.0)] {
        let (grid, settings, eps, kk) = common::resting_gas_between_walls(mixture);
        let (g, n) = (settings.gravity, grid.n_cells());
        let mut s = NativeSolver::new(grid.clone(), settings);
        s.set_void_fraction(&eps);
        let src = vec![Vector3::zeros(); n];
        for _ in 0..5 {
            let r = s.advance(&FluidInput { void_fraction: &eps, implicit: &kk, explicit: &src }, 1e-3);
            // the flux scale here is the body-force flux the predictor gave before the projection
            assert!(r.continuity_error < 1e-8, "continuity {}", r.continuity_error);
        }
        let umax = (0..3).map(|d| s.u[d].iter().fold(0.0f64, |m, v| m.max(v.abs()))).fold(0.0, f64::max);
        // the scale: the speed the unbalanced body force (rho - rho_mix) g would give in one
        // step; the pressure solve removes it to its tolerance
        let scale = (1.3 - mixture.unwrap_or(0.0)).abs() / 1.3 * 9.81 * 1e-3;
        println!(
            "rho_mix {mixture:?}: largest gas speed {umax:.3e} m/s = {:.3e} of the free-fall speed of a step",
            umax / scale
        );
        assert!(umax < 1e-7 * scale, "gas moved: {umax:.3e} m/s ({mixture:?})");
        // p_dyn carries (rho - rho_mix) g: its solve tolerance is relative to that
        let p_dyn_gradient = 9.81 * (1.3 - mixture.unwrap_or(0.0)).abs().max(1.3);
        let st = s.state();
        for c in 0..n {
            let e = (st.pressure_gradient[c] - g * 1.3).norm();
            assert!(e < 1e-8 * p_dyn_gradient, "cell {c}: grad p {:?}, rho g {:?}", st.pressure_gradient[c], g * 1.3);
        }
    }
}

/// A void fraction that oscillates along x between walls (total eps constant):
/// continuity fixes the face flux, eps_f u_f (x_i) = -h sum_{cells < i} d eps / dt (zero
/// at the wall), independently of viscosity and pressure. Checks the wall faces, the
/// first-step Euler and the later BDF2 d(eps)/dt against that sum (the largest flux is
/// h sum 0.1 * 5 |cos(2 pi x)| ~ 5e-3 here).
#[test]
fn moving_void_fraction_drives_the_flux_continuity_asks_for() {
    let nx = 16;
    let grid = Grid::new(Vector3::new(1.0, 0.25, 0.25), [nx, 4, 4], [false, true, true]);
    let n = grid.n_cells();
    let mut s = NativeSolver::new(grid.clone(), settings(0.05, Vector3::zeros()));
    let field = |t: f64| -> Vec<f64> {
        (0..n)
            .map(|c| {
                let i = c % nx;
                let x = (i as f64 + 0.5) / nx as f64;
                0.8 + 0.1 * (2.0 * PI * x).cos() * (5.0 * t).cos()
            })
            .collect()
    };
    s.set_void_fraction(&field(0.0));
    let kk = vec![2.0; n];
    let src = vec![Vector3::zeros(); n];
    let dt = 0.01;
    let (mut e2, mut e1) = (field(0.0), field(0.0));
    for step in 1..=30 {
        let e0 = field(step as f64 * dt);
        let r = s.advance(&FluidInput { void_fraction: &e0, implicit: &kk, explicit: &src }, dt);
        assert!(r.continuity_error < 1e-9, "step {step}: continuity {}", r.continuity_error);
        // the solver's d(eps)/dt: Euler on the first step, BDF2 with a constant step after
        let deps: Vec<f64> = (0..n)
            .map(|c| if step == 1 { (e0[c] - e1[c]) / dt } else { (1.5 * e0[c] - 2.0 * e1[c] + 0.5 * e2[c]) / dt })
            .collect();
        let h = 1.0 / nx as f64;
        let mut flux = 0.0;
        for i in 0..nx {
            let c = grid.index(i, 1, 2);
            let eps_f = if i == 0 { 1.0 } else { 0.5 * (e0[c] + e0[grid.index(i - 1, 1, 2)]) };
            let u = s.u[0][c];
            // to the solver tolerance: the y and z components carry ~1e-10 m/s of
            // non-final-corrector noise, whose divergence moves the x flux by as much
            assert!(
                (eps_f * u - flux).abs() < 1e-6 * 5e-3,
                "step {step}, face {i}: eps u = {:.6e}, -h sum deps/dt = {flux:.6e}",
                eps_f * u
            );
            flux -= h * deps[c];
        }
        assert!(flux.abs() < 1e-12, "total eps not conserved: {flux}");
        (e2, e1) = (e1, e0);
    }
}

/// The solver's parallel stencils, sums and smoother give bitwise the same state for any
/// thread count, with and without walls, on a grid large enough (16 x 32 x 16) for every
/// parallel path to be taken; non-uniform eps, K and S.
#[test]
fn identical_for_any_thread_count() {
    for periodic in [[true; 3], [true, false, true]] {
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
                let grid = Grid::new(Vector3::new(4e-3, 8e-3, 4e-3), [16, 32, 16], periodic);
                let n = grid.n_cells();
                let mut s = NativeSolver::new(
                    grid.clone(),
                    NativeSettings { mixture_density: Some(20.0), ..NativeSettings::default() },
                );
                s.set_face_velocity(|d, x| if d == 0 { 0.05 * (2000.0 * x.y).sin() } else { 0.0 });
                let eps: Vec<f64> = (0..n).map(|c| 0.8 + 0.15 * ((c as f64) * 0.37).sin()).collect();
                let k: Vec<f64> = (0..n).map(|c| 1e3 * (1.0 + ((c as f64) * 0.11).cos())).collect();
                let src: Vec<Vector3<f64>> =
                    (0..n).map(|c| Vector3::new(0.0, 50.0 * ((c as f64) * 0.05).sin(), 0.0)).collect();
                s.set_void_fraction(&eps);
                for _ in 0..3 {
                    s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, 5e-4);
                }
                (s.u.clone(), s.p.clone())
            })
        };
        let (u1, p1) = run(1);
        let (u3, p3) = run(3);
        for d in 0..3 {
            assert!(u1[d].iter().zip(&u3[d]).all(|(a, b)| a.to_bits() == b.to_bits()), "{periodic:?}: u[{d}] differs");
        }
        assert!(p1.iter().zip(&p3).all(|(a, b)| a.to_bits() == b.to_bits()), "{periodic:?}: p differs");
        assert!(u1[0].iter().any(|v| v.abs() > 1e-6), "the test must move the gas");
    }
}
