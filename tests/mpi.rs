//! `mpirun -np N foamdem run SCENE` (docs/parallel.md) against the serial run of the same
//! command line. Needs OpenMPI and a binary built with `--features mpi`: scripts/test
//! installs it (scripts/install-mpi.sh) and runs these with
//! `cargo test --release --features mpi --test mpi -- --ignored`.

use foamdem::io::series::NumericTable;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_foamdem");

/// The dense granular gas of tests/parallel.rs for 0.6 ms (about 1,800 steps, a hundred
/// rebuilds with migrations). Longer, the round-off of the sums' order (below) grows as
/// chaos does: at 1.5 ms the largest overlap differs in its ninth digit.
fn gas_args(out: &Path) -> Vec<String> {
    [
        "run",
        "scenes/granular_gas.toml",
        "--quiet",
        "--threads",
        "1",
        "--set",
        "domain.size_in_diameters=[12.0, 48.0, 12.0]",
        "--set",
        "particles.volume_fraction=0.2",
        "--set",
        "particles.temperature=0.1",
        "--set",
        "time.duration=0.0006",
        "--set",
        "output.series_interval=6e-6",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain(["--set".to_string(), format!("output.directory={:?}", out.display().to_string())])
    .collect()
}

fn mpirun(n: usize, args: &[String]) -> Output {
    Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", &n.to_string(), BIN])
        .args(args)
        .output()
        .expect("mpirun (scripts/install-mpi.sh installs it)")
}

/// `run --resume DIR --set SET` on one thread each, quietly.
fn resume_args(dir: &Path, set: String) -> Vec<String> {
    let dir = dir.display().to_string();
    ["run", "--quiet", "--threads", "1", "--resume", &dir, "--set", &set].iter().map(|s| s.to_string()).collect()
}

/// Start `mpirun -np 2 foamdem ARGS`, wait until RUN/series.csv has `rows` lines, send
/// SIGUSR1 to mpirun and wait for it: its exit status, its stderr and how long it took
/// after the signal.
fn stop_with_sigusr1(args: &[String], run: &Path, rows: usize) -> (std::process::ExitStatus, String, Duration) {
    let mut child = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "2", BIN])
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let count = || std::fs::read_to_string(run.join("series.csv")).map_or(0, |t| t.lines().count());
    while count() < rows {
        assert!(start.elapsed() < Duration::from_secs(120), "the run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    Command::new("kill").args(["-USR1", &child.id().to_string()]).status().unwrap();
    let signalled = Instant::now();
    let status = child.wait().unwrap();
    let waited = signalled.elapsed();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    println!("stopped {waited:?} after the signal, {status:?}\n{err}");
    (status, err, waited)
}

/// The neighbour rebuilds a run's summary reports ("..., N neighbour rebuilds)").
fn neighbour_rebuilds(summary: &str) -> u64 {
    let at = summary.find(" neighbour rebuilds").unwrap_or_else(|| panic!("no rebuild count in {summary}"));
    let count = summary[..at].rsplit(|c: char| !c.is_ascii_digit()).next().unwrap();
    count.parse().unwrap_or_else(|_| panic!("a rebuild count in {summary}"))
}

fn require_mpi_build() {
    let probe = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "2", BIN, "run", "--help"])
        .output()
        .expect("mpirun (scripts/install-mpi.sh installs it)");
    assert!(probe.status.success(), "mpirun cannot start foamdem: {}", String::from_utf8_lossy(&probe.stderr));
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn two_three_and_four_processes_write_the_serial_series() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let serial = dir.path().join("serial");
    let out = Command::new(BIN).args(gas_args(&serial)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let serial_rebuilds = neighbour_rebuilds(&String::from_utf8_lossy(&out.stdout));
    let path = serial.join("series.csv");
    let reference = NumericTable::read(&path).unwrap();
    let col = |name: &str| reference.column(name, &path).unwrap();
    // slabs along y, and a 2 x 1 x 2 grid of sub-boxes (domain.process_grid)
    for (n, grid) in [(2, None), (3, None), (4, None), (4, Some([2, 1, 2]))] {
        let run = dir.path().join(format!("np{n}{}", if grid.is_some() { "grid" } else { "" }));
        let mut args = gas_args(&run);
        if let Some([x, y, z]) = grid {
            args.extend(["--set".to_string(), format!("domain.process_grid=[{x}, {y}, {z}]")]);
        }
        let out = mpirun(n, &args);
        assert!(out.status.success(), "{n} processes: {}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        let [x, y, z] = grid.unwrap_or([1, n, 1]);
        assert!(text.contains(&format!("{n} processes ({x} x {y} x {z} along x, y, z)")), "{text}");
        // the processes decide each rebuild together (an allreduce overlapped with the
        // ghosts' messages), at the steps the serial run rebuilds
        assert_eq!(neighbour_rebuilds(&text), serial_rebuilds, "{n} processes: rebuilds\n{text}");
        let p = run.join("series.csv");
        let got = NumericTable::read(&p).unwrap();
        assert_eq!(got.header, reference.header);
        assert_eq!(got.rows.len(), reference.rows.len(), "{n} processes: rows");
        for (a, b) in reference.rows.iter().zip(&got.rows) {
            // the particles move bitwise as in the serial run (tests/parallel.rs), so the
            // counts are equal and the sums differ only by the order of the processes' parts
            for c in ["step", "contacts", "wall_contacts", "sliding_contacts"] {
                assert_eq!(a[col(c)], b[col(c)], "{n} processes, t = {}: {c}", a[0]);
            }
            for c in ["kinetic_energy", "rotational_energy", "elastic_energy", "max_relative_overlap"] {
                let (x, y) = (a[col(c)], b[col(c)]);
                assert!((x - y).abs() <= 1e-9 * x.abs().max(1e-30), "{n} processes, t = {}: {c} {x} vs {y}", a[0]);
            }
        }
        // the last VTK output as ParaView's parallel format: an index naming one piece per
        // process, the pieces holding every particle once
        let index = std::fs::read_to_string(run.join("particles_000001.pvtu")).unwrap();
        assert!(index.contains("PUnstructuredGrid"), "{index}");
        let pieces: Vec<&str> = index.split("<Piece Source=\"").skip(1).map(|r| r.split('"').next().unwrap()).collect();
        assert_eq!(pieces.len(), n, "{n} processes: one piece each: {index}");
        let mut ids: Vec<i64> = pieces.iter().flat_map(|f| vtu_ids(&run.join(f))).collect();
        ids.sort_unstable();
        let serial_ids = vtu_ids(&serial.join("particles_000001.vtu"));
        assert_eq!(ids, serial_ids, "{n} processes: the pieces hold every particle once");
    }
}

/// The particle ids of a .vtu that foamdem wrote (its first appended array, after the
/// `_` that starts the raw data: a u64 byte count, then Int64 ids).
fn vtu_ids(path: &Path) -> Vec<i64> {
    let bytes = std::fs::read(path).unwrap();
    let marker = b"<AppendedData encoding=\"raw\">\n   _";
    let at = bytes.windows(marker.len()).position(|w| w == marker).expect("appended data") + marker.len();
    let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
    let text = String::from_utf8_lossy(&bytes[..at]);
    let n: usize = text.split("NumberOfPoints=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
    assert_eq!(len, 8 * n, "{}: the id array holds NumberOfPoints ids", path.display());
    bytes[at + 8..at + 8 + len].chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect()
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn a_bad_scene_is_refused_once_and_every_process_exits_2() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let mut args = gas_args(&dir.path().join("bad"));
    args.extend(["--set".to_string(), "particles.volume_fraction=0.9".to_string()]);
    let out = mpirun(3, &args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.matches("particles.volume_fraction").count(), 1, "said once, by rank 0: {err}");
    assert!(!dir.path().join("bad").exists(), "nothing written");
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn a_process_that_dies_stops_the_others_within_seconds() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("killed");
    let mut args = gas_args(&run);
    args.extend(["--set".to_string(), "time.duration=10.0".to_string()]); // hours if left alone
    let start = Instant::now();
    let child = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "3", BIN])
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // whatever happens below, the hours-long job does not outlive the test
    struct KillOnDrop(std::process::Child);
    impl Drop for KillOnDrop {
        fn drop(&mut self) {
            // SIGTERM: mpirun passes it on to its processes (SIGKILL would orphan them)
            let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status();
            let _ = self.0.wait();
        }
    }
    let mut guard = KillOnDrop(child);
    let child = &mut guard.0;
    // wait until the run is under way (series.csv has its first row), then kill one process
    while std::fs::metadata(run.join("series.csv")).map_or(true, |m| m.len() == 0) {
        assert!(start.elapsed() < Duration::from_secs(60), "the run did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(1));
    let pids = Command::new("pgrep").args(["-f", &run.display().to_string()]).output().unwrap();
    let pids: Vec<String> = String::from_utf8_lossy(&pids.stdout).lines().map(String::from).collect();
    let workers: Vec<&String> = pids.iter().filter(|p| p.parse::<u32>().ok() != Some(child.id())).collect();
    assert!(workers.len() >= 3, "the three foamdem processes: {pids:?}");
    let killed = Instant::now();
    Command::new("kill").args(["-9", workers[1]]).status().unwrap();
    let status = child.wait().unwrap();
    let took = killed.elapsed();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    println!("stopped {took:?} after the kill, status {status:?}\n{err}");
    assert!(!status.success());
    assert!(took < Duration::from_secs(20), "the others ran on for {took:?}");
    assert!(err.to_lowercase().contains("signal") || err.contains("rank"), "mpirun names the process: {err}");
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn a_checkpoint_written_on_two_processes_is_resumed_on_three() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let (whole, split) = (dir.path().join("whole"), dir.path().join("split"));
    let out = mpirun(2, &gas_args(&whole));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // the first 0.3 ms on 2 processes, then the rest on 3 from its checkpoint
    let mut first = gas_args(&split);
    first.extend(["--set".to_string(), "time.duration=0.0003".to_string()]);
    let out = mpirun(2, &first);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rest = resume_args(&split, "time.duration=0.0006".to_string());
    let out = mpirun(3, &rest);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (pa, pb) = (whole.join("series.csv"), split.join("series.csv"));
    let (a, b) = (NumericTable::read(&pa).unwrap(), NumericTable::read(&pb).unwrap());
    assert_eq!(a.rows.len(), b.rows.len(), "the resumed series continues where the checkpoint was");
    let col = |name: &str| a.column(name, &pa).unwrap();
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(x[col("step")], y[col("step")]);
        assert_eq!(x[col("contacts")], y[col("contacts")], "t = {}", x[0]);
        let (u, v) = (x[col("kinetic_energy")], y[col("kinetic_energy")]);
        assert!((u - v).abs() <= 1e-9 * u, "t = {}: kinetic energy {u} vs {v}", x[0]);
    }
    // a serial resume of it says how to continue it
    let out = Command::new(BIN).args(["run", "--resume", &split.display().to_string()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("mpirun -np N foamdem run"), "{err}");
}

/// The embedded default (four-way coupled, native gas) for 0.3 t* with the in-run filtered
/// statistics from the start.
fn coupled_args(out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "run",
        "--quiet",
        "--threads",
        "1",
        "--set",
        "time.duration_tstar=0.3",
        "--set",
        "output.series_interval=1e-4",
        "--set",
        "output.snapshot_interval=1e-3",
        "--set",
        "filter.interval=2e-4",
        "--set",
        "filter.from_tstar=0",
        "--set",
        "filter.filters=[\"3\", \"5\"]",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v.extend(["--set".to_string(), format!("output.directory={:?}", out.display().to_string())]);
    v
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn a_coupled_run_over_two_and_three_processes_writes_the_serial_outputs() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let serial = dir.path().join("serial");
    let out = Command::new(BIN).args(coupled_args(&serial, &[])).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let path = serial.join("series.csv");
    let reference = NumericTable::read(&path).unwrap();
    let col = |name: &str| reference.column(name, &path).unwrap();
    let bins = |d: &Path| NumericTable::read(&d.join("filter/bins_3cells.csv")).unwrap();
    let reference_bins = bins(&serial);
    let snapshots = |d: &Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "fdsnap"))
            .count()
    };
    for n in [2, 3] {
        let run = dir.path().join(format!("np{n}"));
        let out = mpirun(n, &coupled_args(&run, &[]));
        assert!(out.status.success(), "{n} processes: {}", String::from_utf8_lossy(&out.stderr));
        let p = run.join("series.csv");
        let got = NumericTable::read(&p).unwrap();
        assert_eq!(got.header, reference.header);
        assert_eq!(got.rows.len(), reference.rows.len(), "{n} processes: rows");
        // the particles move as in the serial run to round-off (tests/parallel.rs); the
        // sums differ by the order of the processes' parts
        for (a, b) in reference.rows.iter().zip(&got.rows) {
            assert_eq!(a[col("time")], b[col("time")], "{n} processes: the same fluid steps");
            let scale = ["slip_x", "slip_y", "slip_z"].iter().fold(0.0f64, |m, c| m.max(a[col(c)].abs()));
            for c in ["slip_x", "slip_y", "slip_z", "particle_velocity_y", "gas_velocity_y"] {
                let (x, y) = (a[col(c)], b[col(c)]);
                assert!((x - y).abs() <= 1e-8 * scale, "{n} processes, t = {}: {c} {x} vs {y}", a[0]);
            }
            for c in ["void_fraction_variance", "coordination_number"] {
                let (x, y) = (a[col(c)], b[col(c)]);
                assert!((x - y).abs() <= 1e-8 * x.abs().max(1e-30), "{n} processes, t = {}: {c} {x} vs {y}", a[0]);
            }
        }
        assert_eq!(snapshots(&run), snapshots(&serial), "{n} processes: snapshots");
        assert!(snapshots(&run) >= 3);
        // the in-run filtered statistics from the gathered particles: the same samples
        let (a, b) = (&reference_bins, bins(&run));
        let c = |name: &str| a.header.iter().position(|h| h == name).unwrap();
        assert_eq!(a.rows.len(), b.rows.len());
        let mut filled = 0;
        for (x, y) in a.rows.iter().zip(&b.rows) {
            assert_eq!(x[c("count")], y[c("count")], "{n} processes: bin at phi {}", x[0]);
            if x[c("count")] > 0.0 {
                filled += 1;
                let (u, v) = (x[c("normalised_drag")], y[c("normalised_drag")]);
                assert!(
                    (u - v).abs() <= 1e-9 * u.abs(),
                    "{n} processes, bin at phi {}: normalised drag {u} vs {v}",
                    x[0]
                );
            }
        }
        assert!(filled >= 3, "{filled} filled bins");
        // the snapshots are in pieces, one per process, which `foamdem filter` reads as
        // the serial run's: the same samples per bin
        let piece_count = std::fs::read_dir(&run)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".fdsnap-piece"))
            .count();
        assert_eq!(piece_count, n * snapshots(&run), "{n} processes: a piece per process and snapshot");
        let post = |d: &Path| {
            let out = d.join("post");
            let args = ["filter", &d.display().to_string(), "--filters", "3", "--from-tstar", "0", "--out"];
            let o = Command::new(BIN).args(args).arg(&out).output().unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            NumericTable::read(&out.join("bins_3cells.csv")).unwrap()
        };
        let (a, b) = (post(&serial), post(&run));
        assert_eq!(a.rows.len(), b.rows.len());
        for (x, y) in a.rows.iter().zip(&b.rows) {
            assert_eq!(x[c("count")], y[c("count")], "{n} processes, foamdem filter: bin at phi {}", x[0]);
        }
    }
}

/// The optional forces over processes (the hydrodynamic torque and the fluctuating drag,
/// which drive the particles' spin and add a random force): 2 processes write the serial
/// run's series to round-off; without the fluctuating drag the slip is another.
#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn the_torque_and_the_fluctuating_drag_run_over_processes_as_in_the_serial_run() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let optional = [
        "--set",
        "coupling.hydrodynamic_torque=true",
        "--set",
        "coupling.fluctuating_drag={relative_intensity=0.3, correlation_time=2e-5, seed=3}",
        "--set",
        "time.duration_tstar=0.15",
    ];
    let (serial, split, plain) = (dir.path().join("serial"), dir.path().join("np2"), dir.path().join("plain"));
    let out = Command::new(BIN).args(coupled_args(&serial, &optional)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = mpirun(2, &coupled_args(&split, &optional));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    same_coupled_series(&serial, &split, 1e-8, "2 processes with the optional forces");
    // the same run without them moves differently: the comparison above can fail
    let out = mpirun(2, &coupled_args(&plain, &["--set", "time.duration_tstar=0.15"]));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let differs = std::panic::catch_unwind(|| same_coupled_series(&serial, &plain, 1e-8, "")).is_err();
    assert!(differs, "the optional forces changed nothing the series shows");
}

/// Series rows of two runs of one scene: the same fluid steps, slips within `tolerance` of
/// the largest slip component.
fn same_coupled_series(a: &Path, b: &Path, tolerance: f64, who: &str) {
    let (pa, pb) = (a.join("series.csv"), b.join("series.csv"));
    let (x, y) = (NumericTable::read(&pa).unwrap(), NumericTable::read(&pb).unwrap());
    assert_eq!(x.rows.len(), y.rows.len(), "{who}: rows");
    let col = |name: &str| x.column(name, &pa).unwrap();
    for (r, s) in x.rows.iter().zip(&y.rows) {
        assert_eq!(r[col("time")], s[col("time")], "{who}: the same fluid steps");
        let scale = ["slip_x", "slip_y", "slip_z"].iter().fold(0.0f64, |m, c| m.max(r[col(c)].abs()));
        for c in ["slip_x", "slip_y", "slip_z", "particle_velocity_y"] {
            let (u, v) = (r[col(c)], s[col(c)]);
            assert!((u - v).abs() <= tolerance * scale, "{who}, t = {}: {c} {u} vs {v}", r[0]);
        }
    }
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn a_coupled_checkpoint_written_on_two_processes_is_resumed_on_three() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let (whole, split) = (dir.path().join("whole"), dir.path().join("split"));
    let out = mpirun(2, &coupled_args(&whole, &[]));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // stop the first part at one of the whole run's fluid-step ends, so both runs take the
    // same fluid steps (a run shortens its last step to end on time)
    let path = whole.join("series.csv");
    let table = NumericTable::read(&path).unwrap();
    // (t* to 11 digits: its DEM step count rounds to the row's)
    let middle = table.rows[table.rows.len() / 2][table.column("tstar", &path).unwrap()];
    let out = mpirun(2, &coupled_args(&split, &["--set", &format!("time.duration_tstar={middle}")]));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // written in parallel: one piece per process beside the index
    let pieces = |d: &Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("checkpoint_"))
            .count()
    };
    assert_eq!(pieces(&split), 2, "the checkpoint of 2 processes is in 2 pieces");
    let rest = resume_args(&split, "time.duration_tstar=0.3".to_string());
    let out = mpirun(3, &rest);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(pieces(&split), 3, "resumed on 3, its checkpoints are in 3 pieces (the 2 older ones gone)");
    // the resumed processes rebuild their lists from the checkpoint, so the contact sums
    // run in another order from there: round-off, not a jump
    same_coupled_series(&whole, &split, 1e-7, "resumed on 3");
    // the in-run filter accumulation went on from the checkpoint's
    let bins = |d: &Path| NumericTable::read(&d.join("filter/bins_3cells.csv")).unwrap();
    let (a, b) = (bins(&whole), bins(&split));
    let c = |name: &str| a.header.iter().position(|h| h == name).unwrap();
    let total = |t: &NumericTable| t.rows.iter().map(|r| r[c("count")]).sum::<f64>();
    assert_eq!(total(&a), total(&b), "the resumed run's filter samples all the particles at every sample time");
    for (x, y) in a.rows.iter().zip(&b.rows).filter(|(x, _)| x[c("count")] > 1000.0) {
        let (u, v) = (x[c("normalised_drag")], y[c("normalised_drag")]);
        assert!((u - v).abs() <= 1e-6 * u.abs(), "bin at phi {}: normalised drag {u} vs {v}", x[0]);
    }
    // a serial resume says to use mpirun
    let out = Command::new(BIN).args(["run", "--resume", &split.display().to_string()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("coupled run over several processes") && err.contains("mpirun -np N foamdem run"), "{err}");
}

#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn sigusr1_to_mpirun_stops_a_coupled_run_with_a_checkpoint() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("stopped");
    let args = coupled_args(&run, &["--set", "time.duration_tstar=10", "--set", "filter.from_tstar=100"]);
    let (status, err, _) = stop_with_sigusr1(&args, &run, 4);
    assert!(!status.success(), "a stopped run is not a finished one");
    assert_eq!(err.matches("stopped (SIGUSR1)").count(), 1, "said once, by rank 0: {err}");
    assert!(err.contains("resume with: mpirun -np N foamdem run --resume"), "{err}");
    // the checkpoint is that of the last fluid step in the series: resume it a little further
    let path = run.join("series.csv");
    let table = NumericTable::read(&path).unwrap();
    let t_end = table.rows.last().unwrap()[table.column("tstar", &path).unwrap()];
    let rest = resume_args(&run, format!("time.duration_tstar={}", t_end + 0.02));
    let out = mpirun(3, &rest);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = NumericTable::read(&path).unwrap();
    let t_resumed = table.rows.last().unwrap()[table.column("tstar", &path).unwrap()];
    // (to the DEM step nearest the requested end)
    assert!(t_resumed > t_end + 0.015, "resumed from t* {t_end} to {t_resumed}");
}

/// SIGUSR1 to mpirun stops a dry run over processes within a few seconds: every process
/// agrees on the stop within 50 DEM steps, rank 0 writes the checkpoint and says once how
/// to resume, the run exits 138. Resumed on as many processes, it ends where a run
/// that was never stopped ends (kinetic energy per row within 1e-12, contacts equal).
#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn sigusr1_to_mpirun_stops_a_dry_run_with_a_checkpoint() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("stopped");
    let mut args = gas_args(&run);
    args.extend(["--set".to_string(), "time.duration=0.5".to_string()]);
    let (status, err, waited) = stop_with_sigusr1(&args, &run, 20);
    assert!(waited < Duration::from_secs(10), "{waited:?}");
    assert_eq!(status.code(), Some(138), "{err}");
    assert_eq!(err.matches("stopped (SIGUSR1) after DEM step").count(), 1, "said once, by rank 0: {err}");
    assert!(err.contains("resume with: mpirun -np N foamdem run --resume"), "{err}");
    // resumed a little further on 2 processes, against a run to the same end never stopped
    let path = run.join("series.csv");
    let table = NumericTable::read(&path).unwrap();
    let t_stop = table.rows.last().unwrap()[0];
    let end = format!("time.duration={:e}", t_stop + 1.2e-4);
    let rest = resume_args(&run, end.clone());
    let out = mpirun(2, &rest);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let whole = dir.path().join("whole");
    let mut args = gas_args(&whole);
    args.extend(["--set".to_string(), end]);
    let out = mpirun(2, &args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let pw = whole.join("series.csv");
    let (a, b) = (NumericTable::read(&pw).unwrap(), NumericTable::read(&path).unwrap());
    assert_eq!(a.rows.len(), b.rows.len(), "the resumed series continues where the checkpoint was");
    let col = |name: &str| a.column(name, &pw).unwrap();
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(x[col("step")], y[col("step")]);
        assert_eq!(x[col("contacts")], y[col("contacts")], "t = {}", x[0]);
        let (u, v) = (x[col("kinetic_energy")], y[col("kinetic_energy")]);
        assert!((u - v).abs() <= 1e-12 * u, "t = {}: kinetic energy {u} vs {v}", x[0]);
    }
}

/// A coupled run over processes with the gas in OpenFOAM: rank 0 drives one foamdemFoam
/// (serial, and decomposed over 2 OpenFOAM processors, an mpirun inside the mpirun) and
/// broadcasts its answers. The embedded default on cells of 6.66 d for 0.3 t*: the series
/// of 2 processes follows the serial foamdem run with the same foamdemFoam within 1e-8 of
/// the slip (the DEM's sums in another order, then the gas solve's tolerance); the summary
/// says who drove the gas. A checkpoint of it (foamdemFoam's state inside) resumes on 3
/// processes and continues the uninterrupted run's series within 1e-7.
#[test]
#[ignore = "needs MPI, OpenFOAM and --features mpi: scripts/test runs it"]
fn a_coupled_run_over_processes_drives_openfoam_from_rank_0() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let of = ["--fluid", "openfoam", "--exchange", "shm", "--set", "coupling.cell_size_in_diameters=6.66"];
    for foam_processes in [1, 2] {
        let key = format!("coupling.openfoam_processes={foam_processes}");
        let mut extra: Vec<&str> = of.to_vec();
        extra.extend(["--set", &key]);
        let serial = dir.path().join(format!("serial_{foam_processes}"));
        let out = Command::new(BIN).args(coupled_args(&serial, &extra)).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let over = dir.path().join(format!("over2_{foam_processes}"));
        let mut args = coupled_args(&over, &extra);
        args.retain(|a| a != "--quiet");
        let out = mpirun(2, &args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains("driven by rank 0 of 2"), "{stdout}");
        same_coupled_series(&serial, &over, 1e-8, &format!("OpenFOAM on {foam_processes}, 2 processes"));
    }
    // half the run on 2 processes (to one of the whole run's fluid-step ends, so that both
    // take the same steps), the rest on 3 from its checkpoint
    let whole = dir.path().join("over2_1");
    let path = whole.join("series.csv");
    let table = NumericTable::read(&path).unwrap();
    let middle = table.rows[table.rows.len() / 2][table.column("tstar", &path).unwrap()];
    let split = dir.path().join("split");
    let mut first = coupled_args(&split, &of);
    first.extend(["--set".to_string(), format!("time.duration_tstar={middle}")]);
    let out = mpirun(2, &first);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rest = resume_args(&split, "time.duration_tstar=0.3".to_string());
    let out = mpirun(3, &rest);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    same_coupled_series(&whole, &split, 1e-7, "resumed on 3");
}

/// The homogeneous suspension (scenes/homogeneous_suspension.toml: 4,000 particles on a
/// lattice, two-way, starting at Beetstra's force-balance slip 0.607 u_t under a gas at
/// rest) for 0.3 t* over 2, 3 and 4 processes: the series follows the serial run within
/// 1e-8 of the slip, and the slip stays at the analytic value (`foamdem drag --law
/// beetstra --phi 0.05`: 0.60682 u_t) within 0.5%, as the serial run's does.
#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn the_homogeneous_suspension_over_two_to_four_processes_keeps_the_analytic_slip() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let args = |out: &Path| -> Vec<String> {
        ["run", "scenes/homogeneous_suspension.toml", "--quiet", "--threads", "1", "--set", "time.duration_tstar=0.3"]
            .iter()
            .map(|s| s.to_string())
            .chain(["--set".to_string(), format!("output.directory={:?}", out.display().to_string())])
            .collect()
    };
    let serial = dir.path().join("serial");
    let out = Command::new(BIN).args(args(&serial)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let analytic = 0.6068201977445494;
    let path = serial.join("series.csv");
    let table = NumericTable::read(&path).unwrap();
    let slip = table.column("slip_along_gravity_over_terminal", &path).unwrap();
    let last = table.rows.last().unwrap()[slip];
    assert!((last - analytic).abs() < 5e-3 * analytic, "serial: slip {last} against {analytic}");
    for n in [2, 3, 4] {
        let run = dir.path().join(format!("np{n}"));
        let out = mpirun(n, &args(&run));
        assert!(out.status.success(), "{n} processes: {}", String::from_utf8_lossy(&out.stderr));
        same_coupled_series(&serial, &run, 1e-8, &format!("{n} processes"));
        let p = run.join("series.csv");
        let t = NumericTable::read(&p).unwrap();
        let got = t.rows.last().unwrap()[slip];
        assert!((got - analytic).abs() < 5e-3 * analytic, "{n} processes: slip {got} against {analytic}");
    }
}

/// `foamdem bench fluid --json` on `n` processes (1: without mpirun) of `threads` threads.
fn bench_fluid(n: usize, threads: usize, cells: &str) -> serde_json::Value {
    let args: Vec<String> = ["bench", "fluid", "--cells", cells, "--steps", "3", "--json", "--threads"]
        .iter()
        .map(|s| s.to_string())
        .chain([threads.to_string()])
        .collect();
    let out = mpirun(n, &args);
    assert!(out.status.success(), "{n} x {threads}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{n} x {threads}: {e}"))
}

/// The native gas step split over 2, 3 and 4 MPI processes (and 2 of 2 threads, whose
/// thread 0 calls MPI from a pool thread) against one (`mpirun -np 1`, the same gas split
/// along y on the exchanged grid): the kinetic energy after
/// 3 steps of the decaying field, the continuity error and the mean iteration counts
/// printed as the shortest decimal that reads back to the same double, so equal text is
/// equal bits (docs/parallel.md, "The native gas over processes").
#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn the_native_gas_step_over_mpi_processes_is_the_one_process_step_bitwise() {
    require_mpi_build();
    let alone = bench_fluid(1, 1, "16x32x16");
    assert_eq!(alone["processes"], 1);
    // 16 y-planes: 9 processes would have fewer than 2 each, and every one computes the
    // whole step (the same bits again)
    let (alone16, whole) = (bench_fluid(1, 1, "16x16x16"), bench_fluid(9, 1, "16x16x16"));
    assert_eq!(whole["split_over_processes"], 1, "{whole}");
    assert_eq!(whole["kinetic_energy_ratio"], alone16["kinetic_energy_ratio"]);
    for (n, threads) in [(2, 1), (3, 1), (4, 1), (2, 2)] {
        let split = bench_fluid(n, threads, "16x32x16");
        assert_eq!(split["processes"], n, "{split}");
        assert_eq!(split["split_over_processes"], n, "{split}");
        for key in
            ["kinetic_energy_ratio", "max_continuity_error", "mean_pressure_iterations", "mean_momentum_iterations"]
        {
            assert_eq!(split[key], alone[key], "{key} on {n} processes of {threads} threads");
        }
    }
}

/// More processes than the gas has pairs of y-planes: the embedded default on cells of
/// 16.6 d (2 x 8 x 2: at most 4 processes split one gas) on 5 processes, which compute two
/// copies of the gas (ranks 0-1 and 2-4, tests/parallel.rs), writes the serial series.
#[test]
#[ignore = "needs MPI and --features mpi: scripts/test runs it"]
fn more_processes_than_pairs_of_planes_write_the_serial_series() {
    require_mpi_build();
    let dir = tempfile::tempdir().unwrap();
    let args = |out: &Path| -> Vec<String> {
        let set = [
            "time.duration_tstar=0.3",
            "output.series_interval=1e-4",
            "coupling.cell_size_in_diameters=16.625",
            "output.vtk_interval=1e9",
        ];
        let mut v: Vec<String> = ["run", "--quiet", "--threads", "1"].iter().map(|s| s.to_string()).collect();
        for s in set {
            v.extend(["--set".to_string(), s.to_string()]);
        }
        v.extend(["--set".to_string(), format!("output.directory={:?}", out.display().to_string())]);
        v
    };
    let serial = dir.path().join("serial");
    let out = Command::new(BIN).args(args(&serial)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run = dir.path().join("np5");
    let out = mpirun(5, &args(&run));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (path, p) = (serial.join("series.csv"), run.join("series.csv"));
    let (reference, got) = (NumericTable::read(&path).unwrap(), NumericTable::read(&p).unwrap());
    let col = |name: &str| reference.column(name, &path).unwrap();
    assert_eq!(got.rows.len(), reference.rows.len());
    assert!(reference.rows.len() >= 4, "{} rows", reference.rows.len());
    for (a, b) in reference.rows.iter().zip(&got.rows) {
        let scale = ["slip_x", "slip_y", "slip_z"].iter().fold(0.0f64, |m, c| m.max(a[col(c)].abs()));
        for c in ["slip_x", "slip_y", "slip_z", "gas_velocity_y", "void_fraction_variance"] {
            let (x, y) = (a[col(c)], b[col(c)]);
            let s = if c == "void_fraction_variance" { x.abs() } else { scale };
            assert!((x - y).abs() <= 1e-8 * s, "t = {}: {c} {x} vs {y}", a[0]);
        }
    }
}
