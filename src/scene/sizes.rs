//! `[particles]` sizes: one diameter, a list with number fractions, a distribution, or the
//! diameters of a placement file.

use super::file::ParticlesFile;
use super::{exactly_one, positive, required_positive, SceneError, Source};
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// Smallest share of a lognormal distribution that its truncation interval may hold:
/// sizes are drawn by rejection, so this bounds the draws per particle (100 on average).
pub const MIN_TRUNCATED_SHARE: f64 = 0.01;
/// Longest line of a placement file (bytes): a file that never ends a line (/dev/zero) is
/// refused after this much, not read into memory.
const MAX_PLACEMENT_LINE: usize = 1024;

pub(super) enum SizeSampler {
    Mono(f64),
    List { values: Vec<f64>, cumulative: Vec<f64>, seed: u64 },
    LogNormal { median: f64, sigma: f64, min: f64, max: f64, seed: u64 },
    Uniform { min: f64, max: f64, seed: u64 },
    File { positions: Vec<Vector3<f64>>, diameters: Vec<f64>, lines: Vec<usize> },
}

/// Which of the four ways of giving sizes the scene uses, and its sampler.
pub(super) fn resolve(p: &ParticlesFile, src: &Source, max_particles: usize) -> Result<SizeSampler, SceneError> {
    let kind = exactly_one(
        src,
        &[
            ("particles.diameter", p.diameter.is_some()),
            ("particles.diameters", p.diameters.is_some()),
            ("particles.distribution", p.distribution.is_some()),
            ("particles.placement_file", p.placement == "file"),
        ],
    )?;
    size_sampler(p, kind, src, max_particles)
}

impl SizeSampler {
    pub(super) fn seed(&self) -> u64 {
        match self {
            Self::List { seed, .. } | Self::LogNormal { seed, .. } | Self::Uniform { seed, .. } => *seed,
            _ => 0,
        }
    }

    /// The scale of `size_in_diameters` and `neighbor.skin` (the median for a lognormal).
    pub(super) fn mean(&self) -> f64 {
        match self {
            Self::Mono(d) => *d,
            Self::List { values, cumulative, .. } => {
                let mut prev = 0.0;
                values
                    .iter()
                    .zip(cumulative)
                    .map(|(v, c)| {
                        let w = c - prev;
                        prev = *c;
                        v * w
                    })
                    .sum()
            }
            Self::LogNormal { median, .. } => *median,
            Self::Uniform { min, max, .. } => 0.5 * (min + max),
            Self::File { diameters, .. } => diameters.iter().sum::<f64>() / diameters.len() as f64,
        }
    }

    /// Mean particle volume (m^3), for the particle count a volume fraction will give,
    /// estimated before any diameter is stored: exact for one size and for lists, from
    /// 4,096 draws for distributions (a few percent, enough for a limit check).
    pub(super) fn mean_volume(&self) -> f64 {
        let v = |d: f64| std::f64::consts::PI / 6.0 * d.powi(3);
        match self {
            Self::Mono(d) => v(*d),
            Self::List { values, cumulative, .. } => {
                let mut prev = 0.0;
                values
                    .iter()
                    .zip(cumulative)
                    .map(|(d, c)| {
                        let w = c - prev;
                        prev = *c;
                        v(*d) * w
                    })
                    .sum()
            }
            Self::LogNormal { .. } | Self::Uniform { .. } => {
                use rand::SeedableRng;
                let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed() ^ 0x5eed);
                (0..4096).map(|_| v(self.sample(&mut rng))).sum::<f64>() / 4096.0
            }
            Self::File { diameters, .. } => diameters.iter().map(|d| v(*d)).sum::<f64>() / diameters.len() as f64,
        }
    }

    pub(super) fn sample(&self, rng: &mut Xoshiro256PlusPlus) -> f64 {
        match self {
            Self::Mono(d) => *d,
            Self::List { values, cumulative, .. } => {
                let u: f64 = rng.gen();
                values[cumulative.iter().position(|&c| u < c).unwrap_or(values.len() - 1)]
            }
            Self::LogNormal { median, sigma, min, max, .. } => {
                // terminates: resolve checked that [min, max] holds MIN_TRUNCATED_SHARE or more
                let n = Normal::new(median.ln(), *sigma).unwrap();
                loop {
                    let d = n.sample(rng).exp();
                    if d >= *min && d <= *max {
                        return d;
                    }
                }
            }
            Self::Uniform { min, max, .. } => min + (max - min) * rng.gen::<f64>(),
            Self::File { .. } => unreachable!("file sizes are not sampled"),
        }
    }
}

/// Share of a lognormal distribution (median, sigma of ln d) inside [min, max].
fn lognormal_share(median: f64, sigma: f64, min: f64, max: f64) -> f64 {
    let z = |x: f64| (x.ln() - median.ln()) / (sigma * std::f64::consts::SQRT_2);
    0.5 * (crate::util::erfc(-z(max)) - crate::util::erfc(-z(min)))
}

fn size_sampler(p: &ParticlesFile, kind: usize, src: &Source, max_particles: usize) -> Result<SizeSampler, SceneError> {
    Ok(match kind {
        0 => SizeSampler::Mono(positive(src, "particles.diameter", p.diameter.unwrap())?),
        1 => {
            let values = p.diameters.clone().unwrap();
            if values.is_empty() {
                return Err(src.error_key("particles.diameters", "must list at least one diameter"));
            }
            for &v in &values {
                positive(src, "particles.diameters", v)?;
            }
            let fr = p.number_fractions.clone().unwrap_or_else(|| vec![1.0; values.len()]);
            if fr.len() != values.len()
                || fr.iter().any(|&f| !f.is_finite() || f < 0.0)
                || fr.iter().sum::<f64>() <= 0.0
            {
                return Err(src.error(
                    "particles.number_fractions",
                    format!("{fr:?}"),
                    format!("needs {} finite non-negative numbers with a positive sum", values.len()),
                ));
            }
            let total: f64 = fr.iter().sum();
            let mut acc = 0.0;
            let cumulative = fr
                .iter()
                .map(|f| {
                    acc += f / total;
                    acc
                })
                .collect();
            SizeSampler::List { values, cumulative, seed: p.seed }
        }
        2 => {
            let dist = p.distribution.as_ref().unwrap();
            let seed = dist.seed.unwrap_or(p.seed);
            match dist.kind.as_str() {
                "lognormal" => {
                    let median = required_positive(src, "particles.distribution.median", dist.median, "m")?;
                    let sigma =
                        required_positive(src, "particles.distribution.sigma", dist.sigma, "std. dev. of ln d")?;
                    let min = dist.min.unwrap_or(median * (-3.0 * sigma).exp());
                    let max = dist.max.unwrap_or(median * (3.0 * sigma).exp());
                    if !(min > 0.0 && min < max && max.is_finite()) {
                        return Err(src.error("particles.distribution.min", min, "must be > 0 and below `max`"));
                    }
                    let share = lognormal_share(median, sigma, min, max);
                    if share.is_nan() || share < MIN_TRUNCATED_SHARE {
                        return Err(src.error(
                            "particles.distribution.min",
                            format!("{min:e} (max {max:e})"),
                            format!(
                                "[min, max] holds {share:.2e} of the lognormal distribution (median {median:e} m, \
                                 sigma {sigma}); sizes are drawn by rejection, which needs at least {MIN_TRUNCATED_SHARE}: \
                                 widen the interval or move the median into it"
                            ),
                        ));
                    }
                    SizeSampler::LogNormal { median, sigma, min, max, seed }
                }
                "uniform" => {
                    let min = required_positive(src, "particles.distribution.min", dist.min, "m")?;
                    let max = required_positive(src, "particles.distribution.max", dist.max, "m")?;
                    if min >= max {
                        return Err(src.error("particles.distribution.max", max, "must exceed `min`"));
                    }
                    SizeSampler::Uniform { min, max, seed }
                }
                other => {
                    return Err(src.error(
                        "particles.distribution.kind",
                        format!("{other:?}"),
                        "one of \"lognormal\", \"uniform\"",
                    ))
                }
            }
        }
        _ => {
            let rel = p
                .placement_file
                .as_ref()
                .ok_or_else(|| src.error_key("particles.placement_file", "required with placement = \"file\""))?;
            let path = src.file.parent().unwrap_or(Path::new(".")).join(rel);
            let (positions, diameters, lines) = read_particle_file(&path, max_particles)
                .map_err(|m| src.error("particles.placement_file", format!("{rel:?}"), m))?;
            SizeSampler::File { positions, diameters, lines }
        }
    })
}

/// Positions, diameters and line numbers of a placement file's particles.
type FileParticles = (Vec<Vector3<f64>>, Vec<f64>, Vec<usize>);

/// CSV with header `x,y,z,diameter` (m), one particle per line; also returns each
/// particle's line number for messages. Read line by line with bounded lines and at most
/// `max_particles` particles, so an endless file is refused, not read into memory.
fn read_particle_file(path: &Path, max_particles: usize) -> Result<FileParticles, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut reader = BufReader::new(file);
    let mut pos = Vec::new();
    let mut dia = Vec::new();
    let mut lines = Vec::new();
    let mut buf = Vec::new();
    for n in 1.. {
        buf.clear();
        let read = (&mut reader)
            .take(MAX_PLACEMENT_LINE as u64 + 1)
            .read_until(b'\n', &mut buf)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        if read == 0 {
            break;
        }
        if buf.len() > MAX_PLACEMENT_LINE {
            return Err(format!(
                "{}:{n}: line longer than {MAX_PLACEMENT_LINE} bytes: not `x,y,z,diameter` text",
                path.display()
            ));
        }
        let line = std::str::from_utf8(&buf).map_err(|_| format!("{}:{n}: not UTF-8 text", path.display()))?.trim();
        if line.is_empty() || line.starts_with('#') || (n == 1 && line.starts_with('x')) {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split(',').map(|s| s.trim().parse::<f64>()).collect();
        match v {
            Ok(v) if v.len() == 4 && v.iter().all(|x| x.is_finite()) && v[3] > 0.0 => {
                if pos.len() == max_particles {
                    return Err(format!(
                        "{}: more than {max_particles} particles, the most a scene may hold on this machine",
                        path.display()
                    ));
                }
                pos.push(Vector3::new(v[0], v[1], v[2]));
                dia.push(v[3]);
                lines.push(n);
            }
            _ => {
                let shown: String = line.chars().take(80).collect();
                return Err(format!(
                    "{}:{n}: expected `x,y,z,diameter` (finite numbers, diameter > 0), got {shown:?}{}",
                    path.display(),
                    if line.chars().count() > 80 { "..." } else { "" }
                ));
            }
        }
    }
    if pos.is_empty() {
        return Err(format!("{} holds no particles", path.display()));
    }
    Ok((pos, dia, lines))
}
