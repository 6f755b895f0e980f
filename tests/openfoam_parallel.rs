//! foamdemFoam decomposed over OpenFOAM processors (`coupling.openfoam_processes`):
//! decomposePar, `mpirun -np M foamdemFoam -parallel`, one exchange per processor mapped
//! through the processors' cellProcAddressing, against the serial foamdemFoam.
//! Needs the solver built by scripts/install-openfoam.sh (which brings OpenMPI's mpirun
//! with the OpenFOAM packages): the tests are #[ignore]d and scripts/test runs them with
//! `--ignored`. By hand: `cargo test --release --test openfoam_parallel -- --ignored`.

use foamdem::fluid::native::NativeSettings;
use foamdem::fluid::openfoam::exchange::Transport;
use foamdem::fluid::openfoam::{OpenFoamOptions, OpenFoamSolver};
use foamdem::fluid::{FluidInput, FluidSolver, FluidState};
use foamdem::mapping::Grid;
mod common;
use common::installed;
use nalgebra::Vector3;
use std::path::Path;
use std::time::Duration;

const D: f64 = 75e-6;

fn solver(
    grid: &Grid,
    settings: &NativeSettings,
    dir: &Path,
    transport: Transport,
    processes: usize,
) -> OpenFoamSolver {
    let o = OpenFoamOptions {
        transport,
        case_dir: dir.to_path_buf(),
        timeout: Duration::from_secs(120),
        write_interval: 1e9,
        installation: installed(),
        momentum_interpolation: Default::default(),
        processes,
    };
    OpenFoamSolver::new(grid.clone(), settings.clone(), o).unwrap()
}

/// A clustered state as the particles leave it: eps from 0.45 to 0.99 varying from cell
/// to cell without pattern (a hash of the cell and the step, so it also moves in time and
/// d(eps)/dt is not zero), K the Wen-Yu-like resistance of that eps, S a drag with a mean
/// along y and cell-to-cell scatter. Any cell handed to the wrong processor, or any
/// processor's answer written back to the wrong cells, changes the flow at O(1).
fn clustered(grid: &Grid, step: u64) -> (Vec<f64>, Vec<f64>, Vec<Vector3<f64>>) {
    let n = grid.n_cells();
    let hash = |c: usize, salt: u64| {
        let mut h = (c as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5_4A32_D192_ED69);
        h ^= h >> 31;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 29;
        (h >> 11) as f64 / (1u64 << 53) as f64
    };
    let eps: Vec<f64> = (0..n).map(|c| 0.45 + 0.54 * hash(c, step / 4)).collect();
    let k: Vec<f64> = eps.iter().map(|e| 3000.0 * (1.0 - e) / e.powf(2.65)).collect();
    let s: Vec<Vector3<f64>> = (0..n)
        .map(|c| {
            let (a, b, cc) = (hash(c, 101), hash(c, 202), hash(c, 303));
            Vector3::new(60.0 * (a - 0.5), 150.0 + 200.0 * (1.0 - eps[c]) * b, 60.0 * (cc - 0.5))
        })
        .collect();
    (eps, k, s)
}

/// The largest per-cell difference of u and grad p between two states, relative to the
/// largest |u| and |grad p| of the first.
fn difference(a: &FluidState, b: &FluidState) -> (f64, f64) {
    let max = |v: &[Vector3<f64>]| v.iter().fold(0.0f64, |m, x| m.max(x.norm()));
    let diff = |x: &[Vector3<f64>], y: &[Vector3<f64>]| x.iter().zip(y).fold(0.0f64, |m, (p, q)| m.max((p - q).norm()));
    (
        diff(&a.velocity, &b.velocity) / max(&a.velocity),
        diff(&a.pressure_gradient, &b.pressure_gradient) / max(&a.pressure_gradient),
    )
}

fn run(of: &mut dyn FluidSolver, grid: &Grid, steps: std::ops::Range<u64>) {
    for step in steps {
        let (eps, k, s) = clustered(grid, step);
        if step == 0 {
            of.initialize_void_fraction(&eps);
        }
        let r = of.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 2e-4);
        assert!(r.failure.is_none(), "{:?}", r.failure);
    }
}

/// The clustered state on 2 and 3 processors against 1.
/// - With every pressure solve converged (relTol 0, tolerance 1e-12) the processors' flow
///   is the serial flow to the solver tolerance: per-cell differences below 1e-8 of the
///   largest velocity and pressure gradient (measured about 1e-12).
/// - With the default PIMPLE settings the non-final pressure solves stop at relTol 0.01,
///   and the processor-local DIC preconditioner makes those partial solves differ, so the
///   6 outer iterations end elsewhere within their own iteration error. That error is
///   measured as the serial default run's distance from the converged flow (0.35% of the
///   largest velocity in the periodic box); the processors' runs must be as close to the
///   converged flow within a factor 5 (measured: 2 processors 0.34%, 3 processors 0.98%,
///   whose 4-plane slabs precondition worst).
///
/// Boxes walled along x (cut along y: walls and processor patches meet) and along y (the
/// cut axis: the first and last processors hold the walls), cells of 3.33 d.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_case_on_two_and_three_processors_gives_the_serial_flow() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let boxes =
        [("periodic", [true; 3]), ("walled", [false, true, true]), ("walled along the cut", [true, false, true])];
    for (name, periodic) in boxes {
        let grid = Grid::new(Vector3::new(6.0 * h, 12.0 * h, 6.0 * h), [6, 12, 6], periodic);
        let mut serial = vec![];
        for (tolerance, strict) in [("converged", true), ("default", false)] {
            let settings = NativeSettings {
                gravity: Vector3::zeros(),
                pressure_relative_tolerance: if strict { 0.0 } else { 0.01 },
                pressure_tolerance: if strict { 1e-12 } else { 1e-10 },
                ..Default::default()
            };
            let mut states = vec![];
            for processes in [1, 2, 3] {
                // (OpenFOAM drops spaces from case paths: the folder is named without them)
                let case = dir.path().join(format!("{}_{tolerance}_{processes}", name.replace(' ', "_")));
                let mut of = solver(&grid, &settings, &case, Transport::Shm, processes);
                assert_eq!(of.processes(), processes);
                run(&mut of, &grid, 0..12);
                states.push(of.state());
            }
            serial.push(states[0].clone());
            if strict {
                for (m, state) in [(2, &states[1]), (3, &states[2])] {
                    let (du, dg) = difference(&states[0], state);
                    println!("{name}, converged solves, {m} processors vs 1: u {du:.2e}, grad p {dg:.2e}");
                    assert!(du < 1e-8 && dg < 1e-8, "{name} converged {m}: u {du:.3e}, grad p {dg:.3e}");
                }
                continue;
            }
            let (su, sg) = difference(&serial[0], &states[0]);
            println!("{name}: the default serial run is u {su:.2e}, grad p {sg:.2e} from the converged flow");
            for (m, state) in [(2, &states[1]), (3, &states[2])] {
                let (du, dg) = difference(&states[0], state);
                let (cu, cg) = difference(&serial[0], state);
                println!(
                    "{name}, default solves, {m} processors: u {du:.2e}, grad p {dg:.2e} from the serial run, \
                     u {cu:.2e}, grad p {cg:.2e} from the converged flow"
                );
                assert!(cu < 5.0 * su && cg < 5.0 * sg, "{name} default {m}: u {cu:.3e}, grad p {cg:.3e}");
            }
        }
    }
}

/// A decomposed foamdemFoam stopped after step 6 and restored into a new one on as many
/// processors continues bitwise (file transport).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_decomposed_gas_state_resumes_bitwise_on_as_many_processors() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let grid = Grid::new(Vector3::new(6.0 * h, 12.0 * h, 6.0 * h), [6, 12, 6], [true; 3]);
    let settings = NativeSettings { gravity: Vector3::zeros(), ..Default::default() };
    let mut full = solver(&grid, &settings, &dir.path().join("full"), Transport::File, 2);
    run(&mut full, &grid, 0..10);
    let mut first = solver(&grid, &settings, &dir.path().join("first"), Transport::File, 2);
    run(&mut first, &grid, 0..6);
    let saved = first.checkpoint().unwrap();
    drop(first);
    let mut second = solver(&grid, &settings, &dir.path().join("second"), Transport::File, 2);
    second.restore(&saved).unwrap();
    run(&mut second, &grid, 6..10);
    let (a, b) = (full.state(), second.state());
    assert!(a.velocity == b.velocity, "velocities differ after the resume: {:?}", difference(&a, &b));
    assert!(a.pressure_gradient == b.pressure_gradient && a.pressure == b.pressure);
    assert_eq!(full.time(), second.time());
}

/// A gas state goes on on another number of processors: written on 2 and resumed on 1 and
/// 3, written serially and resumed on 2 (the checkpoint holds the whole mesh's state, made
/// from the processors' through decomposePar's cell and face addressing, and split again
/// for the new processors). With every pressure solve converged the flows of 1, 2 and 3
/// processors are one to the solver tolerance (`a_case_on_two_and_three_processors_...`),
/// so each resumed run must end within 1e-8 of the largest velocity and pressure gradient
/// of the uninterrupted run on the writing count; a face flux handed to the wrong face or
/// with the wrong sign changes the next steps at O(1e-3) or more. Walled along x, periodic
/// along the cut axis y (the processors' slabs meet across the wrap as well).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_gas_state_resumes_on_another_number_of_processors() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let grid = Grid::new(Vector3::new(6.0 * h, 12.0 * h, 6.0 * h), [6, 12, 6], [false, true, true]);
    let settings = NativeSettings {
        gravity: Vector3::zeros(),
        pressure_relative_tolerance: 0.0,
        pressure_tolerance: 1e-12,
        ..Default::default()
    };
    let case = |name: &str| dir.path().join(name);
    for written in [2, 1] {
        let mut full = solver(&grid, &settings, &case(&format!("full{written}")), Transport::Shm, written);
        run(&mut full, &grid, 0..10);
        let mut first = solver(&grid, &settings, &case(&format!("first{written}")), Transport::Shm, written);
        run(&mut first, &grid, 0..6);
        let saved = first.checkpoint().unwrap();
        drop(first);
        let others: &[usize] = if written == 2 { &[1, 3] } else { &[2] };
        for &m in others {
            let mut other = solver(&grid, &settings, &case(&format!("from{written}on{m}")), Transport::Shm, m);
            other.restore(&saved).unwrap();
            run(&mut other, &grid, 6..10);
            let (du, dg) = difference(&full.state(), &other.state());
            println!("written on {written}, resumed on {m}: u {du:.2e}, grad p {dg:.2e} from the uninterrupted run");
            assert!(du < 1e-8 && dg < 1e-8, "written on {written}, resumed on {m}: u {du:.3e}, grad p {dg:.3e}");
            assert_eq!(other.time(), full.time());
        }
    }
    // the native solver's state: into a serial foamdemFoam (its staggered load), and into
    // one on 2 processors (a serial one loads it and its whole-mesh state is split): the
    // same flow 4 steps later
    let mut native = foamdem::fluid::native::NativeSolver::new(grid.clone(), settings.clone());
    run(&mut native, &grid, 0..6);
    let saved = native.checkpoint().unwrap();
    let mut states = vec![];
    for m in [1, 2] {
        let mut of = solver(&grid, &settings, &case(&format!("native_on{m}")), Transport::Shm, m);
        of.restore(&saved).unwrap();
        run(&mut of, &grid, 6..10);
        states.push(of.state());
    }
    let (du, dg) = difference(&states[0], &states[1]);
    println!("a native state continued on 2 processors: u {du:.2e}, grad p {dg:.2e} from the serial foamdemFoam");
    assert!(du < 1e-8 && dg < 1e-8, "native on 2: u {du:.3e}, grad p {dg:.3e}");
}

/// The default coupled box (14,105 particles, four-way, cells of 6.66 d) for 0.3 t* with
/// foamdemFoam on 2 processors through the scene key, against the serial foamdemFoam: the
/// slip histories agree to 1e-6 of the slip (measured 1.5e-9: on cells of 6.66 d the coupled
/// step converges well), and
/// the run says it ran on 2 processors.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_coupled_run_with_openfoam_on_two_processors_follows_the_serial_run() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")).unwrap();
    let mut slips = vec![];
    for processes in [1, 2] {
        let out = dir.path().join(format!("p{processes}"));
        let sets = vec![
            "time.duration_tstar=0.3".to_string(),
            "coupling.cell_size_in_diameters=6.66".into(),
            format!("output.directory=\"{}\"", out.display()),
            "coupling.fluid_solver=\"openfoam\"".into(),
            "coupling.exchange=\"shm\"".into(),
            format!("coupling.openfoam_processes={processes}"),
            "output.series_interval=2e-4".into(),
        ];
        let scene = foamdem::scene::from_str(
            &text,
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")),
            &sets,
        )
        .unwrap();
        foamdem::pipeline::run(&scene, false).unwrap();
        let path = out.join("series.csv");
        let table = foamdem::io::series::NumericTable::read(&path).unwrap();
        let column = table.column("slip_along_gravity_over_terminal", &path).unwrap();
        slips.push(table.rows.iter().map(|r| r[column]).collect::<Vec<f64>>());
        if processes == 2 {
            let log = std::fs::read_to_string(out.join("openfoam/log.foamdemFoam")).unwrap();
            assert!(log.contains("on 2 processor(s)"), "{log}");
        }
    }
    assert_eq!(slips[0].len(), slips[1].len());
    assert!(slips[0].len() >= 5, "{} rows", slips[0].len());
    let worst = slips[0].iter().zip(&slips[1]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let scale = slips[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    println!("slip histories on 1 and 2 OpenFOAM processors differ by {worst:.2e} (largest slip {scale:.3})");
    assert!(worst < 1e-6 * scale, "slip histories differ by {worst:.3e}");
    // its final checkpoint resumes on another processor count (here 3)
    let p2 = dir.path().join("p2");
    let longer = "time.duration_tstar=0.35".to_string();
    let rows = |d: &Path| std::fs::read_to_string(d.join("series.csv")).unwrap().lines().count();
    let before = rows(&p2);
    foamdem::pipeline::resume(&p2, &[longer, "coupling.openfoam_processes=3".into()], &Default::default()).unwrap();
    assert!(rows(&p2) > before, "the resumed run on 3 processors went on");
}

/// The pids of the foamdemFoam processors whose case is `case` (scanning /proc: mpirun
/// starts them, so they are not foamdem's children).
fn processors_of(case: &Path) -> Vec<i32> {
    let mut pids = vec![];
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let args: Vec<String> = cmd.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
        let is_solver = args.first().is_some_and(|a| a.ends_with("foamdemFoam"));
        if is_solver && args.iter().any(|a| a == "-parallel") && args.iter().any(|a| Path::new(a) == case) {
            pids.push(pid);
        }
    }
    pids
}

/// One processor killed (SIGKILL) between two steps: mpirun takes the others down, and the
/// next step fails within seconds with a message naming foamdemFoam and its log; no
/// processor is left running.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_killed_processor_stops_the_decomposed_solver_within_seconds() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    let grid = Grid::new(Vector3::new(6.0 * h, 12.0 * h, 6.0 * h), [6, 12, 6], [true; 3]);
    let settings = NativeSettings { gravity: Vector3::zeros(), ..Default::default() };
    let case = dir.path().join("case");
    let mut of = solver(&grid, &settings, &case, Transport::File, 2);
    run(&mut of, &grid, 0..2);
    let pids = processors_of(&case);
    assert_eq!(pids.len(), 2, "two processors running: {pids:?}");
    let st = std::process::Command::new("sh").args(["-c", &format!("kill -KILL {}", pids[1])]).status().unwrap();
    assert!(st.success());
    let t0 = std::time::Instant::now();
    let (eps, k, s) = clustered(&grid, 2);
    let r = of.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 2e-4);
    let waited = t0.elapsed().as_secs_f64();
    let failure = r.failure.expect("the step must fail");
    println!("failed after {waited:.2} s: {failure}");
    assert!(waited < 10.0, "{waited} s");
    assert!(failure.contains("foamdemFoam") && failure.contains("log.foamdemFoam"), "{failure}");
    drop(of);
    std::thread::sleep(Duration::from_millis(500));
    assert!(processors_of(&case).is_empty(), "processors left: {:?}", processors_of(&case));
}

/// `foamdem check` says whether a scene asking for OpenFOAM processors can run here: with
/// the tools on PATH it names the solver and the processors, without decomposePar and
/// mpirun it says what is missing and how to install it (the run itself refuses before
/// any work with the same words).
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn check_says_whether_the_openfoam_processors_can_start() {
    installed();
    let check = |path: &str| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_foamdem"))
            .args(["check", concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")])
            .args(["--set", "coupling.fluid_solver=\"openfoam\"", "--set", "coupling.openfoam_processes=2"])
            .env("PATH", path)
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let ready = check(&std::env::var("PATH").unwrap());
    assert!(ready.contains("on 2 processors (decomposePar, mpirun)"), "{ready}");
    let bare = check("/nonexistent");
    assert!(
        bare.contains("NOT READY: coupling.openfoam_processes = 2 needs decomposePar and mpirun")
            && bare.contains("scripts/install-openfoam.sh"),
        "{bare}"
    );
}

/// foamdemFoam's checkpoint holds its gas in the native solver's form as well (face
/// velocities = flux / (eps_f A) through the mesh's owner and neighbour lists), so that a
/// run made with it can go on in the native solver. A native state (a clustered flow after
/// 6 steps) loaded into foamdemFoam, serial and on 2 processors, and saved at once comes
/// back as the native solver's face velocities, void fractions and pressure within 1e-12
/// of the largest; a face velocity taken from the wrong face, axis or sign would be off at
/// O(1). Periodic, and walled along x.
#[test]
#[ignore = "needs OpenFOAM (scripts/install-openfoam.sh); scripts/test runs it with --ignored"]
fn a_foamdemfoam_checkpoint_holds_the_native_form_of_its_gas() {
    installed();
    let dir = tempfile::tempdir().unwrap();
    let h = 3.33 * D;
    for periodic in [[true; 3], [false, true, true]] {
        let grid = Grid::new(Vector3::new(6.0 * h, 12.0 * h, 4.0 * h), [6, 12, 4], periodic);
        let settings = NativeSettings { gravity: Vector3::zeros(), ..Default::default() };
        let mut native = foamdem::fluid::native::NativeSolver::new(grid.clone(), settings.clone());
        run(&mut native, &grid, 0..6);
        let original = native.checkpoint().unwrap();
        for m in [1, 2] {
            let name = format!("form_{m}_{}", periodic[0]);
            let mut of = solver(&grid, &settings, &dir.path().join(name), Transport::Shm, m);
            of.restore(&original).unwrap();
            let saved = of.checkpoint().unwrap();
            let mut back = foamdem::fluid::native::NativeSolver::new(grid.clone(), settings.clone());
            back.restore(&saved).unwrap();
            let worst = |a: &[f64], b: &[f64]| {
                let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
            };
            let mut report = vec![];
            for d in 0..3 {
                report.push(worst(&native.u[d], &back.u[d]));
            }
            report.push(worst(&native.p, &back.p));
            let shown: Vec<String> = report.iter().map(|r| format!("{r:.2e}")).collect();
            println!(
                "walls {periodic:?}, {m} processors: the native form against the native state (u, v, w, p): {shown:?}"
            );
            assert!(report.iter().all(|&r| r < 1e-12), "{m} processors: {report:?}");
            assert_eq!(back.time(), native.time());
        }
    }
}
