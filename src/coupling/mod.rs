//! The loop that owns time. A scene builds only the stages it needs; a dry granular scene
//! is the DEM stage alone (no fluid grid, no mapping).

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
pub fn run(scene: &Scene, progress: bool) -> anyhow::Result<RunSummary> {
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
    for step in 1..=scene.steps {
        dem.step();
        max_overlap = max_overlap.max(dem.stats.max_relative_overlap);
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
