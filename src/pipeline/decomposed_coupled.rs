//! A coupled scene over several processes (`coupling::decomposed`: the DEM in slabs, the
//! native gas replicated): the serial run's series.csv, VTK files and summary, written by
//! rank 0, whatever the number of processes.
//!
//! Snapshots and the in-run filtered statistics gather the particles to rank 0, which
//! writes them as a serial run does.
//!
//! Not yet over processes, and refused before any work with the key that asks for it
//! ([`refusal`]): OpenFOAM, the hydrodynamic torque and the fluctuating drag. Checkpoints
//! are not written either (the run says so at its start): a coupled run over processes
//! cannot be resumed yet.

use super::run::substeps_for;
use super::{coupling_drag_law, CoupledRunSummary, COUPLED_SERIES_COLUMNS};
use crate::coupling::decomposed::DecomposedCoupled;
use crate::io::{self, series::Series};
use crate::mapping::Grid;
use crate::parallel::{Communicator, DecomposedDem, DemSettings};
use crate::scene::{CouplingSpec, FluidChoice, Scene};
use std::time::Instant;

/// What a coupled scene asks for that a run over processes cannot do yet, said with the
/// key; `None` if it can run.
pub fn refusal(scene: &Scene) -> Option<String> {
    let c = scene.coupling.as_ref()?;
    let why = |key: &str, what: &str| {
        Some(format!(
            "{}: {key}: {what} is not supported over several processes yet (run it without mpirun; docs/parallel.md)",
            scene.source.display()
        ))
    };
    if !matches!(c.fluid_solver, FluidChoice::Native) {
        return why("coupling.fluid_solver", "OpenFOAM");
    }
    if c.hydrodynamic_torque {
        return why("coupling.hydrodynamic_torque", "the hydrodynamic torque");
    }
    if c.fluctuating_drag.is_some() {
        return why("coupling.fluctuating_drag", "the fluctuating drag");
    }
    None
}

/// The scene's coupled stages over the processes of `comm`, each building the same
/// particles and keeping its slab's.
pub fn build<'c, C: Communicator>(
    scene: &Scene,
    spec: &CouplingSpec,
    comm: &'c C,
) -> anyhow::Result<(DecomposedCoupled<'c, C>, Grid)> {
    if let Some(why) = refusal(scene) {
        anyhow::bail!(why);
    }
    let gas = scene.fluid.as_ref().expect("a coupled scene has a gas").clone();
    let all = scene.build_particles()?;
    // rho_mix = (rho_f V_gas + sum m_p) / V_box, of every particle (each process has them all here)
    let box_volume = scene.domain.volume();
    let particle_mass: f64 = all.inv_mass.iter().map(|im| 1.0 / im).sum();
    let rho_mix = (gas.fluid.density * (box_volume - all.solid_volume()) + particle_mass) / box_volume;
    let settings = DemSettings {
        domain: scene.domain.clone(),
        contact: scene.contact,
        dt: scene.dem_step,
        gravity: scene.gravity,
        skin: scene.skin,
    };
    let dd = DecomposedDem::new(comm, all, settings).map_err(anyhow::Error::msg)?;
    let grid = Grid::new(scene.domain.length, spec.cells, scene.domain.periodic);
    let native = crate::fluid::native::NativeSettings { mixture_density: Some(rho_mix), ..spec.fluid.clone() };
    let fluid = Box::new(crate::fluid::native::NativeSolver::new(grid.clone(), native));
    let law = coupling_drag_law(scene).expect("a coupled scene has a gas");
    let mut sim =
        DecomposedCoupled::new(dd, fluid, (spec.kernel.build)(), law, gas.fluid, spec.mode, gas.terminal_velocity);
    sim.momentum_correction = spec.momentum_correction;
    sim.min_void_fraction = spec.min_void_fraction;
    sim.drag_update_interval = spec.drag_update_interval;
    Ok((sim, grid))
}

/// Runs the coupled scene `scene` on the processes of `comm`; rank 0 writes the outputs
/// and returns the summary, the others return `None`.
pub fn run<C: Communicator>(scene: &Scene, comm: &C) -> anyhow::Result<Option<CoupledRunSummary>> {
    let spec = scene.coupling.as_ref().expect("a coupled scene");
    let root = comm.rank() == 0;
    let out = &scene.output.directory;
    let setup = if root {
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
    let lock = setup.unwrap_or(None);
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
    let mut series = if root { Some(Series::create(&out.join("series.csv"), COUPLED_SERIES_COLUMNS)?) } else { None };
    let (mut vtk_entries, mut gas_entries) = (Vec::new(), Vec::new());
    let mut write_vtk = |sim: &DecomposedCoupled<C>| -> std::io::Result<()> {
        // every process takes part in the gather; rank 0 writes
        let Some(all) = sim.dd.gather() else { return Ok(()) };
        let time = sim.dd.dem.time;
        let name = format!("particles_{:06}.vtu", vtk_entries.len());
        io::vtk::write_particles(&out.join(&name), &all)?;
        vtk_entries.push((time, name));
        let gname = format!("gas_{:06}.vti", gas_entries.len());
        let st = sim.fluid_state();
        let h = grid.cell;
        let bytes = io::vtk::grid_vti(
            grid.dims,
            [h.x, h.y, h.z],
            &[("void_fraction", sim.void_fraction()), ("p_dyn", &st.pressure)],
            &[("U", &st.velocity), ("grad_p", &st.pressure_gradient)],
        );
        io::atomic::write(&out.join(&gname), &bytes)?;
        gas_entries.push((time, gname));
        io::atomic::write(&out.join("particles.pvd"), io::vtk::pvd(&vtk_entries).as_bytes())?;
        io::atomic::write(&out.join("gas.pvd"), io::vtk::pvd(&gas_entries).as_bytes())
    };
    if scene.output.vtk_interval.is_some() {
        write_vtk(&sim)?;
    }
    let (mut slips, mut variances) = (Vec::new(), Vec::new());
    let (mut max_drift, mut max_continuity, mut last_variance, mut last_correction) = (0.0f64, 0.0f64, 0.0, 0.0);
    let (mut pressure_iterations, mut pressure_solves) = (0usize, 0usize);
    let (mut snapshots, mut filter, mut filter_seconds) = (0usize, None::<crate::post::Accumulated>, 0.0);
    // samples taken: the same count on every process (only rank 0 holds them)
    let mut filter_samples = 0usize;
    let start = Instant::now();
    let mut step = 0u64;
    while sim.dd.dem.step_count < scene.steps {
        step += 1;
        let remaining = (scene.steps - sim.dd.dem.step_count) as usize;
        sim.substeps =
            substeps_for(spec, sim.fluid.as_ref(), &sim.fluid_state().velocity, scene.dem_step).min(remaining);
        let t_before = sim.dd.dem.time;
        let s = sim.step();
        if let Some(why) = &s.fluid.failure {
            anyhow::bail!("{why}\nthe run stopped at fluid step {step} (t = {t_before:.6e} s)");
        }
        let last = sim.dd.dem.step_count >= scene.steps;
        let slip = -s.slip.dot(&g_dir) / u_t;
        slips.push(slip);
        variances.push(s.void_fraction_variance);
        max_drift = if s.momentum_drift.is_nan() { f64::NAN } else { max_drift.max(s.momentum_drift) };
        max_continuity = max_continuity.max(s.fluid.continuity_error);
        pressure_iterations += s.fluid.pressure_iterations.iter().sum::<usize>();
        pressure_solves += s.fluid.pressure_iterations.len();
        last_variance = s.void_fraction_variance;
        last_correction = s.momentum_correction;
        let failure = sim.first_non_finite().or_else(|| {
            (!(s.slip.iter().all(|v| v.is_finite()) && s.void_fraction_variance.is_finite()))
                .then(|| "domain-averaged slip or void-fraction variance".to_string())
        });
        if super::run::crossed(scene.output.series_interval, t_before, s.time) || last || failure.is_some() {
            // every process takes part in the contact sums
            let coordination = sim.dd.totals().stats.coordination_number(sim.dd.global_count);
            if let Some(series) = series.as_mut() {
                series.row(&[
                    s.time,
                    s.time * g / u_t,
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
                ])?;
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
            write_vtk(&sim)?;
        }
        if scene.output.snapshot_interval.is_some_and(|i| super::run::crossed(i, t_before, s.time)) {
            if let Some(snap) = sim.snapshot(u_t) {
                snap.write(&out.join(format!("snapshot_{snapshots:06}.fdsnap")))?;
            }
            snapshots += 1;
        }
        if let Some((fs, interval)) = &scene.filter {
            if super::run::crossed(*interval, t_before, s.time) && s.time * g / u_t >= fs.from_tstar {
                let started = Instant::now();
                filter_samples += 1;
                if let Some(snap) = sim.snapshot(u_t) {
                    if filter.is_none() {
                        filter = Some(crate::post::Accumulated::start(&snap, fs).map_err(anyhow::Error::msg)?);
                    }
                    filter.as_mut().expect("started").add(&snap).map_err(anyhow::Error::msg)?;
                }
                filter_seconds += started.elapsed().as_secs_f64();
            }
        }
    }
    // the filtered statistics' tables and plots, as the serial run writes them
    let end_snapshot = if filter_samples > 0 { sim.snapshot(u_t) } else { None };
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
    let wall = start.elapsed().as_secs_f64();
    drop(lock);
    if !root {
        return Ok(None);
    }
    let (mean, se) = crate::util::second_half_mean(&slips, 10);
    let (variance_mean, variance_se) = crate::util::second_half_mean(&variances, 10);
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
        slip_drift_in_errors: crate::util::second_half_drift(&slips, 10),
        homogeneous_slip_over_terminal: w_hom / u_t,
        void_fraction_variance_end: last_variance,
        mean_void_fraction_variance: variance_mean,
        void_fraction_variance_standard_error: variance_se,
        max_momentum_drift: max_drift,
        momentum_correction: last_correction,
        max_continuity_error: max_continuity,
        mean_pressure_iterations: pressure_iterations as f64 / pressure_solves.max(1) as f64,
        fluid_solver: format!("native (replicated on {} processes)", comm.size()),
        timing: sim.timing,
        exchange_seconds: 0.0,
        filter_seconds,
        filter_directory,
        output_directory: out.clone(),
    }))
}
