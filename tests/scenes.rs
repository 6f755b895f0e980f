//! Scene files: shipped examples, every refusal (file, key, value, what is allowed),
//! `--set` overrides, dimensionless inputs giving the same run as dimensional ones.

use foamdem::scene::{self, Placement};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The embedded default scene, as `foamdem run` with no scene uses it.
const DEFAULT: &str = include_str!("../scenes/default.toml");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// the dry scene most refusal tests perturb
fn default_scene() -> PathBuf {
    root().join("scenes/granular_gas.toml")
}

#[test]
fn every_shipped_scene_checks() {
    let mut n = 0;
    for entry in std::fs::read_dir(root().join("scenes")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = scene::load(&path, &[]).unwrap_or_else(|e| panic!("{e}"));
            assert!(s.particle_count() > 0);
            assert!(s.summary().contains("stages:"));
            n += 1;
        }
    }
    assert!(n >= 4);
}

/// (override, key the error must name, words the message must contain)
const REFUSALS: &[(&str, &str, &str)] = &[
    ("particles.colour=3", "particles.colour", "unknown field"),
    // serde's fixed arrays would take the first three and drop the rest
    (
        "domain.size_in_diameters=[20.0, 20.0, 20.0, 5.0]",
        "domain.size_in_diameters",
        "exactly 3 values (x, y, z), found 4",
    ),
    ("physics.gravity=[0.0, -9.81]", "physics.gravity", "exactly 3 values (x, y, z), found 2"),
    ("domain.periodic=[true, true, true, false]", "domain.periodic", "exactly 3 values"),
    ("particles.diameter=\"big\"", "particles.diameter", "expected a number"),
    ("particles.diameter=-1e-6", "particles.diameter", "> 0"),
    ("particles.diameter=0", "particles.diameter", "> 0"),
    ("particles.density=-5", "particles.density", "> 0"),
    ("contact.restitution=1.5", "contact.restitution", "(0, 1]"),
    ("contact.restitution=0", "contact.restitution", "(0, 1]"),
    ("contact.friction=-0.1", "contact.friction", ">= 0"),
    ("particles.volume_fraction=0.5", "particles.volume_fraction", "random insertion cannot reach"),
    ("particles.volume_fraction=0.8", "particles.volume_fraction", "(0, 0.74)"),
    ("time.dem_step_fraction=0.3", "time.dem_step_fraction", "at most 0.2 t_c"),
    ("domain.size_in_diameters=[0.5,20,20]", "domain.size_in_diameters", "smaller than a particle"),
    ("domain.size_in_diameters=[2.1,20,20]", "domain.size_in_diameters", "minimum-image"),
    ("domain.size_in_diameters=[-1,20,20]", "domain.size_in_diameters", "> 0"),
    ("fluid.drag_law=\"stokes\"", "fluid.drag_law", "unknown drag law"),
    ("particles.count=100", "particles.volume_fraction", "only one of"),
    ("particles.placement=\"hexagonal\"", "particles.placement", "one of"),
    ("particles.velocity=\"uniform\"", "particles.velocity_value", "required"),
    ("time.duration_tstar=3", "time.duration_tstar", "only one of"),
    ("neighbor.skin=0", "neighbor.skin", "(0, 2]"),
    ("output.vtk_interval=-1", "output.vtk_interval", "> 0"),
];

#[test]
fn bad_values_are_refused_naming_key_value_and_rule() {
    for (set, key, words) in REFUSALS {
        let err = scene::load(&default_scene(), &[set.to_string()]).expect_err(set);
        let text = err.to_string();
        assert_eq!(err.key.as_deref(), Some(*key), "{set}: {text}");
        assert!(text.contains(words), "{set}: {text}");
        assert!(text.contains("granular_gas.toml"), "{set}: names the file: {text}");
    }
}

/// `coupling.openfoam_processes`: only with the OpenFOAM solver, at least 1, at most the
/// cells along the longest axis (the slabs decomposePar cuts are at least a plane thick):
/// the default coupled box is 33.3 x 133.2 x 33.3 d, cut into 10 x 40 x 10 cells of 3.33 d, so 40 is
/// the largest.
#[test]
fn openfoam_processes_is_checked_before_any_work() {
    let coupled = root().join("scenes/default.toml");
    let openfoam = "coupling.fluid_solver=\"openfoam\"".to_string();
    let err = scene::load(&coupled, &["coupling.openfoam_processes=2".into()]).unwrap_err();
    assert_eq!(err.key.as_deref(), Some("coupling.openfoam_processes"), "{err}");
    assert!(err.to_string().contains("only with coupling.fluid_solver = \"openfoam\""), "{err}");
    for bad in [0, 41, -3] {
        let err = scene::load(&coupled, &[openfoam.clone(), format!("coupling.openfoam_processes={bad}")]).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("coupling.openfoam_processes"), "{err}");
        assert!(err.to_string().contains("must be between 1 and 40"), "{bad}: {err}");
    }
    let s = scene::load(&coupled, &[openfoam, "coupling.openfoam_processes=40".into()]).unwrap();
    assert!(s.summary().contains("40 processors (decomposePar, mpirun)"), "{}", s.summary());
}

/// OpenFOAM drops whitespace, quotes and its dictionary syntax from file names, so a case
/// under such a folder cannot be meshed: refused with the key before any work, and only
/// for the OpenFOAM solver.
#[test]
fn an_openfoam_run_in_a_folder_with_spaces_is_refused() {
    let coupled = root().join("scenes/default.toml");
    for bad in ["/tmp/my runs/a", "/tmp/x;y", "/tmp/tab\there"] {
        let set = vec!["coupling.fluid_solver=\"openfoam\"".to_string(), format!("output.directory=\"{bad}\"")];
        let err = scene::load(&coupled, &set).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("output.directory"), "{err}");
        assert!(err.to_string().contains("OpenFOAM") && err.to_string().contains("whitespace"), "{err}");
    }
    scene::load(&coupled, &["output.directory=\"/tmp/my runs/a\"".to_string()])
        .expect("the native solver does not mind");
}

#[test]
fn errors_in_the_file_carry_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(default_scene()).unwrap().replace("restitution = 0.9", "restitution = 2.0");
    std::fs::write(&path, &text).unwrap();
    let err = scene::load(&path, &[]).unwrap_err();
    let line = text.lines().position(|l| l.starts_with("restitution = 2.0")).unwrap() + 1;
    assert_eq!(err.location, Some((line, 15)), "{err}");
    assert!(err.to_string().contains(&format!("bad.toml:{line}:15: `contact.restitution` = 2")), "{err}");

    std::fs::write(&path, "[domain\nsize = 1").unwrap();
    let err = scene::load(&path, &[]).unwrap_err();
    assert_eq!(err.location.map(|l| l.0), Some(1), "syntax error located: {err}");
}

#[test]
fn check_exit_codes() {
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let good = Command::new(bin).args(["check"]).arg(default_scene()).output().unwrap();
    assert!(good.status.success());
    assert!(String::from_utf8_lossy(&good.stdout).contains("stages:"));
    let bad = Command::new(bin)
        .args(["check"])
        .arg(default_scene())
        .args(["--set", "contact.restitution=7"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("contact.restitution"));
    // a bad scene never starts a run
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let run = Command::new(bin)
        .args(["run"])
        .arg(default_scene())
        .args(["--set", "time.dem_step_fraction=0.5", "--set"])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(!out.exists(), "nothing written for a refused scene");
}

#[test]
fn overrides_change_exactly_one_key() {
    let a = scene::load(&default_scene(), &[]).unwrap();
    let b = scene::load(&default_scene(), &["contact.friction=0.4".into(), "particles.seed=9".into()]).unwrap();
    assert_eq!(b.contact.friction, 0.4);
    assert_eq!(a.contact.restitution, b.contact.restitution);
    assert_eq!(a.particle_count(), b.particle_count());
    assert_eq!(b.particles.placement, Placement::Random { seed: 9 });
    // an override can create a key that the file leaves to its default
    let c = scene::load(&default_scene(), &["contact.rolling_friction=0.1".into()]).unwrap();
    assert_eq!(c.contact.rolling_friction, 0.1);
}

/// The reference case given dimensionally and through (Re_p, Fr_p, rho_p/rho_f) computed
/// from it must resolve to the same gas and particles and give the same trajectory.
#[test]
fn dimensionless_input_gives_the_same_run() {
    let dimensional = r#"
[domain]
size_in_diameters = [12.0, 12.0, 12.0]
[physics]
gravity = [0.0, -9.81, 0.0]
[fluid]
density = 1.3
viscosity = 1.8e-5
[particles]
volume_fraction = 0.1
diameter = 75e-6
density = 1500.0
velocity = "random"
temperature = 1e-3
[contact]
gamma_star = 1e-3
[time]
steps = 300
"#;
    let a = scene::from_str(dimensional, Path::new("a.toml"), &[]).unwrap();
    let fa = a.fluid.as_ref().unwrap();
    // docs/physics.md: Re_p and Fr_p use the Wen-Yu terminal velocity
    let u = fa.terminal_velocity_wen_yu;
    let (d, g) = (75e-6, 9.81);
    let re = 1.3 * d * u / 1.8e-5;
    let fr = u * u / (g * d);
    let ratio = 1500.0 / 1.3;
    println!("Re_p = {re:.6}, Fr_p = {fr:.6}, ratio = {ratio:.6}");
    assert!((re - 1.18).abs() < 0.01 && (fr - 65.0).abs() < 0.5, "docs/physics.md quotes Re_p 1.18, Fr_p 65");
    let dimensionless = dimensional.replace("viscosity = 1.8e-5\n", "").replace("density = 1500.0\n", "").replace(
        "[particles]",
        &format!("[dimensionless]\nre_p = {re:.17e}\nfr_p = {fr:.17e}\ndensity_ratio = {ratio:.17e}\n[particles]"),
    );
    let b = scene::from_str(&dimensionless, Path::new("b.toml"), &[]).unwrap();
    let fb = b.fluid.as_ref().unwrap();
    let rel = |x: f64, y: f64| (x - y).abs() / x.abs();
    assert!(rel(fa.fluid.viscosity, fb.fluid.viscosity) < 1e-12);
    assert!(rel(a.particles.density, b.particles.density) < 1e-12);
    assert!(rel(a.contact.normal_stiffness, b.contact.normal_stiffness) < 1e-12);
    assert!(rel(a.dem_step, b.dem_step) < 1e-12);
    assert_eq!(a.steps, b.steps);
    let mut da = a.build_dem().unwrap();
    let mut db = b.build_dem().unwrap();
    da.run_steps(a.steps);
    db.run_steps(b.steps);
    let worst = (0..da.particles.len())
        .map(|i| (da.particles.position[i] - db.particles.position[i]).norm())
        .fold(0.0, f64::max);
    assert!(worst < 1e-9 * d, "trajectories differ by {worst:e} m");
}

#[test]
fn size_distributions_and_file_placement() {
    let poly = scene::load(&root().join("scenes/polydisperse.toml"), &[]).unwrap();
    let ds = &poly.particles.diameters;
    assert!(ds.iter().all(|&d| (50e-6..=120e-6).contains(&d)));
    let mean_ln = ds.iter().map(|d| d.ln()).sum::<f64>() / ds.len() as f64;
    // truncation at +-1.6 sigma is nearly symmetric in ln d around the median
    assert!((mean_ln - 75e-6f64.ln()).abs() < 0.02, "median of ln d");
    assert!((poly.volume_fraction() - 0.15).abs() < 0.005);

    let list = scene::load(
        &default_scene(),
        &["particles.diameters=[60e-6, 90e-6]".into(), "particles.number_fractions=[3, 1]".into()],
    );
    let err = list.unwrap_err();
    assert!(err.to_string().contains("only one of"), "diameter and diameters together: {err}");

    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("p.csv");
    std::fs::write(&csv, "x,y,z,diameter\n1e-4,1e-4,1e-4,75e-6\n3e-4,1e-4,1e-4,75e-6\n").unwrap();
    let text = std::fs::read_to_string(default_scene())
        .unwrap()
        .replace("volume_fraction = 0.1\ndiameter = 75e-6            # m\n", "")
        .replace(
            "placement = \"random\"",
            &format!("placement = \"file\"\nplacement_file = {:?}", csv.display().to_string()),
        );
    let s = scene::from_str(&text, &dir.path().join("f.toml"), &[]).unwrap();
    assert_eq!(s.particle_count(), 2);
    let dem = s.build_dem().unwrap();
    assert_eq!(dem.particles.len(), 2);
}

#[test]
fn dry_scene_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let run = Command::new(bin)
        .arg("run")
        .arg(default_scene())
        .args(["--quiet", "--json", "--set", "time.duration=2e-4", "--set", "output.vtk_interval=1e-4", "--set"])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(summary["momentum_drift"].as_f64().unwrap() < 1e-12);
    let series = std::fs::read_to_string(out.join("series.csv")).unwrap();
    assert!(series.lines().count() > 10);
    assert!(series.starts_with("time,step,kinetic_energy"));
    // VTK: well-formed XML header, as many points as particles
    let vtu = std::fs::read(out.join("particles_000001.vtu")).unwrap();
    let head = String::from_utf8_lossy(&vtu[..600]);
    assert!(head.contains("<VTKFile type=\"UnstructuredGrid\""));
    assert!(head.contains(&format!("NumberOfPoints=\"{}\"", summary["particles"])));
    let pvd = std::fs::read_to_string(out.join("particles.pvd")).unwrap();
    assert!(pvd.matches("<DataSet").count() >= 3);
}

/// The embedded default (the coupled periodic box) runs a few fluid steps end to end and
/// writes the coupled series, particle .vtu and gas .vti snapshots.
#[test]
fn embedded_default_runs_coupled() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("coupled");
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let run = Command::new(bin)
        .args([
            "run",
            "--quiet",
            "--json",
            "--set",
            "time.duration_tstar=0.02",
            "--set",
            "output.vtk_interval=3e-4",
            "--set",
            "output.snapshot_interval=3e-4",
            "--set",
        ])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(summary["fluid_steps"].as_u64().unwrap() >= 1);
    assert!(summary["max_continuity_error"].as_f64().unwrap() < 1e-8);
    assert!(summary["max_momentum_drift"].as_f64().unwrap() < 0.01);
    let series = std::fs::read_to_string(out.join("series.csv")).unwrap();
    assert!(series.starts_with("time,tstar,slip_x"));
    let vti = std::fs::read(out.join("gas_000001.vti")).unwrap();
    assert!(String::from_utf8_lossy(&vti[..400]).contains("<ImageData WholeExtent=\"0 10 0 40 0 10\""));
    assert!(out.join("gas.pvd").exists() && out.join("particles.pvd").exists());
    // the binary snapshot for the filtered statistics reads back consistently
    let snap = foamdem::io::snapshot::Snapshot::read(&out.join("snapshot_000000.fdsnap")).unwrap();
    assert_eq!(snap.position.len() as u64, summary["particles"].as_u64().unwrap());
    assert_eq!(snap.dims, [10, 40, 10]);
    let cell_volume = snap.cell.iter().product::<f64>();
    let solid: f64 = snap.diameter.iter().map(|d| std::f64::consts::PI / 6.0 * d.powi(3)).sum();
    let mapped: f64 = snap.void_fraction.iter().map(|e| (1.0 - e) * cell_volume).sum();
    assert!((mapped - solid).abs() < 1e-12 * solid);
    assert!(snap.beta.iter().all(|b| b.is_finite() && *b > 0.0));
    assert_eq!(foamdem::io::snapshot::Snapshot::from_bytes(&snap.to_bytes()).unwrap(), snap);
}

/// A finished run extended with `--resume --set time.steps=...`: its last fluid step was
/// cut to 10 DEM steps to end on time, and the first step of the extension may not jump
/// back to the full 982. Variable-step BDF2 is zero-stable only while a step is less
/// than 1 + sqrt(2) times the last (its parasitic root is r^2 / (1 + 2r): 49 at r = 98),
/// and the <phi> 0.05 reference run extended this way blew up (Courant number 349 in one
/// step). The extension ramps back up by at most 2x per step: 10, 20, 40, ... 640, then
/// the Courant limit.
#[test]
fn an_extended_run_grows_its_fluid_step_back_by_at_most_twice_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    // the run length in DEM steps (time.steps) in place of the file's duration_tstar
    let text = DEFAULT.replace("duration_tstar = 1.0", "steps = 1");
    assert_ne!(text, DEFAULT);
    let set = |steps: usize| -> Vec<String> {
        vec![
            "domain.size_in_diameters=[20.0, 40.0, 20.0]".into(),
            format!("time.steps={steps}"),
            "output.series_interval=1e-9".into(),
            "output.vtk_interval=1.0".into(),
            format!("output.directory=\"{}\"", out.display()),
        ]
    };
    let load = |steps| scene::from_str(&text, &root().join("scenes/default.toml"), &set(steps)).unwrap();
    let n = load(1).coupling.unwrap().substeps;
    assert!((640..1280).contains(&n), "the test assumes a fluid step of 640-1279 DEM steps, not {n}");
    let s = load(3 * n + 10);
    foamdem::pipeline::run_with(&s, &Default::default()).unwrap();
    foamdem::pipeline::resume(&out, &set(12 * n)[1..2], &Default::default()).unwrap();
    let path = out.join("series.csv");
    let t = foamdem::io::series::NumericTable::read(&path).unwrap();
    let (time, courant) = (t.column("time", &path).unwrap(), t.column("courant", &path).unwrap());
    let mut last = 0.0;
    let steps: Vec<usize> = t
        .rows
        .iter()
        .map(|r| {
            let k = ((r[time] - last) / s.dem_step).round() as usize;
            last = r[time];
            k
        })
        .collect();
    println!("fluid steps in DEM steps: {steps:?}");
    assert_eq!(&steps[..4], &[n, n, n, 10], "the first run ends with a short step");
    for w in steps[3..].windows(2) {
        assert!(w[1] <= 2 * w[0], "the fluid step grew from {} to {} DEM steps", w[0], w[1]);
    }
    assert_eq!(&steps[4..10], &[20, 40, 80, 160, 320, 640]);
    let co_max = t.rows.iter().map(|r| r[courant]).fold(0.0, f64::max);
    assert!(co_max < 0.5, "gas Courant number {co_max}");
}

/// A coupled run stopped after fluid step 2 of 4 and resumed from its checkpoint ends
/// bitwise where the uninterrupted run ends (same thread count): same series.csv bytes,
/// same final checkpoint state. A copy of the folder resumes into the copy; a checkpoint
/// with one flipped byte, or truncated, is refused naming the file.
#[test]
fn resume_equals_uninterrupted_run() {
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, stop_after: Option<u64>| {
        let out = dir.path().join(name);
        let set: Vec<String> = [
            "domain.size_in_diameters=[20.0, 40.0, 20.0]",
            "time.duration_tstar=0.06",
            "output.checkpoint_interval=3e-4",
            "output.vtk_interval=1.0",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("output.directory=\"{}\"", out.display())])
        .collect();
        let s = scene::from_str(DEFAULT, &root().join("scenes/default.toml"), &set).unwrap();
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
    assert_eq!((stop.fluid_step, stop.exit_code()), (2, 1));
    assert_eq!(stop.checkpoint.as_deref(), Some(part_dir.join("checkpoint.bin").as_path()));
    foamdem::pipeline::resume(&part_dir, &[], &Default::default()).unwrap();
    let a = std::fs::read(full_dir.join("series.csv")).unwrap();
    let b = std::fs::read(part_dir.join("series.csv")).unwrap();
    assert_eq!(String::from_utf8_lossy(&a), String::from_utf8_lossy(&b), "series differ after resume");
    // resuming a finished run says it is complete instead of reprinting it
    let done = foamdem::pipeline::resume(&part_dir, &[], &Default::default()).unwrap_err().to_string();
    assert!(done.contains("the run is complete") && done.contains("time.duration_tstar"), "{done}");
    let ca: foamdem::pipeline::RunCheckpoint =
        foamdem::pipeline::read_checkpoint(&full_dir.join("checkpoint.bin")).unwrap();
    let cb: foamdem::pipeline::RunCheckpoint =
        foamdem::pipeline::read_checkpoint(&part_dir.join("checkpoint.bin")).unwrap();
    assert_eq!(ca.completed_fluid_steps, cb.completed_fluid_steps);
    assert_eq!(ca.simulation.dem.particles, cb.simulation.dem.particles, "particle state differs bitwise");
    assert_eq!(ca.simulation.fluid, cb.simulation.fluid, "gas state differs bitwise");

    // a copied run folder resumes into the copy, not into the folder it was written to
    let copy = dir.path().join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["checkpoint.bin", "series.csv"] {
        std::fs::copy(part_dir.join(f), copy.join(f)).unwrap();
    }
    let before = std::fs::read(part_dir.join("series.csv")).unwrap();
    let extended = Command::new(bin)
        .args(["run", "--quiet", "--json", "--threads", "2", "--resume"])
        .arg(&copy)
        .args(["--set", "time.duration_tstar=0.09"])
        .output()
        .unwrap();
    assert!(extended.status.success(), "{}", String::from_utf8_lossy(&extended.stderr));
    assert_eq!(std::fs::read(part_dir.join("series.csv")).unwrap(), before, "the original folder was written to");
    assert!(std::fs::read(copy.join("series.csv")).unwrap().len() > before.len(), "the copy did not go on");

    // a flipped byte in the middle of the checkpoint, and a truncated one, are refused
    // before any work, naming the file
    let ck = std::fs::read(copy.join("checkpoint.bin")).unwrap();
    for (name, bytes) in [
        ("flipped", {
            let mut b = ck.clone();
            let m = b.len() / 2;
            b[m] ^= 1;
            b
        }),
        ("truncated", ck[..ck.len() - 100].to_vec()),
    ] {
        std::fs::write(copy.join("checkpoint.bin"), &bytes).unwrap();
        let r = Command::new(bin).args(["run", "--quiet", "--resume"]).arg(&copy).output().unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        println!("{name}: {err}");
        assert!(
            r.status.code() == Some(2)
                && err.contains("checkpoint.bin")
                && (err.contains("corrupt") || err.contains("truncated")),
            "{name}: {err}"
        );
    }
}

/// The adaptive fluid step: particles launched at 2 m/s (9 u_t) drag the gas along; the
/// fluid step shrinks so the gas Courant number stays at or below 0.3 (plus the growth
/// within one step), and the run takes more fluid steps than the fixed step would.
#[test]
fn fluid_step_adapts_to_the_courant_limit() {
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fast");
    let run = Command::new(bin)
        .args(["run", "--quiet", "--json", "--threads", "2"])
        .args(["--set", "domain.size_in_diameters=[20.0, 40.0, 20.0]", "--set", "time.duration_tstar=0.2"])
        .args(["--set", "particles.velocity=\"uniform\"", "--set", "particles.velocity_value=[0.0, 2.0, 0.0]"])
        .args(["--set", "output.series_interval=1e-9", "--set"])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let fixed_steps = (0.2f64 * 0.2320 / 9.81 / 3.2292e-4).ceil() as u64; // fluid steps at the longest step
    let steps = summary["fluid_steps"].as_u64().unwrap();
    let path = out.join("series.csv");
    let series = foamdem::io::series::NumericTable::read(&path).unwrap();
    let col = series.column("courant", &path).unwrap();
    let max_co = series.rows.iter().map(|r| r[col]).fold(0.0, f64::max);
    println!("fluid steps {steps} (fixed step would take {fixed_steps}), max Courant {max_co:.3}");
    assert!(steps > fixed_steps, "the step must have shrunk");
    assert!(max_co < 0.45, "Courant {max_co}");
}

/// A lattice that the particle count cannot fill is announced: 4,001 particles in the box of
/// scenes/homogeneous_suspension.toml need 10 x 41 x 10 = 4,100 sites, leaving 99 empty (a
/// non-uniform packing); 4,000 fill 10 x 40 x 10 exactly and raise no warning.
#[test]
fn a_partly_filled_lattice_is_announced() {
    let text = include_str!("../scenes/homogeneous_suspension.toml");
    let path = std::path::Path::new("homogeneous_suspension.toml");
    let full = foamdem::scene::from_str(text, path, &[]).unwrap();
    assert!(full.warnings.iter().all(|w| !w.contains("lattice")), "{:?}", full.warnings);
    let partial = foamdem::scene::from_str(text, path, &["particles.count=4001".into()]).unwrap();
    let w = partial.warnings.iter().find(|w| w.contains("lattice")).expect("a warning");
    println!("{w}");
    assert!(
        w.contains("4100 sites for 4001 particles") && w.contains("99 sites stay empty") && w.contains("4000"),
        "{w}"
    );
}

/// A coupled box with walls loads with either gas solver (scenes/settling_column.toml);
/// what cannot work with walls is refused before any step, naming the key.
#[test]
fn walled_coupled_scenes() {
    let column = root().join("scenes/settling_column.toml");
    let s = scene::load(&column, &[]).unwrap_or_else(|e| panic!("{e}"));
    assert!(s.summary().contains("y walls"));
    let of =
        scene::load(&column, &["coupling.fluid_solver=\"openfoam\"".to_string()]).unwrap_or_else(|e| panic!("{e}"));
    assert!(of.summary().contains("y walls") && of.summary().contains("OpenFOAM"), "{}", of.summary());
    for (set, key, words) in [
        ("coupling.mode=\"two-way\"", "coupling.mode", "particles would leave through the walls"),
        ("filter.bins=50", "domain.periodic", "every axis must be periodic"),
    ] {
        let err = scene::load(&column, &[set.to_string()]).expect_err(set).to_string();
        assert!(err.contains(key) && err.contains(words), "{set}: {err}");
    }
}
