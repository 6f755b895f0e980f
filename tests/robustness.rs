//! Nothing lost, nothing silently wrong (docs/reliability.md): one test per class of bad
//! input or fault, each through the command line a user types or the library a script
//! calls, each checking the exit code, the key or file named, and the rule stated.

use foamdem::scene;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn foamdem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_foamdem"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// A dry scene in a box of 1 mm with walls on y, for the cases that need a scene file.
const WALLED: &str = r#"
[domain]
size = [1e-3, 1e-3, 1e-3]
periodic = [true, false, true]
[physics]
gravity = [0.0, -9.81, 0.0]
[particles]
diameter = 1e-4
density = 1500.0
count = 10
[contact]
stiffness = 6.0
[time]
dem_step_fraction = 0.02
duration = 1e-3
"#;

fn write_scene(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `foamdem check` with these overrides must refuse (exit 2) within `limit`, naming `key`
/// and saying `words`.
fn refused(scene: &Path, set: &[&str], env: &[(&str, &str)], key: &str, words: &str) {
    let mut c = foamdem();
    c.arg("check").arg(scene);
    for s in set {
        c.args(["--set", s]);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    let started = Instant::now();
    let o = c.output().unwrap();
    let took = started.elapsed();
    let err = stderr(&o);
    println!("{set:?}: {err}({:.2} s)", took.as_secs_f64());
    assert_eq!(o.status.code(), Some(2), "{set:?}: {err}");
    assert!(err.contains(key) && err.contains(words), "{set:?}: expected `{key}` and {words:?} in: {err}");
    assert!(took < Duration::from_secs(10), "{set:?}: refused only after {took:?}");
}

/// Every scene is checked in bounded time and memory: counts and bytes are estimated and
/// refused with the number and the limit before anything of the scene's size exists.
#[test]
fn scenes_are_checked_in_bounded_time_and_memory() {
    let dir = tempfile::tempdir().unwrap();
    let walled = write_scene(dir.path(), "walled.toml", WALLED);
    let limit = [("FOAMDEM_MEMORY_LIMIT", "1G")];
    // 2e9 particles: over the limit of 1 GiB / 200 bytes = 5.4e6 particles
    refused(&walled, &["particles.count=2000000000"], &limit, "particles.count", "must be between 1 and 5368709");
    // a box of 1 mm^3 at phi 0.3 of 1 um particles: 5.7e8 particles, estimated, not drawn
    let by_phi = write_scene(dir.path(), "phi.toml", &WALLED.replace("count = 10", "volume_fraction = 0.3"));
    refused(
        &by_phi,
        &["particles.diameter=1e-6"],
        &limit,
        "particles.volume_fraction",
        "gives about 5.730e8 particles",
    );
    // a truncation interval three sigma above the median holds 1.3e-3 of a lognormal: the
    // rejection sampler would loop ~770 times per particle; far outside it would never end
    for (min, max) in [("2.0e-4", "2.5e-4"), ("1e-2", "2e-2")] {
        let dist = format!(
            "distribution = {{ kind = \"lognormal\", median = 1e-4, sigma = 0.3, min = {min}, max = {max} }}\n"
        );
        let p = write_scene(dir.path(), "lognormal.toml", &WALLED.replace("diameter = 1e-4\n", &dist));
        refused(&p, &[], &[], "particles.distribution.min", "of the lognormal distribution");
    }
    // a placement file that never ends a line, and one that never ends
    let endless = WALLED
        .replace("diameter = 1e-4\n", "")
        .replace("count = 10\n", "placement = \"file\"\nplacement_file = \"/dev/zero\"\n");
    let p = write_scene(dir.path(), "endless.toml", &endless);
    refused(&p, &[], &[], "particles.placement_file", "line longer than 1024 bytes");
    let many = dir.path().join("many.csv");
    let mut text = String::from("x,y,z,diameter\n");
    for i in 0..2000 {
        text.push_str(&format!("{},{},{},1e-9\n", (i % 10) as f64 * 1e-4 + 5e-5, 5e-4, (i / 10) as f64 * 4e-6));
    }
    std::fs::write(&many, text).unwrap();
    let p = write_scene(dir.path(), "many.toml", &endless.replace("/dev/zero", many.to_str().unwrap()));
    // FOAMDEM_MEMORY_LIMIT of 200 KB: at most 1000 particles
    refused(&p, &[], &[("FOAMDEM_MEMORY_LIMIT", "200000")], "particles.placement_file", "more than 1000 particles");
    // 1000 particles in a box 13,000 d wide on 3.33 d cells: 6e10 cells, tens of terabytes,
    // refused with the estimate and the limit
    let sparse = include_str!("../scenes/default.toml")
        .replace("volume_fraction = 0.05", "count = 1000")
        .replace("size_in_diameters = [33.3, 133.2, 33.3]", "size_in_diameters = [13000.0, 13000.0, 13000.0]");
    let p = write_scene(dir.path(), "sparse.toml", &sparse);
    refused(&p, &[], &[], "coupling.cell_size_in_diameters", "the run would take about");
}

fn load_err(text: &str, path: &Path, set: &[&str]) -> String {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    match scene::from_str(text, path, &set) {
        Ok(_) => panic!("{set:?} was accepted"),
        Err(e) => {
            println!("{set:?}: {e}");
            e.to_string()
        }
    }
}

/// Values that used to be accepted and turned into something else: each is refused by
/// name with what is allowed, or (table overrides) behaves as documented.
#[test]
fn accepted_but_wrong_inputs_are_refused_by_name() {
    let default = include_str!("../scenes/default.toml");
    let path = root().join("scenes/default.toml");
    // step counts that would overflow: the message names the duration and the step
    let e = load_err(default, &path, &["time.dem_step_fraction=1e-300"]);
    assert!(e.contains("time.duration_tstar") && e.contains("time.dem_step_fraction") && e.contains("at most 1e12"));
    let e = load_err(default, &path, &["time.duration_tstar=1e308"]);
    assert!(e.contains("`time.duration_tstar` = 1e308:"), "a huge value is shown in exponent form: {e}");
    // a fluid cell larger than the box
    let e = load_err(default, &path, &["coupling.cell_size_in_diameters=40"]);
    assert!(e.contains("larger than the box side 0 (33.3000 d)"), "{e}");
    // NaN and inf anywhere
    let e = load_err(default, &path, &["particles.velocity=\"uniform\"", "particles.velocity_value=[nan, 0.0, 0.0]"]);
    assert!(e.contains("particles.velocity_value") && e.contains("finite"), "{e}");
    let e = load_err(default, &path, &["fluid.viscosity=inf"]);
    assert!(e.contains("fluid.viscosity") && e.contains("finite"), "{e}");
    // an empty output directory
    let e = load_err(default, &path, &["output.directory=\"\""]);
    assert!(e.contains("output.directory") && e.contains("\".\" for the current one"), "{e}");
    // a table given with --set sets its keys and keeps the file's others
    let set = vec!["fluid={viscosity=2e-5}".to_string()];
    let s = scene::from_str(default, &path, &set).unwrap();
    let f = s.fluid.unwrap();
    assert_eq!((f.fluid.density, f.fluid.viscosity, f.drag_law.name), (1.3, 2e-5, "beetstra"));

    // particles from a file: outside a walled box, or on top of each other
    let dir = tempfile::tempdir().unwrap();
    let scene_with = |rows: &str| {
        let csv = dir.path().join("p.csv");
        std::fs::write(&csv, format!("x,y,z,diameter\n{rows}")).unwrap();
        let text = WALLED
            .replace("diameter = 1e-4\n", "")
            .replace("count = 10\n", &format!("placement = \"file\"\nplacement_file = \"{}\"\n", csv.display()));
        scene::from_str(&text, &dir.path().join("s.toml"), &[]).map(|_| ()).map_err(|e| e.to_string())
    };
    scene_with("5e-4,5e-4,5e-4,1e-4\n2e-4,5e-4,5e-4,1e-4\n").unwrap();
    let e = scene_with("5e-4,5e-4,5e-4,1e-4\n2e-4,0.98e-3,5e-4,1e-4\n").unwrap_err();
    assert!(e.contains("line 3") && e.contains("crosses the wall of axis 1"), "{e}");
    let e = scene_with("5e-4,5e-4,5e-4,1e-4\n2e-4,5e-4,5e-4,1e-4\n5e-4,5e-4,5e-4,1e-4\n").unwrap_err();
    assert!(e.contains("lines 2 and 4") && e.contains("coincident"), "{e}");
    // across the periodic x boundary: 0.2e-4 and 0.99e-3 are 3e-5 apart by minimum image
    let e = scene_with("2e-5,5e-4,5e-4,1e-4\n0.99e-3,5e-4,5e-4,1e-4\n").unwrap_err();
    assert!(e.contains("lines 2 and 3"), "{e}");
}

/// Messages name what the user wrote: paths of output directories that cannot be
/// written (in `check`, before any work), the line of the file (not of the rendered text
/// with the overrides in it), and long values cut to a readable length.
#[test]
fn messages_name_the_path_the_key_and_the_line_the_user_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let default = root().join("scenes/default.toml");
    for (out, words) in
        [(file.clone(), "is a file, not a directory"), (file.join("below"), "which is a file, not a directory")]
    {
        refused(&default, &[&format!("output.directory=\"{}\"", out.display())], &[], "output.directory", words);
    }
    // an override inserted into [particles] shifts the rendered text by a line: the error
    // in [time] must still point at the line of the file
    let text = include_str!("../scenes/default.toml");
    let line = text.lines().position(|l| l.starts_with("dem_step_fraction")).unwrap() + 1;
    let bad = text.replace("dem_step_fraction = 0.02", "dem_step_fraction = 0.5");
    let p = write_scene(dir.path(), "bad.toml", &bad);
    for set in [&[][..], &["particles.temperature=1.0", "fluid={viscosity=2e-5, density=1.2}"][..]] {
        let e = load_err(&bad, &p, set);
        assert!(e.contains(&format!("bad.toml:{line}:")), "{set:?}: expected line {line}: {e}");
    }
    // a long value is shown cut, with its length
    let long = "x".repeat(5000);
    let e = load_err(text, &default, &[&format!("particles.placement=\"{long}\"")]);
    assert!(e.len() < 400 && e.contains("(5002 characters)"), "{} characters: {e}", e.len());
}

/// Two runs cannot write one output directory: the second is refused (exit 2) naming the
/// holder's process. SIGTERM then ends the first with a checkpoint and exit 143.
#[test]
fn a_second_run_in_the_same_directory_is_refused_and_sigterm_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = |c: &mut Command| {
        c.args(["run", "--quiet", "--threads", "1", "--set", "domain.size_in_diameters=[20.0, 40.0, 20.0]"])
            .args(["--set", "time.duration_tstar=5", "--set", "output.vtk_interval=1.0"])
            .args(["--set", "output.checkpoint_interval=3e-4", "--set"])
            .arg(format!("output.directory=\"{}\"", out.display()));
    };
    let mut c = foamdem();
    args(&mut c);
    let first = c.stderr(std::process::Stdio::piped()).stdout(std::process::Stdio::null()).spawn().unwrap();
    let pid = first.id();
    let ck = out.join("checkpoint.bin");
    let started = Instant::now();
    while !ck.exists() {
        assert!(started.elapsed() < Duration::from_secs(120), "no checkpoint after two minutes");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut c = foamdem();
    args(&mut c);
    let second = c.output().unwrap();
    let err = stderr(&second);
    println!("second run: {err}");
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(err.contains("in use by another foamdem run") && err.contains(&format!("pid {pid}")), "{err}");
    // SIGTERM: the first finishes its fluid step, checkpoints, says how to resume
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGTERM) }, 0);
    let o = first.wait_with_output().unwrap();
    let err = stderr(&o);
    println!("first run: {err}");
    assert_eq!(o.status.code(), Some(143), "{err}");
    assert!(err.contains("terminated (SIGTERM)") && err.contains(&format!("foamdem run --resume {}", out.display())));
    let resumed = foamdem::pipeline::read_checkpoint(&ck).unwrap();
    assert!(resumed.completed_fluid_steps > 0);
}

/// Ctrl-C (SIGINT) ends a run at the end of a fluid step with a checkpoint (exit 130); the
/// run resumed from it ends bitwise where the uninterrupted run ends.
#[test]
fn ctrl_c_checkpoints_and_the_resumed_run_equals_the_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let run = |out: &Path| {
        let mut c = foamdem();
        c.args(["run", "--quiet", "--threads", "2", "--set", "domain.size_in_diameters=[20.0, 40.0, 20.0]"])
            .args(["--set", "time.duration_tstar=2", "--set", "output.vtk_interval=1.0"])
            .args(["--set", "output.checkpoint_interval=3e-4", "--set"])
            .arg(format!("output.directory=\"{}\"", out.display()));
        c
    };
    let full = dir.path().join("full");
    let o = run(&full).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let part = dir.path().join("part");
    let child = run(&part).stderr(std::process::Stdio::piped()).stdout(std::process::Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    while !part.join("checkpoint.bin").exists() {
        assert!(started.elapsed() < Duration::from_secs(120), "no checkpoint after two minutes");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    println!("{err}");
    assert_eq!(o.status.code(), Some(130), "the run ended before the signal, or not by it: {err}");
    assert!(err.contains("interrupted (SIGINT)") && err.contains("checkpoint written"), "{err}");
    let o = foamdem().args(["run", "--quiet", "--threads", "2", "--resume"]).arg(&part).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (std::fs::read(full.join("series.csv")).unwrap(), std::fs::read(part.join("series.csv")).unwrap());
    assert!(a == b, "series differ after the interrupted run was resumed");
}

/// Snapshots: a flipped byte, a header whose count overflows the size arithmetic, NaN
/// inside, and snapshots of two runs in one folder are each refused naming the file.
#[test]
fn snapshots_are_checked_before_they_are_used() {
    use foamdem::bench::filter::synthetic_snapshot;
    use foamdem::io::snapshot::Snapshot;
    let dir = tempfile::tempdir().unwrap();
    let s = synthetic_snapshot(500, [4, 8, 4], 1);
    let bytes = s.to_bytes();
    assert_eq!(Snapshot::from_bytes(&bytes).unwrap(), s);
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 4;
    assert!(Snapshot::from_bytes(&flipped).unwrap_err().contains("checksum"));
    for n in [u64::MAX, u64::MAX / 14 + 1, 1 << 40] {
        let mut huge = bytes.clone();
        huge[8..16].copy_from_slice(&n.to_le_bytes());
        let e = Snapshot::from_bytes(&huge).unwrap_err();
        assert!(e.contains("does not hold"), "{e}");
    }
    let mut nan = s.clone();
    nan.beta[17] = f64::NAN;
    let p = dir.path().join("snapshot_000000.fdsnap");
    nan.write(&p).unwrap();
    let e = Snapshot::read(&p).unwrap_err();
    assert!(e.contains("snapshot_000000.fdsnap") && e.contains("non-finite beta") && e.contains("index 17"), "{e}");
    // two runs in one folder
    s.write(&p).unwrap();
    synthetic_snapshot(600, [4, 8, 4], 2).write(&dir.path().join("snapshot_000001.fdsnap")).unwrap();
    let settings = foamdem::post::FilterSettings { from_tstar: 0.0, min_samples: 1, ..Default::default() };
    let e = foamdem::post::filter_run(dir.path(), &settings, None).unwrap_err();
    println!("{e}");
    assert!(e.contains("snapshot_000001.fdsnap") && e.contains("particle count 600 differs from 500"), "{e}");
}
