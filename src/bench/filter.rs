//! `foamdem bench filter`: the filtered statistics of one synthetic snapshot (N particles of
//! 75 um at random positions sorted by cell as a run stores them, random gas fields on cells
//! 3.33 d wide), K filter sizes of 3, 5, 8, 16, 24, 32 cells, binned into 100 bins.

use crate::io::snapshot::Snapshot;
use crate::post::statistics;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::time::Instant;

#[derive(Clone, Debug, serde::Serialize)]
pub struct FilterBenchResult {
    pub benchmark: &'static str,
    pub particles: usize,
    pub cells: [usize; 3],
    pub filters_cells: Vec<f64>,
    pub threads: usize,
    /// fastest of the repeats: filter + bin of one snapshot, all filter sizes (s)
    pub seconds_per_snapshot: f64,
    pub ns_per_particle_and_filter: f64,
    pub peak_rss_bytes: Option<u64>,
}

/// A snapshot with random but physically shaped fields (for the benchmark and tests).
pub fn synthetic_snapshot(particles: usize, cells: [usize; 3], seed: u64) -> Snapshot {
    let d = 75e-6;
    let h = 3.33 * d;
    let length = [0, 1, 2].map(|a| cells[a] as f64 * h);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut pos: Vec<Vector3<f64>> = (0..particles)
        .map(|_| Vector3::new(rng.gen::<f64>() * length[0], rng.gen::<f64>() * length[1], rng.gen::<f64>() * length[2]))
        .collect();
    let key = |x: &Vector3<f64>| {
        let c = |v: f64, k: usize| ((v / h) as usize).min(cells[k] - 1);
        (c(x.z, 2), c(x.y, 1), c(x.x, 0))
    };
    pos.sort_by_key(key);
    let nc = cells.iter().product::<usize>();
    let vec3 = |rng: &mut Xoshiro256PlusPlus, s: f64, m: f64| {
        Vector3::new(s * (rng.gen::<f64>() - 0.5), m + s * (rng.gen::<f64>() - 0.5), s * (rng.gen::<f64>() - 0.5))
    };
    Snapshot {
        time: 1.0,
        dims: cells,
        cell: [h; 3],
        gravity: [0.0, -9.81, 0.0],
        terminal_velocity: 0.232,
        particle_density: 1500.0,
        gas_density: 1.3,
        gas_viscosity: 1.8e-5,
        uniform_pressure_gradient: Some([0.0, -9.81 * 76.0, 0.0]),
        drag_law: Some("beetstra".into()),
        velocity: (0..particles).map(|_| vec3(&mut rng, 0.2, -0.1)).collect(),
        diameter: vec![d; particles],
        beta: (0..particles).map(|_| 2e5 * (0.5 + rng.gen::<f64>())).collect(),
        gas_velocity_at_particle: (0..particles).map(|_| vec3(&mut rng, 0.2, 0.1)).collect(),
        pressure_gradient_at_particle: (0..particles).map(|_| vec3(&mut rng, 100.0, -746.0)).collect(),
        position: pos,
        void_fraction: (0..nc).map(|_| 0.6 + 0.4 * rng.gen::<f64>()).collect(),
        gas_velocity: (0..nc).map(|_| vec3(&mut rng, 0.2, 0.1)).collect(),
        pressure: (0..nc).map(|_| 0.01 * (rng.gen::<f64>() - 0.5)).collect(),
    }
}

pub fn run(
    particles: usize,
    cells: [usize; 3],
    filters: usize,
    threads: usize,
    repeats: usize,
) -> Result<FilterBenchResult, String> {
    const SIZES: [f64; 6] = [3.0, 5.0, 8.0, 16.0, 24.0, 32.0];
    if filters == 0 || filters > SIZES.len() {
        return Err(format!("--filters {filters}: between 1 and {}", SIZES.len()));
    }
    let snap = synthetic_snapshot(particles, cells, 5);
    let widths: Vec<f64> = SIZES[..filters].iter().map(|w| w * snap.cell[0]).collect();
    let law = crate::drag::law_by_name("beetstra").unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())?;
    let mut best = f64::INFINITY;
    pool.install(|| -> Result<(), String> {
        for _ in 0..repeats.max(1) {
            let t0 = Instant::now();
            let samples = statistics::filter_snapshot(&snap, &widths, law.as_ref(), false)?;
            let binned: Vec<_> = samples.iter().map(|s| statistics::bin_samples(s, 100, 0.64)).collect();
            std::hint::black_box(&binned);
            best = best.min(t0.elapsed().as_secs_f64());
        }
        Ok(())
    })?;
    Ok(FilterBenchResult {
        benchmark: "filter",
        particles,
        cells,
        filters_cells: SIZES[..filters].to_vec(),
        threads,
        seconds_per_snapshot: best,
        ns_per_particle_and_filter: best * 1e9 / (particles * filters) as f64,
        peak_rss_bytes: super::peak_rss_bytes(),
    })
}
