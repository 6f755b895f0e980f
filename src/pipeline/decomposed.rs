//! A dry granular scene over several processes (`crate::parallel`): the same outputs as
//! the serial dry loop, written by rank 0 (series.csv from sums over the processes, the
//! particles gathered for VTK), whatever the number of processes.

use super::{RunSummary, SERIES_COLUMNS};
use crate::io::{self, series::Series};
use crate::parallel::{Communicator, DecomposedDem, Traffic};
use crate::scene::Scene;
use std::time::Instant;

/// What a decomposed run reports: the serial summary (on rank 0) and each process's
/// traffic.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DecomposedSummary {
    pub processes: usize,
    pub run: RunSummary,
    /// per process, in rank order
    pub traffic: Vec<Traffic>,
    /// owned particles per process at the end, in rank order
    pub owned: Vec<usize>,
}

impl std::fmt::Display for DecomposedSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}", self.run)?;
        write!(f, "  {} processes (slabs along y):", self.processes)?;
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

/// Runs the dry scene `scene` on the processes of `comm`; rank 0 writes the outputs and
/// returns the summary, the others return `None`.
pub fn run_dry<C: Communicator>(scene: &Scene, comm: &C) -> anyhow::Result<Option<DecomposedSummary>> {
    anyhow::ensure!(
        scene.coupling.is_none(),
        "{}: a coupled scene over several processes is not supported yet: the gas solvers run on one \
         process (run it without mpirun; docs/parallel.md)",
        scene.source.display()
    );
    let root = comm.rank() == 0;
    let out = &scene.output.directory;
    let mut lock = None;
    if root {
        std::fs::create_dir_all(out)
            .map_err(|e| anyhow::anyhow!("cannot create the output directory {}: {e}", out.display()))?;
        lock = Some(io::lock::OutputLock::acquire(out)?);
        io::atomic::write(&out.join("scene-summary.txt"), scene.summary().as_bytes())?;
    }
    let particles = scene.build_particles()?;
    let mut d = DecomposedDem::new(
        comm,
        particles,
        scene.domain.clone(),
        scene.contact,
        scene.dem_step,
        scene.gravity,
        scene.skin,
    )
    .map_err(anyhow::Error::msg)?;
    let start_totals = d.totals();
    let p0 = start_totals.momentum;
    let scale = start_totals
        .momentum_scale
        .max(start_totals.mass * scene.gravity.norm() * scene.dem_step * scene.steps as f64)
        .max(f64::MIN_POSITIVE);
    let n = d.global_count;
    let row = |d: &DecomposedDem<C>| -> Vec<f64> {
        let t = d.totals();
        let drift = (t.momentum - p0 - d.dem.gravity * (t.mass * d.dem.time)).norm() / scale;
        let s = &t.stats;
        vec![
            d.dem.time,
            d.dem.step_count as f64,
            t.kinetic_energy,
            t.rotational_energy,
            s.elastic_energy,
            t.momentum.x,
            t.momentum.y,
            t.momentum.z,
            drift,
            s.coordination_number(n),
            s.pair_contacts as f64,
            s.wall_contacts as f64,
            s.sliding_contacts as f64,
            s.max_relative_overlap,
            s.mean_relative_overlap,
            d.traffic.rebuilds as f64,
        ]
    };
    let mut series = if root { Some(Series::create(&out.join("series.csv"), SERIES_COLUMNS)?) } else { None };
    let series_every = ((scene.output.series_interval / scene.dem_step).round() as u64).max(1);
    let vtk_every = scene.output.vtk_interval.map(|v| ((v / scene.dem_step).round() as u64).max(1));
    let mut vtk_entries: Vec<(f64, String)> = Vec::new();
    let write_vtk = |d: &DecomposedDem<C>, entries: &mut Vec<(f64, String)>| -> std::io::Result<()> {
        // every process takes part in the gather; rank 0 writes
        if let Some(all) = d.gather() {
            let name = format!("particles_{:06}.vtu", entries.len());
            io::vtk::write_particles(&out.join(&name), &all)?;
            entries.push((d.dem.time, name));
            io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(entries).as_bytes())?;
        }
        Ok(())
    };
    let first = row(&d);
    if let Some(s) = series.as_mut() {
        s.row(&first)?;
    }
    if vtk_every.is_some() {
        write_vtk(&d, &mut vtk_entries)?;
    }
    let ke0 = start_totals.kinetic_energy;
    let wall = Instant::now();
    let mut max_overlap: f64 = 0.0;
    for step in 1..=scene.steps {
        d.step();
        max_overlap = max_overlap.max(d.dem.stats.max_relative_overlap);
        if step % series_every == 0 || step == scene.steps {
            let r = row(&d);
            if let Some(s) = series.as_mut() {
                s.row(&r)?;
            }
        }
        if vtk_every.is_some_and(|every| step % every == 0 || step == scene.steps) {
            write_vtk(&d, &mut vtk_entries)?;
        }
    }
    let wall = wall.elapsed().as_secs_f64();
    let end = d.totals();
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
    let drift = (end.momentum - p0 - d.dem.gravity * (end.mass * d.dem.time)).norm() / scale;
    Ok(Some(DecomposedSummary {
        processes: comm.size(),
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
