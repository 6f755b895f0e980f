//! The pipeline: builds the stages a resolved scene asks for and runs the loop that owns
//! time (the dry DEM loop, or the coupled stage with its outputs, checkpoints and resume).
//! A scene builds only the stages it needs; a dry granular scene is the DEM stage alone
//! (no fluid grid, no mapping). This is the only module that reads `crate::scene`
//! besides the commands; the stages take plain specs and never see the scene.

pub mod compare;
pub mod decomposed;
pub mod decomposed_coupled;
mod run;

pub use run::{
    build_fluid, build_simulation, checkpointed_scene, fluid_step_substeps, read_checkpoint, resume, Interrupted,
    ResumePlan, RunCheckpoint, RunOptions, RunTotals, RESUME_OVERRIDABLE,
};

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
/// A dry run's state as series.csv reports it: one process's DEM, or the sums over the
/// processes of a decomposed run (`decomposed::run_dry`), so both write the same row.
pub(crate) struct DryTotals {
    pub time: f64,
    pub step_count: u64,
    pub kinetic_energy: f64,
    pub rotational_energy: f64,
    pub momentum: nalgebra::Vector3<f64>,
    pub mass: f64,
    pub gravity: nalgebra::Vector3<f64>,
    pub stats: crate::dem::ContactStats,
    pub particles: usize,
    pub builds: u64,
}

impl DryTotals {
    fn of(dem: &Dem) -> Self {
        Self {
            time: dem.time,
            step_count: dem.step_count,
            kinetic_energy: dem.kinetic_energy(),
            rotational_energy: dem.rotational_energy(),
            momentum: dem.momentum(),
            mass: dem.particles.inv_mass.iter().map(|im| 1.0 / im).sum(),
            gravity: dem.gravity,
            stats: dem.stats,
            particles: dem.particles.len(),
            builds: dem.neighbors.builds,
        }
    }

    /// |p - p0 - M g t| / scale: the momentum not explained by gravity.
    pub fn momentum_drift(&self, p0: nalgebra::Vector3<f64>, scale: f64) -> f64 {
        (self.momentum - p0 - self.gravity * (self.mass * self.time)).norm() / scale
    }

    /// The row of [`SERIES_COLUMNS`].
    pub fn series_row(&self, p0: nalgebra::Vector3<f64>, scale: f64) -> Vec<f64> {
        let (p, s) = (self.momentum, &self.stats);
        vec![
            self.time,
            self.step_count as f64,
            self.kinetic_energy,
            self.rotational_energy,
            s.elastic_energy,
            p.x,
            p.y,
            p.z,
            self.momentum_drift(p0, scale),
            s.coordination_number(self.particles),
            s.pair_contacts as f64,
            s.wall_contacts as f64,
            s.sliding_contacts as f64,
            s.max_relative_overlap,
            s.mean_relative_overlap,
            self.builds as f64,
        ]
    }
}

/// The drag law the coupling evaluates: the microscopic `fluid.drag_law`, wrapped in the
/// scene's filtered correction if it asks for one (its filter size in fluid cells).
/// None for a scene without a gas.
pub fn coupling_drag_law(scene: &Scene) -> Option<Box<dyn crate::drag::DragLaw>> {
    use crate::drag::filtered::{stokes_settling_velocity, FilterSetup, Filtered};
    let f = scene.fluid.as_ref()?;
    let base = (f.drag_law.build)();
    let (Some(spec), Some(c)) = (&f.filtered, &scene.coupling) else {
        return Some(base);
    };
    let l = scene.domain.length;
    let cell = (l.x * l.y * l.z / (c.cells[0] * c.cells[1] * c.cells[2]) as f64).cbrt();
    let (d, g) = (scene.particles.mean_diameter, scene.gravity.norm());
    let setup = FilterSetup {
        filter_size: spec.filter_size_in_cells * cell,
        diameter: d,
        froude: f.terminal_velocity_wen_yu.powi(2) / (g * d),
        settling_velocity: stokes_settling_velocity(d, scene.particles.density, &f.fluid, g),
        gravity: g,
        coefficients: spec.coefficients.clone(),
    };
    Some(Box::new(Filtered::new(base, (spec.model.build)(&setup))))
}

/// Run a scene to its end, writing its outputs, with a progress bar if asked.
pub fn run(scene: &Scene, progress: bool) -> anyhow::Result<RunReport> {
    run_with(scene, &RunOptions::with_progress(progress))
}

/// [`run`] with the options of [`RunOptions`]: signals, and the stops tests ask for.
pub fn run_with(scene: &Scene, options: &RunOptions) -> anyhow::Result<RunReport> {
    match &scene.coupling {
        Some(c) => Ok(RunReport::Coupled(run::run_coupled(scene, c, options, None)?)),
        None => Ok(RunReport::Dry(run_dry(scene, options)?)),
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
    /// the two quarters of that half differ by this many combined errors: above 3 the slip
    /// still drifts and its standard error understates the uncertainty
    pub slip_drift_in_errors: f64,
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
    /// over processes: what each received per fluid step of this session (the steps
    /// alone: outputs and checkpoints apart), in rank order
    #[serde(skip_serializing_if = "Option::is_none")]
    pub communication: Option<Vec<ProcessTraffic>>,
}

/// Bytes one process received per fluid step of a run over processes, by kind
/// (`parallel::metered`).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ProcessTraffic {
    /// migrants, ghosts and their state
    pub particle_bytes: f64,
    /// the split gas's halo planes inside its step
    pub gas_halo_bytes: f64,
    /// the split gas's planes between the coupling's processes: the deposit summed into
    /// owners, the planes read next to a slab
    pub gas_plane_bytes: f64,
    /// tree sums, all-gathers and gathers (reductions, the multigrid's coarse levels run
    /// whole, checkpoints, snapshots)
    pub collective_bytes: f64,
    pub messages: f64,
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
        if self.slip_drift_in_errors > 3.0 {
            writeln!(
                f,
                "  NOT STATIONARY: the slip still drifts (the two quarters of the second half differ by {:.1} combined errors), \
                 so its +- understates the uncertainty; run longer and average the developed part (foamdem average DIR --from-tstar T)",
                self.slip_drift_in_errors
            )?;
        }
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
        for (r, t) in self.communication.iter().flatten().enumerate() {
            writeln!(
                f,
                "  rank {r} received per fluid step: {:.0} B of particles, {:.0} B of gas halos, {:.0} B of gas planes, {:.0} B in collectives ({:.0} messages)",
                t.particle_bytes, t.gas_halo_bytes, t.gas_plane_bytes, t.collective_bytes, t.messages
            )?;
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

fn run_dry(scene: &Scene, options: &RunOptions) -> anyhow::Result<RunSummary> {
    let out = &scene.output.directory;
    std::fs::create_dir_all(out)
        .map_err(|e| anyhow::anyhow!("cannot create the output directory {}: {e}", out.display()))?;
    let _lock = io::lock::OutputLock::acquire(out)?;
    let mut dem = scene.build_dem()?;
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
        io::vtk::write_particles(&out.join(&name), &dem.synchronized_particles().sorted_by_id())?;
        entries.push((dem.time, name));
        io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(entries).as_bytes())
    };
    series.row(&DryTotals::of(&dem).series_row(p0, scale))?;
    if vtk_every.is_some() {
        write_vtk(&dem, &mut vtk_entries)?;
    }
    let bar = if options.progress { ProgressBar::new(scene.steps) } else { ProgressBar::hidden() };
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
            series.row(&DryTotals::of(&dem).series_row(p0, scale))?;
        }
        if let Some(every) = vtk_every {
            if step % every == 0 {
                write_vtk(&dem, &mut vtk_entries)?;
            }
        }
        let signal = options.interrupt.as_ref().map(|f| f.load(std::sync::atomic::Ordering::Relaxed)).unwrap_or(0);
        if signal != 0 && step < scene.steps {
            bar.finish_and_clear();
            return Err(Interrupted {
                signal,
                fluid_step: step,
                dry: true,
                checkpoint: None,
                output_directory: out.clone(),
                processes: 1,
            }
            .into());
        }
        if step % update_every == 0 {
            let rate = (step as f64 * n as f64) / start.elapsed().as_secs_f64().max(1e-9);
            bar.set_position(step);
            bar.set_message(format!("{:.4e} s | {:.2e} particle-steps/s", dem.time, rate));
        }
    }
    if vtk_every.is_some_and(|every| !scene.steps.is_multiple_of(every)) {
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
        momentum_drift: DryTotals::of(&dem).momentum_drift(p0, scale),
        max_relative_overlap: max_overlap,
        coordination_number_end: dem.stats.coordination_number(n),
        output_directory: out.clone(),
        vtk_files: vtk_entries.len(),
    })
}
