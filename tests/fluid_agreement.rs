//! Native (staggered) and OpenFOAM (collocated) gas solvers under cell-scale forcing: the
//! controlled experiments of docs/openfoam.md, "Sub-grid forcing". Each test runs
//! foamdemFoam with its default face momentum interpolation and with pimpleFoam's cell form
//! (`MomentumInterpolation::Cell`), so that it shows both what agrees and that it would
//! catch the old 14% difference.

use foamdem::drag::{self, Fluid};
use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::fluid::openfoam::exchange::Transport;
use foamdem::fluid::openfoam::{MomentumInterpolation, OpenFoamSolver};
use foamdem::fluid::{FluidInput, FluidSolver, FluidState};
use foamdem::mapping::{self, Grid, ParticleSample, Quartic};
mod common;
use common::installed;
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::path::Path;

const D: f64 = 75e-6;
const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
const RHO_P: f64 = 1500.0;

fn openfoam(
    grid: &Grid,
    settings: &NativeSettings,
    dir: &Path,
    interpolation: MomentumInterpolation,
) -> OpenFoamSolver {
    common::openfoam_solver(grid, settings, dir, Transport::Shm, interpolation)
}

/// Run a solver `steps` fluid steps of `dt` on frozen fields; its state at the end.
fn run(solver: &mut dyn FluidSolver, eps: &[f64], k: &[f64], s: &[Vector3<f64>], steps: usize, dt: f64) -> FluidState {
    solver.initialize_void_fraction(eps);
    let input = FluidInput { void_fraction: eps, implicit: k, explicit: s };
    for _ in 0..steps {
        let r = solver.advance(&input, dt);
        assert!(r.failure.is_none(), "{:?}", r.failure);
    }
    solver.state()
}

/// The clustered bed of the default box: `n` particles, 60% of them in six balls of radius
/// 10 d at random centres, the rest uniform (max cell phi 0.48 on 3.33 d cells, max K 21x
/// the mean), from a small deterministic generator (xorshift) so it is the same everywhere.
fn clustered_bed(length: Vector3<f64>, n: usize) -> Vec<Vector3<f64>> {
    let mut state = 0x2545F4914F6CDD1Du64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let centres: Vec<Vector3<f64>> =
        (0..6).map(|_| Vector3::new(uniform() * length.x, uniform() * length.y, uniform() * length.z)).collect();
    let radius = 10.0 * D;
    let mut position = Vec::with_capacity(n);
    for i in 0..n {
        let x = if i % 5 < 3 {
            // inside a cluster: uniform in a ball
            let c = centres[i % 6];
            loop {
                let d = Vector3::new(2.0 * uniform() - 1.0, 2.0 * uniform() - 1.0, 2.0 * uniform() - 1.0);
                if d.norm() <= 1.0 {
                    break c + d * radius;
                }
            }
        } else {
            Vector3::new(uniform() * length.x, uniform() * length.y, uniform() * length.z)
        };
        position.push(Vector3::new(x.x.rem_euclid(length.x), x.y.rem_euclid(length.y), x.z.rem_euclid(length.z)));
    }
    position
}

/// Layers of alternating K across the flow (K_1, K_2 in successive y-layers), uniform
/// eps = 0.8 and a uniform force S_y = 200 N/m^3, no gravity: the layers are in series, so
/// continuity makes eps u the same in every layer and the pressure takes up the
/// difference; summed over a period 0 = <S> - <K> u, so u = <S>/<K> exactly (the mean
/// resistance, i.e. the harmonic mean of the mobility 1/K), whatever the contrast. Both the
/// native solver and foamdemFoam's face interpolation must give it to 1e-6; pimpleFoam's
/// cell form (the mean of the mobilities at each face) lets 25% too much gas through at a
/// contrast of 3 (the arithmetic: 1/(K_1 K_2) (K_1 + K_2)^2/4 = 1.33 for the fluxes).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn layered_resistance_in_series_is_exact() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [4usize, 16, 4];
    let grid = Grid::new(Vector3::new(4.0 * h, 16.0 * h, 4.0 * h), cells, [true; 3]);
    let n = grid.n_cells();
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity: Vector3::zeros(),
        ..Default::default()
    };
    for contrast in [3.0f64, 10.0, 30.0] {
        let (k1, k2) = (2000.0, 2000.0 * contrast);
        let k: Vec<f64> = (0..n).map(|c| if ((c / cells[0]) % cells[1]).is_multiple_of(2) { k1 } else { k2 }).collect();
        let eps = vec![0.8; n];
        let s = vec![Vector3::new(0.0, 200.0, 0.0); n];
        let exact = 200.0 / (0.5 * (k1 + k2));
        let mean = |st: &FluidState| st.velocity.iter().map(|u| u.y).sum::<f64>() / n as f64;
        let native = mean(&run(&mut NativeSolver::new(grid.clone(), settings.clone()), &eps, &k, &s, 80, 2e-4));
        let mut got = vec![];
        for interp in [MomentumInterpolation::Face, MomentumInterpolation::Cell] {
            let mut of = openfoam(&grid, &settings, &dir.path().join(format!("c{contrast}{interp:?}")), interp);
            got.push(mean(&run(&mut of, &eps, &k, &s, 80, 2e-4)));
        }
        println!(
            "contrast {contrast:>4}: exact u {exact:.6e} m/s; native {:+.2e}, OpenFOAM face {:+.2e}, cell {:+.3} (relative errors)",
            native / exact - 1.0,
            got[0] / exact - 1.0,
            got[1] / exact - 1.0
        );
        assert!((native / exact - 1.0).abs() < 1e-6);
        assert!((got[0] / exact - 1.0).abs() < 1e-6);
        assert!(got[1] / exact - 1.0 > 0.2, "the cell form should let too much gas through");
    }
}

/// A frozen clustered bed: 14,105 particles of the default box (33.3 x 133.2 x 33.3 d,
/// 10 x 40 x 10 cells of 3.33 d, <phi> = 0.05), 60% of them in six dense clusters
/// (local phi up to about 0.35) and the rest spread at random; eps and K deposited with
/// the quartic kernel and Beetstra's beta at the local phi and the homogeneous slip. The
/// particles are at rest and the gas feels the mixture-weight body force, so it flows
/// down through the bed as it does relative to falling particles (the frame of the
/// developed box). Both solvers from rest, 1 and 60 fluid steps of 2e-4 s (steady after
/// about 40; Courant up to 0.3), compared on the particle-side drag sum_i V beta u(x_i)
/// (what the slip of a coupled run answers to), the fluid-weighted mean gas velocity and
/// the cell-by-cell velocities (relative L2). After one step foamdemFoam's face
/// interpolation is within 0.1% and 0.5% of the native solver (the cell form 10.5% in the
/// cell velocities); in the steady flow, where convection and viscosity act at the cell
/// scale too, within 1.3% (drag), 3.1% (gas velocity) and 7% (cells), the cell form 6.6%,
/// 13.7% and 27%; with viscosity and weight both scaled by 1/100 the face form comes
/// within 0.1% (drag) and 0.3% (gas velocity).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn frozen_clustered_bed_agrees_cell_by_cell() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [10usize, 40, 10];
    let length = Vector3::new(10.0 * h, 40.0 * h, 10.0 * h);
    let grid = Grid::new(length, cells, [true; 3]);
    let n = 14105usize;
    let position = clustered_bed(length, n);
    let r = vec![D / 2.0; n];
    let eps =
        mapping::deposit(&grid, &Quartic, &ParticleSample { position: &position, radius: &r, beta: &[], slip: &[] })
            .void_fraction;
    let law = drag::law_by_name("beetstra").unwrap();
    let w = drag::homogeneous_slip(law.as_ref(), 0.05, D, RHO_P, &GAS, 9.81).unwrap();
    let eps_p = mapping::interpolate_scalars(&grid, &eps, &position);
    let beta: Vec<f64> = eps_p.iter().map(|e| law.beta(1.0 - e, w, D, &GAS)).collect();
    let zero = vec![Vector3::zeros(); n];
    let fields = mapping::deposit(
        &grid,
        &Quartic,
        &ParticleSample { position: &position, radius: &r, beta: &beta, slip: &zero },
    );
    let phi_max = fields.void_fraction.iter().map(|e| 1.0 - e).fold(0.0, f64::max);
    let k_ratio = fields.implicit.iter().fold(0.0, |a: f64, &k| a.max(k))
        / (fields.implicit.iter().sum::<f64>() / grid.n_cells() as f64);
    println!("clustered bed: max cell phi {phi_max:.3}, max K / mean K {k_ratio:.1}");
    let vp = PI / 6.0 * D.powi(3);
    let rho_mix = GAS.density + (RHO_P - GAS.density) * n as f64 * vp / (length.x * length.y * length.z);
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity: Vector3::new(0.0, -9.81, 0.0),
        mixture_density: Some(rho_mix),
        ..Default::default()
    };
    let s = vec![Vector3::zeros(); grid.n_cells()];
    let dt = 2e-4;
    let summary = |st: &FluidState| {
        let u_p = mapping::interpolate_vectors(&grid, &st.velocity, &position);
        let drag: f64 = u_p.iter().zip(&beta).map(|(u, b)| vp * b * u.y).sum();
        let gas: f64 = st.velocity.iter().zip(&fields.void_fraction).map(|(u, e)| e * u.y).sum::<f64>()
            / fields.void_fraction.iter().sum::<f64>();
        (drag, gas)
    };
    // (drag, mean gas velocity, cell-velocity L2) of foamdemFoam relative to native
    let compare = |settings: &NativeSettings, steps: usize, interp: MomentumInterpolation, tag: &str| {
        let native = run(
            &mut NativeSolver::new(grid.clone(), settings.clone()),
            &fields.void_fraction,
            &fields.implicit,
            &s,
            steps,
            dt,
        );
        let (drag_n, gas_n) = summary(&native);
        let norm = native.velocity.iter().map(|u| u.norm_squared()).sum::<f64>().sqrt();
        let mut of = openfoam(
            &grid,
            settings,
            &dir.path().join(format!("{interp:?}{steps}{}", tag.replace(|c: char| !c.is_alphanumeric(), "_"))),
            interp,
        );
        let st = run(&mut of, &fields.void_fraction, &fields.implicit, &s, steps, dt);
        let (drag, gas) = summary(&st);
        let du =
            native.velocity.iter().zip(&st.velocity).map(|(a, b)| (a - b).norm_squared()).sum::<f64>().sqrt() / norm;
        println!(
            "{steps:>2} steps, {interp:?}{tag}: particle drag {:+.2}%, mean gas velocity {:+.2}%, cell velocities \
             {:.2}% (relative L2) from native (native drag {drag_n:.4e} N, gas u_y {gas_n:.4e} m/s)",
            100.0 * (drag / drag_n - 1.0),
            100.0 * (gas / gas_n - 1.0),
            100.0 * du
        );
        (drag / drag_n - 1.0, gas / gas_n - 1.0, du)
    };
    let mut rows = vec![];
    for steps in [1usize, 60] {
        for interp in [MomentumInterpolation::Face, MomentumInterpolation::Cell] {
            rows.push(compare(&settings, steps, interp, ""));
        }
    }
    // one step from rest: the discretisations of K, S and the pressure alone
    let (face, cell) = (rows[0], rows[1]);
    assert!(face.0.abs() < 0.005 && face.1.abs() < 0.005 && face.2 < 0.01, "one step, face: {face:?}");
    assert!(cell.2 > 0.05, "one step, the cell form should differ: {cell:?}");
    // developed (steady after about 40 steps): convection and viscosity at the cell scale too
    let (face, cell) = (rows[2], rows[3]);
    assert!(face.0.abs() < 0.025 && face.1.abs() < 0.05 && face.2 < 0.1, "steady, face: {face:?}");
    assert!(cell.1 > 0.09 && cell.2 > 0.2, "steady, the cell form should differ: {cell:?}");

    // What the steady difference is made of: the face form differs from the native solver
    // only where velocities vary from cell to cell under viscosity and convection (the
    // native solver applies both to face velocities, foamdemFoam to cell velocities
    // interpolated to the faces). With 1/100 of the viscosity alone, convection keeps it
    // (+3.4% in the gas velocity); with 1/100 of the weight alone (velocities 100 times
    // smaller, convection 10^4 times weaker against the drag), viscosity keeps it (+3.2%);
    // with both, it falls to 0.3%.
    let scaled = |viscosity: f64, weight: f64| NativeSettings {
        viscosity: settings.viscosity * viscosity,
        gravity: settings.gravity * weight,
        ..settings.clone()
    };
    let face = MomentumInterpolation::Face;
    let convection = compare(&scaled(0.01, 1.0), 60, face, ", viscosity / 100");
    let viscosity = compare(&scaled(1.0, 0.01), 60, face, ", weight / 100");
    let neither = compare(&scaled(0.01, 0.01), 60, face, ", viscosity and weight / 100");
    assert!(convection.1 > 0.02 && viscosity.1 > 0.02, "{convection:?} {viscosity:?}");
    assert!(neither.0.abs() < 0.003 && neither.1.abs() < 0.01, "{neither:?}");
}

/// The clustered bed let go: the default box's 14,105 particles in the clustered state of
/// the frozen-bed test, four-way coupled (contacts, the clusters falling through the gas and
/// the gas displaced by them: d(eps)/dt at the cluster edges), both gas solvers from the
/// same state, 0.15 t* (22 fluid steps). The domain-averaged slip histories of the native
/// solver and foamdemFoam's face interpolation agree within 1.5% (0.9% measured);
/// pimpleFoam's cell form, which let 14% too much gas through the developed box, misses
/// that bound (2.8%).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn clustered_bed_let_go_agrees_in_the_coupled_run() {
    use foamdem::coupling::coupled::{mixture_density, CoupledSimulation, CouplingMode};
    use foamdem::dem::{ContactParams, Dem, Domain, Particles};
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let cells = [10usize, 40, 10];
    let length = Vector3::new(10.0 * h, 40.0 * h, 10.0 * h);
    let n = 14105usize;
    let position = clustered_bed(length, n);
    let g = Vector3::new(0.0, -9.81, 0.0);
    let law = drag::law_by_name("beetstra").unwrap();
    let u_t = drag::terminal_velocity(law.as_ref(), D, RHO_P, &GAS, 9.81).unwrap();
    let tstar = u_t / 9.81;
    let run = |solver: Option<MomentumInterpolation>| -> Vec<f64> {
        let domain = Domain::new(length, [true; 3]);
        let p = Particles::new(position.clone(), vec![D / 2.0; n], RHO_P);
        let dem = Dem::new(
            p,
            domain.clone(),
            ContactParams { normal_stiffness: 6.0, ..Default::default() },
            1.64e-6,
            g,
            0.1 * D,
        );
        let rho_mix = mixture_density(&dem, &GAS, domain.volume());
        let settings = NativeSettings {
            density: GAS.density,
            viscosity: GAS.viscosity,
            gravity: g,
            mixture_density: Some(rho_mix),
            ..Default::default()
        };
        let grid = Grid::new(length, cells, [true; 3]);
        let fluid: Box<dyn FluidSolver> = match solver {
            None => Box::new(NativeSolver::new(grid, settings)),
            Some(i) => Box::new(openfoam(&grid, &settings, &dir.path().join(format!("{i:?}")), i)),
        };
        let mut sim = CoupledSimulation::new(
            dem,
            fluid,
            Box::new(Quartic),
            drag::law_by_name("beetstra").unwrap(),
            GAS,
            CouplingMode::FourWay,
            100,
            rho_mix,
            u_t,
        );
        let mut slips = vec![];
        while sim.dem.time < 0.15 * tstar {
            let r = sim.step();
            assert!(r.fluid.failure.is_none(), "{:?}", r.fluid.failure);
            slips.push(r.slip.y / u_t);
        }
        slips
    };
    let native = run(None);
    let face = run(Some(MomentumInterpolation::Face));
    let cell = run(Some(MomentumInterpolation::Cell));
    let largest = native.iter().fold(0.0f64, |a, s| a.max(s.abs()));
    let worst = |other: &[f64]| native.iter().zip(other).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / largest;
    let (face_diff, cell_diff) = (worst(&face), worst(&cell));
    println!(
        "{} fluid steps, final slip/u_t: native {:.4}, face {:.4}, cell {:.4}; max difference of the history: \
         face {:.2}%, cell {:.2}% of the largest slip {largest:.4}",
        native.len(),
        native.last().unwrap(),
        face.last().unwrap(),
        cell.last().unwrap(),
        100.0 * face_diff,
        100.0 * cell_diff
    );
    // measured: face 0.89%, cell 2.77%; the bound lies between them with a margin of 1.7x
    // on either side, so the test would fail with the cell form
    assert!(face_diff < 0.015, "face: slip histories differ by {:.2}%", 100.0 * face_diff);
    assert!(cell_diff > 0.015, "the cell form should fail the bound: {:.2}%", 100.0 * cell_diff);
}

/// Both gas solvers from one developed, clustered checkpoint: the default box run by the
/// native solver to t* 4 (the clusters formed, slip near its developed value), then
/// continued 0.5 t* by the native solver and by foamdemFoam (`foamdem run --resume DIR
/// --fluid openfoam`: foamdemFoam loads the native gas state, face velocities as the
/// fluxes eps_f u_f A of all three time levels).
///
/// First the loaded state itself: foamdemFoam's cell velocities (the mean of the face
/// velocities), p_dyn and grad p must equal the native solver's from the same checkpoint
/// (a face put in the wrong place or with the wrong sign would show at O(1)).
/// Then the continued runs: the slip histories of the native solver and the face
/// interpolation stay within 3% of each other (the systematic part of the frozen bed is
/// 1.2% in the drag); pimpleFoam's cell form, 14% off in the developed state, leaves that
/// bound within the 0.5 t*.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn developed_box_from_one_checkpoint_agrees() {
    use foamdem::pipeline::{build_simulation, checkpointed_scene};
    installed();
    let tmp = tempfile::tempdir().unwrap();
    let foamdem = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_foamdem")).args(args).output().unwrap();
        assert!(out.status.success(), "foamdem {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    let developed = tmp.path().join("developed");
    let dir_set = format!("output.directory={:?}", developed.to_str().unwrap());
    foamdem(&[
        "run",
        "--quiet",
        "--threads",
        "2",
        "--set",
        "time.duration_tstar=4",
        "--set",
        "time.dem_step_fraction=0.1",
        "--set",
        "output.vtk_interval=1e9",
        "--set",
        "output.snapshot_interval=1e9",
        "--set",
        "output.series_interval=0.0005",
        "--set",
        &dir_set,
    ]);

    // the loaded state, field by field
    let (mut scene, spec, checkpoint) = checkpointed_scene(
        &developed,
        &["coupling.fluid_solver=\"openfoam\"".into(), "coupling.exchange=\"shm\"".into()],
    )
    .unwrap();
    scene.output.directory = tmp.path().join("loaded");
    let (mut of, ..) = build_simulation(&scene, &spec).unwrap();
    of.fluid.restore(&checkpoint.simulation.fluid).unwrap();
    let (native_scene, native_spec, _) = checkpointed_scene(&developed, &[]).unwrap();
    let (mut native, ..) = build_simulation(&native_scene, &native_spec).unwrap();
    native.fluid.restore(&checkpoint.simulation.fluid).unwrap();
    let (a, b) = (native.fluid.state(), of.fluid.state());
    let relative = |x: &[Vector3<f64>], y: &[Vector3<f64>]| {
        x.iter().zip(y).map(|(p, q)| (p - q).norm_squared()).sum::<f64>().sqrt()
            / x.iter().map(|p| p.norm_squared()).sum::<f64>().sqrt()
    };
    let du = relative(&a.velocity, &b.velocity);
    let dg = relative(&a.pressure_gradient, &b.pressure_gradient);
    let dp = a.pressure.iter().zip(&b.pressure).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max)
        / a.pressure.iter().fold(0.0f64, |m, p| m.max(p.abs()));
    println!("loaded state, foamdemFoam against native: velocity {du:.1e}, grad p {dg:.1e} (relative L2), p_dyn {dp:.1e} (max)");
    // measured: velocity 5.8e-9 (the x components to 1e-16; y and z to about 1e-7 of the
    // largest velocity, in most cells: a rounding in foamdemFoam's reconstruction from the
    // fluxes that this test does not resolve), grad p 1.3e-15, p_dyn 1e-16; a face read
    // from the wrong cell or with the wrong sign changes a cell velocity by O(1)
    assert!(du < 1e-6 && dg < 1e-10 && dp < 1e-10, "the loaded gas state differs: {du:e} {dg:e} {dp:e}");
    drop(of);

    // the continued runs
    let slips = |name: &str, extra: &[&str]| -> Vec<(f64, f64)> {
        let dir = tmp.path().join(name);
        let cp = std::process::Command::new("cp").arg("-r").arg(&developed).arg(&dir).status().unwrap();
        assert!(cp.success());
        let mut args = vec!["run", "--quiet", "--threads", "2", "--resume", dir.to_str().unwrap()];
        args.extend(["--set", "time.duration_tstar=4.5"]);
        args.extend(extra);
        foamdem(&args);
        let text = std::fs::read_to_string(dir.join("series.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |c: &str| header.iter().position(|h| *h == c).unwrap();
        let (t, s) = (col("tstar"), col("slip_along_gravity_over_terminal"));
        lines
            .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect::<Vec<_>>())
            .filter(|v| v[t] > 4.0 + 1e-9)
            .map(|v| (v[t], v[s]))
            .collect()
    };
    let native = slips("native", &[]);
    let face = slips("face", &["--fluid", "openfoam", "--exchange", "shm"]);
    let cell = slips(
        "cell",
        &["--fluid", "openfoam", "--exchange", "shm", "--set", "coupling.openfoam_momentum_interpolation=\"cell\""],
    );
    let compare = |other: &[(f64, f64)]| {
        assert_eq!(other.len(), native.len(), "series rows");
        let worst = native.iter().zip(other).map(|(a, b)| (b.1 / a.1 - 1.0).abs()).fold(0.0, f64::max);
        let mean = |v: &[(f64, f64)]| v.iter().map(|r| r.1).sum::<f64>() / v.len() as f64;
        (worst, mean(other) / mean(&native) - 1.0)
    };
    let ((face_worst, face_mean), (cell_worst, cell_mean)) = (compare(&face), compare(&cell));
    println!(
        "{} series rows over t* 4-4.5; slip/u_t native {:.4} -> {:.4}; from native: face largest {:.2}%, mean \
         {:+.2}%; cell largest {:.2}%, mean {:+.2}%",
        native.len(),
        native[0].1,
        native.last().unwrap().1,
        100.0 * face_worst,
        100.0 * face_mean,
        100.0 * cell_worst,
        100.0 * cell_mean
    );
    assert!(face_worst < 0.03, "face: the slip histories differ by {:.2}%", 100.0 * face_worst);
    assert!(cell_worst > 0.06, "the cell form should leave the bound: {:.2}%", 100.0 * cell_worst);
}
