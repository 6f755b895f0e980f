//! The loop that owns time. A scene builds only the stages it needs; a dry granular scene
//! is the DEM stage alone (no fluid grid, no mapping).

pub mod compare;
pub mod coupled;

use crate::dem::Dem;
use crate::io::{self, series::Series};
use crate::scene::Scene;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// What a finished run reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub particles: usize,
    pub steps: u64,
    pub simulated_time: f64,
    pub wall_seconds: f64,
    pub ns_per_particle_step: f64,
    pub neighbor_rebuilds: u64,
    pub kinetic_energy_start: f64,
    pub kinetic_energy_end: f64,
    pub rotational_energy_end: f64,
    /// |P(t) - P(0)| / sum m|v| at the end
    pub momentum_drift: f64,
    pub max_relative_overlap: f64,
    pub coordination_number_end: f64,
    pub output_directory: PathBuf,
    pub vtk_files: usize,
}

impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "run summary")?;
        writeln!(f, "  {} particles, {} steps, {:.4e} s simulated in {:.2} s wall ({:.1} ns per particle-step, {} neighbour rebuilds)",
            self.particles, self.steps, self.simulated_time, self.wall_seconds, self.ns_per_particle_step, self.neighbor_rebuilds)?;
        writeln!(
            f,
            "  kinetic energy {:.4e} J -> {:.4e} J (rotational {:.4e} J)",
            self.kinetic_energy_start, self.kinetic_energy_end, self.rotational_energy_end
        )?;
        writeln!(
            f,
            "  momentum drift {:.3e} of sum m|v|; largest overlap {:.3e} d/2; coordination number {:.3}",
            self.momentum_drift, self.max_relative_overlap, self.coordination_number_end
        )?;
        write!(f, "  output in {} ({} VTK snapshots)", self.output_directory.display(), self.vtk_files)
    }
}

pub const SERIES_COLUMNS: &[&str] = &[
    "time",
    "step",
    "kinetic_energy",
    "rotational_energy",
    "elastic_energy",
    "momentum_x",
    "momentum_y",
    "momentum_z",
    "momentum_drift",
    "coordination_number",
    "contacts",
    "wall_contacts",
    "sliding_contacts",
    "max_relative_overlap",
    "mean_relative_overlap",
    "neighbor_rebuilds",
];

/// Momentum change not explained by gravity, over the momentum scale. Exact
/// conservation holds in fully periodic boxes; walls exchange momentum with the particles.
fn momentum_drift(dem: &Dem, p0: nalgebra::Vector3<f64>, scale: f64) -> f64 {
    let total_mass: f64 = dem.particles.inv_mass.iter().map(|im| 1.0 / im).sum();
    (dem.momentum() - p0 - dem.gravity * (total_mass * dem.time)).norm() / scale
}

fn series_row(dem: &Dem, p0: nalgebra::Vector3<f64>, scale: f64) -> Vec<f64> {
    let p = dem.momentum();
    let s = &dem.stats;
    vec![
        dem.time,
        dem.step_count as f64,
        dem.kinetic_energy(),
        dem.rotational_energy(),
        s.elastic_energy,
        p.x,
        p.y,
        p.z,
        momentum_drift(dem, p0, scale),
        s.coordination_number(dem.particles.len()),
        s.pair_contacts as f64,
        s.wall_contacts as f64,
        s.sliding_contacts as f64,
        s.max_relative_overlap,
        s.mean_relative_overlap,
        dem.neighbors.builds as f64,
    ]
}

/// Run a scene to its end, writing its outputs. `progress` shows a bar on a terminal.
pub fn run(scene: &Scene, progress: bool) -> anyhow::Result<RunReport> {
    match &scene.coupling {
        Some(c) => Ok(RunReport::Coupled(run_coupled(scene, c, progress)?)),
        None => Ok(RunReport::Dry(run_dry(scene, progress)?)),
    }
}

/// The summary of either kind of run.
#[derive(Clone, Debug, serde::Serialize)]
#[serde(untagged)]
pub enum RunReport {
    Dry(RunSummary),
    Coupled(CoupledRunSummary),
}

impl std::fmt::Display for RunReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunReport::Dry(s) => s.fmt(f),
            RunReport::Coupled(s) => s.fmt(f),
        }
    }
}

/// What a coupled run reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CoupledRunSummary {
    pub particles: usize,
    pub cells: [usize; 3],
    pub fluid_steps: u64,
    pub dem_substeps: usize,
    pub simulated_time: f64,
    pub simulated_tstar: f64,
    pub wall_seconds: f64,
    pub terminal_velocity: f64,
    /// domain-averaged slip along gravity over the second half of the run, over u_t
    pub mean_slip_over_terminal: f64,
    /// standard error of that mean from 10 time blocks
    pub mean_slip_standard_error: f64,
    /// the force-balance slip of a homogeneous suspension at the mean phi, over u_t
    pub homogeneous_slip_over_terminal: f64,
    pub void_fraction_variance_end: f64,
    /// void-fraction variance averaged over the second half of the run, with its standard
    /// error from 10 blocks
    pub mean_void_fraction_variance: f64,
    pub void_fraction_variance_standard_error: f64,
    pub max_momentum_drift: f64,
    /// |sum of the momentum corrections returned to the gas| over M_p u_t at the end
    pub momentum_correction: f64,
    pub max_continuity_error: f64,
    pub mean_pressure_iterations: f64,
    /// "native" or "openfoam/file", "openfoam/shm"
    pub fluid_solver: String,
    /// wall time per stage (s): mapping, fluid (including any exchange), interpolation and
    /// drag, DEM; and the part of the fluid time spent moving bytes through the exchange
    pub timing: crate::coupling::coupled::CoupledTiming,
    pub exchange_seconds: f64,
    /// wall time of the in-run filtered statistics in this session of the run (0 without
    /// a `[filter]` table)
    pub filter_seconds: f64,
    /// the in-run filtered statistics (`[filter]`), if the scene asked for them
    pub filter_directory: Option<PathBuf>,
    pub output_directory: PathBuf,
}

impl std::fmt::Display for CoupledRunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "run summary (coupled)")?;
        writeln!(
            f,
            "  {} particles on {}x{}x{} cells, {} fluid steps x {} DEM steps, {:.4e} s = {:.2} t* in {:.1} s wall",
            self.particles,
            self.cells[0],
            self.cells[1],
            self.cells[2],
            self.fluid_steps,
            self.dem_substeps,
            self.simulated_time,
            self.simulated_tstar,
            self.wall_seconds
        )?;
        writeln!(f, "  domain-averaged slip (second half) {:.4} +- {:.4} u_t; homogeneous-suspension value {:.4} u_t (u_t = {:.4} m/s)",
            self.mean_slip_over_terminal, self.mean_slip_standard_error, self.homogeneous_slip_over_terminal, self.terminal_velocity)?;
        let momentum = if self.max_momentum_drift.is_nan() {
            "momentum not balanced (walls take momentum)".to_string()
        } else {
            format!(
                "momentum drift <= {:.3e} of M_p u_t (after returning {:.3e} of M_p u_t of splitting imbalance to the gas)",
                self.max_momentum_drift, self.momentum_correction
            )
        };
        writeln!(f, "  void-fraction variance {:.3e} at the end; {momentum}; continuity error <= {:.2e}; {:.2} pressure iterations per solve",
            self.void_fraction_variance_end, self.max_continuity_error, self.mean_pressure_iterations)?;
        let t = &self.timing;
        let total = (t.mapping + t.fluid + t.interpolation_and_drag + t.dem).max(1e-12);
        writeln!(
            f,
            "  time split: DEM {:.1}%, interpolation + drag {:.1}%, mapping {:.1}%, fluid ({}) {:.1}%, of it exchange {:.2}%",
            100.0 * t.dem / total,
            100.0 * t.interpolation_and_drag / total,
            100.0 * t.mapping / total,
            self.fluid_solver,
            100.0 * t.fluid / total,
            100.0 * self.exchange_seconds / total
        )?;
        if let Some(d) = &self.filter_directory {
            writeln!(f, "  filtered statistics in {} (foamdem filter's tables and plots)", d.display())?;
        }
        write!(f, "  output in {}", self.output_directory.display())
    }
}

pub const COUPLED_SERIES_COLUMNS: &[&str] = &[
    "time",
    "tstar",
    "slip_x",
    "slip_y",
    "slip_z",
    "slip_along_gravity_over_terminal",
    "particle_velocity_y",
    "gas_velocity_y",
    "void_fraction_variance",
    "momentum_drift",
    "courant",
    "pressure_iterations",
    "continuity_error",
    "coordination_number",
    "momentum_correction",
];

/// The state of a coupled run at a fluid-step boundary (written atomically to
/// `checkpoint.bin`, bincode): the scene as run, the simulation, and the run's running sums.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct RunCheckpoint {
    pub version: u32,
    pub scene_source: PathBuf,
    pub scene_text: String,
    pub completed_fluid_steps: u64,
    pub simulation: crate::coupling::coupled::CoupledCheckpoint,
    pub slips: Vec<f64>,
    /// void-fraction variance per fluid step
    pub variances: Vec<f64>,
    pub max_drift: f64,
    pub max_continuity: f64,
    pub pressure_iterations: usize,
    pub pressure_solves: usize,
    pub last_variance: f64,
    pub series_bytes: u64,
    pub vtk_entries: Vec<(f64, String)>,
    pub gas_entries: Vec<(f64, String)>,
    pub snapshots: usize,
    pub wall_seconds: f64,
}

/// 2: the momentum correction's running sum joined the simulation state; 3: the file is
/// sealed with a checksum (io::sealed).
const CHECKPOINT_VERSION: u32 = 3;
const CHECKPOINT_TAG: &[u8; 8] = b"FDCHECK3";
const FILTER_TAG: &[u8; 8] = b"FDFILTR1";

/// Read and check a run's checkpoint (`DIR/checkpoint.bin`): its seal, its version, its
/// layout, each refused with a message naming the file.
pub fn read_checkpoint(path: &std::path::Path) -> anyhow::Result<RunCheckpoint> {
    let bytes =
        std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: cannot read the checkpoint: {e}", path.display()))?;
    let payload = io::sealed::unseal(&bytes, CHECKPOINT_TAG, path, "checkpoint").map_err(anyhow::Error::msg)?;
    // the version leads the payload (bincode writes the first u32 field as 4 little-endian
    // bytes): check it before the layout it announces
    let version = payload.get(..4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if version != Some(CHECKPOINT_VERSION) {
        anyhow::bail!(
            "{}: checkpoint version {} (this foamdem reads {CHECKPOINT_VERSION}); continue it with the foamdem \
             that wrote it",
            path.display(),
            version.map(|v| v.to_string()).unwrap_or_else(|| "unreadable".into())
        );
    }
    bincode::deserialize(payload).map_err(|e| anyhow::anyhow!("{}: not a foamdem checkpoint ({e})", path.display()))
}

/// Scene keys that `foamdem run --resume DIR --set ...` may change: outputs and the run
/// length, which leave the trajectory so far (and its bitwise continuation) untouched, and
/// the drag update interval, which changes only what follows (a developed state continued
/// at several intervals is how their error is measured, docs/study.md).
pub const RESUME_OVERRIDABLE: &[&str] =
    &["output.", "time.duration", "time.duration_tstar", "time.steps", "coupling.drag_update_interval"];

/// Continue a coupled run from `dir/checkpoint.bin`; the result equals an uninterrupted
/// run bitwise on the same thread count. `overrides` may change only the keys of
/// [`RESUME_OVERRIDABLE`] (e.g. add snapshots or extend the run).
pub fn resume(dir: &std::path::Path, overrides: &[String], progress: bool) -> anyhow::Result<RunReport> {
    for o in overrides {
        let key = o.split('=').next().unwrap_or("").trim();
        let allowed = RESUME_OVERRIDABLE.iter().any(|p| if p.ends_with('.') { key.starts_with(p) } else { key == *p });
        if !allowed || key == "output.directory" {
            anyhow::bail!(
                "--set {o}: a resumed run may change only output.* (not output.directory: it writes into the folder \
                 it resumes), the run length (time.duration, time.duration_tstar, time.steps) and \
                 coupling.drag_update_interval; other keys would change the trajectory so far"
            );
        }
    }
    let ck = read_checkpoint(&dir.join("checkpoint.bin"))?;
    let mut scene = crate::scene::from_str(&ck.scene_text, &ck.scene_source, overrides)?;
    // the run goes on where the user resumes it, not in the folder it was first written to
    // (a copied run folder continues in the copy)
    scene.output.directory = dir.to_path_buf();
    let spec = scene.coupling.clone().ok_or_else(|| {
        anyhow::anyhow!("{}: the checkpointed scene is not coupled", dir.join("checkpoint.bin").display())
    })?;
    Ok(RunReport::Coupled(run_coupled_from(&scene, &spec, progress, Some(ck))?))
}

/// The scene's gas solver: the native one, or foamdemFoam started in OUT/openfoam.
pub fn build_fluid(
    scene: &Scene,
    spec: &crate::scene::CouplingSpec,
    grid: crate::mapping::Grid,
    settings: crate::fluid::native::NativeSettings,
) -> anyhow::Result<(Box<dyn crate::fluid::FluidSolver>, String)> {
    use crate::fluid::openfoam::{find_installation, OpenFoamOptions, OpenFoamSolver};
    Ok(match &spec.fluid_solver {
        crate::scene::FluidChoice::Native => {
            (Box::new(crate::fluid::native::NativeSolver::new(grid, settings)), "native".into())
        }
        crate::scene::FluidChoice::OpenFoam { transport, timeout, interpolation } => {
            let installation = find_installation().map_err(|e| anyhow::anyhow!(e))?;
            let o = OpenFoamOptions {
                transport: *transport,
                case_dir: scene.output.directory.join("openfoam"),
                timeout: std::time::Duration::from_secs_f64(*timeout),
                write_interval: scene.output.vtk_interval.unwrap_or(1e30),
                installation,
                momentum_interpolation: *interpolation,
            };
            let solver = OpenFoamSolver::new(grid, settings, o).map_err(|e| anyhow::anyhow!(e))?;
            (Box::new(solver), format!("openfoam/{}", transport.name()))
        }
    })
}

fn run_coupled(scene: &Scene, spec: &crate::scene::CouplingSpec, progress: bool) -> anyhow::Result<CoupledRunSummary> {
    run_coupled_from(scene, spec, progress, None)
}

fn run_coupled_from(
    scene: &Scene,
    spec: &crate::scene::CouplingSpec,
    progress: bool,
    resume_from: Option<RunCheckpoint>,
) -> anyhow::Result<CoupledRunSummary> {
    use crate::coupling::coupled::{mixture_density, CoupledSimulation};
    let gas = scene.fluid.as_ref().expect("checked by the scene").clone();
    let dem = scene.build_dem()?;
    let out = &scene.output.directory;
    std::fs::create_dir_all(out)?;
    io::atomic::write(&out.join("scene-summary.txt"), scene.summary().as_bytes())?;
    let rho_mix = mixture_density(&dem, &gas.fluid, scene.domain.volume());
    let grid = crate::mapping::Grid::new(scene.domain.length, spec.cells, scene.domain.periodic);
    let settings = crate::fluid::native::NativeSettings { mixture_density: Some(rho_mix), ..spec.fluid.clone() };
    let (fluid, fluid_name) = build_fluid(scene, spec, grid.clone(), settings)?;
    let kernel = crate::mapping::kernel_by_name(&spec.kernel).expect("checked");
    let law = crate::drag::law_by_name(&gas.drag_law).expect("checked");
    let u_t = gas.terminal_velocity;
    let g = scene.gravity.norm();
    let g_dir = scene.gravity / g;
    let phi_mean = scene.volume_fraction();
    let w_hom = crate::drag::homogeneous_slip(
        law.as_ref(),
        phi_mean,
        scene.particles.mean_diameter,
        scene.particles.density,
        &gas.fluid,
        g,
    )?;
    let n = dem.particles.len();
    let mut sim = CoupledSimulation::new(
        dem,
        fluid,
        kernel,
        scene.coupling_drag_law().expect("checked by the scene"),
        gas.fluid,
        spec.mode,
        spec.substeps,
        rho_mix,
        u_t,
    );
    sim.hydrodynamic_torque = spec.hydrodynamic_torque;
    sim.fluctuating_drag = spec.fluctuating_drag;
    sim.momentum_correction = spec.momentum_correction;
    sim.min_void_fraction = spec.min_void_fraction;
    sim.drag_update_interval = spec.drag_update_interval;
    let series_path = out.join("series.csv");
    let mut series = match &resume_from {
        Some(ck) => Series::resume(&series_path, ck.series_bytes, COUPLED_SERIES_COLUMNS.len())?,
        None => Series::create(&series_path, COUPLED_SERIES_COLUMNS)?,
    };
    // the longest fluid step; with a Courant limit the step shrinks when the gas is fast
    let fluid_steps = scene.steps.div_ceil(spec.substeps as u64);
    let h_min = grid.cell.x.min(grid.cell.y).min(grid.cell.z);
    // an output is due when the step crossed a multiple of its interval
    let due = |interval: f64, before: f64, after: f64| {
        ((after / interval) + 1e-9).floor() > ((before / interval) + 1e-9).floor()
    };
    let mut vtk_entries: Vec<(f64, String)> = Vec::new();
    let mut gas_entries: Vec<(f64, String)> = Vec::new();
    let write_vtk =
        |sim: &CoupledSimulation, pe: &mut Vec<(f64, String)>, ge: &mut Vec<(f64, String)>| -> std::io::Result<()> {
            let name = format!("particles_{:06}.vtu", pe.len());
            io::vtk::write_particles(&out.join(&name), &sim.dem.synchronized_particles())?;
            pe.push((sim.dem.time, name));
            let gname = format!("gas_{:06}.vti", ge.len());
            let st = sim.fluid_state();
            let h = grid.cell;
            let bytes = io::vtk::grid_vti(
                grid.dims,
                [h.x, h.y, h.z],
                &[("void_fraction", sim.void_fraction()), ("p_dyn", &st.pressure)],
                &[("U", &st.velocity), ("grad_p", &st.pressure_gradient)],
            );
            io::atomic::write(&out.join(&gname), &bytes)?;
            ge.push((sim.dem.time, gname));
            io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(pe).as_bytes())?;
            io::atomic::write(&out.join("gas.pvd"), io::vtk::pvd(ge).as_bytes())
        };
    let bar = if progress { ProgressBar::new(scene.steps) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} DEM step {pos}/{len} | {msg} | ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    let mut slips = Vec::with_capacity(fluid_steps as usize);
    let mut variances = Vec::with_capacity(fluid_steps as usize);
    let (mut max_drift, mut max_cont, mut p_iters, mut p_solves) = (0.0f64, 0.0f64, 0usize, 0usize);
    let mut last_var = 0.0;
    let mut last_correction = 0.0;
    // wall time of the in-run filtered statistics (0 when the scene has no [filter])
    let mut filter_seconds = 0.0;
    let mut first_step = 1;
    let mut wall_before = 0.0;
    let mut snapshots = 0usize;

    let filter_path = out.join("filter-accumulation.bin");
    let mut filter_acc: Option<crate::post::Accumulated> = None;
    match resume_from {
        Some(ck) => {
            sim.restore(ck.simulation).map_err(|e| anyhow::anyhow!("checkpoint does not fit the scene: {e}"))?;
            // a resumed run that has no step left still reports what was returned before
            last_correction = sim.momentum_returned();
            variances = ck.variances;
            (slips, max_drift, max_cont, p_iters, p_solves, last_var) = (
                ck.slips,
                ck.max_drift,
                ck.max_continuity,
                ck.pressure_iterations,
                ck.pressure_solves,
                ck.last_variance,
            );
            (vtk_entries, gas_entries) = (ck.vtk_entries, ck.gas_entries);
            first_step = ck.completed_fluid_steps + 1;
            wall_before = ck.wall_seconds;
            snapshots = ck.snapshots;
            bar.set_position(sim.dem.step_count);
            // the in-run filter accumulation is saved before each checkpoint: drop what
            // came after this one, the resumed run repeats it
            if scene.filter.is_some() {
                if let Ok(bytes) = std::fs::read(&filter_path) {
                    let payload = io::sealed::unseal(&bytes, FILTER_TAG, &filter_path, "filter accumulation")
                        .map_err(anyhow::Error::msg)?;
                    let mut a: crate::post::Accumulated = bincode::deserialize(payload)
                        .map_err(|e| anyhow::anyhow!("{}: unreadable ({e})", filter_path.display()))?;
                    a.truncate_after(sim.dem.time);
                    filter_acc = Some(a);
                }
            }
        }
        None => {
            if scene.output.vtk_interval.is_some() {
                write_vtk(&sim, &mut vtk_entries, &mut gas_entries)?;
            }
        }
    }
    let mut step = first_step - 1;
    while sim.dem.step_count < scene.steps {
        step += 1;
        // substeps of this fluid step: the Courant limit on the gas (if set), never more than
        // the scene's fluid step, never past the end of the run
        let remaining = (scene.steps - sim.dem.step_count) as usize;
        let mut substeps = spec.substeps;
        if let Some(co) = spec.courant {
            let u_max = sim.fluid_state().velocity.iter().fold(0.0f64, |m, u| m.max(u.norm()));
            if u_max > 0.0 {
                let allowed = (co * h_min / (u_max * scene.dem_step)).floor() as usize;
                substeps = substeps.min(allowed.max(1));
            }
        }
        sim.substeps = substeps.min(remaining);
        let t_before = sim.dem.time;
        let s = sim.step();
        if let Some(why) = &s.fluid.failure {
            anyhow::bail!(
                "{why}\nthe run stopped at fluid step {step} (t = {:.6e} s); the last checkpoint in {} is intact",
                t_before,
                out.display()
            );
        }
        let last = sim.dem.step_count >= scene.steps;
        let slip_g = -s.slip.dot(&g_dir) / u_t; // positive: gas moving against gravity relative to particles
        slips.push(slip_g);
        variances.push(s.void_fraction_variance);
        // NaN (walls: no momentum balance) stays NaN
        max_drift = if s.momentum_drift.is_nan() { f64::NAN } else { max_drift.max(s.momentum_drift) };
        last_correction = s.momentum_correction;
        max_cont = max_cont.max(s.fluid.continuity_error);
        p_iters += s.fluid.pressure_iterations.iter().sum::<usize>();
        p_solves += s.fluid.pressure_iterations.len();
        last_var = s.void_fraction_variance;
        // test hook: poison one particle's velocity after this fluid step
        if std::env::var("FOAMDEM_POISON_AFTER").ok().and_then(|v| v.parse::<u64>().ok()) == Some(step) {
            sim.dem.particles.velocity[0].x = f64::NAN;
        }
        let non_finite = sim.first_non_finite();
        let bad =
            non_finite.is_some() || !(s.slip.iter().all(|v| v.is_finite()) && s.void_fraction_variance.is_finite());
        if due(scene.output.series_interval, t_before, s.time) || last || bad {
            series.row(&[
                s.time,
                s.time * g / u_t,
                s.slip.x,
                s.slip.y,
                s.slip.z,
                slip_g,
                s.particle_velocity.y,
                s.gas_velocity.y,
                s.void_fraction_variance,
                s.momentum_drift,
                s.fluid.courant,
                s.fluid.pressure_iterations.iter().sum::<usize>() as f64,
                s.fluid.continuity_error,
                sim.dem.stats.coordination_number(n),
                s.momentum_correction,
            ])?;
        }
        if bad {
            anyhow::bail!(
                "non-finite value after fluid step {step} (t = {:.6e} s): {}; stopping; the last checkpoint and outputs are intact",
                s.time,
                non_finite.unwrap_or_else(|| "domain-averaged slip or void-fraction variance".into())
            );
        }
        // refuse to go on silently once the gas outruns the fluid step (a fixed step, or a
        // Courant-limited one that cannot shrink below one DEM step)
        if s.fluid.courant > 1.0 {
            anyhow::bail!(
                "the gas Courant number reached {:.2} at fluid step {step} (t = {:.6e} s): the fixed fluid step is too long for the gas velocities; \
                 rerun with a smaller `coupling.fluid_step`",
                s.fluid.courant,
                s.time
            );
        }
        if let Some(interval) = scene.output.vtk_interval {
            if due(interval, t_before, s.time) {
                write_vtk(&sim, &mut vtk_entries, &mut gas_entries)?;
            }
        }
        bar.set_position(sim.dem.step_count);
        bar.set_message(format!("t* = {:.2}, slip {:.3} u_t", s.time * g / u_t, slip_g));
        if let Some(interval) = scene.output.snapshot_interval {
            if due(interval, t_before, s.time) {
                sim.snapshot(u_t).write(&out.join(format!("snapshot_{snapshots:06}.fdsnap")))?;
                snapshots += 1;
            }
        }
        if let Some((fs, interval)) = &scene.filter {
            if due(*interval, t_before, s.time) && s.time * g / u_t >= fs.from_tstar {
                let t_filter = Instant::now();
                let snap = sim.snapshot(u_t);
                if filter_acc.is_none() {
                    filter_acc = Some(crate::post::Accumulated::start(&snap, fs).map_err(anyhow::Error::msg)?);
                }
                filter_acc.as_mut().unwrap().add(&snap).map_err(anyhow::Error::msg)?;
                filter_seconds += t_filter.elapsed().as_secs_f64();
            }
        }
        if due(scene.output.checkpoint_interval, t_before, s.time) || last {
            if let Some(a) = &filter_acc {
                io::atomic::write(&filter_path, &io::sealed::seal(FILTER_TAG, &bincode::serialize(a)?))?;
            }
            let ck = RunCheckpoint {
                version: CHECKPOINT_VERSION,
                scene_source: scene.source.clone(),
                scene_text: scene.text.clone(),
                completed_fluid_steps: step,
                simulation: sim.checkpoint(),
                slips: slips.clone(),
                variances: variances.clone(),
                max_drift,
                max_continuity: max_cont,
                pressure_iterations: p_iters,
                pressure_solves: p_solves,
                last_variance: last_var,
                series_bytes: std::fs::metadata(&series_path)?.len(),
                vtk_entries: vtk_entries.clone(),
                gas_entries: gas_entries.clone(),
                snapshots,
                wall_seconds: wall_before + start.elapsed().as_secs_f64(),
            };
            io::atomic::write(
                &out.join("checkpoint.bin"),
                &io::sealed::seal(CHECKPOINT_TAG, &bincode::serialize(&ck)?),
            )?;
        }
        if std::env::var_os("FOAMDEM_STOP_AFTER").and_then(|v| v.to_str().and_then(|v| v.parse::<u64>().ok()))
            == Some(step)
        {
            anyhow::bail!(
                "stopped after fluid step {step} (FOAMDEM_STOP_AFTER): resume with `foamdem run --resume {}`",
                out.display()
            );
        }
    }
    bar.finish_and_clear();
    let filter_directory = match &filter_acc {
        Some(a) => {
            let dir = out.join("filter");
            let rep = crate::post::report::build(a).map_err(anyhow::Error::msg)?;
            crate::post::report::write(&rep, a, &dir).map_err(anyhow::Error::msg)?;
            let snap = sim.snapshot(u_t);
            let title = format!("end of the run: t* = {:.2}, {} particles", sim.dem.time * g / u_t, n);
            crate::post::plot::snapshot_picture(&snap, &dir.join("clusters.png"), &title)
                .map_err(anyhow::Error::msg)?;
            Some(dir)
        }
        None => None,
    };
    let (mean, se) = crate::util::second_half_mean(&slips, 10);
    let (variance_mean, variance_se) = crate::util::second_half_mean(&variances, 10);
    Ok(CoupledRunSummary {
        particles: n,
        cells: spec.cells,
        fluid_steps: step,
        dem_substeps: spec.substeps,
        simulated_time: sim.dem.time,
        simulated_tstar: sim.dem.time * g / u_t,
        wall_seconds: wall_before + start.elapsed().as_secs_f64(),
        terminal_velocity: u_t,
        mean_slip_over_terminal: mean,
        mean_slip_standard_error: se,
        homogeneous_slip_over_terminal: w_hom / u_t,
        void_fraction_variance_end: last_var,
        mean_void_fraction_variance: variance_mean,
        void_fraction_variance_standard_error: variance_se,
        max_momentum_drift: max_drift,
        momentum_correction: last_correction,
        max_continuity_error: max_cont,
        mean_pressure_iterations: p_iters as f64 / p_solves.max(1) as f64,
        fluid_solver: fluid_name,
        timing: sim.timing,
        exchange_seconds: sim.fluid.exchange_seconds(),
        filter_seconds,
        filter_directory,
        output_directory: out.clone(),
    })
}

fn run_dry(scene: &Scene, progress: bool) -> anyhow::Result<RunSummary> {
    let mut dem = scene.build_dem()?;
    let out = &scene.output.directory;
    std::fs::create_dir_all(out)?;
    io::atomic::write(&out.join("scene-summary.txt"), scene.summary().as_bytes())?;
    let mut series = Series::create(&out.join("series.csv"), SERIES_COLUMNS)?;
    let n = dem.particles.len();
    let p0 = dem.momentum();
    // sum m|v| at the start, or the weight impulse over the run for a bed at rest
    let total_mass: f64 = dem.particles.inv_mass.iter().map(|im| 1.0 / im).sum();
    let scale = dem
        .particles
        .momentum_scale()
        .max(total_mass * scene.gravity.norm() * scene.dem_step * scene.steps as f64)
        .max(f64::MIN_POSITIVE);
    let ke0 = dem.kinetic_energy();
    let series_every = ((scene.output.series_interval / scene.dem_step).round() as u64).max(1);
    let vtk_every = scene.output.vtk_interval.map(|v| ((v / scene.dem_step).round() as u64).max(1));
    let mut vtk_entries: Vec<(f64, String)> = Vec::new();
    let write_vtk = |dem: &Dem, entries: &mut Vec<(f64, String)>| -> std::io::Result<()> {
        let name = format!("particles_{:06}.vtu", entries.len());
        io::vtk::write_particles(&out.join(&name), &dem.synchronized_particles())?;
        entries.push((dem.time, name));
        io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(entries).as_bytes())
    };
    series.row(&series_row(&dem, p0, scale))?;
    if vtk_every.is_some() {
        write_vtk(&dem, &mut vtk_entries)?;
    }
    let bar = if progress { ProgressBar::new(scene.steps) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} step {pos}/{len} | t = {msg} | ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    let mut max_overlap: f64 = 0.0;
    let update_every = (scene.steps / 1000).max(1);
    // steps run in batches up to the next output or progress update: within a batch the
    // DEM updates the particles in place (`Dem::run_steps_observing`)
    let next_multiple = |step: u64, every: u64| (step / every + 1) * every;
    let mut step = 0;
    while step < scene.steps {
        let mut next = next_multiple(step, series_every).min(next_multiple(step, update_every)).min(scene.steps);
        if let Some(every) = vtk_every {
            next = next.min(next_multiple(step, every));
        }
        dem.run_steps_observing(next - step, |stats| max_overlap = max_overlap.max(stats.max_relative_overlap));
        step = next;
        if step % series_every == 0 || step == scene.steps {
            series.row(&series_row(&dem, p0, scale))?;
        }
        if let Some(every) = vtk_every {
            if step % every == 0 {
                write_vtk(&dem, &mut vtk_entries)?;
            }
        }
        if step % update_every == 0 {
            let rate = (step as f64 * n as f64) / start.elapsed().as_secs_f64().max(1e-9);
            bar.set_position(step);
            bar.set_message(format!("{:.4e} s | {:.2e} particle-steps/s", dem.time, rate));
        }
    }
    if vtk_every.is_some_and(|every| scene.steps % every != 0) {
        write_vtk(&dem, &mut vtk_entries)?; // the final state, always
    }
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    Ok(RunSummary {
        particles: n,
        steps: scene.steps,
        simulated_time: dem.time,
        wall_seconds: wall,
        ns_per_particle_step: wall * 1e9 / (scene.steps as f64 * n as f64),
        neighbor_rebuilds: dem.neighbors.builds,
        kinetic_energy_start: ke0,
        kinetic_energy_end: dem.kinetic_energy(),
        rotational_energy_end: dem.rotational_energy(),
        momentum_drift: momentum_drift(&dem, p0, scale),
        max_relative_overlap: max_overlap,
        coordination_number_end: dem.stats.coordination_number(n),
        output_directory: out.clone(),
        vtk_files: vtk_entries.len(),
    })
}
