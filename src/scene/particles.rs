//! `[particles]`: how many (a count, a volume fraction or a file), where (random, lattice,
//! file) and how fast they start. Counts are estimated and bounded before any diameter is
//! stored.

use super::file::ParticlesFile;
use super::sizes::SizeSampler;
use super::{exactly_one, limits, non_negative, DomainSpec, Placement, SceneError, Source, VelocityInit};
use crate::dem::{insertion, Domain};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::f64::consts::PI;
use std::path::PathBuf;

/// Centres of two particles from a file closer than this share of their contact distance
/// are refused: the contact force of such an overlap is far outside the linear spring's
/// range and the first step ends in NaN.
pub const MAX_FILE_OVERLAP: f64 = 0.5;

pub(super) struct Placed {
    pub diameters: Vec<f64>,
    pub positions: Option<Vec<Vector3<f64>>>,
    pub placement: Placement,
    pub velocity: VelocityInit,
}

pub(super) fn resolve(
    p: &ParticlesFile,
    src: &Source,
    sampler: &SizeSampler,
    dom: &DomainSpec,
    max_particles: usize,
    warnings: &mut Vec<String>,
) -> Result<Placed, SceneError> {
    let volume = dom.domain.volume();
    let (diameters, positions) = if let SizeSampler::File { positions, diameters, lines } = sampler {
        if p.count.is_some() || p.volume_fraction.is_some() {
            return Err(src.error_key(
                "particles.count",
                "the particle count comes from `placement_file`; remove `count` / `volume_fraction`",
            ));
        }
        check_file_positions(
            src,
            p.placement_file.as_deref().unwrap_or_default(),
            &dom.domain,
            positions,
            diameters,
            lines,
        )?;
        (diameters.clone(), Some(positions.clone()))
    } else {
        let dia = sampled_diameters(p, src, sampler, volume, max_particles)?;
        (dia, None)
    };
    let d_max = diameters.iter().cloned().fold(0.0, f64::max);
    box_holds(src, dom, d_max)?;
    let solid: f64 = diameters.iter().map(|d| PI / 6.0 * d.powi(3)).sum();
    let phi = solid / volume;
    let placement = placement(p, src, dom, &diameters, d_max, phi, warnings)?;
    let velocity = initial_velocity(p, src)?;
    Ok(Placed { diameters, positions, placement, velocity })
}

/// Diameters drawn from the size distribution until `particles.count` or
/// `particles.volume_fraction` is met; the count is bounded before any is stored.
fn sampled_diameters(
    p: &ParticlesFile,
    src: &Source,
    sampler: &SizeSampler,
    volume: f64,
    max_particles: usize,
) -> Result<Vec<f64>, SceneError> {
    let which = exactly_one(
        src,
        &[("particles.count", p.count.is_some()), ("particles.volume_fraction", p.volume_fraction.is_some())],
    )?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(sampler.seed());
    let mut dia = Vec::new();
    if which == 0 {
        let n = p.count.unwrap();
        if n <= 0 || n as u64 > max_particles as u64 {
            return Err(src.error(
                "particles.count",
                n,
                format!(
                    "must be between 1 and {max_particles} (the most a scene may hold on this machine: {})",
                    limits::describe()
                ),
            ));
        }
        for _ in 0..n {
            dia.push(sampler.sample(&mut rng));
        }
    } else {
        let phi = p.volume_fraction.unwrap();
        if !(phi > 0.0 && phi < 0.74) {
            return Err(src.error("particles.volume_fraction", phi, "must be in (0, 0.74)"));
        }
        let target = phi * volume;
        // the count this gives, estimated before any diameter is stored
        let estimate = target / sampler.mean_volume();
        if estimate.is_nan() || estimate > max_particles as f64 {
            return Err(src.error(
                "particles.volume_fraction",
                phi,
                format!(
                    "gives about {estimate:.3e} particles in this box ({volume:.3e} m^3); at most {max_particles} \
                     fit on this machine ({})",
                    limits::describe()
                ),
            ));
        }
        let mut solid = 0.0;
        // add particles while that brings the solid volume closer to the target
        loop {
            let next = sampler.sample(&mut rng);
            let v = PI / 6.0 * next.powi(3);
            if solid + 0.5 * v > target {
                break;
            }
            solid += v;
            dia.push(next);
        }
        if dia.is_empty() {
            return Err(src.error("particles.volume_fraction", phi, "gives no particle in this box"));
        }
    }
    Ok(dia)
}

/// Every side holds the largest particle, and a periodic side twice its contact range
/// (the minimum-image convention).
fn box_holds(src: &Source, dom: &DomainSpec, d_max: f64) -> Result<(), SceneError> {
    for k in 0..3 {
        if dom.domain.length[k] < d_max {
            return Err(src.error(
                dom.size_key,
                &dom.given,
                format!("side {k} ({:.4e} m) is smaller than a particle ({d_max:.4e} m)", dom.domain.length[k]),
            ));
        }
        if dom.domain.periodic[k] && dom.domain.length[k] <= 2.0 * (d_max + dom.skin) {
            return Err(src.error(
                dom.size_key,
                &dom.given,
                format!("periodic side {k} ({:.4e} m) must exceed 2 (d_max + skin) = {:.4e} m for the minimum-image convention", dom.domain.length[k], 2.0 * (d_max + dom.skin)),
            ));
        }
    }
    Ok(())
}

/// `particles.placement`, checked against the volume fraction each method can reach.
fn placement(
    p: &ParticlesFile,
    src: &Source,
    dom: &DomainSpec,
    diameters: &[f64],
    d_max: f64,
    phi: f64,
    warnings: &mut Vec<String>,
) -> Result<Placement, SceneError> {
    let placement = match p.placement.as_str() {
        "random" => {
            if phi > insertion::RANDOM_INSERTION_MAX_PHI {
                let key = if p.volume_fraction.is_some() { "particles.volume_fraction" } else { "particles.count" };
                return Err(src.error(key, format!("{phi:.4} (volume fraction)"), format!(
                    "random insertion cannot reach volume fraction {phi:.3} (limit {}); use placement = \"lattice\" (up to {:.3})",
                    insertion::RANDOM_INSERTION_MAX_PHI, insertion::LATTICE_MAX_PHI
                )));
            }
            Placement::Random { seed: p.seed }
        }
        "lattice" => {
            if phi > insertion::LATTICE_MAX_PHI {
                return Err(src.error(
                    "particles.placement",
                    "\"lattice\"",
                    format!(
                        "volume fraction {phi:.3} exceeds the simple-cubic limit {:.3}",
                        insertion::LATTICE_MAX_PHI
                    ),
                ));
            }
            insertion::lattice_positions(&dom.domain, diameters.len(), d_max / 2.0)
                .map_err(|e| src.error("particles.placement", "\"lattice\"", e.to_string()))?;
            let sites = insertion::lattice_sites(&dom.domain, diameters.len());
            let total = sites[0] * sites[1] * sites[2];
            if total != diameters.len() {
                warnings.push(format!(
                    "placement \"lattice\": {} x {} x {} = {total} sites for {} particles, so {} sites stay empty \
                     and the packing is not uniform; a particles.count of {} fills this box",
                    sites[0],
                    sites[1],
                    sites[2],
                    diameters.len(),
                    total - diameters.len(),
                    {
                        // the nearest full lattice below n for the box's aspect ratio
                        let mut below = insertion::lattice_sites(&dom.domain, diameters.len());
                        while below.iter().product::<usize>() > diameters.len() && below.iter().all(|&c| c > 1) {
                            let k = (0..3).max_by(|&a, &b| below[a].cmp(&below[b])).unwrap_or(0);
                            below[k] -= 1;
                        }
                        below.iter().product::<usize>()
                    }
                ));
            }
            Placement::Lattice
        }
        "file" => Placement::File(PathBuf::from(p.placement_file.clone().unwrap_or_default())),
        other => {
            return Err(src.error(
                "particles.placement",
                format!("{other:?}"),
                "one of \"random\", \"lattice\", \"file\"",
            ))
        }
    };
    Ok(placement)
}

/// `particles.velocity`: zero, uniform (m/s) or random with a granular temperature (m^2/s^2).
fn initial_velocity(p: &ParticlesFile, src: &Source) -> Result<VelocityInit, SceneError> {
    let velocity = match p.velocity.as_str() {
        "zero" => VelocityInit::Zero,
        "uniform" => {
            let v = p.velocity_value.ok_or_else(|| {
                src.error_key("particles.velocity_value", "required with velocity = \"uniform\" (m/s)")
            })?;
            if !v.iter().all(|x| x.is_finite()) {
                return Err(src.error("particles.velocity_value", format!("{v:?}"), "must be finite (m/s)"));
            }
            VelocityInit::Uniform(Vector3::from(v))
        }
        "random" => VelocityInit::Random {
            temperature: non_negative(
                src,
                "particles.temperature",
                p.temperature.ok_or_else(|| {
                    src.error_key("particles.temperature", "required with velocity = \"random\" (m^2/s^2)")
                })?,
            )?,
            seed: p.seed.wrapping_add(1),
        },
        other => {
            return Err(src.error(
                "particles.velocity",
                format!("{other:?}"),
                "one of \"zero\", \"uniform\", \"random\"",
            ))
        }
    };
    Ok(velocity)
}

/// Particles read from a file must lie inside the box on its walled axes and must not sit
/// on top of each other (a cell list of the largest diameter; minimum image on periodic axes).
fn check_file_positions(
    src: &Source,
    rel: &str,
    domain: &Domain,
    positions: &[Vector3<f64>],
    diameters: &[f64],
    lines: &[usize],
) -> Result<(), SceneError> {
    let key = "particles.placement_file";
    let shown = || format!("{rel:?}");
    let l = domain.length;
    for (i, (x, d)) in positions.iter().zip(diameters).enumerate() {
        for k in 0..3 {
            if !domain.periodic[k] && (x[k] - 0.5 * d < 0.0 || x[k] + 0.5 * d > l[k]) {
                return Err(src.error(
                    key,
                    shown(),
                    format!(
                        "line {}: the particle at {:?} (d = {d:e} m) crosses the wall of axis {k}: \
                         centres must lie in [d/2, L - d/2] = [{:e}, {:e}] m on walled axes",
                        lines[i],
                        x.as_slice(),
                        0.5 * d,
                        l[k] - 0.5 * d
                    ),
                ));
            }
        }
    }
    let d_max = diameters.iter().cloned().fold(0.0, f64::max);
    let cells: [usize; 3] = std::array::from_fn(|k| ((l[k] / d_max).floor() as usize).clamp(1, 1 << 20));
    let cell_of = |x: &Vector3<f64>| -> [usize; 3] {
        let w = domain.wrap(*x);
        std::array::from_fn(|k| ((w[k] / l[k] * cells[k] as f64).floor().max(0.0) as usize).min(cells[k] - 1))
    };
    let mut grid: std::collections::HashMap<[usize; 3], Vec<usize>> = std::collections::HashMap::new();
    for (i, x) in positions.iter().enumerate() {
        grid.entry(cell_of(x)).or_default().push(i);
    }
    for (i, x) in positions.iter().enumerate() {
        let c = cell_of(x);
        for dx in -1i64..=1 {
            for dy in -1i64..=1 {
                for dz in -1i64..=1 {
                    let o = [dx, dy, dz];
                    let n: [usize; 3] =
                        std::array::from_fn(|k| (c[k] as i64 + o[k]).rem_euclid(cells[k] as i64) as usize);
                    for &j in grid.get(&n).into_iter().flatten() {
                        if j <= i {
                            continue;
                        }
                        let r = domain.min_image(positions[j] - x).norm();
                        let contact = 0.5 * (diameters[i] + diameters[j]);
                        if r < MAX_FILE_OVERLAP * contact {
                            return Err(src.error(
                                key,
                                shown(),
                                format!(
                                    "lines {} and {}: centres {r:.3e} m apart, less than {MAX_FILE_OVERLAP} of their \
                                     contact distance {contact:.3e} m (coincident or deeply overlapping particles)",
                                    lines[i], lines[j]
                                ),
                            ));
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
