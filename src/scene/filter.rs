//! `[filter]`: filtered statistics accumulated during a coupled run (docs/filtered.md).

use super::file::FilterFile;
use super::{positive, SceneError, Source};
use crate::dem::Domain;
use crate::post::{FilterSettings, FilterSize};
use nalgebra::Vector3;

/// The settings and the sampling interval (s; default half the particle relaxation time
/// u_t/g).
pub(super) fn resolve(
    f: &FilterFile,
    src: &Source,
    coupled: bool,
    domain: &Domain,
    u_t: f64,
    gravity: Vector3<f64>,
) -> Result<Option<(FilterSettings, f64)>, SceneError> {
    if !coupled {
        return Err(src.error_key("filter", "filtered statistics need a coupled scene ([coupling])"));
    }
    if domain.periodic.iter().any(|p| !p) {
        return Err(src.error(
            "domain.periodic",
            format!("{:?}", domain.periodic),
            "filtered statistics ([filter]) wrap their boxes periodically: every axis must be periodic",
        ));
    }
    let mut st = FilterSettings::default();
    if let Some(list) = &f.filters {
        if list.is_empty() {
            return Err(src.error_key("filter.filters", "give at least one filter size"));
        }
        st.filters = list
            .iter()
            .map(|x| FilterSize::parse(x).map_err(|m| src.error("filter.filters", format!("{x:?}"), m)))
            .collect::<Result<_, _>>()?;
    }
    let count = |key: &str, v: Option<i64>, default: usize| -> Result<usize, SceneError> {
        match v {
            None => Ok(default),
            Some(n) if n >= 1 => Ok(n as usize),
            Some(n) => Err(src.error(key, n, "must be at least 1")),
        }
    };
    st.bins = count("filter.bins", f.bins, 100)?;
    st.blocks = count("filter.blocks", f.blocks, 5)?;
    st.min_samples = count("filter.min_samples", f.min_samples, 100)? as u64;
    if let Some(p) = f.phi_max {
        if !(p > 0.0 && p <= 1.0) {
            return Err(src.error("filter.phi_max", p, "must be in (0, 1]"));
        }
        st.phi_max = p;
    }
    if let Some(t) = f.from_tstar {
        if !(t >= 0.0 && t.is_finite()) {
            return Err(src.error("filter.from_tstar", t, "must be >= 0"));
        }
        st.from_tstar = t;
    }

    let interval = match f.interval {
        Some(v) => positive(src, "filter.interval", v)?,
        None => 0.5 * u_t / gravity.norm(),
    };
    Ok(Some((st, interval)))
}
