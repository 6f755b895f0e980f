//! `foamdem bench coupled`: fluid steps of the coupled periodic box (the reference
//! particles at <phi> = 0.05 on cells of 3.33 d, Beetstra, four-way, contact settings of
//! docs/physics.md, DEM step t_c/50, fluid step at Courant 0.3 of u_t), with the split of the
//! time between DEM, mapping, interpolation/drag and the gas solver. Built from the
//! embedded default scene with the box scaled to the requested cells.

use crate::coupling::coupled::CoupledTiming;
use std::time::Instant;

#[derive(Clone, Debug, serde::Serialize)]
pub struct CoupledBenchResult {
    pub benchmark: &'static str,
    pub particles: usize,
    pub cells: [usize; 3],
    pub fluid_steps: usize,
    /// DEM substeps timed, over all fluid steps
    pub dem_substeps: usize,
    pub threads: usize,
    pub drag_update_interval: usize,
    pub seconds_per_fluid_step: f64,
    pub ns_per_particle_substep: f64,
    /// seconds per fluid step by stage
    pub split: CoupledTiming,
    /// neighbour-list rebuilds per fluid step, and their seconds per fluid step (part of
    /// `split.dem`): the skin's trade against the contact tests
    pub neighbor_rebuilds_per_fluid_step: f64,
    pub neighbor_rebuild_seconds: f64,
    /// with `--from`: the same particles from the same state, as many DEM steps without the
    /// gas (contacts, gravity, drift: the dry DEM of the clustered state, the baseline of
    /// the coupled figure)
    pub dry_dem_ns_per_particle_step: Option<f64>,
}

/// What to run: the default scene scaled to `cells` at `phi`, with `overrides` (`--set`).
pub struct CoupledBenchInput<'a> {
    pub cells: [usize; 3],
    pub phi: f64,
    pub overrides: &'a [String],
}

pub fn run(
    scene_text: &str,
    input: &CoupledBenchInput,
    steps: usize,
    threads: usize,
) -> anyhow::Result<CoupledBenchResult> {
    let cells = input.cells;
    let size = [cells[0] as f64 * 3.33, cells[1] as f64 * 3.33, cells[2] as f64 * 3.33];
    // cells of 3.33 d: the scene's cell_size_in_diameters gives exactly these counts
    let mut overrides = vec![
        format!("domain.size_in_diameters=[{}, {}, {}]", size[0], size[1], size[2]),
        format!("particles.volume_fraction={}", input.phi),
    ];
    overrides.extend(input.overrides.iter().cloned());
    let scene = crate::scene::from_str(scene_text, std::path::Path::new("bench coupled"), &overrides)?;
    let got = scene.coupling.as_ref().map(|c| c.cells);
    anyhow::ensure!(got == Some(cells), "the scene resolved to {got:?} cells, not {cells:?}");
    let spec = scene.coupling.clone().ok_or_else(|| anyhow::anyhow!("the scene is not coupled"))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| {
        let (sim, _, _) = crate::pipeline::build_simulation(&scene, &spec)?;
        Ok(time_steps(sim, &spec, steps, threads, false))
    })
}

/// The same measurement from a run's checkpoint (`--from DIR`): a developed, clustered
/// state, so that contacts and clusters are those of a real run. `overrides` may change
/// what a resume may (coupling.drag_update_interval, for one); a finished run is fine.
pub fn run_from(
    dir: &std::path::Path,
    overrides: &[String],
    steps: usize,
    threads: usize,
) -> anyhow::Result<CoupledBenchResult> {
    let (scene, spec, checkpoint) = crate::pipeline::checkpointed_scene(dir, overrides)?;
    anyhow::ensure!(
        matches!(spec.fluid_solver, crate::scene::FluidChoice::Native),
        "{}: bench coupled times the native gas solver; this run used OpenFOAM",
        dir.display()
    );
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| {
        let (mut sim, _, _) = crate::pipeline::build_simulation(&scene, &spec)?;
        sim.restore(checkpoint.simulation).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        // a finished run's last fluid step was cut short to end on time, and the step
        // grows back by at most BDF2_MAX_STEP_RATIO per step: take (untimed) the steps
        // of that ramp, so that the timed steps are as long as the run's
        let mut previous = 0;
        loop {
            sim.substeps = crate::pipeline::fluid_step_substeps(&spec, &sim, sim.dem.dt);
            if sim.substeps <= previous {
                break;
            }
            previous = sim.substeps;
            sim.step();
        }
        Ok(time_steps(sim, &spec, steps, threads, true))
    })
}

/// Time `steps` fluid steps, each as long as a run would make it (the Courant limit and
/// the step-growth bound of [`crate::pipeline::fluid_step_substeps`]), and the split.
fn time_steps(
    mut sim: crate::coupling::coupled::CoupledSimulation,
    spec: &crate::scene::CouplingSpec,
    steps: usize,
    threads: usize,
    dry_baseline: bool,
) -> CoupledBenchResult {
    let n = sim.dem.particles.len();
    let dry = dry_baseline.then(|| sim.dem.clone());
    let before = sim.timing;
    let (builds_before, rebuild_before) = (sim.dem.neighbors.builds, sim.dem.timing.neighbor_rebuild);
    let dem_step = sim.dem.dt;
    let mut substeps = 0;
    let t0 = Instant::now();
    for _ in 0..steps {
        sim.substeps = crate::pipeline::fluid_step_substeps(spec, &sim, dem_step);
        substeps += sim.substeps;
        sim.step();
    }
    let wall = t0.elapsed().as_secs_f64();
    let per = |x: f64, y: f64| (x - y) / steps as f64;
    let (t, b) = (sim.timing, before);
    let dry_dem_ns_per_particle_step = dry.map(|mut dem| {
        let t0 = Instant::now();
        dem.run_steps(substeps as u64);
        t0.elapsed().as_secs_f64() * 1e9 / (substeps * n) as f64
    });
    CoupledBenchResult {
        benchmark: "coupled",
        particles: n,
        cells: spec.cells,
        fluid_steps: steps,
        dem_substeps: substeps,
        threads,
        drag_update_interval: spec.drag_update_interval,
        seconds_per_fluid_step: wall / steps as f64,
        ns_per_particle_substep: wall * 1e9 / (substeps * n) as f64,
        split: CoupledTiming {
            mapping: per(t.mapping, b.mapping),
            fluid: per(t.fluid, b.fluid),
            interpolation_and_drag: per(t.interpolation_and_drag, b.interpolation_and_drag),
            dem: per(t.dem, b.dem),
            optional_forces: per(t.optional_forces, b.optional_forces),
            // per fluid step, rounded down
            gas_evaluations: (t.gas_evaluations - b.gas_evaluations) / steps.max(1) as u64,
        },
        neighbor_rebuilds_per_fluid_step: (sim.dem.neighbors.builds - builds_before) as f64 / steps.max(1) as f64,
        neighbor_rebuild_seconds: per(sim.dem.timing.neighbor_rebuild, rebuild_before),
        dry_dem_ns_per_particle_step,
    }
}

/// OpenFOAM `kinematicCloudPositions` for scripts/bench-dpmfoam.sh: `particles` random,
/// non-overlapping 75 um spheres (foamdem's random insertion, seed 1) in the periodic box
/// of `cells` cells 3.33 d wide.
pub fn openfoam_positions(particles: usize, cells: [usize; 3]) -> Result<String, String> {
    use std::fmt::Write;
    let d = 75e-6;
    let h = 3.33 * d;
    let length = nalgebra::Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let domain = crate::dem::Domain::new(length, [true; 3]);
    let pos =
        crate::dem::insertion::random_positions(&domain, &vec![d / 2.0; particles], 1).map_err(|e| e.to_string())?;
    let mut s = String::from(
        "FoamFile\n{\n    version 2.0;\n    format ascii;\n    class vectorField;\n    object kinematicCloudPositions;\n}\n\n(\n",
    );
    for x in &pos {
        let _ = writeln!(s, "({:.9e} {:.9e} {:.9e})", x.x, x.y, x.z);
    }
    s.push_str(")\n");
    Ok(s)
}
