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
    pub dem_substeps: usize,
    pub threads: usize,
    pub drag_update_interval: usize,
    pub seconds_per_fluid_step: f64,
    pub ns_per_particle_substep: f64,
    /// seconds per fluid step by stage
    pub split: CoupledTiming,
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
    let cells = spec.cells;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| {
        let (mut sim, _, _) = crate::pipeline::build_simulation(&scene, &spec)?;
        let n = sim.dem.particles.len();
        let t0 = Instant::now();
        for _ in 0..steps {
            sim.step();
        }
        let wall = t0.elapsed().as_secs_f64();
        let per = |x: f64| x / steps as f64;
        let t = sim.timing;
        Ok(CoupledBenchResult {
            benchmark: "coupled",
            particles: n,
            cells,
            fluid_steps: steps,
            dem_substeps: spec.substeps,
            threads,
            drag_update_interval: spec.drag_update_interval,
            seconds_per_fluid_step: wall / steps as f64,
            ns_per_particle_substep: wall * 1e9 / (steps * spec.substeps * n) as f64,
            split: CoupledTiming {
                mapping: per(t.mapping),
                fluid: per(t.fluid),
                interpolation_and_drag: per(t.interpolation_and_drag),
                dem: per(t.dem),
                optional_forces: per(t.optional_forces),
            },
        })
    })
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
