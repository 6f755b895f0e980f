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
    (0..steps).map(|_| t.solver.advance(&FluidInput { void_fraction: &t.eps, implicit: &t.k, explicit: &t.s }, dt)).collect()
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
            (0..2).map(|d| s.u[d].iter().zip(&reference.u[d]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)).fold(0.0, f64::max)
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
