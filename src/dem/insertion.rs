//! Initial particle placement: random sequential insertion without overlaps, lattices,
//! or a file; and initial velocities.

use super::domain::Domain;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Random sequential insertion jams near phi = 0.38 in 3-D; beyond this it becomes
/// hopelessly slow, so scenes asking for more are refused and pointed to a lattice.
pub const RANDOM_INSERTION_MAX_PHI: f64 = 0.35;

/// Closest approach of a simple-cubic lattice of touching spheres: pi/6.
pub const LATTICE_MAX_PHI: f64 = std::f64::consts::PI / 6.0;

#[derive(Debug, thiserror::Error)]
pub enum InsertionError {
    #[error("random insertion placed only {placed} of {wanted} particles after {attempts} attempts (volume fraction too high for random insertion; use placement = \"lattice\")")]
    Jammed { placed: usize, wanted: usize, attempts: u64 },
    #[error("a lattice of {wanted} particles of diameter {diameter:e} m does not fit in the box: spacing {spacing:e} m is smaller than a diameter")]
    LatticeTooTight { wanted: usize, diameter: f64, spacing: f64 },
}

/// Place spheres of the given radii without overlap, uniformly at random, using a
/// hash grid of cell size = largest diameter. Larger spheres go first (they are the
/// hardest to fit); the returned positions follow the order of `radii`.
pub fn random_positions(domain: &Domain, radii: &[f64], seed: u64) -> Result<Vec<Vector3<f64>>, InsertionError> {
    let n = radii.len();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let d_max = 2.0 * radii.iter().cloned().fold(0.0, f64::max);
    let dims: [usize; 3] = std::array::from_fn(|k| ((domain.length[k] / d_max).floor() as usize).max(1));
    let width = Vector3::new(
        domain.length.x / dims[0] as f64,
        domain.length.y / dims[1] as f64,
        domain.length.z / dims[2] as f64,
    );
    let cell_of = |x: &Vector3<f64>| -> [usize; 3] {
        let mut c = [0usize; 3];
        for k in 0..3 {
            c[k] = ((x[k] / width[k]) as usize).min(dims[k] - 1);
        }
        c
    };
    let index = |c: [usize; 3]| c[0] + dims[0] * (c[1] + dims[1] * c[2]);
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| radii[b].total_cmp(&radii[a]));
    let mut pos = vec![Vector3::zeros(); n];
    let max_attempts_each = 20_000u64;
    let mut attempts_total = 0u64;
    for (placed, &i) in order.iter().enumerate() {
        let r = radii[i];
        let mut ok = false;
        for _ in 0..max_attempts_each {
            attempts_total += 1;
            let mut x = Vector3::zeros();
            for k in 0..3 {
                // walls: keep the sphere inside; periodic: anywhere
                x[k] = if domain.periodic[k] {
                    rng.gen::<f64>() * domain.length[k]
                } else {
                    r + rng.gen::<f64>() * (domain.length[k] - 2.0 * r)
                };
            }
            let c = cell_of(&x);
            let mut clear = true;
            'search: for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let off = [dx, dy, dz];
                        let mut cc = [0usize; 3];
                        let mut valid = true;
                        for k in 0..3 {
                            let v = c[k] as i64 + off[k];
                            let m = dims[k] as i64;
                            if domain.periodic[k] {
                                cc[k] = v.rem_euclid(m) as usize;
                            } else if v < 0 || v >= m {
                                valid = false;
                            } else {
                                cc[k] = v as usize;
                            }
                        }
                        if !valid {
                            continue;
                        }
                        for &j in &cells[index(cc)] {
                            let j = j as usize;
                            let reach = r + radii[j];
                            if domain.min_image(x - pos[j]).norm_squared() < reach * reach {
                                clear = false;
                                break 'search;
                            }
                        }
                    }
                }
            }
            if clear {
                pos[i] = x;
                cells[index(c)].push(i as u32);
                ok = true;
                break;
            }
        }
        if !ok {
            return Err(InsertionError::Jammed { placed, wanted: n, attempts: attempts_total });
        }
    }
    Ok(pos)
}

/// A near-cubic simple lattice filling the box: n_x : n_y : n_z follow the box's
/// aspect ratio, and the first `n` sites (x fastest) are used. Sites sit at cell centres.
/// Sites per axis of the simple cubic lattice `lattice_positions` fills with `n`
/// particles: when their product exceeds n, the last sites (in x-fastest order) stay empty.
pub fn lattice_sites(domain: &Domain, n: usize) -> [usize; 3] {
    let l = domain.length;
    let mut counts = [0usize; 3];
    // shrink the spacing guess until the lattice holds n sites
    let mut s = (domain.volume() / n.max(1) as f64).cbrt();
    loop {
        for k in 0..3 {
            counts[k] = ((l[k] / s).floor() as usize).max(1);
        }
        if counts[0] * counts[1] * counts[2] >= n {
            return counts;
        }
        s *= 0.999;
    }
}

pub fn lattice_positions(domain: &Domain, n: usize, max_radius: f64) -> Result<Vec<Vector3<f64>>, InsertionError> {
    let l = domain.length;
    let counts = lattice_sites(domain, n);
    let spacing = (0..3).map(|k| l[k] / counts[k] as f64).fold(f64::INFINITY, f64::min);
    if spacing < 2.0 * max_radius {
        return Err(InsertionError::LatticeTooTight { wanted: n, diameter: 2.0 * max_radius, spacing });
    }
    let mut pos = Vec::with_capacity(n);
    'fill: for iz in 0..counts[2] {
        for iy in 0..counts[1] {
            for ix in 0..counts[0] {
                if pos.len() == n {
                    break 'fill;
                }
                pos.push(Vector3::new(
                    (ix as f64 + 0.5) * l.x / counts[0] as f64,
                    (iy as f64 + 0.5) * l.y / counts[1] as f64,
                    (iz as f64 + 0.5) * l.z / counts[2] as f64,
                ));
            }
        }
    }
    Ok(pos)
}

/// Gaussian velocities with per-component variance `temperature` (m^2/s^2, the granular
/// temperature), shifted to zero mean and rescaled so the sample temperature is exact.
pub fn thermal_velocities(n: usize, temperature: f64, seed: u64) -> Vec<Vector3<f64>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut v: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            )
        })
        .collect();
    if n > 1 {
        let mean = v.iter().fold(Vector3::zeros(), |a, b| a + b) / n as f64;
        for x in &mut v {
            *x -= mean;
        }
    }
    let t_sample = v.iter().map(|x| x.norm_squared()).sum::<f64>() / (3.0 * n as f64);
    let scale = if t_sample > 0.0 { (temperature / t_sample).sqrt() } else { 0.0 };
    for x in &mut v {
        *x *= scale;
    }
    v
}
