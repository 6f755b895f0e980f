//! A dry granular scene over several processes (`crate::parallel`): the same outputs as
//! the serial dry loop, written by rank 0 (series.csv from sums over the processes, the
//! particles gathered for VTK), whatever the number of processes.

use super::{DryTotals, RunSummary, SERIES_COLUMNS};
use crate::io::{self, series::Series};
use crate::parallel::pieces::{self, Pieces};
use crate::parallel::{Communicator, DecomposedDem, DecomposedState, DemSettings, ProcessGrid, Traffic};
use crate::scene::Scene;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The state of a decomposed dry run, written in parallel ([`crate::parallel::pieces`]):
/// each process's particles and springs in its own piece, and the index
/// `DIR/checkpoint.bin` (bincode, sealed, written atomically by rank 0) with the scene as
/// run, the run's running totals and the pieces. Any number of processes can continue
/// it; as read back for a process, `state` holds the particles of the pieces it read.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct DecomposedCheckpoint {
    pub version: u32,
    pub processes: usize,
    pub scene_source: PathBuf,
    pub scene_text: String,
    pub state: DecomposedState,
    pub pieces: Pieces,
    /// bytes of series.csv at the checkpoint (a resumed run truncates to it)
    pub series_bytes: u64,
    pub vtk_entries: Vec<(f64, String)>,
    pub momentum_start: [f64; 3],
    pub momentum_scale: f64,
    pub kinetic_energy_start: f64,
    pub max_relative_overlap: f64,
}

/// 3: the pieces' spans along x, y and z (2 had y alone)
const DECOMPOSED_VERSION: u32 = 3;
const DECOMPOSED_TAG: &[u8; 8] = b"FDDECK02";
/// the tag of a process's piece (its particles and springs)
const PIECE_TAG: &[u8; 8] = b"FDDEPC02";

/// Read and check `path` as a decomposed run's checkpoint.
pub fn read_checkpoint(path: &Path) -> anyhow::Result<DecomposedCheckpoint> {
    let bytes =
        std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: cannot read the checkpoint: {e}", path.display()))?;
    let payload = io::sealed::unseal(&bytes, DECOMPOSED_TAG, path, "checkpoint of a run over processes")
        .map_err(anyhow::Error::msg)?;
    super::run::check_version(payload, DECOMPOSED_VERSION, path)?;
    bincode::deserialize(payload).map_err(|e| anyhow::anyhow!("{}: not a foamdem checkpoint ({e})", path.display()))
}

/// `foamdem run --resume DIR` of a run over processes, on process `rank` of `processes`:
/// its checkpoint with the particles of the pieces this process needs, and its scene with
/// `overrides` (the keys a resume may change), checked before any work.
pub fn load_resume(
    dir: &Path,
    overrides: &[String],
    rank: usize,
    processes: usize,
) -> anyhow::Result<(Scene, DecomposedCheckpoint)> {
    super::run::check_resume_overrides(overrides)?;
    let mut checkpoint = read_checkpoint(&dir.join("checkpoint.bin"))?;
    let mut scene = crate::scene::from_str(&checkpoint.scene_text, &checkpoint.scene_source, overrides)?;
    scene.output.directory = dir.to_path_buf();
    // only where the sub-boxes lie matters here, not how far the ghosts reach
    let grid = ProcessGrid::new(&scene.domain, processes, scene.process_grid, 0.0).map_err(anyhow::Error::msg)?;
    let count = checkpoint.state.global_count;
    let parts = pieces::read_for(dir, &checkpoint.pieces, PIECE_TAG, (&grid, rank), count, |p: &DecomposedState| {
        (p.particles.len(), p.step_count)
    })
    .map_err(anyhow::Error::msg)?;
    if !parts.is_empty() {
        checkpoint.state = DecomposedState::merge(parts).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    }
    anyhow::ensure!(
        checkpoint.state.step_count < scene.steps,
        "{}: the run is complete ({} of {} DEM steps); to go on, extend it: --set time.duration=... (or time.steps)",
        dir.display(),
        checkpoint.state.step_count,
        scene.steps
    );
    Ok((scene, checkpoint))
}

/// What a decomposed run reports: the serial summary (on rank 0) and each process's
/// traffic.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DecomposedSummary {
    pub processes: usize,
    /// processes along x, y, z
    pub grid: [usize; 3],
    pub run: RunSummary,
    /// per process, in rank order
    pub traffic: Vec<Traffic>,
    /// owned particles per process at the end, in rank order
    pub owned: Vec<usize>,
}

impl std::fmt::Display for DecomposedSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}", self.run)?;
        let [x, y, z] = self.grid;
        write!(f, "  {} processes ({x} x {y} x {z} along x, y, z):", self.processes)?;
        for (r, (t, n)) in self.traffic.iter().zip(&self.owned).enumerate() {
            let steps = t.halo_exchanges.max(1) as f64;
            write!(
                f,
                "\n    rank {r}: {n} particles, {} ghosts, {:.0} B sent per step for ghosts, {} rebuilds ({:.0} B each)",
                t.ghosts,
                t.halo_bytes as f64 / steps,
                t.rebuilds,
                t.rebuild_bytes as f64 / t.rebuilds.max(1) as f64
            )?;
        }
        Ok(())
    }
}

/// Rank 0 takes the scene's output directory (creates it, locks it, writes the scene
/// summary); every process learns whether it could before any waits on it. The lock is
/// rank 0's (`None` elsewhere).
pub(super) fn take_output_directory<C: Communicator>(
    scene: &Scene,
    comm: &C,
) -> anyhow::Result<Option<io::lock::OutputLock>> {
    let out = &scene.output.directory;
    let setup = if comm.rank() == 0 {
        (|| -> anyhow::Result<io::lock::OutputLock> {
            std::fs::create_dir_all(out)
                .map_err(|e| anyhow::anyhow!("cannot create the output directory {}: {e}", out.display()))?;
            let lock = io::lock::OutputLock::acquire(out)?;
            io::atomic::write(&out.join("scene-summary.txt"), scene.summary().as_bytes())?;
            Ok(lock)
        })()
        .map(Some)
    } else {
        Ok(None)
    };
    if comm.max(&[setup.is_err() as u8 as f64])[0] > 0.0 {
        return Err(setup.err().unwrap_or_else(|| anyhow::anyhow!("rank 0 could not take the output directory")));
    }
    Ok(setup.unwrap_or(None))
}

/// DEM steps between two looks at the interrupt flag (a max over the processes): a
/// signal stops a dry run within this many steps.
const SIGNAL_CHECK_STEPS: u64 = 50;

/// Runs the dry scene `scene` on the processes of `comm`; rank 0 writes the outputs and
/// returns the summary, the others return `None`. A signal number in `interrupt` on any
/// process stops every process within [`SIGNAL_CHECK_STEPS`] steps, with a checkpoint
/// ([`super::Interrupted`]).
pub fn run_dry<C: Communicator>(
    scene: &Scene,
    comm: &C,
    resume: Option<DecomposedCheckpoint>,
    interrupt: Option<&std::sync::atomic::AtomicUsize>,
) -> anyhow::Result<Option<DecomposedSummary>> {
    anyhow::ensure!(
        scene.coupling.is_none(),
        "{}: a coupled scene runs over processes in pipeline::decomposed_coupled, not here",
        scene.source.display()
    );
    let root = comm.rank() == 0;
    let out = &scene.output.directory;
    let lock = take_output_directory(scene, comm)?;
    let settings = DemSettings {
        domain: scene.domain.clone(),
        contact: scene.contact,
        dt: scene.dem_step,
        gravity: scene.gravity,
        skin: scene.skin,
        process_grid: scene.process_grid,
    };
    let mut d = match &resume {
        Some(c) => DecomposedDem::from_state(comm, &c.state, settings),
        None => DecomposedDem::new(comm, scene.build_particles()?, settings),
    }
    .map_err(anyhow::Error::msg)?;
    let start_totals = d.totals();
    let (p0, scale) = match &resume {
        Some(c) => (Vector3::from(c.momentum_start), c.momentum_scale),
        None => (
            start_totals.momentum,
            start_totals
                .momentum_scale
                .max(start_totals.mass * scene.gravity.norm() * scene.dem_step * scene.steps as f64)
                .max(f64::MIN_POSITIVE),
        ),
    };
    let n = d.global_count;
    let dry_totals = |d: &DecomposedDem<C>| -> DryTotals {
        let t = d.totals();
        DryTotals {
            time: d.dem.time,
            step_count: d.dem.step_count,
            kinetic_energy: t.kinetic_energy,
            rotational_energy: t.rotational_energy,
            momentum: t.momentum,
            mass: t.mass,
            gravity: d.dem.gravity,
            stats: t.stats,
            particles: n,
            builds: d.traffic.rebuilds,
        }
    };
    let row = |d: &DecomposedDem<C>| dry_totals(d).series_row(p0, scale);
    let series_path = out.join("series.csv");
    let mut series = match (root, &resume) {
        (false, _) => None,
        (true, None) => Some(Series::create(&series_path, SERIES_COLUMNS)?),
        (true, Some(c)) => Some(Series::resume(&series_path, c.series_bytes, SERIES_COLUMNS.len())?),
    };
    let series_every = ((scene.output.series_interval / scene.dem_step).round() as u64).max(1);
    let vtk_every = scene.output.vtk_interval.map(|v| ((v / scene.dem_step).round() as u64).max(1));
    let checkpoint_every = ((scene.output.checkpoint_interval / scene.dem_step).round() as u64).max(1);
    let mut vtk_entries: Vec<(f64, String)> = resume.as_ref().map(|c| c.vtk_entries.clone()).unwrap_or_default();
    let write_vtk = |d: &DecomposedDem<C>, entries: &mut Vec<(f64, String)>| -> std::io::Result<()> {
        // one piece per process, the index and the collection from rank 0
        let stem = format!("particles_{:06}", entries.len());
        let index = d.write_vtk_pieces(out, &stem)?;
        entries.push((d.dem.time, format!("{stem}.pvtu")));
        if index.is_some() {
            io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(entries).as_bytes())?;
        }
        Ok(())
    };
    if resume.is_none() {
        let first = row(&d);
        if let Some(s) = series.as_mut() {
            s.row(&first)?;
        }
        if vtk_every.is_some() {
            write_vtk(&d, &mut vtk_entries)?;
        }
    }
    let ke0 = resume.as_ref().map_or(start_totals.kinetic_energy, |c| c.kinetic_energy_start);
    let wall = Instant::now();
    let mut max_overlap: f64 = resume.as_ref().map_or(0.0, |c| c.max_relative_overlap);
    let first_step = d.dem.step_count + 1;
    // what a resumed run keeps: the rows and files of the output grid, not those a run
    // writes at its end between two grid points (a longer run would not have them)
    let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let mut series_kept = if root { size(&series_path) } else { 0 };
    let mut vtk_kept = vtk_entries.len();
    // the steps after which the whole state is read (a row, a VTK output, a checkpoint,
    // the signal check that may end in one) are double-buffered, the others run in place
    let observed = |step: u64| {
        step.is_multiple_of(series_every)
            || step == scene.steps
            || vtk_every.is_some_and(|every| step.is_multiple_of(every))
            || step.is_multiple_of(checkpoint_every)
            || (interrupt.is_some() && step.is_multiple_of(SIGNAL_CHECK_STEPS))
    };
    for step in first_step..=scene.steps {
        if observed(step) {
            d.step();
        } else {
            d.step_in_place();
        }
        max_overlap = max_overlap.max(d.dem.stats.max_relative_overlap);
        if step % series_every == 0 || step == scene.steps {
            let r = row(&d);
            if let Some(s) = series.as_mut() {
                s.row(&r)?;
            }
            if root && step % series_every == 0 {
                series_kept = size(&series_path);
            }
        }
        if vtk_every.is_some_and(|every| step % every == 0 || step == scene.steps) {
            write_vtk(&d, &mut vtk_entries)?;
            if vtk_every.is_some_and(|every| step % every == 0) {
                vtk_kept = vtk_entries.len();
            }
        }
        let signal = match interrupt {
            Some(flag) if step % SIGNAL_CHECK_STEPS == 0 => {
                comm.max(&[flag.load(std::sync::atomic::Ordering::Relaxed) as f64])[0] as usize
            }
            _ => 0,
        };
        let stop = signal != 0 && step < scene.steps;
        if step % checkpoint_every == 0 || step == scene.steps || stop {
            // every process gives its part; rank 0 writes
            let max_overlap = comm.max(&[max_overlap])[0];
            // every process writes its own particles; then rank 0 the index naming them
            let piece = d.state_piece();
            let payload = bincode::serialize(&piece)?;
            let written = pieces::write(
                comm,
                out,
                piece.step_count,
                PIECE_TAG,
                &payload,
                piece.particles.len(),
                d.owned_spans(),
            )?;
            if let Some(written) = written {
                let c = DecomposedCheckpoint {
                    version: DECOMPOSED_VERSION,
                    processes: comm.size(),
                    scene_source: scene.source.clone(),
                    scene_text: scene.text.clone(),
                    state: DecomposedState { particles: Default::default(), springs: vec![], ..piece },
                    pieces: written,
                    series_bytes: series_kept,
                    vtk_entries: vtk_entries[..vtk_kept].to_vec(),
                    momentum_start: p0.into(),
                    momentum_scale: scale,
                    kinetic_energy_start: ke0,
                    max_relative_overlap: max_overlap,
                };
                let bytes = io::sealed::seal(DECOMPOSED_TAG, &bincode::serialize(&c)?);
                io::atomic::write(&out.join("checkpoint.bin"), &bytes)?;
                // the older checkpoints' pieces go only once the new index names its own
                pieces::retire(out, &c.pieces)?;
            }
            if stop {
                // nobody leaves before rank 0 has written it
                comm.max(&[0.0]);
                return Err(super::Interrupted {
                    signal,
                    fluid_step: step,
                    dry: true,
                    checkpoint: Some(out.join("checkpoint.bin")),
                    output_directory: out.clone(),
                    processes: comm.size(),
                }
                .into());
            }
        }
    }
    let wall = wall.elapsed().as_secs_f64();
    let end = dry_totals(&d);
    let max_overlap = comm.max(&[max_overlap])[0];
    let traffic = comm.all_gather(
        bincode::serialize(&[
            d.traffic.halo_bytes,
            d.traffic.halo_exchanges,
            d.traffic.rebuild_bytes,
            d.traffic.rebuilds,
            d.traffic.ghosts as u64,
            d.owned_count() as u64,
        ])
        .expect("numbers serialise"),
    );
    drop(lock);
    if !root {
        return Ok(None);
    }
    let (traffic, owned): (Vec<Traffic>, Vec<usize>) = traffic
        .iter()
        .map(|b| {
            let v: [u64; 6] = bincode::deserialize(b).expect("from a process of this build");
            (
                Traffic {
                    halo_bytes: v[0],
                    halo_exchanges: v[1],
                    rebuild_bytes: v[2],
                    rebuilds: v[3],
                    ghosts: v[4] as usize,
                },
                v[5] as usize,
            )
        })
        .unzip();
    let drift = end.momentum_drift(p0, scale);
    Ok(Some(DecomposedSummary {
        processes: comm.size(),
        grid: d.grid.dims,
        run: RunSummary {
            particles: n,
            steps: scene.steps,
            simulated_time: d.dem.time,
            wall_seconds: wall,
            ns_per_particle_step: wall * 1e9 / (scene.steps as f64 * n as f64),
            neighbor_rebuilds: d.traffic.rebuilds,
            kinetic_energy_start: ke0,
            kinetic_energy_end: end.kinetic_energy,
            rotational_energy_end: end.rotational_energy,
            momentum_drift: drift,
            max_relative_overlap: max_overlap,
            coordination_number_end: end.stats.coordination_number(n),
            output_directory: out.clone(),
            vtk_files: vtk_entries.len(),
        },
        traffic,
        owned,
    }))
}
