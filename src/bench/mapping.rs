//! `foamdem bench mapping`: deposit eps, K and S of N particles and interpolate the gas
//! velocity and pressure gradient back to them, on a periodic grid of cells 3.33 d wide
//! (the reference case's fluid cell), particles of d = 75 um at uniform random positions,
//! stored sorted by cell as the DEM keeps them.

use crate::mapping::{self, Grid, ParticleSample};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct MappingBenchConfig {
    pub particles: usize,
    pub cells: [usize; 3],
    pub kernel: String,
    pub threads: usize,
    pub repeats: usize,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct MappingBenchResult {
    pub benchmark: &'static str,
    pub particles: usize,
    pub cells: [usize; 3],
    pub kernel: String,
    pub threads: usize,
    pub volume_fraction: f64,
    pub deposit_ns_per_particle: f64,
    pub interpolate_ns_per_particle: f64,
    /// deposit + interpolation of u and grad p
    pub ns_per_particle: f64,
    /// |sum of deposited solid volume - particle volume| / particle volume
    pub volume_error: f64,
}

pub fn run(cfg: &MappingBenchConfig) -> Result<MappingBenchResult, String> {
    let kernel = mapping::kernel_by_name(&cfg.kernel)
        .ok_or_else(|| format!("--kernel {:?}: one of {}", cfg.kernel, mapping::kernel_names().join(", ")))?;
    let d = 75e-6;
    let h = 3.33 * d;
    let length = Vector3::new(cfg.cells[0] as f64 * h, cfg.cells[1] as f64 * h, cfg.cells[2] as f64 * h);
    let grid = Grid::new(length, cfg.cells, [true; 3]);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let n = cfg.particles;
    let mut pos: Vec<Vector3<f64>> = (0..n)
        .map(|_| Vector3::new(rng.gen::<f64>() * length.x, rng.gen::<f64>() * length.y, rng.gen::<f64>() * length.z))
        .collect();
    // in a run the particles are kept sorted by (DEM) cell, z slowest: do the same here
    let key = |x: &Vector3<f64>| {
        let c = |v: f64, k: usize| ((v / h) as usize).min(cfg.cells[k] - 1);
        (c(x.z, 2), c(x.y, 1), c(x.x, 0))
    };
    pos.sort_by_key(key);
    let rad = vec![0.5 * d; n];
    let beta: Vec<f64> = (0..n).map(|_| 2e5 * (0.5 + rng.gen::<f64>())).collect();
    let slip: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(0.0, 0.2 * rng.gen::<f64>(), 0.0)).collect();
    let u: Vec<Vector3<f64>> = (0..grid.n_cells()).map(|c| Vector3::new(0.0, 0.1 + 1e-6 * c as f64, 0.0)).collect();
    let gradp = u.clone();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cfg.threads).build().map_err(|e| e.to_string())?;
    pool.install(|| {
        let sample = ParticleSample { position: &pos, radius: &rad, beta: &beta, slip: &slip };
        let mut t_dep = f64::INFINITY;
        let mut t_int = f64::INFINITY;
        let mut fields = None;
        for _ in 0..cfg.repeats.max(1) {
            let t0 = Instant::now();
            fields = Some(mapping::deposit(&grid, kernel.as_ref(), &sample));
            let t1 = Instant::now();
            let ui = mapping::interpolate_vectors(&grid, &u, &pos);
            let gi = mapping::interpolate_vectors(&grid, &gradp, &pos);
            std::hint::black_box((ui, gi));
            t_dep = t_dep.min((t1 - t0).as_secs_f64());
            t_int = t_int.min(t1.elapsed().as_secs_f64());
        }
        let f = fields.unwrap();
        let solid: f64 = rad.iter().map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3)).sum();
        let got = f.solid_fraction.iter().sum::<f64>() * grid.cell_volume();
        Ok(MappingBenchResult {
            benchmark: "mapping",
            particles: n,
            cells: cfg.cells,
            kernel: cfg.kernel.clone(),
            threads: cfg.threads,
            volume_fraction: solid / (length.x * length.y * length.z),
            deposit_ns_per_particle: t_dep * 1e9 / n as f64,
            interpolate_ns_per_particle: t_int * 1e9 / n as f64,
            ns_per_particle: (t_dep + t_int) * 1e9 / n as f64,
            volume_error: (got - solid).abs() / solid,
        })
    })
}
