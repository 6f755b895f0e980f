//! `[domain]` and `[neighbor]`: the box (m, or in mean diameters), which axes are periodic,
//! how a run over processes cuts it, and the Verlet skin.

use super::file::SceneFile;
use super::{exactly_one, SceneError, Source};
use crate::dem::Domain;
use nalgebra::Vector3;

pub(super) struct DomainSpec {
    pub domain: Domain,
    /// Verlet skin (m)
    pub skin: f64,
    pub process_grid: Option<[usize; 3]>,
    /// the key the box was given with, and its value as written, for messages
    pub size_key: &'static str,
    pub given: String,
}

pub(super) fn resolve(raw: &SceneFile, src: &Source, mean_diameter: f64) -> Result<DomainSpec, SceneError> {
    let d = &raw.domain;
    let size_key = ["domain.size", "domain.size_in_diameters"][exactly_one(
        src,
        &[("domain.size", d.size.is_some()), ("domain.size_in_diameters", d.size_in_diameters.is_some())],
    )?];
    let given = format!("{:?}", d.size.or(d.size_in_diameters).unwrap_or_default());
    let length = match (d.size, d.size_in_diameters) {
        (Some(s), _) => Vector3::from(s),
        (_, Some(s)) => Vector3::from(s) * mean_diameter,
        _ => unreachable!(),
    };
    for k in 0..3 {
        if !(length[k].is_finite() && length[k] > 0.0) {
            return Err(src.error(size_key, &given, "every side must be > 0"));
        }
    }
    let skin = raw.neighbor.skin.unwrap_or(0.1);
    if !(skin > 0.0 && skin <= 2.0) {
        return Err(src.error("neighbor.skin", skin, "must be in (0, 2] particle diameters"));
    }
    let skin = skin * mean_diameter;
    if let Some(g) = d.process_grid {
        if g.contains(&0) {
            return Err(src.error("domain.process_grid", format!("{g:?}"), "every count must be at least 1"));
        }
    }
    let domain = Domain::new(length, d.periodic);
    Ok(DomainSpec { domain, skin, process_grid: d.process_grid, size_key, given })
}
