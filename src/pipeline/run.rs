//! A coupled run from its first fluid step (or a checkpoint) to its end: the loop, the
//! running totals it checkpoints, the outputs it schedules, and how it stops (the end, a
//! failure, a signal, or a stop a test asks for).

use super::{CoupledRunSummary, COUPLED_SERIES_COLUMNS};
use crate::coupling::coupled::{mixture_density, CoupledSample, CoupledSimulation};
use crate::fluid::native::BDF2_MAX_STEP_RATIO;
use crate::io::{self, series::Series};
use crate::mapping::Grid;
use crate::scene::{CouplingSpec, Scene};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// How a run is driven, beyond its scene.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// a progress bar on the terminal
    pub progress: bool,
    /// set to a signal number (SIGINT 2, SIGTERM 15) by the command line's handlers: the
    /// run finishes its fluid step, writes a checkpoint and returns [`Interrupted`]
    pub interrupt: Option<Arc<AtomicUsize>>,
    /// stop with [`Interrupted`] (signal 0) after this fluid step, once its checkpoint is
    /// written: how tests cut a run to resume it
    pub stop_after: Option<u64>,
    /// make particle 0's velocity NaN after this fluid step: how tests reach the
    /// non-finite stop
    pub poison_after: Option<u64>,
}

impl RunOptions {
    pub fn with_progress(progress: bool) -> Self {
        Self { progress, ..Default::default() }
    }

    fn signal(&self) -> usize {
        self.interrupt.as_ref().map(|f| f.load(Ordering::Relaxed)).unwrap_or(0)
    }
}

/// A run that stopped before its end on request: by a signal, or by
/// [`RunOptions::stop_after`] (signal 0).
#[derive(Debug, Clone)]
pub struct Interrupted {
    pub signal: usize,
    /// the last step done: a fluid step of a coupled run, a DEM step of a dry one
    pub fluid_step: u64,
    /// a dry run (its steps are DEM steps)
    pub dry: bool,
    /// the checkpoint the run can be resumed from (None: a dry run, which has none)
    pub checkpoint: Option<PathBuf>,
    pub output_directory: PathBuf,
    /// processes the run was on (1: a serial run); a run over processes resumes under mpirun
    pub processes: usize,
}

impl Interrupted {
    /// 128 + the signal, as shells report a process a signal ended (130 for SIGINT, 143
    /// for SIGTERM); 1 for a requested stop.
    pub fn exit_code(&self) -> u8 {
        if self.signal == 0 {
            1
        } else {
            (128 + self.signal).min(255) as u8
        }
    }
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let why = match self.signal {
            0 => "stopped on request".to_string(),
            2 => "interrupted (SIGINT)".to_string(),
            15 => "terminated (SIGTERM)".to_string(),
            10 => "stopped (SIGUSR1)".to_string(),
            s => format!("stopped by signal {s}"),
        };
        let step = if self.dry { "DEM step" } else { "fluid step" };
        match &self.checkpoint {
            Some(c) => write!(
                f,
                "{why} after {step} {}; checkpoint written: {}\nresume with: {}foamdem run --resume {}",
                self.fluid_step,
                c.display(),
                if self.processes > 1 { "mpirun -np N " } else { "" },
                self.output_directory.display()
            ),
            None => write!(
                f,
                "{why} at step {}; a dry run writes no checkpoint: its outputs so far are in {}",
                self.fluid_step,
                self.output_directory.display()
            ),
        }
    }
}

impl std::error::Error for Interrupted {}

/// What a coupled run has accumulated so far, checkpointed with the simulation so that a
/// resumed run reports what the uninterrupted one would.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct RunTotals {
    /// domain-averaged slip along gravity over u_t, per fluid step
    pub slips: Vec<f64>,
    /// void-fraction variance per fluid step
    pub variances: Vec<f64>,
    /// NaN once walls take momentum (no balance to check)
    pub max_drift: f64,
    pub max_continuity: f64,
    pub pressure_iterations: usize,
    pub pressure_solves: usize,
    pub last_variance: f64,
    /// bytes of series.csv written at the checkpoint (a resumed run truncates to it)
    pub series_bytes: u64,
    pub vtk_entries: Vec<(f64, String)>,
    pub gas_entries: Vec<(f64, String)>,
    pub snapshots: usize,
    pub wall_seconds: f64,
}

impl RunTotals {
    pub(super) fn add(&mut self, s: &CoupledSample, slip: f64) {
        self.slips.push(slip);
        self.variances.push(s.void_fraction_variance);
        self.max_drift = if s.momentum_drift.is_nan() { f64::NAN } else { self.max_drift.max(s.momentum_drift) };
        self.max_continuity = self.max_continuity.max(s.fluid.continuity_error);
        self.pressure_iterations += s.fluid.pressure_iterations.iter().sum::<usize>();
        self.pressure_solves += s.fluid.pressure_iterations.len();
        self.last_variance = s.void_fraction_variance;
    }
}

/// The state of a coupled run at a fluid-step boundary (written atomically to
/// `checkpoint.bin`, bincode, sealed): the scene as run, the simulation, the totals.
/// (Totals after the simulation keep the layout of version 3, which listed them one by one.)
#[derive(serde::Serialize, serde::Deserialize)]
pub struct RunCheckpoint {
    pub version: u32,
    pub scene_source: PathBuf,
    pub scene_text: String,
    pub completed_fluid_steps: u64,
    pub simulation: crate::coupling::coupled::CoupledCheckpoint,
    pub totals: RunTotals,
}

/// 2: the momentum correction's running sum joined the simulation state; 3: the file is
/// sealed with a checksum (io::sealed).
pub(super) const CHECKPOINT_VERSION: u32 = 3;
const CHECKPOINT_TAG: &[u8; 8] = b"FDCHECK3";
const FILTER_TAG: &[u8; 8] = b"FDFILTR1";

/// Read and check a run's checkpoint (`DIR/checkpoint.bin`): its seal, its version, its
/// layout, each refused with a message naming the file.
pub fn read_checkpoint(path: &Path) -> anyhow::Result<RunCheckpoint> {
    let bytes =
        std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: cannot read the checkpoint: {e}", path.display()))?;
    for (tag, what) in [(&b"FDDECK"[..], "a dry run"), (&super::decomposed_coupled::TAG[..6], "a coupled run")] {
        if bytes.starts_with(tag) {
            anyhow::bail!(
                "{}: the checkpoint of {what} over several processes: continue it with `mpirun -np N foamdem run \
                 --resume DIR` (any N; a foamdem built with --features mpi, docs/parallel.md)",
                path.display()
            );
        }
    }
    let payload = io::sealed::unseal(&bytes, CHECKPOINT_TAG, path, "checkpoint").map_err(anyhow::Error::msg)?;
    check_version(payload, CHECKPOINT_VERSION, path)?;
    bincode::deserialize(payload).map_err(|e| anyhow::anyhow!("{}: not a foamdem checkpoint ({e})", path.display()))
}

/// A checkpoint payload's version against `expected`, before the layout it announces is
/// read: bincode writes the leading u32 field as 4 little-endian bytes.
pub(super) fn check_version(payload: &[u8], expected: u32, path: &Path) -> anyhow::Result<()> {
    let version = payload.get(..4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if version != Some(expected) {
        anyhow::bail!(
            "{}: checkpoint version {} (this foamdem reads {expected}); continue it with the foamdem that wrote it",
            path.display(),
            version.map(|v| v.to_string()).unwrap_or_else(|| "unreadable".into())
        );
    }
    Ok(())
}

/// Scene keys that `foamdem run --resume DIR --set ...` may change: outputs and the run
/// length, which leave the trajectory so far (and its bitwise continuation) untouched, and
/// the drag update interval, which changes only what follows (a developed state continued
/// at several intervals is how their error is measured, docs/study.md).
pub const RESUME_OVERRIDABLE: &[&str] = &[
    "output.",
    "time.duration",
    "time.duration_tstar",
    "time.steps",
    "coupling.drag_update_interval",
    // a native run may continue in foamdemFoam from its gas state (not the other way)
    "coupling.fluid_solver",
    "coupling.exchange",
    "coupling.exchange_timeout",
    "coupling.openfoam_momentum_interpolation",
    // checked against the gas state below: a decomposed state resumes on as many
    "coupling.openfoam_processes",
    // how the box is cut over processes: a checkpoint resumes on any number, so on any grid
    "domain.process_grid",
];

/// Overrides of a resumed run touch only [`RESUME_OVERRIDABLE`] keys.
pub(super) fn check_resume_overrides(overrides: &[String]) -> anyhow::Result<()> {
    for o in overrides {
        let key = o.split('=').next().unwrap_or("").trim();
        let allowed = RESUME_OVERRIDABLE.iter().any(|p| if p.ends_with('.') { key.starts_with(p) } else { key == *p });
        if !allowed || key == "output.directory" {
            anyhow::bail!(
                "--set {o}: a resumed run may change only output.* (not output.directory: it writes into the \
                 folder it resumes), the run length (time.duration, time.duration_tstar, time.steps), \
                 coupling.drag_update_interval, domain.process_grid and the gas solver (coupling.fluid_solver and the OpenFOAM keys: a \
                 native run may go on in OpenFOAM); other keys would change the trajectory so far"
            );
        }
    }
    Ok(())
}

/// A checkpointed run checked and ready to continue: everything that can be wrong with
/// the folder, the checkpoint or the overrides is found here, before any work.
pub struct ResumePlan {
    pub scene: Scene,
    spec: CouplingSpec,
    checkpoint: RunCheckpoint,
}

impl ResumePlan {
    /// Read `dir/checkpoint.bin` and its scene with `overrides`, which may change only the
    /// keys of [`RESUME_OVERRIDABLE`] (e.g. add snapshots or extend the run).
    pub fn load(dir: &Path, overrides: &[String]) -> anyhow::Result<Self> {
        check_resume_overrides(overrides)?;
        let checkpoint = read_checkpoint(&dir.join("checkpoint.bin"))?;
        // (before the scene is read: its OpenFOAM keys would be refused first, less clearly)
        let asks_native = overrides.iter().any(|o| {
            o.split_once('=')
                .is_some_and(|(k, v)| k.trim() == "coupling.fluid_solver" && v.trim().trim_matches('"') == "native")
        });
        let mut checkpoint = checkpoint;
        if asks_native {
            check_gas_state(dir, &checkpoint.simulation.fluid, &crate::scene::FluidChoice::Native)?;
            // the run goes on without the keys that only OpenFOAM reads
            checkpoint.scene_text = crate::scene::without_openfoam_keys(&checkpoint.scene_text);
        }
        let mut scene = crate::scene::from_str(&checkpoint.scene_text, &checkpoint.scene_source, overrides)?;
        // the run goes on where the user resumes it, not in the folder it was first written
        // to (a copied run folder continues in the copy)
        scene.output.directory = dir.to_path_buf();
        let spec = scene.coupling.clone().ok_or_else(|| {
            anyhow::anyhow!("{}: the checkpointed scene is not coupled", dir.join("checkpoint.bin").display())
        })?;
        check_gas_state(dir, &checkpoint.simulation.fluid, &spec.fluid_solver)?;
        if checkpoint.simulation.dem.step_count >= scene.steps {
            anyhow::bail!(
                "{}: the run is complete ({} of {} DEM steps, t = {:.6e} s); to go on, extend it: \
                 --set time.duration_tstar=... (or time.duration, time.steps)",
                dir.display(),
                checkpoint.simulation.dem.step_count,
                scene.steps,
                checkpoint.simulation.dem.time
            );
        }
        Ok(Self { scene, spec, checkpoint })
    }

    /// Continue the run; the result equals an uninterrupted run bitwise on the same thread
    /// count.
    pub fn run(self, options: &RunOptions) -> anyhow::Result<super::RunReport> {
        Ok(super::RunReport::Coupled(run_coupled(&self.scene, &self.spec, options, Some(self.checkpoint))?))
    }
}

/// Whether the checkpoint's gas state can go on in the solver `choice`: foamdemFoam's on
/// any number of processors (`fluid::openfoam::resumes_on` says which cannot), the native
/// solver's in either; the native solver takes foamdemFoam's when the checkpoint holds its
/// native form (written since 2026-12-24).
pub(super) fn check_gas_state(dir: &Path, gas: &[u8], choice: &crate::scene::FluidChoice) -> anyhow::Result<()> {
    let crate::scene::FluidChoice::OpenFoam { processes, .. } = choice else {
        // foamdemFoam's state with its native form beside it goes on in the native solver
        if crate::fluid::openfoam::is_openfoam_gas_state(gas) && crate::fluid::split_with_native(gas).is_none() {
            anyhow::bail!(
                "{}: the checkpoint's gas state is foamdemFoam's, written by an older foamdem without its native \
                 form; the native solver cannot continue from it (resume with --fluid openfoam, or without \
                 --fluid/--set coupling.fluid_solver)",
                dir.join("checkpoint.bin").display()
            );
        }
        return Ok(());
    };
    crate::fluid::openfoam::resumes_on(gas, *processes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join("checkpoint.bin").display()))
}

/// A run folder's checkpoint with its scene (and `overrides` of the keys a resume may
/// change), finished or not: what `foamdem bench coupled --from DIR` starts from.
pub fn checkpointed_scene(dir: &Path, overrides: &[String]) -> anyhow::Result<(Scene, CouplingSpec, RunCheckpoint)> {
    check_resume_overrides(overrides)?;
    let checkpoint = read_checkpoint(&dir.join("checkpoint.bin"))?;
    let scene = crate::scene::from_str(&checkpoint.scene_text, &checkpoint.scene_source, overrides)?;
    let spec = scene.coupling.clone().ok_or_else(|| {
        anyhow::anyhow!("{}: the checkpointed scene is not coupled", dir.join("checkpoint.bin").display())
    })?;
    Ok((scene, spec, checkpoint))
}

/// [`ResumePlan::load`] and [`ResumePlan::run`] in one.
pub fn resume(dir: &Path, overrides: &[String], options: &RunOptions) -> anyhow::Result<super::RunReport> {
    ResumePlan::load(dir, overrides)?.run(options)
}

/// The scene's gas solver: the native one, or foamdemFoam started in OUT/openfoam.
pub fn build_fluid(
    scene: &Scene,
    spec: &CouplingSpec,
    grid: Grid,
    settings: crate::fluid::native::NativeSettings,
) -> anyhow::Result<(Box<dyn crate::fluid::FluidSolver>, String)> {
    use crate::fluid::openfoam::{find_installation, OpenFoamOptions, OpenFoamSolver};
    Ok(match &spec.fluid_solver {
        crate::scene::FluidChoice::Native => {
            (Box::new(crate::fluid::native::NativeSolver::new(grid, settings)), "native".into())
        }
        crate::scene::FluidChoice::OpenFoam { transport, timeout, interpolation, processes } => {
            let installation = find_installation().map_err(|e| anyhow::anyhow!(e))?;
            let o = OpenFoamOptions {
                transport: *transport,
                case_dir: scene.output.directory.join("openfoam"),
                timeout: std::time::Duration::from_secs_f64(*timeout),
                write_interval: scene.output.vtk_interval.unwrap_or(1e30),
                installation,
                momentum_interpolation: *interpolation,
                processes: *processes,
            };
            let solver = OpenFoamSolver::new(grid, settings, o).map_err(|e| anyhow::anyhow!(e))?;
            let name = match processes {
                1 => format!("openfoam/{}", transport.name()),
                m => format!("openfoam/{} x{m}", transport.name()),
            };
            (Box::new(solver), name)
        }
    })
}

/// A coupled series.csv row ([`super::COUPLED_SERIES_COLUMNS`]) of the step sample `s`, its
/// slip along gravity over u_t, g/u_t (1/s) and the coordination number.
pub(super) fn coupled_series_row(s: &CoupledSample, slip: f64, g_over_u_t: f64, coordination: f64) -> [f64; 15] {
    [
        s.time,
        s.time * g_over_u_t,
        s.slip.x,
        s.slip.y,
        s.slip.z,
        slip,
        s.particle_velocity.y,
        s.gas_velocity.y,
        s.void_fraction_variance,
        s.momentum_drift,
        s.fluid.courant,
        s.fluid.pressure_iterations.iter().sum::<usize>() as f64,
        s.fluid.continuity_error,
        coordination,
        s.momentum_correction,
    ]
}

/// The gas at `time` as `dir/gas_NNNNNN.vti` (eps, p_dyn, U, grad p per cell), added to
/// `entries` and to the collection `dir/gas.pvd`.
pub(super) fn write_gas_vti(
    dir: &Path,
    grid: &Grid,
    void_fraction: &[f64],
    gas: &crate::fluid::FluidState,
    time: f64,
    entries: &mut Vec<(f64, String)>,
) -> std::io::Result<()> {
    let name = format!("gas_{:06}.vti", entries.len());
    let h = grid.cell;
    let bytes = io::vtk::grid_vti(
        grid.dims,
        [h.x, h.y, h.z],
        &[("void_fraction", void_fraction), ("p_dyn", &gas.pressure)],
        &[("U", &gas.velocity), ("grad_p", &gas.pressure_gradient)],
    );
    io::atomic::write(&dir.join(&name), &bytes)?;
    entries.push((time, name));
    io::atomic::write(&dir.join("gas.pvd"), io::vtk::pvd(entries).as_bytes())
}

/// An output is due when a step crossed a multiple of its interval.
pub(super) fn crossed(interval: f64, before: f64, after: f64) -> bool {
    ((after / interval) + 1e-9).floor() > ((before / interval) + 1e-9).floor()
}

/// The files a coupled run writes, and when.
struct Outputs<'a> {
    scene: &'a Scene,
    dir: &'a Path,
    grid: Grid,
    series: Series,
    series_path: PathBuf,
    filter_path: PathBuf,
    filter: Option<crate::post::Accumulated>,
    filter_seconds: f64,
    terminal_velocity: f64,
}

impl Outputs<'_> {
    fn series_row(&mut self, sim: &CoupledSimulation, s: &CoupledSample, slip: f64, g: f64) -> std::io::Result<()> {
        let coordination = sim.dem.stats.coordination_number(sim.dem.particles.len());
        self.series.row(&coupled_series_row(s, slip, g / self.terminal_velocity, coordination))
    }

    /// The particles (.vtu) and the gas (.vti) now, and the ParaView collections of both.
    fn vtk(&self, sim: &CoupledSimulation, totals: &mut RunTotals) -> std::io::Result<()> {
        let name = format!("particles_{:06}.vtu", totals.vtk_entries.len());
        io::vtk::write_particles(&self.dir.join(&name), &sim.dem.synchronized_particles().sorted_by_id())?;
        totals.vtk_entries.push((sim.dem.time, name));
        write_gas_vti(
            self.dir,
            &self.grid,
            sim.void_fraction(),
            sim.fluid_state(),
            sim.dem.time,
            &mut totals.gas_entries,
        )?;
        io::atomic::write(&self.dir.join("particles.pvd"), io::vtk::pvd(&totals.vtk_entries).as_bytes())
    }

    /// VTK, snapshots and in-run filter samples due after a step from `t_before`.
    fn after_step(
        &mut self,
        sim: &CoupledSimulation,
        totals: &mut RunTotals,
        t_before: f64,
        g: f64,
    ) -> anyhow::Result<()> {
        let (o, t) = (&self.scene.output, sim.dem.time);
        if o.vtk_interval.is_some_and(|i| crossed(i, t_before, t)) {
            self.vtk(sim, totals)?;
        }
        if o.snapshot_interval.is_some_and(|i| crossed(i, t_before, t)) {
            let path = self.dir.join(format!("snapshot_{:06}.fdsnap", totals.snapshots));
            sim.snapshot(self.terminal_velocity).write(&path)?;
            totals.snapshots += 1;
        }
        if let Some((fs, interval)) = &self.scene.filter {
            if crossed(*interval, t_before, t) && t * g / self.terminal_velocity >= fs.from_tstar {
                let started = Instant::now();
                let snap = sim.snapshot(self.terminal_velocity);
                if self.filter.is_none() {
                    self.filter = Some(crate::post::Accumulated::start(&snap, fs).map_err(anyhow::Error::msg)?);
                }
                self.filter.as_mut().unwrap().add(&snap).map_err(anyhow::Error::msg)?;
                self.filter_seconds += started.elapsed().as_secs_f64();
            }
        }
        Ok(())
    }

    /// The checkpoint (and the in-run filter accumulation it goes with) after `step`.
    fn checkpoint(&self, sim: &mut CoupledSimulation, step: u64, totals: &mut RunTotals) -> anyhow::Result<PathBuf> {
        if let Some(a) = &self.filter {
            io::atomic::write(&self.filter_path, &io::sealed::seal(FILTER_TAG, &bincode::serialize(a)?))?;
        }
        totals.series_bytes = std::fs::metadata(&self.series_path)?.len();
        let ck = RunCheckpoint {
            version: CHECKPOINT_VERSION,
            scene_source: self.scene.source.clone(),
            scene_text: self.scene.text.clone(),
            completed_fluid_steps: step,
            simulation: sim.checkpoint().map_err(|e| anyhow::anyhow!("checkpoint after fluid step {step}: {e}"))?,
            totals: totals.clone(),
        };
        let path = self.dir.join("checkpoint.bin");
        io::atomic::write(&path, &io::sealed::seal(CHECKPOINT_TAG, &bincode::serialize(&ck)?))?;
        Ok(path)
    }

    /// The in-run filter accumulation saved with the checkpoint, without what came after it
    /// (the resumed run repeats that).
    fn restore_filter(&mut self, time: f64) -> anyhow::Result<()> {
        if self.scene.filter.is_none() {
            return Ok(());
        }
        if let Ok(bytes) = std::fs::read(&self.filter_path) {
            let payload = io::sealed::unseal(&bytes, FILTER_TAG, &self.filter_path, "filter accumulation")
                .map_err(anyhow::Error::msg)?;
            let mut a: crate::post::Accumulated = bincode::deserialize(payload)
                .map_err(|e| anyhow::anyhow!("{}: unreadable ({e})", self.filter_path.display()))?;
            a.truncate_after(time);
            self.filter = Some(a);
        }
        Ok(())
    }

    /// The filtered statistics' tables and plots at the end of the run.
    fn finish_filter(&self, sim: &CoupledSimulation, g: f64) -> anyhow::Result<Option<PathBuf>> {
        let Some(a) = &self.filter else { return Ok(None) };
        let dir = self.dir.join("filter");
        let rep = crate::post::report::build(a).map_err(anyhow::Error::msg)?;
        crate::post::report::write(&rep, a, &dir).map_err(anyhow::Error::msg)?;
        let snap = sim.snapshot(self.terminal_velocity);
        let title = format!(
            "end of the run: t* = {:.2}, {} particles",
            sim.dem.time * g / self.terminal_velocity,
            sim.dem.particles.len()
        );
        crate::post::plot::snapshot_picture(&snap, &dir.join("clusters.png"), &title).map_err(anyhow::Error::msg)?;
        Ok(Some(dir))
    }
}

/// The coupled simulation of a scene with its stages built, the grid and the gas solver's name.
pub fn build_simulation(scene: &Scene, spec: &CouplingSpec) -> anyhow::Result<(CoupledSimulation, Grid, String)> {
    let gas = scene.fluid.as_ref().expect("a coupled scene has a gas").clone();
    let dem = scene.build_dem()?;
    let rho_mix = mixture_density(&dem, &gas.fluid, scene.domain.volume());
    let grid = Grid::new(scene.domain.length, spec.cells, scene.domain.periodic);
    let settings = crate::fluid::native::NativeSettings { mixture_density: Some(rho_mix), ..spec.fluid.clone() };
    let (fluid, fluid_name) = build_fluid(scene, spec, grid.clone(), settings)?;
    let kernel = (spec.kernel.build)();
    let mut sim = CoupledSimulation::new(
        dem,
        fluid,
        kernel,
        super::coupling_drag_law(scene).expect("a coupled scene has a gas"),
        gas.fluid,
        spec.mode,
        spec.substeps,
        rho_mix,
        gas.terminal_velocity,
    );
    sim.hydrodynamic_torque = spec.hydrodynamic_torque;
    sim.fluctuating_drag = spec.fluctuating_drag;
    sim.momentum_correction = spec.momentum_correction;
    sim.min_void_fraction = spec.min_void_fraction;
    sim.drag_update_interval = spec.drag_update_interval;
    Ok((sim, grid, fluid_name))
}

/// DEM substeps of the next fluid step: the Courant limit on the gas (if set), never more
/// than the scene's fluid step, never more than [`BDF2_MAX_STEP_RATIO`] times the last
/// step (a run extended after its shortened last step ramps back up: a larger jump makes
/// variable-step BDF2 unstable), and never past the end of the run.
fn next_substeps(scene: &Scene, spec: &CouplingSpec, sim: &CoupledSimulation) -> usize {
    let remaining = (scene.steps - sim.dem.step_count) as usize;
    fluid_step_substeps(spec, sim, scene.dem_step).min(remaining)
}

/// [`next_substeps`] without the end of the run: what `foamdem bench coupled` steps by.
pub fn fluid_step_substeps(spec: &CouplingSpec, sim: &CoupledSimulation, dem_step: f64) -> usize {
    let u_max = sim.fluid_state().velocity.iter().fold(0.0f64, |m, u| m.max(u.norm()));
    substeps_for(spec, sim.fluid.as_ref(), u_max, dem_step)
}

/// [`fluid_step_substeps`] of a gas solver and the largest gas speed `u_max` (m/s; any coupled loop's).
pub(super) fn substeps_for(
    spec: &CouplingSpec,
    fluid: &dyn crate::fluid::FluidSolver,
    u_max: f64,
    dem_step: f64,
) -> usize {
    let mut substeps = spec.substeps;
    if let Some(co) = spec.courant {
        if u_max > 0.0 {
            let h_min = fluid.grid().cell.min();
            let allowed = (co * h_min / (u_max * dem_step)).floor() as usize;
            substeps = substeps.min(allowed.max(1));
        }
    }
    if let Some(previous) = fluid.previous_step() {
        let previous_substeps = (previous / dem_step).round().max(1.0);
        substeps = substeps.min((BDF2_MAX_STEP_RATIO * previous_substeps) as usize);
    }
    substeps
}

/// Why a fluid step's state cannot be continued from, if it cannot.
fn step_failure(sim: &CoupledSimulation, s: &CoupledSample, step: u64, out: &Path) -> Option<String> {
    if let Some(why) = sim.first_non_finite().or_else(|| {
        (!(s.slip.iter().all(|v| v.is_finite()) && s.void_fraction_variance.is_finite()))
            .then(|| "domain-averaged slip or void-fraction variance".to_string())
    }) {
        return Some(format!(
            "non-finite value after fluid step {step} (t = {:.6e} s): {why}; stopping; {}",
            s.time,
            checkpoint_state(out, step)
        ));
    }
    // a fixed step, or a Courant-limited one that cannot shrink below one DEM step
    (s.fluid.courant > 1.0).then(|| {
        format!(
            "the gas Courant number reached {:.2} at fluid step {step} (t = {:.6e} s): the fixed fluid step is too \
             long for the gas velocities; rerun with a smaller `coupling.fluid_step`",
            s.fluid.courant, s.time
        )
    })
}

pub(super) fn run_coupled(
    scene: &Scene,
    spec: &CouplingSpec,
    options: &RunOptions,
    resume_from: Option<RunCheckpoint>,
) -> anyhow::Result<CoupledRunSummary> {
    let out = &scene.output.directory;
    std::fs::create_dir_all(out)
        .map_err(|e| anyhow::anyhow!("cannot create the output directory {}: {e}", out.display()))?;
    let _lock = io::lock::OutputLock::acquire(out)?;
    io::atomic::write(&out.join("scene-summary.txt"), scene.summary().as_bytes())?;
    let (mut sim, grid, fluid_name) = build_simulation(scene, spec)?;
    let gas = scene.fluid.as_ref().expect("a coupled scene has a gas");
    let (u_t, g) = (gas.terminal_velocity, scene.gravity.norm());
    let g_dir = scene.gravity / g;
    let law = (gas.drag_law.build)();
    let d = scene.particles.mean_diameter;
    let w_hom = crate::drag::homogeneous_slip(
        law.as_ref(),
        scene.volume_fraction(),
        d,
        scene.particles.density,
        &gas.fluid,
        g,
    )?;
    let series_path = out.join("series.csv");
    let series = match &resume_from {
        Some(ck) => Series::resume(&series_path, ck.totals.series_bytes, COUPLED_SERIES_COLUMNS.len())?,
        None => Series::create(&series_path, COUPLED_SERIES_COLUMNS)?,
    };
    let mut outputs = Outputs {
        scene,
        dir: out,
        grid: grid.clone(),
        series,
        series_path,
        filter_path: out.join("filter-accumulation.bin"),
        filter: None,
        filter_seconds: 0.0,
        terminal_velocity: u_t,
    };
    let bar = if options.progress { ProgressBar::new(scene.steps) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} DEM step {pos}/{len} | {msg} | ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (mut totals, mut step, mut last_correction) = match resume_from {
        Some(ck) => {
            sim.restore(ck.simulation).map_err(|e| anyhow::anyhow!("checkpoint does not fit the scene: {e}"))?;
            outputs.restore_filter(sim.dem.time)?;
            bar.set_position(sim.dem.step_count);
            // a resumed run that has no step left still reports what was returned before
            (ck.totals, ck.completed_fluid_steps, sim.momentum_returned())
        }
        None => {
            let mut totals = RunTotals::default();
            if scene.output.vtk_interval.is_some() {
                outputs.vtk(&sim, &mut totals)?;
            }
            (totals, 0, 0.0)
        }
    };
    let wall_before = totals.wall_seconds;
    let start = Instant::now();
    while sim.dem.step_count < scene.steps {
        step += 1;
        sim.substeps = next_substeps(scene, spec, &sim);
        let t_before = sim.dem.time;
        let s = sim.step();
        if let Some(why) = &s.fluid.failure {
            anyhow::bail!(
                "{why}\nthe run stopped at fluid step {step} (t = {t_before:.6e} s); {}",
                checkpoint_state(out, step)
            );
        }
        let last = sim.dem.step_count >= scene.steps;
        let slip = -s.slip.dot(&g_dir) / u_t; // positive: gas moving against gravity relative to particles
        totals.add(&s, slip);
        last_correction = s.momentum_correction;
        if options.poison_after == Some(step) {
            sim.dem.particles.velocity[0].x = f64::NAN;
        }
        let failure = step_failure(&sim, &s, step, out);
        if crossed(scene.output.series_interval, t_before, s.time) || last || failure.is_some() {
            outputs.series_row(&sim, &s, slip, g)?;
        }
        if let Some(why) = failure {
            anyhow::bail!(why);
        }
        outputs.after_step(&sim, &mut totals, t_before, g)?;
        bar.set_position(sim.dem.step_count);
        bar.set_message(format!("t* = {:.2}, slip {:.3} u_t", s.time * g / u_t, slip));
        let signal = options.signal();
        let stop = signal != 0 || options.stop_after == Some(step);
        if crossed(scene.output.checkpoint_interval, t_before, s.time) || last || stop {
            totals.wall_seconds = wall_before + start.elapsed().as_secs_f64();
            // a checkpoint that fails (foamdemFoam dying while it saves, a full disk)
            // leaves the previous one in place: the atomic write never started
            let checkpoint = outputs.checkpoint(&mut sim, step, &mut totals).map_err(|e| {
                anyhow::anyhow!(
                    "{e}\nthe run stopped at fluid step {step} (t = {:.6e} s); {}",
                    s.time,
                    checkpoint_state(out, step)
                )
            })?;
            if stop && !last {
                bar.finish_and_clear();
                return Err(Interrupted {
                    signal,
                    fluid_step: step,
                    dry: false,
                    checkpoint: Some(checkpoint),
                    output_directory: out.clone(),
                    processes: 1,
                }
                .into());
            }
        }
    }
    bar.finish_and_clear();
    let filter_directory = outputs.finish_filter(&sim, g)?;
    let (mean, se) = crate::util::second_half_mean(&totals.slips, 10);
    let (variance_mean, variance_se) = crate::util::second_half_mean(&totals.variances, 10);
    Ok(CoupledRunSummary {
        particles: sim.dem.particles.len(),
        cells: spec.cells,
        fluid_steps: step,
        dem_substeps: spec.substeps,
        simulated_time: sim.dem.time,
        simulated_tstar: sim.dem.time * g / u_t,
        wall_seconds: wall_before + start.elapsed().as_secs_f64(),
        terminal_velocity: u_t,
        mean_slip_over_terminal: mean,
        mean_slip_standard_error: se,
        slip_drift_in_errors: crate::util::second_half_drift(&totals.slips, 10),
        homogeneous_slip_over_terminal: w_hom / u_t,
        void_fraction_variance_end: totals.last_variance,
        mean_void_fraction_variance: variance_mean,
        void_fraction_variance_standard_error: variance_se,
        max_momentum_drift: totals.max_drift,
        momentum_correction: last_correction,
        max_continuity_error: totals.max_continuity,
        mean_pressure_iterations: totals.pressure_iterations as f64 / totals.pressure_solves.max(1) as f64,
        fluid_solver: fluid_name,
        timing: sim.timing,
        exchange_seconds: sim.fluid.exchange_seconds(),
        filter_seconds: outputs.filter_seconds,
        filter_directory,
        output_directory: out.clone(),
        communication: None,
    })
}

/// What a failed run leaves to continue from, said as it is.
fn checkpoint_state(out: &Path, step: u64) -> String {
    let path = out.join("checkpoint.bin");
    match read_checkpoint(&path) {
        Ok(ck) => format!(
            "the last checkpoint, {} (after fluid step {} of this run), is intact",
            path.display(),
            ck.completed_fluid_steps
        ),
        Err(_) if !path.exists() => {
            format!("no checkpoint was written before fluid step {step}: the run must start again")
        }
        Err(e) => format!("{} cannot be resumed from: {e}", path.display()),
    }
}
