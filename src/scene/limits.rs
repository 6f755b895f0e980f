//! What a scene may ask of this machine: every scene is checked in bounded time and memory,
//! so counts are estimated and compared with the memory there is before anything of the
//! scene's size is allocated.
//!
//! The limit is the machine's physical memory (MemTotal of /proc/meminfo), or the
//! `FOAMDEM_MEMORY_LIMIT` environment variable (bytes, with an optional K, M, G or T
//! suffix) where that is set: a batch job's share of a node, say.

use super::{Scene, SceneError, Source};

/// The least heap a particle takes in any run (the DEM state alone is ~250 bytes), used to
/// bound particle counts before the full estimate can be made.
const MIN_BYTES_PER_PARTICLE: f64 = 200.0;
/// Particle indices are 32-bit in the neighbour lists and the exchange.
const MAX_INDEX: usize = 1 << 31;

/// Bytes a run may use, and where that number comes from.
pub fn memory_limit() -> (f64, &'static str) {
    if let Some(v) = std::env::var("FOAMDEM_MEMORY_LIMIT").ok().and_then(|v| parse_bytes(&v)) {
        return (v, "FOAMDEM_MEMORY_LIMIT");
    }
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        let line = t.lines().find(|l| l.starts_with("MemTotal:"))?;
        let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb * 1024.0)
    });
    match total {
        Some(b) => (b, "the machine's physical memory"),
        // no /proc: only the index limit applies
        None => (f64::INFINITY, "no memory limit known"),
    }
}

/// `"24G"`, `"512M"`, `"1e9"`.
fn parse_bytes(v: &str) -> Option<f64> {
    let v = v.trim();
    let (num, scale) = match v.chars().last()? {
        'K' | 'k' => (&v[..v.len() - 1], 1024.0),
        'M' | 'm' => (&v[..v.len() - 1], 1024.0 * 1024.0),
        'G' | 'g' => (&v[..v.len() - 1], 1024.0 * 1024.0 * 1024.0),
        'T' | 't' => (&v[..v.len() - 1], 1024.0f64.powi(4)),
        _ => (v, 1.0),
    };
    let x: f64 = num.trim().parse().ok()?;
    (x.is_finite() && x > 0.0).then_some(x * scale)
}

/// Most particles a scene may hold here: the memory limit at the least bytes per
/// particle, and the 32-bit index limit.
pub fn max_particles() -> usize {
    let (bytes, _) = memory_limit();
    ((bytes / MIN_BYTES_PER_PARTICLE).floor().min(MAX_INDEX as f64)) as usize
}

/// The limit in words, for messages.
pub fn describe() -> String {
    let (bytes, from) = memory_limit();
    if bytes.is_finite() {
        format!("{:.1} GB from {from}, at least {MIN_BYTES_PER_PARTICLE:.0} bytes per particle", bytes / 1e9)
    } else {
        format!("{from}; particle indices are 32-bit")
    }
}

/// Refuse a scene whose estimated heap exceeds the limit, naming the stages.
/// `count_key` and `cells_key` are the keys the scene set the particle count and the grid
/// with: the message blames the larger part.
pub(super) fn check_memory(scene: &Scene, src: &Source, count_key: &str, cells_key: &str) -> Result<(), SceneError> {
    let m = scene.memory_estimate();
    let (limit, from) = memory_limit();
    if m.total() <= limit {
        return Ok(());
    }
    let cells = scene.coupling.as_ref().map(|c| c.cells.iter().product::<usize>()).unwrap_or(0);
    let key = if m.dem + m.output >= m.fluid + m.coupling + m.filter { count_key } else { cells_key };
    Err(src.error_key(
        key,
        format!(
            "the run would take about {:.3e} bytes ({} particles, {cells} fluid cells: DEM {:.2e}, gas {:.2e}, \
             coupling {:.2e}, filter {:.2e}, output {:.2e}); the limit is {:.3e} bytes ({from})",
            m.total(),
            scene.particle_count(),
            m.dem,
            m.fluid,
            m.coupling,
            m.filter,
            m.output,
            limit
        ),
    ))
}

#[cfg(test)]
mod tests {
    #[test]
    fn byte_suffixes() {
        assert_eq!(super::parse_bytes("1e9"), Some(1e9));
        assert_eq!(super::parse_bytes("2K"), Some(2048.0));
        assert_eq!(super::parse_bytes("24G"), Some(24.0 * 1024.0 * 1024.0 * 1024.0));
        assert_eq!(super::parse_bytes("-3"), None);
        assert_eq!(super::parse_bytes("x"), None);
    }
}
