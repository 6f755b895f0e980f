#![allow(clippy::needless_range_loop)]
//! Verification of the native gas solver: Taylor-Green vortex (decay rate, orders in space
//! and time), Darcy flow, continuity, momentum balance, manufactured solution.

use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::{FluidInput, FluidSolver};
use foamdem::mapping::Grid;
use nalgebra::Vector3;
use std::f64::consts::PI;

fn unit_settings(nu: f64) -> NativeSettings {
    NativeSettings { density: 1.0, viscosity: nu, gravity: Vector3::zeros(), ..Default::default() }
}

struct Tgv {
    solver: NativeSolver,
    eps: Vec<f64>,
    k: Vec<f64>,
    s: Vec<Vector3<f64>>,
}

/// 2-D Taylor-Green vortex u = sin x cos y, v = -cos x sin y in a 2 pi periodic box
/// (exact Navier-Stokes solution decaying as e^(-2 nu t); kinetic energy as e^(-4 nu t)).
fn tgv(n: [usize; 3], nu: f64, bdf2: bool) -> Tgv {
    let l = 2.0 * PI;
    let grid = Grid::new(Vector3::new(l, l, l * n[2] as f64 / n[0] as f64), n, [true; 3]);
    let cells = grid.n_cells();
    let mut solver = NativeSolver::new(grid, NativeSettings { bdf2, ..unit_settings(nu) });
    solver.set_face_velocity(|d, x| match d {
        0 => x.x.sin() * x.y.cos(),
        1 => -x.x.cos() * x.y.sin(),
        _ => 0.0,
    });
    Tgv { solver, eps: vec![1.0; cells], k: vec![0.0; cells], s: vec![Vector3::zeros(); cells] }
}

fn run(t: &mut Tgv, dt: f64, steps: usize) -> Vec<foamdem::fluid::StepReport> {
    (0..steps)
        .map(|_| t.solver.advance(&FluidInput { void_fraction: &t.eps, implicit: &t.k, explicit: &t.s }, dt))
        .collect()
}

fn kinetic_energy(s: &NativeSolver) -> f64 {
    (0..3).map(|d| s.u[d].iter().map(|v| v * v).sum::<f64>()).sum::<f64>() * 0.5
}

/// max face error against the exact solution at time t
fn tgv_error(s: &NativeSolver, nu: f64, t: f64) -> f64 {
    let g = s.grid().clone();
    let decay = (-2.0 * nu * t).exp();
    let mut err: f64 = 0.0;
    for k in 0..g.dims[2] {
        for j in 0..g.dims[1] {
            for i in 0..g.dims[0] {
                let c = g.index(i, j, k);
                let xc = g.centre(i, j, k);
                let xu = xc - Vector3::new(0.5 * g.cell.x, 0.0, 0.0);
                let xv = xc - Vector3::new(0.0, 0.5 * g.cell.y, 0.0);
                err = err.max((s.u[0][c] - xu.x.sin() * xu.y.cos() * decay).abs());
                err = err.max((s.u[1][c] + xv.x.cos() * xv.y.sin() * decay).abs());
            }
        }
    }
    err
}

#[test]
fn taylor_green_decay_rate_at_32_cubed() {
    let nu = 0.05;
    let mut t = tgv([32, 32, 32], nu, true);
    let e0 = kinetic_energy(&t.solver);
    let (dt, steps) = (0.02, 50);
    let reports = run(&mut t, dt, steps);
    let rate = -(kinetic_energy(&t.solver) / e0).ln() / (dt * steps as f64);
    let exact = 4.0 * nu;
    println!("decay rate {rate:.6} vs {exact:.6} ({:+.3}%)", 100.0 * (rate - exact) / exact);
    println!("pressure iterations per solve: {:?}", &reports.last().unwrap().pressure_iterations);
    assert!((rate - exact).abs() < 0.01 * exact);
    for r in &reports {
        assert!(r.continuity_error < 1e-8, "continuity {}", r.continuity_error);
    }
}

#[test]
fn taylor_green_second_order_in_space() {
    let nu = 0.05;
    let t_end = 0.5;
    let errs: Vec<f64> = [8usize, 16, 32]
        .iter()
        .map(|&n| {
            let mut t = tgv([n, n, 2], nu, true);
            let dt = 0.005;
            run(&mut t, dt, (t_end / dt) as usize);
            tgv_error(&t.solver, nu, t_end)
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        println!("space: errors {:.3e} -> {:.3e}, order {order:.3}", w[0], w[1]);
        assert!((order - 2.0).abs() < 0.2, "order {order}");
    }
}

#[test]
fn taylor_green_second_order_in_time() {
    // strong viscous decay (e^-2 over the run) so the temporal error dominates
    let nu = 1.0;
    let t_end = 1.0;
    let solve = |dt: f64| {
        let mut t = tgv([16, 16, 2], nu, true);
        run(&mut t, dt, (t_end / dt).round() as usize);
        t.solver
    };
    let reference = solve(0.0025);
    let errs: Vec<f64> = [0.04, 0.02, 0.01]
        .iter()
        .map(|&dt| {
            let s = solve(dt);
            (0..2)
                .map(|d| s.u[d].iter().zip(&reference.u[d]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max))
                .fold(0.0, f64::max)
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        println!("time: errors {:.3e} -> {:.3e}, order {order:.3}", w[0], w[1]);
    }
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((order - 2.0).abs() < 0.25, "order {order}");
    }
}

/// Uniform K and a uniform body force S: the steady interstitial velocity is S/K
/// (Darcy), independent of eps, to solver tolerance.
#[test]
fn darcy_velocity_is_force_over_k() {
    let grid = Grid::new(Vector3::new(1.0, 2.0, 1.0), [8, 16, 8], [true; 3]);
    let n = grid.n_cells();
    let mut s = NativeSolver::new(grid, unit_settings(0.01));
    let eps = vec![0.6; n];
    s.set_void_fraction(&eps);
    let k = vec![10.0; n];
    let src = vec![Vector3::new(0.0, 5.0, 1.0); n];
    for _ in 0..150 {
        s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, 0.05);
    }
    let st = s.state();
    for u in &st.velocity {
        assert!((u - Vector3::new(0.0, 0.5, 0.1)).norm() < 1e-9, "{u:?}");
    }
}

/// A void-fraction wave moving through the box: div(eps u) + d eps/dt = 0 to 1e-8 of the
/// flux scale after every step, with the d(eps)/dt term in the pressure equation.
#[test]
fn continuity_with_moving_void_fraction() {
    let l = 2.0 * PI;
    let grid = Grid::new(Vector3::new(l, l, l / 4.0), [16, 16, 4], [true; 3]);
    let n = grid.n_cells();
    let g = grid.clone();
    let mut s = NativeSolver::new(grid, unit_settings(0.05));
    let eps_at = |t: f64| -> Vec<f64> {
        (0..n)
            .map(|c| {
                let (i, j) = (c % 16, (c / 16) % 16);
                let x = g.centre(i, j, 0);
                0.7 + 0.1 * (x.x - 0.5 * t).sin() * x.y.cos()
            })
            .collect()
    };
    s.set_void_fraction(&eps_at(0.0));
    s.set_face_velocity(|d, x| if d == 1 { 0.2 * x.x.sin() } else { 0.0 });
    let k = vec![1.0; n];
    let src = vec![Vector3::zeros(); n];
    let dt = 0.05;
    for step in 1..=40 {
        let eps = eps_at(step as f64 * dt);
        let r = s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, dt);
        assert!(r.continuity_error < 1e-8, "step {step}: continuity error {}", r.continuity_error);
    }
}

/// Uniform eps and K, an arbitrary source field: the discrete change of fluid momentum
/// equals the integrated coupling force sum (S - K u) V to round-off (convection,
/// viscous and pressure fluxes telescope on the staggered grid).
#[test]
fn momentum_balance_to_round_off() {
    let grid = Grid::new(Vector3::new(1.0, 2.0, 1.0), [8, 16, 8], [true; 3]);
    let n = grid.n_cells();
    let vol = grid.cell_volume();
    let g = grid.clone();
    let mut s = NativeSolver::new(grid, unit_settings(0.02));
    let eps = vec![0.8; n];
    s.set_void_fraction(&eps);
    s.set_face_velocity(|d, x| {
        [0.3 * (2.0 * PI * x.y).sin(), 0.2 * (2.0 * PI * x.z).cos(), 0.1 * (2.0 * PI * x.x).sin()][d]
    });
    let k = vec![3.0; n];
    let src: Vec<Vector3<f64>> = (0..n)
        .map(|c| {
            let x = g.centre(c % 8, (c / 8) % 16, c / 128);
            Vector3::new((6.0 * x.y).sin(), 1.0 + (3.0 * x.x).cos(), (5.0 * x.z).sin() * x.x)
        })
        .collect();
    let dt = 0.01;
    let mut p_prev = s.face_momentum();
    // the first step is Euler: rho eps (u1 - u0)/dt summed = sum (S - K u1) V
    for step in 0..5 {
        let before = s.face_momentum();
        s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, dt);
        let after = s.face_momentum();
        // coupling force on the faces: S_f - K_f u_f (S and K face-averaged)
        let mut force: Vector3<f64> = Vector3::zeros();
        for d in 0..3 {
            for c in 0..n {
                let m = [
                    c - c % 8 + (c % 8 + 7) % 8,
                    (c / 128) * 128 + ((c / 8 % 16 + 15) % 16) * 8 + c % 8,
                    (c + n - 128) % n,
                ][d];
                force[d] += (0.5 * (src[c][d] + src[m][d]) - 3.0 * s.u[d][c]) * vol;
            }
        }
        let rate = if step == 0 { (after - before) / dt } else { (after * 1.5 - before * 2.0 + p_prev * 0.5) / dt };
        let scale = force.norm().max(1e-300);
        println!("step {step}: d(momentum)/dt {rate:?} vs force {force:?}");
        assert!((rate - force).norm() < 1e-10 * scale + 1e-12, "step {step}");
        p_prev = before;
    }
}

/// Manufactured steady solution with spatially varying eps and K:
/// eps u = (sin x cos y, -cos x sin y) (so div(eps u) = 0), eps = 0.7 + 0.2 sin x sin y,
/// K = 5 (1 + 0.5 cos x), p = 0.3 cos x cos y. The source S that makes it exact,
/// S = rho div(eps u u) - div(eps mu grad u) + eps grad p + K u, is evaluated from the exact
/// fields by fine central differences (step 1e-4, error ~1e-8). Face velocities must
/// converge at second order.
#[test]
fn manufactured_solution_second_order() {
    let (rho, mu) = (1.0, 0.05);
    let eps_f = |x: f64, y: f64| 0.7 + 0.2 * x.sin() * y.sin();
    let k_f = |x: f64, _y: f64| 5.0 * (1.0 + 0.5 * x.cos());
    let p_f = |x: f64, y: f64| 0.3 * x.cos() * y.cos();
    let u_f = |x: f64, y: f64| [x.sin() * y.cos() / eps_f(x, y), -x.cos() * y.sin() / eps_f(x, y)];
    let h = 1e-4;
    let dx = |f: &dyn Fn(f64, f64) -> f64, x: f64, y: f64| (f(x + h, y) - f(x - h, y)) / (2.0 * h);
    let dy = |f: &dyn Fn(f64, f64) -> f64, x: f64, y: f64| (f(x, y + h) - f(x, y - h)) / (2.0 * h);
    let source = |x: f64, y: f64| -> [f64; 2] {
        let mut s = [0.0; 2];
        for d in 0..2 {
            let uu_x = |a: f64, b: f64| eps_f(a, b) * u_f(a, b)[0] * u_f(a, b)[d];
            let uu_y = |a: f64, b: f64| eps_f(a, b) * u_f(a, b)[1] * u_f(a, b)[d];
            let conv = dx(&uu_x, x, y) + dy(&uu_y, x, y);
            let gx = |a: f64, b: f64| eps_f(a, b) * mu * dx(&|c: f64, e: f64| u_f(c, e)[d], a, b);
            let gy = |a: f64, b: f64| eps_f(a, b) * mu * dy(&|c: f64, e: f64| u_f(c, e)[d], a, b);
            let visc = dx(&gx, x, y) + dy(&gy, x, y);
            let gp = if d == 0 { dx(&p_f, x, y) } else { dy(&p_f, x, y) };
            s[d] = rho * conv - visc + eps_f(x, y) * gp + k_f(x, y) * u_f(x, y)[d];
        }
        s
    };
    let l = 2.0 * PI;
    let errs: Vec<f64> = [16usize, 32, 64]
        .iter()
        .map(|&n| {
            let grid = Grid::new(Vector3::new(l, l, l * 2.0 / n as f64), [n, n, 2], [true; 3]);
            let g = grid.clone();
            let cells = grid.n_cells();
            let mut s = NativeSolver::new(grid, unit_settings(mu));
            let mut eps = vec![0.0; cells];
            let mut k = vec![0.0; cells];
            let mut src = vec![Vector3::zeros(); cells];
            for c in 0..cells {
                let x = g.centre(c % n, (c / n) % n, 0);
                eps[c] = eps_f(x.x, x.y);
                k[c] = k_f(x.x, x.y);
                let sv = source(x.x, x.y);
                src[c] = Vector3::new(sv[0], sv[1], 0.0);
            }
            s.set_void_fraction(&eps);
            s.set_face_velocity(|d, x| if d < 2 { u_f(x.x, x.y)[d] } else { 0.0 });
            for _ in 0..100 {
                s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, 0.1);
            }
            let mut err: f64 = 0.0;
            for c in 0..cells {
                let xc = g.centre(c % n, (c / n) % n, 0);
                for d in 0..2 {
                    let mut xf = xc;
                    xf[d] -= 0.5 * g.cell[d];
                    err = err.max((s.u[d][c] - u_f(xf.x, xf.y)[d]).abs());
                }
            }
            err
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        println!("manufactured: {:.3e} -> {:.3e}, order {order:.3}", w[0], w[1]);
        assert!((order - 2.0).abs() < 0.25, "order {order}");
    }
}

/// Pressure iterations stay nearly flat under refinement and under a 1000:1 contrast of
/// the coefficient eps^2/(a_P + K) (K varying from 1 to 1e3 across the box).
#[test]
fn pressure_iterations_flat_under_refinement_and_contrast() {
    let mut counts = Vec::new();
    for (n, contrast) in [(16usize, 1.0), (32, 1.0), (64, 1.0), (32, 1e3)] {
        let grid = Grid::new(Vector3::new(1.0, 1.0, 1.0), [n, n, n], [true; 3]);
        let g = grid.clone();
        let cells = grid.n_cells();
        // every solve to full tolerance, to count the iterations a full solve takes
        let mut s = NativeSolver::new(
            grid,
            NativeSettings { outer_correctors: 2, pressure_relative_tolerance: 0.0, ..unit_settings(0.01) },
        );
        // a divergent start (u_x = sin 2 pi x + ...) so the first pressure solve has work
        s.set_face_velocity(
            |d, x| if d == 0 { (2.0 * PI * x.x).sin() + 0.5 * (2.0 * PI * (x.y + x.z)).cos() } else { 0.0 },
        );
        let eps = vec![1.0; cells];
        let k: Vec<f64> = (0..cells)
            .map(|c| {
                let x = g.centre(c % n, (c / n) % n, c / (n * n));
                if contrast > 1.0 {
                    1.0 + (contrast - 1.0) * (0.5 + 0.5 * (2.0 * PI * x.x).sin())
                } else {
                    0.0
                }
            })
            .collect();
        let src = vec![Vector3::new(0.0, 0.0, 1.0); cells];
        let r = s.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &src }, 0.01);
        let max = *r.pressure_iterations.iter().max().unwrap();
        println!(
            "{n}^3, contrast {contrast}: pressure iterations {:?}, residuals {:?}",
            r.pressure_iterations, r.pressure_residuals
        );
        counts.push(max);
        assert!(r.pressure_residuals.iter().all(|&x| x <= 1e-10));
    }
    assert!(counts.iter().all(|&c| c <= 15), "{counts:?}");
    assert!(counts[2] <= counts[0] + 4, "iterations grow with refinement: {counts:?}");
}
