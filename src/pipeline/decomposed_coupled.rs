//! A coupled scene over several processes (`coupling::decomposed`: the DEM in slabs, the
//! native gas held by every process and its step split over them, or foamdemFoam
//! driven from rank 0 with its state broadcast,
//! `coupling::root_fluid`): the serial run's series.csv, VTK files and summary, written by
//! rank 0, whatever the number of processes.
//!
//! Snapshots are written in pieces (every process its particles, rank 0 an index with the
//! gas; `io::snapshot::read` merges them). For the in-run filtered statistics every
//! process filters and bins its own particles (it holds the whole gas), and rank 0 merges
//! the bins in rank order: no particle is gathered.
//!
//! Checkpoints are written in parallel ([`crate::parallel::pieces`]): every process writes
//! its own particles with their gas values (`DIR/checkpoint_STEP_pRANK.bin`), then rank 0
//! the index `DIR/checkpoint.bin` with the gas, the run's totals and the in-run filter
//! accumulation (all sealed and atomic). `mpirun -np M foamdem run --resume DIR` continues
//! on any M, each process reading only the pieces near its slab. SIGINT or SIGTERM on any
//! process stops every process after the fluid step, with a checkpoint.

use super::run::{substeps_for, Interrupted};
use super::{coupling_drag_law, CoupledRunSummary, COUPLED_SERIES_COLUMNS};
use crate::coupling::decomposed::{CoupledPiece, DecomposedCoupled, DecomposedCoupledState};
use crate::io::{self, series::Series};
use crate::mapping::Grid;
use crate::parallel::metered::Metered;
use crate::parallel::pieces::{self, Pieces};
use crate::parallel::{Communicator, DecomposedDem, DemSettings, ProcessGrid};
use crate::scene::{CouplingSpec, FluidChoice, Scene};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// A coupled run over processes at a fluid-step boundary (`DIR/checkpoint.bin`, bincode,
/// sealed): the scene as run, the loop's state, the totals, and the pieces that hold the
/// particles. As read back for a process, `simulation` holds the particles of the pieces
/// it read.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct CoupledProcessesCheckpoint {
    pub version: u32,
    /// processes that wrote it (any number resumes it)
    pub processes: usize,
    pub scene_source: PathBuf,
    pub scene_text: String,
    pub completed_fluid_steps: u64,
    pub simulation: DecomposedCoupledState,
    pub pieces: Pieces,
    pub totals: Totals,
    pub filter: Option<crate::post::Accumulated>,
}

/// 3: the pieces' spans along x, y and z (2 had y alone)
const VERSION: u32 = 3;
pub(super) const TAG: &[u8; 8] = b"FDCPCK02";
/// the tag of a process's piece (its particles with their gas values)
const PIECE_TAG: &[u8; 8] = b"FDCPPC02";

/// What the run has accumulated so far (checkpointed, so a resumed run reports what the
/// uninterrupted one would): the serial run's totals and what only this loop counts.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Totals {
    pub run: super::RunTotals,
    pub last_correction: f64,
    /// in-run filter samples taken (the same count on every process)
    pub filter_samples: usize,
    pub filter_seconds: f64,
}

/// Read and check `path` as a coupled run's checkpoint over processes.
pub fn read_checkpoint(path: &Path) -> anyhow::Result<CoupledProcessesCheckpoint> {
    let bytes =
        std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: cannot read the checkpoint: {e}", path.display()))?;
    let payload = io::sealed::unseal(&bytes, TAG, path, "checkpoint of a coupled run over processes")
        .map_err(anyhow::Error::msg)?;
    super::run::check_version(payload, VERSION, path)?;
    bincode::deserialize(payload).map_err(|e| anyhow::anyhow!("{}: not a foamdem checkpoint ({e})", path.display()))
}

/// Whether `path` is sealed as a coupled run's checkpoint over processes (its tag alone).
pub fn is_checkpoint(path: &Path) -> bool {
    use std::io::Read;
    let mut tag = [0u8; 8];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut tag)).is_ok() && &tag == TAG
}

/// `mpirun ... foamdem run --resume DIR` of a coupled run over processes, on process
/// `rank` of `processes`: its checkpoint with the particles of the pieces this process
/// needs, and its scene with `overrides` (the keys a resume may change), checked before
/// any work.
pub fn load_resume(
    dir: &Path,
    overrides: &[String],
    rank: usize,
    processes: usize,
) -> anyhow::Result<(Scene, CoupledProcessesCheckpoint)> {
    super::run::check_resume_overrides(overrides)?;
    let mut checkpoint = read_checkpoint(&dir.join("checkpoint.bin"))?;
    let mut scene = crate::scene::from_str(&checkpoint.scene_text, &checkpoint.scene_source, overrides)?;
    scene.output.directory = dir.to_path_buf();
    let pieces = read_pieces(dir, &checkpoint, &scene, rank, processes)?;
    checkpoint.simulation =
        checkpoint.simulation.with_pieces(pieces).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    if let Some(c) = &scene.coupling {
        super::run::check_gas_state(dir, &checkpoint.simulation.fluid, &c.fluid_solver)?;
    }
    anyhow::ensure!(
        checkpoint.simulation.dem.step_count < scene.steps,
        "{}: the run is complete ({} of {} DEM steps); to go on, extend it: --set time.duration=... (or time.steps)",
        dir.display(),
        checkpoint.simulation.dem.step_count,
        scene.steps
    );
    Ok((scene, checkpoint))
}

/// The pieces of `checkpoint` that process `rank` of `processes` needs, read from `dir`.
fn read_pieces(
    dir: &Path,
    checkpoint: &CoupledProcessesCheckpoint,
    scene: &Scene,
    rank: usize,
    processes: usize,
) -> anyhow::Result<Vec<CoupledPiece>> {
    // only where the sub-boxes lie matters here, not how far the ghosts reach
    let grid = ProcessGrid::new(&scene.domain, processes, scene.process_grid, 0.0).map_err(anyhow::Error::msg)?;
    let count = checkpoint.simulation.dem.global_count;
    pieces::read_for(dir, &checkpoint.pieces, PIECE_TAG, (&grid, rank), count, |p: &CoupledPiece| {
        (p.dem.particles.len(), p.dem.step_count)
    })
    .map_err(anyhow::Error::msg)
}

/// Whether the native gas's step can be split over the processes of `comm`: its solvers'
/// calls come from a team thread, which MPI must allow (MPI_THREAD_SERIALIZED) unless the
/// team is the one thread that started MPI.
fn spreads_native<C: Communicator>(comm: &C) -> bool {
    comm.threads_may_call() || rayon::current_num_threads() == 1
}

/// The scene's coupled stages over the processes of `comm`, each building the same
/// particles and keeping its slab's.
pub fn build<'c, C: Communicator>(
    scene: &Scene,
    spec: &CouplingSpec,
    comm: &'c C,
) -> anyhow::Result<(DecomposedCoupled<'c, C>, Grid)> {
    let gas = scene.fluid.as_ref().expect("a coupled scene has a gas").clone();
    let all = scene.build_particles()?;
    // rho_mix = (rho_f V_gas + sum m_p) / V_box, of every particle (each process has them all here)
    let box_volume = scene.domain.volume();
    let particle_mass: f64 = all.inv_mass.iter().map(|im| 1.0 / im).sum();
    let rho_mix = (gas.fluid.density * (box_volume - all.solid_volume()) + particle_mass) / box_volume;
    let dd = DecomposedDem::new(comm, all, dem_settings(scene)).map_err(anyhow::Error::msg)?;
    let grid = Grid::new(scene.domain.length, spec.cells, scene.domain.periodic);
    let native = crate::fluid::native::NativeSettings { mixture_density: Some(rho_mix), ..spec.fluid.clone() };
    // more processes than pairs of y-planes: each group of them splits a copy of the gas
    let gas_groups = crate::fluid::native::spread::gas_groups(spec.cells[1], comm.size());
    let fluid: Box<dyn crate::fluid::FluidSolver + 'c> = match spec.fluid_solver {
        // every process holds the whole gas; its step is split over the processes
        FluidChoice::Native if comm.size() > 1 && spreads_native(comm) => {
            let group = crate::parallel::Group::of(comm, gas_groups);
            Box::new(crate::fluid::native::spread::SpreadNative::over(grid.clone(), native, group))
        }
        FluidChoice::Native => Box::new(crate::fluid::native::NativeSolver::new(grid.clone(), native)),
        // one co-simulation peer, started by rank 0, its answers broadcast
        FluidChoice::OpenFoam { .. } => Box::new(
            crate::coupling::root_fluid::RootFluid::new(comm, grid.clone(), || {
                super::run::build_fluid(scene, spec, grid.clone(), native).map(|(f, _)| f).map_err(|e| e.to_string())
            })
            .map_err(anyhow::Error::msg)?,
        ),
    };
    let law = coupling_drag_law(scene).expect("a coupled scene has a gas");
    let mut sim = DecomposedCoupled::new(
        dd,
        fluid,
        gas_groups,
        (spec.kernel.build)(),
        law,
        gas.fluid,
        spec.mode,
        gas.terminal_velocity,
    );
    sim.momentum_correction = spec.momentum_correction;
    sim.min_void_fraction = spec.min_void_fraction;
    sim.drag_update_interval = spec.drag_update_interval;
    sim.hydrodynamic_torque = spec.hydrodynamic_torque;
    sim.fluctuating_drag = spec.fluctuating_drag;
    Ok((sim, grid))
}

/// Runs the coupled scene `scene` on the processes of `comm` (from `resume` if given);
/// rank 0 writes the outputs and returns the summary, the others return `None`. A signal
/// number in `interrupt` on any process stops every process after its fluid step with a
/// checkpoint ([`Interrupted`]).
pub fn run<C: Communicator>(
    scene: &Scene,
    comm: &C,
    resume: Option<CoupledProcessesCheckpoint>,
    interrupt: Option<&AtomicUsize>,
) -> anyhow::Result<Option<CoupledRunSummary>> {
    // every byte received is counted (the summary's communication per fluid step)
    let metered = Metered::new(comm);
    let comm = &metered;
    let spec = scene.coupling.as_ref().expect("a coupled scene");
    let root = comm.rank() == 0;
    let out = &scene.output.directory;
    let lock = super::decomposed::take_output_directory(scene, comm)?;
    let (mut sim, grid) = build(scene, spec, comm)?;
    let gas = scene.fluid.as_ref().expect("a coupled scene has a gas");
    let (u_t, g) = (gas.terminal_velocity, scene.gravity.norm());
    let g_dir = scene.gravity / g;
    let law = (gas.drag_law.build)();
    let w_hom = crate::drag::homogeneous_slip(
        law.as_ref(),
        scene.volume_fraction(),
        scene.particles.mean_diameter,
        scene.particles.density,
        &gas.fluid,
        g,
    )?;
    let series_path = out.join("series.csv");
    let (mut totals, mut filter, mut step) = match resume {
        Some(c) => {
            sim.restore(&c.simulation, dem_settings(scene))
                .map_err(|e| anyhow::anyhow!("checkpoint does not fit the scene: {e}"))?;
            (c.totals, c.filter, c.completed_fluid_steps)
        }
        None => (Totals::default(), None, 0),
    };
    let first_step = step;
    // what the fluid steps receive, the outputs and checkpoints apart
    let mut stepping = crate::parallel::metered::Received::default();
    let mut series = match (root, step) {
        (false, _) => None,
        (true, 0) => Some(Series::create(&series_path, COUPLED_SERIES_COLUMNS)?),
        (true, _) => Some(Series::resume(&series_path, totals.run.series_bytes, COUPLED_SERIES_COLUMNS.len())?),
    };
    let write_vtk = |sim: &DecomposedCoupled<Metered<C>>, totals: &mut Totals| -> std::io::Result<()> {
        // one piece per process; rank 0 writes the index, the gas and the collections
        let time = sim.dd.dem.time;
        let stem = format!("particles_{:06}", totals.run.vtk_entries.len());
        let index = sim.dd.write_vtk_pieces(out, &stem)?;
        totals.run.vtk_entries.push((time, format!("{stem}.pvtu")));
        if index.is_none() {
            // the same entries on every process (a checkpoint is rank 0's)
            totals.run.gas_entries.push((time, format!("gas_{:06}.vti", totals.run.gas_entries.len())));
            return Ok(());
        }
        super::run::write_gas_vti(
            out,
            &grid,
            sim.void_fraction(),
            sim.fluid_state(),
            time,
            &mut totals.run.gas_entries,
        )?;
        io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(&totals.run.vtk_entries).as_bytes())
    };
    if step == 0 && scene.output.vtk_interval.is_some() {
        sim.gather_gas();
        write_vtk(&sim, &mut totals)?;
    }
    let wall_before = totals.run.wall_seconds;
    let start = Instant::now();
    while sim.dd.dem.step_count < scene.steps {
        step += 1;
        let remaining = (scene.steps - sim.dd.dem.step_count) as usize;
        sim.substeps = substeps_for(spec, sim.fluid.as_ref(), sim.max_gas_speed(), scene.dem_step).min(remaining);
        let t_before = sim.dd.dem.time;
        let before = comm.received();
        let s = sim.step();
        stepping.add(&comm.received().since(&before));
        if let Some(why) = &s.fluid.failure {
            anyhow::bail!("{why}\nthe run stopped at fluid step {step} (t = {t_before:.6e} s)");
        }
        let last = sim.dd.dem.step_count >= scene.steps;
        let slip = -s.slip.dot(&g_dir) / u_t;
        totals.run.add(&s, slip);
        totals.last_correction = s.momentum_correction;
        let failure = sim.first_non_finite().or_else(|| {
            (!(s.slip.iter().all(|v| v.is_finite()) && s.void_fraction_variance.is_finite()))
                .then(|| "domain-averaged slip or void-fraction variance".to_string())
        });
        if super::run::crossed(scene.output.series_interval, t_before, s.time) || last || failure.is_some() {
            // every process takes part in the contact sums
            let coordination = sim.dd.totals().stats.coordination_number(sim.dd.global_count);
            if let Some(series) = series.as_mut() {
                series.row(&super::run::coupled_series_row(&s, slip, g / u_t, coordination))?;
            }
        }
        if let Some(why) = failure {
            anyhow::bail!("non-finite value after fluid step {step} (t = {:.6e} s): {why}; stopping", s.time);
        }
        if s.fluid.courant > 1.0 {
            anyhow::bail!(
                "the gas Courant number reached {:.2} at fluid step {step} (t = {:.6e} s): the fixed fluid step is \
                 too long for the gas velocities; rerun with a smaller `coupling.fluid_step`",
                s.fluid.courant,
                s.time
            );
        }
        if scene.output.vtk_interval.is_some_and(|i| super::run::crossed(i, t_before, s.time)) {
            sim.gather_gas();
            write_vtk(&sim, &mut totals)?;
        }
        if scene.output.snapshot_interval.is_some_and(|i| super::run::crossed(i, t_before, s.time)) {
            // in pieces, one per process, and an index from rank 0: nothing gathered
            sim.write_snapshot_pieces(out, &format!("snapshot_{:06}", totals.run.snapshots), u_t)?;
            totals.run.snapshots += 1;
        }
        if let Some((fs, interval)) = &scene.filter {
            if super::run::crossed(*interval, t_before, s.time) && s.time * g / u_t >= fs.from_tstar {
                let started = Instant::now();
                totals.filter_samples += 1;
                // every process filters and bins its own particles; rank 0 merges the bins
                let (own, part, mean_diameter, solid) = sim.filter_part(fs, u_t).map_err(anyhow::Error::msg)?;
                let part = bincode::serialize(&part)?;
                if let Some(parts) = comm.gather(part) {
                    let parts: Vec<crate::post::SamplePart> =
                        parts.iter().map(|b| bincode::deserialize(b)).collect::<Result<_, _>>()?;
                    if filter.is_none() {
                        let a = crate::post::Accumulated::start_with(&own, fs, mean_diameter, solid);
                        filter = Some(a.map_err(anyhow::Error::msg)?);
                    }
                    filter.as_mut().expect("started").add_parts(&own, &parts).map_err(anyhow::Error::msg)?;
                }
                totals.filter_seconds += started.elapsed().as_secs_f64();
            }
        }
        // a signal on any process stops them all, after this step
        let signal = comm.max(&[interrupt.map_or(0, |f| f.load(Ordering::Relaxed)) as f64])[0] as usize;
        if super::run::crossed(scene.output.checkpoint_interval, t_before, s.time) || last || signal != 0 {
            totals.run.wall_seconds = wall_before + start.elapsed().as_secs_f64();
            let (piece, index) =
                sim.state_in_pieces().map_err(|e| anyhow::anyhow!("checkpoint after fluid step {step}: {e}"))?;
            let path = out.join("checkpoint.bin");
            // every process writes its own particles; then rank 0 the index naming them
            let owned = piece.dem.particles.len();
            let payload = bincode::serialize(&piece)?;
            drop(piece);
            let written =
                pieces::write(comm, out, index.dem.step_count, PIECE_TAG, &payload, owned, sim.dd.owned_spans())?;
            if let Some(written) = written {
                totals.run.series_bytes = std::fs::metadata(&series_path)?.len();
                let c = CoupledProcessesCheckpoint {
                    version: VERSION,
                    processes: comm.size(),
                    scene_source: scene.source.clone(),
                    scene_text: scene.text.clone(),
                    completed_fluid_steps: step,
                    simulation: index,
                    pieces: written,
                    totals: totals.clone(),
                    filter: filter.clone(),
                };
                io::atomic::write(&path, &io::sealed::seal(TAG, &bincode::serialize(&c)?))?;
                // the older checkpoints' pieces go only once the new index names its own
                pieces::retire(out, &c.pieces)?;
            }
            // nobody leaves before rank 0 has written it
            comm.max(&[0.0]);
            if signal != 0 && !last {
                return Err(Interrupted {
                    signal,
                    fluid_step: step,
                    dry: false,
                    checkpoint: Some(path),
                    output_directory: out.clone(),
                    processes: comm.size(),
                }
                .into());
            }
        }
    }
    // the filtered statistics' tables and plots, as the serial run writes them
    let end_snapshot = if totals.filter_samples > 0 { sim.snapshot(u_t) } else { None };
    let filter_directory = match (&filter, &end_snapshot) {
        (Some(a), Some(snap)) => {
            let dir = out.join("filter");
            let rep = crate::post::report::build(a).map_err(anyhow::Error::msg)?;
            crate::post::report::write(&rep, a, &dir).map_err(anyhow::Error::msg)?;
            let title =
                format!("end of the run: t* = {:.2}, {} particles", sim.dd.dem.time * g / u_t, sim.dd.global_count);
            crate::post::plot::snapshot_picture(snap, &dir.join("clusters.png"), &title).map_err(anyhow::Error::msg)?;
            Some(dir)
        }
        _ => None,
    };
    let wall = wall_before + start.elapsed().as_secs_f64();
    let steps_here = (step - first_step).max(1) as f64;
    let received = comm.all_gather(bincode::serialize(&stepping).expect("numbers serialise"));
    drop(lock);
    if !root {
        return Ok(None);
    }
    use crate::parallel::metered::{Kind, Received};
    let communication = received
        .iter()
        .map(|b| {
            let r: Received = bincode::deserialize(b).expect("from a process of this build");
            let per = |k: Kind| r.of(k).0 as f64 / steps_here;
            super::ProcessTraffic {
                particle_bytes: per(Kind::Particles),
                gas_halo_bytes: per(Kind::GasHalo),
                gas_plane_bytes: per(Kind::GasPlanes),
                collective_bytes: per(Kind::Collective),
                messages: r.messages.iter().sum::<u64>() as f64 / steps_here,
            }
        })
        .collect();
    let t = &totals.run;
    let (mean, se) = crate::util::second_half_mean(&t.slips, 10);
    let (variance_mean, variance_se) = crate::util::second_half_mean(&t.variances, 10);
    Ok(Some(CoupledRunSummary {
        particles: sim.dd.global_count,
        cells: spec.cells,
        fluid_steps: step,
        dem_substeps: spec.substeps,
        simulated_time: sim.dd.dem.time,
        simulated_tstar: sim.dd.dem.time * g / u_t,
        wall_seconds: wall,
        terminal_velocity: u_t,
        mean_slip_over_terminal: mean,
        mean_slip_standard_error: se,
        slip_drift_in_errors: crate::util::second_half_drift(&t.slips, 10),
        homogeneous_slip_over_terminal: w_hom / u_t,
        void_fraction_variance_end: t.last_variance,
        mean_void_fraction_variance: variance_mean,
        void_fraction_variance_standard_error: variance_se,
        max_momentum_drift: t.max_drift,
        momentum_correction: totals.last_correction,
        max_continuity_error: t.max_continuity,
        mean_pressure_iterations: t.pressure_iterations as f64 / t.pressure_solves.max(1) as f64,
        fluid_solver: match &spec.fluid_solver {
            FluidChoice::Native if comm.size() == 1 => "native".to_string(),
            FluidChoice::Native if spreads_native(comm) && crate::team::spreads(spec.cells[1], comm.size()) => {
                format!("native (split over {} processes)", comm.size())
            }
            // a grid of fewer than 2 y-planes per process, or an MPI without
            // MPI_THREAD_SERIALIZED under threads: every process computes the whole step
            FluidChoice::Native => format!("native (whole on each of {} processes)", comm.size()),
            FluidChoice::OpenFoam { transport, processes, .. } => format!(
                "openfoam/{}{} (driven by rank 0 of {})",
                transport.name(),
                if *processes > 1 { format!(" x{processes}") } else { String::new() },
                comm.size()
            ),
        },
        timing: sim.timing,
        exchange_seconds: 0.0,
        filter_seconds: totals.filter_seconds,
        filter_directory,
        output_directory: out.clone(),
        communication: Some(communication),
    }))
}

fn dem_settings(scene: &Scene) -> DemSettings {
    DemSettings {
        domain: scene.domain.clone(),
        contact: scene.contact,
        dt: scene.dem_step,
        gravity: scene.gravity,
        skin: scene.skin,
        process_grid: scene.process_grid,
    }
}
