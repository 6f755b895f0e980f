//! The OpenFOAM co-simulation against the native solver, and its failure handling.
//! Needs the solver built by scripts/install-openfoam.sh: the tests are #[ignore]d, and
//! scripts/test builds the solver and runs them with `--ignored` (where a missing solver
//! fails them). By hand: `cargo test --release --test openfoam -- --ignored`.

use foamdem::coupling::coupled::{mixture_density, CoupledSimulation, CouplingMode};
use foamdem::dem::{ContactParams, Dem, Domain, Particles};
use foamdem::drag::{self, Fluid};
use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::openfoam::exchange::Transport;
use foamdem::fluid::openfoam::{OpenFoamOptions, OpenFoamSolver};
use foamdem::fluid::{FluidInput, FluidSolver};
use foamdem::mapping::{Grid, Quartic};
mod common;
use common::installed;
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::path::Path;
use std::time::Duration;

const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
const D: f64 = 75e-6;
const RHO_P: f64 = 1500.0;

/// Send a signal with the shell's built-in kill (no procps needed).
fn signal(pid: i32, name: &str) {
    let st = std::process::Command::new("sh").args(["-c", &format!("kill -{name} {pid}")]).status().unwrap();
    assert!(st.success(), "kill -{name} {pid}");
}

/// The reference gas without gravity and without a mixture split.
fn no_gravity() -> NativeSettings {
    NativeSettings { density: GAS.density, viscosity: GAS.viscosity, gravity: Vector3::zeros(), ..Default::default() }
}

fn openfoam(grid: &Grid, settings: &NativeSettings, dir: &Path, transport: Transport) -> OpenFoamSolver {
    let o = OpenFoamOptions {
        transport,
        case_dir: dir.to_path_buf(),
        timeout: Duration::from_secs(60),
        write_interval: 1e9,
        installation: installed(),
        momentum_interpolation: Default::default(),
        processes: 1,
    };
    OpenFoamSolver::new(grid.clone(), settings.clone(), o).unwrap()
}

/// Uniform eps = 0.8 and K, and a force S_y that varies with x and z only (so it is
/// divergence-free and the pressure stays zero): both solvers integrate
/// d(eps u)/dt = S - K u + div(eps mu grad u) from rest. The pattern differs in every cell,
/// so a different cell numbering on the OpenFOAM side could not agree: per-cell velocities
/// agree to 1e-3 of the Darcy velocity S/K during the spin-up and 1e-6 at the end, and the
/// steady state is S/K with viscous smoothing.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn cell_order_and_darcy_flow_match_the_native_solver() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [6usize, 4, 5];
    let grid = Grid::new(Vector3::new(6.0 * h, 4.0 * h, 5.0 * h), cells, [true; 3]);
    let settings = no_gravity();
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
    let (mut worst, mut last) = (0.0f64, 0.0f64);
    for step in 0..60 {
        let a = native.advance(&input, dt);
        let b = of.advance(&input, dt);
        assert!(b.failure.is_none(), "{:?}", b.failure);
        let (ua, ub) = (native.state().velocity, of.state().velocity);
        last = (0..n).map(|c| (ua[c] - ub[c]).norm() / (s[c].y / k[c])).fold(0.0, f64::max);
        worst = worst.max(last);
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
    // foamdemFoam's face interpolation iterates the viscous coupling between cells within
    // each step's PIMPLE passes (docs/openfoam.md, "Sub-grid forcing"), so during the spin-up
    // it trails the native solver's implicit face solve by up to 3.5e-4 of S/K; a permuted
    // numbering would differ by O(1) (S varies threefold between cells)
    println!("worst per-cell difference over the run {worst:.2e}, at the end {last:.2e} of S/K");
    assert!(worst < 1e-3, "per-cell difference {worst:.3e} of S/K");
    assert!(last < 1e-6, "per-cell difference at the end {last:.3e} of S/K");
}

/// Smooth, spatially varying eps, K and S (one wavelength per box side, 12 to 24 cells per
/// wavelength), pressure-driven as well as shear flow: both second-order solvers (staggered
/// native, collocated OpenFOAM) give the same velocity and pressure gradient to the
/// discretisation error, which falls at second order when the grid is refined.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn smooth_variable_void_fraction_flow_matches_the_native_solver() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let mut errors = vec![];
    for (level, m) in [(0, 1usize), (1, 2)] {
        let cells = [6 * m, 12 * m, 6 * m];
        let length = Vector3::new(6.0 * 3.33 * D, 12.0 * 3.33 * D, 6.0 * 3.33 * D);
        let grid = Grid::new(length, cells, [true; 3]);
        let settings = no_gravity();
        let n = grid.n_cells();
        let (mut eps, mut k, mut s) = (vec![0.0; n], vec![0.0; n], vec![Vector3::zeros(); n]);
        let tau = 2.0 * PI;
        for kk in 0..cells[2] {
            for j in 0..cells[1] {
                for i in 0..cells[0] {
                    let x = grid.centre(i, j, kk);
                    let (a, b, c) = (tau * x.x / length.x, tau * x.y / length.y, tau * x.z / length.z);
                    let c_ = grid.index(i, j, kk);
                    eps[c_] = 0.85 + 0.08 * a.sin() * b.cos();
                    k[c_] = 3000.0 * (1.0 - eps[c_]) / 0.15;
                    s[c_] = Vector3::new(40.0 * b.sin(), 150.0 * (1.0 + 0.5 * c.cos() + 0.3 * a.sin()), 30.0 * a.cos());
                }
            }
        }
        let mut native = NativeSolver::new(grid.clone(), settings.clone());
        let mut of = openfoam(&grid, &settings, &dir.path().join(format!("case{level}")), Transport::Shm);
        native.initialize_void_fraction(&eps);
        of.initialize_void_fraction(&eps);
        let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &s };
        for _ in 0..40 {
            native.advance(&input, 2e-4);
            let r = of.advance(&input, 2e-4);
            assert!(r.failure.is_none(), "{:?}", r.failure);
        }
        let (a, b) = (native.state(), of.state());
        let du: f64 = a.velocity.iter().zip(&b.velocity).map(|(x, y)| (x - y).norm_squared()).sum::<f64>().sqrt();
        let nu: f64 = a.velocity.iter().map(|x| x.norm_squared()).sum::<f64>().sqrt();
        let dg: f64 = a
            .pressure_gradient
            .iter()
            .zip(&b.pressure_gradient)
            .map(|(x, y)| (x - y).norm_squared())
            .sum::<f64>()
            .sqrt();
        let ng: f64 = a.pressure_gradient.iter().map(|x| x.norm_squared()).sum::<f64>().sqrt();
        println!("{cells:?}: relative L2 difference u {:.3e}, grad p {:.3e}", du / nu, dg / ng);
        errors.push(du / nu);
    }
    let order = (errors[0] / errors[1]).log2();
    println!("observed order of the difference {order:.2}");
    assert!(errors[0] < 0.03, "u differs by {:.3e} on the coarse grid", errors[0]);
    assert!(order > 1.6, "the difference should fall at second order, got {order:.2}");
}

/// A void-fraction wave eps = e0 + a sin(k (y - c t)) carried through the box at speed c,
/// as moving particles carry theirs: continuity, d(eps)/dt + d(eps u)/dy = 0, then says
/// d(eps (u - c))/dy = 0, i.e. eps (u_y - c) is the same in every cell at every instant,
/// whatever the drag and the momentum do to its mean. Each solver is checked against that
/// (the spread of eps (u_y - c) over the cells, in units of the flux amplitude c a; the
/// discretisation leaves about (k h)^2 / 6 = 1%) and the two against each other. A solver
/// that lost d(eps)/dt would show a spread of 1 (u = const), one that took the eps of the
/// wrong time levels a spread of order 1 as well.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn moving_void_fraction_wave_displaces_the_gas_as_continuity_says() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [2usize, 24, 2];
    let length = Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let grid = Grid::new(length, cells, [true; 3]);
    let settings = no_gravity();
    let n = grid.n_cells();
    let (e0, a, c) = (0.8, 0.1, 0.05);
    let wave = 2.0 * PI / length.y;
    let eps_at = |t: f64| -> Vec<f64> {
        let mut e = vec![0.0; n];
        for kk in 0..cells[2] {
            for j in 0..cells[1] {
                for i in 0..cells[0] {
                    e[grid.index(i, j, kk)] = e0 + a * (wave * (grid.centre(i, j, kk).y - c * t)).sin();
                }
            }
        }
        e
    };
    let k = vec![3000.0; n];
    let s = vec![Vector3::zeros(); n];
    let dt = 2e-4;
    let mut native = NativeSolver::new(grid.clone(), settings.clone());
    let mut of = openfoam(&grid, &settings, dir.path(), Transport::Shm);
    native.initialize_void_fraction(&eps_at(0.0));
    of.initialize_void_fraction(&eps_at(0.0));
    // the spread of eps (u_y - c) over the cells, over c a
    let spread = |eps: &[f64], u: &[Vector3<f64>]| -> f64 {
        let q: Vec<f64> = eps.iter().zip(u).map(|(e, u)| e * (u.y - c)).collect();
        let (lo, hi) = q.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
        (hi - lo) / (c * a)
    };
    for step in 1..=30 {
        let eps = eps_at(step as f64 * dt);
        let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &s };
        native.advance(&input, dt);
        let r = of.advance(&input, dt);
        assert!(r.failure.is_none(), "{:?}", r.failure);
        if step % 10 == 0 {
            let (un, uo) = (native.state().velocity, of.state().velocity);
            let (sn, so) = (spread(&eps, &un), spread(&eps, &uo));
            let diff = un.iter().zip(&uo).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max) / (c * a / e0);
            println!(
                "step {step}: spread of eps (u - c) / (c a): native {sn:.3e}, OpenFOAM {so:.3e}; \
                 max |u_native - u_openfoam| / (c a / e0) {diff:.3e}"
            );
            assert!(sn < 0.03, "native: eps (u - c) varies by {sn:.3e} of c a at step {step}");
            assert!(so < 0.03, "OpenFOAM: eps (u - c) varies by {so:.3e} of c a at step {step}");
            assert!(diff < 1e-3, "the solvers differ by {diff:.3e} of c a / e0 at step {step}");
        }
    }
}

fn lattice(cells: [usize; 3], h: f64, per_cell: [usize; 3]) -> Vec<Vector3<f64>> {
    let mut pos = vec![];
    for k in 0..cells[2] * per_cell[2] {
        for j in 0..cells[1] * per_cell[1] {
            for i in 0..cells[0] * per_cell[0] {
                let f = |n: usize, p: usize| (n as f64 + 0.5) * h / p as f64;
                pos.push(Vector3::new(f(i, per_cell[0]), f(j, per_cell[1]), f(k, per_cell[2])));
            }
        }
    }
    pos
}

/// A coupled simulation on a lattice (uniform eps) with either gas solver.
fn lattice_simulation(
    phi: f64,
    law: &str,
    gravity: f64,
    mean_gradient: f64,
    of_dir: Option<&Path>,
) -> (CoupledSimulation, f64) {
    let h = (8.0 * PI / 6.0 * D.powi(3) / phi).cbrt();
    let cells = [4usize, 8, 4];
    let pos = lattice(cells, h, [2, 2, 2]);
    let length = Vector3::new(4.0 * h, 8.0 * h, 4.0 * h);
    let domain = Domain::new(length, [true; 3]);
    let n = pos.len();
    let g = Vector3::new(0.0, -gravity, 0.0);
    let p = Particles::new(pos, vec![D / 2.0; n], RHO_P);
    let dem =
        Dem::new(p, domain.clone(), ContactParams { normal_stiffness: 6.0, ..Default::default() }, 2e-4, g, 0.1 * D);
    let rho_mix = if gravity > 0.0 { mixture_density(&dem, &GAS, domain.volume()) } else { GAS.density };
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity: g,
        mixture_density: Some(rho_mix),
        mean_pressure_gradient: Vector3::new(0.0, -mean_gradient, 0.0),
        ..Default::default()
    };
    let grid = Grid::new(length, cells, [true; 3]);
    let fluid: Box<dyn FluidSolver> = match of_dir {
        None => Box::new(NativeSolver::new(grid, settings)),
        Some(d) => Box::new(openfoam(&grid, &settings, d, Transport::Shm)),
    };
    let sim = CoupledSimulation::new(
        dem,
        fluid,
        Box::new(Quartic),
        drag::law_by_name(law).unwrap(),
        GAS,
        CouplingMode::TwoWay,
        1,
        rho_mix,
        0.23,
    );
    (sim, h)
}

/// A fixed bed (frozen lattice, phi = 0.3) with an imposed mean pressure gradient of
/// 2000 Pa/m and no gravity: both gas solvers give the same superficial velocity within 1%
/// and the drag law's value (eps G = phi beta(phi, u) u, solved here by bisection) within 2%.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn fixed_bed_superficial_velocity_agrees() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let (phi, grad) = (0.3, 2000.0);
    let law = drag::law_by_name("beetstra").unwrap();
    let (mut lo, mut hi) = (1e-9f64, 10.0f64);
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if phi * law.beta(phi, mid, D, &GAS) * mid > (1.0 - phi) * grad {
            hi = mid
        } else {
            lo = mid
        }
    }
    let expected = (1.0 - phi) * lo;
    let mut got = vec![];
    for of in [None, Some(dir.path().join("bed"))] {
        let (mut sim, _) = lattice_simulation(phi, "beetstra", 0.0, grad, of.as_deref());
        sim.dem.frozen = true;
        let mut s = sim.step();
        for _ in 0..200 {
            s = sim.step();
        }
        assert!(s.fluid.failure.is_none(), "{:?}", s.fluid.failure);
        got.push((1.0 - phi) * s.gas_velocity.y);
    }
    println!("superficial velocity: native {:.6e}, OpenFOAM {:.6e}, Beetstra {expected:.6e} m/s", got[0], got[1]);
    assert!((got[1] - got[0]).abs() < 0.01 * got[0]);
    assert!((got[1] - expected).abs() < 0.02 * expected);
}

/// A homogeneous lattice suspension (phi = 0.05, no collisions, two-way, Wen-Yu): both
/// gas solvers reach the same steady slip within 1%, and the force-balance slip of the drag
/// library within 1%.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn homogeneous_suspension_slip_agrees() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let expected =
        drag::homogeneous_slip(drag::law_by_name("wen-yu").unwrap().as_ref(), 0.05, D, RHO_P, &GAS, 9.81).unwrap();
    let mut got = vec![];
    for of in [None, Some(dir.path().join("susp"))] {
        let (mut sim, _) = lattice_simulation(0.05, "wen-yu", 9.81, 0.0, of.as_deref());
        let mut s = sim.step();
        for _ in 0..1500 {
            s = sim.step();
        }
        assert!(s.fluid.failure.is_none(), "{:?}", s.fluid.failure);
        got.push(s.slip.y);
    }
    println!("steady slip: native {:.6}, OpenFOAM {:.6}, force balance {expected:.6} m/s", got[0], got[1]);
    assert!((got[1] - got[0]).abs() < 0.01 * got[0]);
    assert!((got[1] - expected).abs() < 0.01 * expected);
}

/// The default scene for a short coupled comparison: `cell` d cells, `tstar` long.
fn short_scene(dir: &Path, cell: f64, tstar: f64, extra: &[&str]) -> foamdem::scene::Scene {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")).unwrap();
    let mut sets = vec![
        format!("time.duration_tstar={tstar}"),
        format!("coupling.cell_size_in_diameters={cell}"),
        format!("output.directory=\"{}\"", dir.display()),
        "output.vtk_interval=1.0".into(),
        "coupling.fluid_solver=\"openfoam\"".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    foamdem::scene::from_str(&text, Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")), &sets)
        .unwrap()
}

/// The fully coupled default box (14,105 particles, four-way) from one initial state with
/// both solvers: the domain-averaged slip histories agree within 2% on cells of 6.66 d
/// (0.02% measured; 1.3% with pimpleFoam's momentum interpolation).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn short_coupled_run_slip_history_agrees() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let s = short_scene(dir.path(), 6.66, 0.2, &["coupling.exchange=\"shm\""]);
    let r = foamdem::pipeline::compare::compare(&s, 0.002, None, false).unwrap();
    println!("{r}");
    assert!(r.rows.len() >= 5, "{} rows", r.rows.len());
    assert!(r.max_slip_difference < 0.02, "slip histories differ by {:.2}%", 100.0 * r.max_slip_difference);
    assert!(!r.fields.is_empty() && r.fields.iter().all(|f| f.void_fraction.is_finite() && f.gas_velocity.is_finite()));
}

/// The same on the reference 3.33 d cells (3.5 particles per cell), where the particle
/// forcing jumps from cell to cell: with pimpleFoam's momentum interpolation the slip
/// histories differ by 6.7% over 0.2 t* (`foamdem compare --set time.duration_tstar=0.2
/// --set time.dem_step_fraction=0.1 --set coupling.openfoam_momentum_interpolation=\"cell\"`),
/// with the face interpolation by 0.5%.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn short_coupled_run_on_the_reference_cells_agrees() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let s = short_scene(dir.path(), 3.33, 0.2, &["coupling.exchange=\"shm\"", "time.dem_step_fraction=0.1"]);
    let r = foamdem::pipeline::compare::compare(&s, 0.002, None, false).unwrap();
    println!("{r}");
    assert!(r.max_slip_difference < 0.01, "slip histories differ by {:.2}%", 100.0 * r.max_slip_difference);
}

/// File and shared-memory transports move the same bytes: the two runs' series and
/// snapshots are bitwise identical.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn file_and_shm_transports_give_identical_runs() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let mut outputs = vec![];
    for t in ["file", "shm"] {
        let out = dir.path().join(t);
        let s =
            short_scene(&out, 3.33, 0.05, &[&format!("coupling.exchange=\"{t}\""), "output.snapshot_interval=0.0005"]);
        foamdem::pipeline::run(&s, false).unwrap();
        outputs.push(out);
    }
    let series = |d: &Path| std::fs::read(d.join("series.csv")).unwrap();
    assert!(series(&outputs[0]) == series(&outputs[1]), "series differ");
    let snaps = foamdem::post::snapshot_files(&outputs[0]).unwrap();
    assert!(snaps.len() >= 2);
    for p in snaps {
        let other = outputs[1].join(p.file_name().unwrap());
        assert!(std::fs::read(&p).unwrap() == std::fs::read(&other).unwrap(), "{} differs", p.display());
    }
}

/// A coupled OpenFOAM run stopped after fluid step 2 (where the next step is the first
/// variable-step BDF2 one, which needs the old step length and both old time levels of
/// eps, U and the face fluxes) and resumed in a new foamdemFoam process ends bitwise where
/// the uninterrupted run ends, with either transport: the same series.csv bytes and the
/// same final gas state. Resuming it with the native solver is refused before any work.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn stopped_and_resumed_openfoam_run_equals_the_uninterrupted_one() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    for t in ["file", "shm"] {
        let run = |name: &str, stop_after: Option<u64>| {
            let out = dir.path().join(format!("{t}_{name}"));
            let s = short_scene(
                &out,
                3.33,
                0.08,
                &[
                    &format!("coupling.exchange=\"{t}\""),
                    "output.checkpoint_interval=3e-4",
                    "domain.size_in_diameters=[20.0, 40.0, 20.0]",
                ],
            );
            let options = foamdem::pipeline::RunOptions { stop_after, ..Default::default() };
            (foamdem::pipeline::run_with(&s, &options), out)
        };
        let (full, full_dir) = run("full", None);
        match full.unwrap() {
            foamdem::pipeline::RunReport::Coupled(c) => assert!(c.fluid_steps >= 4, "{c}"),
            other => panic!("{other}"),
        }
        let (stopped, part_dir) = run("part", Some(2));
        let stop = stopped.expect_err("the stop must end the run early");
        let stop = stop.downcast_ref::<foamdem::pipeline::Interrupted>().expect("an Interrupted stop");
        assert_eq!(stop.fluid_step, 2);
        foamdem::pipeline::resume(&part_dir, &[], &Default::default()).unwrap();
        let series = |d: &Path| std::fs::read_to_string(d.join("series.csv")).unwrap();
        let (a, b) = (series(&full_dir), series(&part_dir));
        println!("{t}: {} series rows", a.lines().count());
        assert_eq!(a, b, "{t}: series differ after resume");
        let ck = |d: &Path| foamdem::pipeline::read_checkpoint(&d.join("checkpoint.bin")).unwrap();
        let (ca, cb) = (ck(&full_dir), ck(&part_dir));
        assert_eq!(ca.completed_fluid_steps, cb.completed_fluid_steps);
        assert!(ca.simulation.fluid == cb.simulation.fluid, "{t}: gas state differs bitwise");
        assert!(ca.simulation.dem.particles == cb.simulation.dem.particles, "{t}: particles differ bitwise");
        // the checkpoint holds the gas in the native form too: the run goes on in the native
        // solver, its scene without the keys only OpenFOAM reads (tests/openfoam_parallel.rs
        // checks the form against the native solver's own state)
        let longer = ["coupling.fluid_solver=\"native\"".to_string(), "time.duration_tstar=0.1".to_string()];
        let before = series(&part_dir).lines().count();
        match foamdem::pipeline::resume(&part_dir, &longer, &Default::default()).unwrap() {
            foamdem::pipeline::RunReport::Coupled(c) => assert!(c.fluid_solver.starts_with("native"), "{c}"),
            other => panic!("{other}"),
        }
        assert!(series(&part_dir).lines().count() > before, "{t}: the native resume went on");
    }
}

/// Killing foamdemFoam mid-run makes `foamdem run` exit non-zero within 10 s with a message
/// that names the cause, and leaves the last checkpoint intact: it reads back, holds a step
/// before the failed one, and the run resumed from it ends bitwise where an uninterrupted
/// run ends. (A watcher thread notices the death while foamdem runs the DEM substeps: 0.09 s
/// here.)
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn killed_openfoam_is_detected_within_seconds() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let command = |out: &Path| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_foamdem"));
        c.args(["run", "--quiet", "--fluid", "openfoam", "--exchange", "shm", "--threads", "1"])
            .args(["--set", "time.duration_tstar=0.15", "--set", "output.checkpoint_interval=0.0003"])
            .args(["--set", "output.vtk_interval=1.0", "--set"])
            .arg(format!("output.directory=\"{}\"", out.display()));
        c
    };
    let mut child =
        command(&out).stderr(std::process::Stdio::piped()).stdout(std::process::Stdio::null()).spawn().unwrap();
    // wait for a checkpoint, then find and kill the solver
    let ck = out.join("checkpoint.bin");
    let t0 = std::time::Instant::now();
    while !ck.exists() {
        assert!(t0.elapsed().as_secs() < 120, "no checkpoint appeared");
        std::thread::sleep(Duration::from_millis(50));
    }
    let children = std::fs::read_to_string(format!("/proc/{0}/task/{0}/children", child.id())).unwrap_or_default();
    let solver: i32 = children
        .split_whitespace()
        .map(|p| p.parse().unwrap())
        .find(|p: &i32| std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default().trim() == "foamdemFoam")
        .expect("foamdemFoam is a child of foamdem");
    std::thread::sleep(Duration::from_millis(200));
    let killed = std::time::Instant::now();
    signal(solver, "KILL");
    let status = child.wait().unwrap();
    let took = killed.elapsed().as_secs_f64();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    println!("exit {status} after {took:.2} s: {err}");
    assert!(!status.success());
    assert!(took < 10.0, "took {took} s");
    assert!(err.contains("foamdemFoam exited") && err.contains("signal: 9"), "{err}");
    assert!(err.contains("is intact"), "{err}");
    let failed: u64 = err
        .split("run stopped at fluid step ")
        .nth(1)
        .unwrap()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let c = foamdem::pipeline::read_checkpoint(&ck).unwrap();
    println!("failed at fluid step {failed}, checkpoint holds {} completed steps", c.completed_fluid_steps);
    assert!(c.completed_fluid_steps < failed && c.completed_fluid_steps > 0);
    // resumed, it ends where the run that was not killed ends
    let resumed = std::process::Command::new(env!("CARGO_BIN_EXE_foamdem"))
        .args(["run", "--quiet", "--threads", "1", "--resume"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let full = dir.path().join("full");
    let o = command(&full).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let series = |d: &Path| std::fs::read_to_string(d.join("series.csv")).unwrap();
    assert_eq!(series(&out), series(&full), "the resumed run differs from the uninterrupted one");
}

/// Bad messages are refused by the solver with the cause sent back: a wrong cell count and
/// a version mismatch over both transports, a corrupted and a truncated exchange file.
/// (Shared memory carries no payload checksum: its sequence counter publishes whole
/// messages, and the 1.5 MB checksum would double the round trip.)
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn bad_messages_are_refused_with_the_cause() {
    use foamdem::fluid::openfoam::wire::{encode, Kind, Message};
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let grid = Grid::new(Vector3::new(4.0 * h, 4.0 * h, 4.0 * h), [4, 4, 4], [true; 3]);
    let settings = NativeSettings::default();
    let n = grid.n_cells();
    let step = |cells: usize| {
        let mut m = Message::new(Kind::Step, 1, cells, "eps,K,S3", vec![0.9; 5 * cells]);
        m.dt = 1e-4;
        m
    };
    type Spoil = fn(&mut Vec<u8>);
    let cases: [(&str, usize, Spoil, &str); 4] = [
        ("cells", n + 3, |_| {}, "cell count 67 from foamdem at step 1, the mesh has 64"),
        ("version", n, |b| b[8] = 9, "wire format version 9, this solver speaks version 2"),
        ("corrupt", n, |b| b[200] ^= 0x40, "corrupted message (payload checksum mismatch)"),
        ("truncated", n, |b| b.truncate(b.len() - 80), "truncated message"),
    ];
    for (name, cells, spoil, expected) in cases {
        for transport in [Transport::File, Transport::Shm] {
            if transport == Transport::Shm && (name == "corrupt" || name == "truncated") {
                continue;
            }
            let mut of =
                openfoam(&grid, &settings, &dir.path().join(format!("{name}-{}", transport.name())), transport);
            of.initialize_void_fraction(&vec![0.9; n]);
            let m = step(cells);
            let mut bytes = encode(&m);
            spoil(&mut bytes);
            let e = of.request_raw(&m, &bytes).unwrap_err();
            println!("{name} over {}: {e}", transport.name());
            assert!(e.contains(expected), "{name} over {}: {e}", transport.name());
        }
    }
}

/// The wire format on foamdem's side (no OpenFOAM needed): a message survives the round
/// trip bit for bit, and truncated, corrupted, foreign and future-version messages are
/// refused naming the cause.
#[test]
fn wire_format_round_trip_and_refusals() {
    use foamdem::fluid::openfoam::wire::{decode, encode, Kind, Message};
    let mut m = Message::new(Kind::State, 7, 3, "U3,gradp3,p", (0..21).map(|i| i as f64 * 0.1 - 1.0).collect());
    (m.time, m.dt, m.stats) = (1.5e-3, 2e-4, [1e-12, 48.0, 3e-11, 12.0]);
    let b = encode(&m);
    assert_eq!(b.len(), 128 + 21 * 8);
    assert_eq!(decode(&b, "test").unwrap(), m);
    let refuse = |bytes: &[u8], cause: &str| {
        let e = decode(bytes, "from_fluid.bin").unwrap_err();
        assert!(e.contains("from_fluid.bin") && e.contains(cause), "{e}");
    };
    refuse(&b[..100], "truncated message (100 bytes");
    refuse(&b[..b.len() - 8], "truncated message (160 payload bytes, the header announces 168)");
    let mut c = b.clone();
    c[140] ^= 1;
    refuse(&c, "checksum mismatch");
    let mut v = b.clone();
    v[8] = 9;
    refuse(&v, "wire format version 9; this foamdem speaks version 2");
    let mut f = b.clone();
    f[..8].copy_from_slice(b"NOTFOAMD");
    refuse(&f, "not a foamdem exchange message");
    let mut e = Message::new(Kind::Error, 3, 3, "", vec![]);
    e.text = "cell count 67 from foamdem".into();
    assert_eq!(decode(&encode(&e), "x").unwrap().text, e.text);
}

/// The peer that stalls (stopped with SIGSTOP) ends the run after `coupling.exchange_timeout`
/// with a message saying so; and a foamdem that dies leaves no orphan: foamdemFoam notices
/// its parent is gone and exits within a second.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn stalled_peer_and_dead_parent_are_detected() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let find_solver = |pid: u32| -> Option<i32> {
        let children = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
        children.split_whitespace().filter_map(|p| p.parse().ok()).find(|p: &i32| {
            std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default().trim() == "foamdemFoam"
        })
    };
    let start = |out: &Path, timeout: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_foamdem"))
            .args(["run", "--quiet", "--fluid", "openfoam", "--exchange", "shm", "--threads", "1"])
            .args(["--set", "time.duration_tstar=1.0", "--set", "output.vtk_interval=1.0"])
            .args(["--set", &format!("coupling.exchange_timeout={timeout}"), "--set"])
            .arg(format!("output.directory=\"{}\"", out.display()))
            .stderr(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let wait_for_solver = |child: &std::process::Child| {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(p) = find_solver(child.id()) {
                return p;
            }
            assert!(t0.elapsed().as_secs() < 60, "foamdemFoam never started");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // a stalled peer
    let mut child = start(&dir.path().join("stall"), "2.0");
    let solver = wait_for_solver(&child);
    signal(solver, "STOP");
    let t0 = std::time::Instant::now();
    let status = child.wait().unwrap();
    let took = t0.elapsed().as_secs_f64();
    // foamdem kills and reaps a stalled child when it gives up; make sure anyway
    let _ = std::process::Command::new("sh").args(["-c", &format!("kill -KILL {solver} 2>/dev/null")]).status();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    println!("stalled peer: exit {status} after {took:.2} s: {}", err.lines().next().unwrap_or(""));
    assert!(!status.success() && err.contains("within 2 s (the peer stalls)"), "{err}");
    // a dead parent
    let mut child = start(&dir.path().join("orphan"), "600");
    let solver = wait_for_solver(&child);
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap();
    let _ = child.wait();
    let t0 = std::time::Instant::now();
    while Path::new(&format!("/proc/{solver}")).exists()
        && !std::fs::read_to_string(format!("/proc/{solver}/stat")).unwrap_or_default().contains(") Z")
    {
        assert!(t0.elapsed().as_secs_f64() < 5.0, "foamdemFoam outlived its parent by 5 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("orphaned foamdemFoam exited {:.2} s after foamdem died", t0.elapsed().as_secs_f64());
}
