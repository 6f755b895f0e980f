//! `foamdem bench coupled`: fluid steps of the coupled periodic box (the reference
//! particles at <phi> = 0.05 on cells of 3.33 d, Beetstra, four-way, contact settings of
//! physics.md, DEM step t_c/50, fluid step at Courant 0.3 of u_t), with the split of the
//! time between DEM, mapping, interpolation/drag and the gas solver. Built from the
//! embedded default scene with the box scaled to the requested cells.

use crate::coupling::coupled::{mixture_density, CoupledSimulation, CoupledTiming};
use std::time::Instant;

#[derive(Clone, Debug, serde::Serialize)]
pub struct CoupledBenchResult {
    pub benchmark: &'static str,
    pub particles: usize,
    pub cells: [usize; 3],
    pub fluid_steps: usize,
    pub dem_substeps: usize,
    pub threads: usize,
    pub seconds_per_fluid_step: f64,
    pub ns_per_particle_substep: f64,
    /// seconds per fluid step by stage
    pub split: CoupledTiming,
}

pub fn run(scene_text: &str, cells: [usize; 3], steps: usize, threads: usize) -> anyhow::Result<CoupledBenchResult> {
    let size = [cells[0] as f64 * 3.33, cells[1] as f64 * 3.33, cells[2] as f64 * 3.33];
    // cells of 3.33 d: the scene's cell_size_in_diameters gives exactly these counts
    let overrides = vec![format!("domain.size_in_diameters=[{}, {}, {}]", size[0], size[1], size[2])];
    let scene = crate::scene::from_str(scene_text, std::path::Path::new("bench coupled"), &overrides)?;
    let spec = scene.coupling.clone().expect("the default scene is coupled");
    anyhow::ensure!(spec.cells == cells, "the scene resolved to {:?} cells, not {cells:?}", spec.cells);
    let gas = scene.fluid.clone().expect("coupled");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| {
        let dem = scene.build_dem()?;
        let rho_mix = mixture_density(&dem, &gas.fluid, scene.domain.volume());
        let grid = crate::mapping::Grid::new(scene.domain.length, spec.cells, scene.domain.periodic);
        let settings = crate::fluid::native::NativeSettings { mixture_density: Some(rho_mix), ..spec.fluid.clone() };
        let fluid = Box::new(crate::fluid::native::NativeSolver::new(grid, settings));
        let n = dem.particles.len();
        let mut sim = CoupledSimulation::new(
            dem,
            fluid,
            crate::mapping::kernel_by_name(&spec.kernel).unwrap(),
            scene.coupling_drag_law().unwrap(),
            gas.fluid,
            spec.mode,
            spec.substeps,
            rho_mix,
            gas.terminal_velocity,
        );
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
            seconds_per_fluid_step: wall / steps as f64,
            ns_per_particle_substep: wall * 1e9 / (steps * spec.substeps * n) as f64,
            split: CoupledTiming {
                mapping: per(t.mapping),
                fluid: per(t.fluid),
                interpolation_and_drag: per(t.interpolation_and_drag),
                dem: per(t.dem),
            },
        })
    })
}
