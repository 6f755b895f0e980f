//! `[time]`: the DEM step (s, or a fraction of the contact time) and the run's length
//! (s, t* or steps).

use super::file::TimeFile;
use super::{exactly_one, positive, SceneError, Source, MAX_STEP_FRACTION, WARN_STEP_FRACTION};
use crate::dem::ContactParams;
use std::f64::consts::PI;

/// Most DEM steps a run may take: beyond 2^53 step counts lose exactness in f64, and 1e12
/// steps of even a thousand particles are years of computing.
pub const MAX_STEPS: u64 = 1_000_000_000_000;

pub(super) struct TimeSpec {
    /// shortest contact time over the pairs of the size distribution (s)
    pub contact_time: f64,
    pub dem_step: f64,
    pub steps: u64,
}

#[allow(clippy::too_many_arguments)]
pub(super) fn resolve(
    t: &TimeFile,
    src: &Source,
    contact: &ContactParams,
    density: f64,
    d_min: f64,
    velocity_scale: Option<f64>,
    g: f64,
    warnings: &mut Vec<String>,
) -> Result<TimeSpec, SceneError> {
    let m_min = density * PI / 6.0 * d_min.powi(3);
    let contact_time = contact.contact_time(m_min / 2.0);
    let dem_step = match exactly_one(
        src,
        &[("time.dem_step", t.dem_step.is_some()), ("time.dem_step_fraction", t.dem_step_fraction.is_some())],
    ) {
        Ok(0) => positive(src, "time.dem_step", t.dem_step.unwrap())?,
        Ok(_) => positive(src, "time.dem_step_fraction", t.dem_step_fraction.unwrap())? * contact_time,
        Err(_) if t.dem_step.is_none() && t.dem_step_fraction.is_none() => contact_time / 50.0,
        Err(e) => return Err(e),
    };
    let fraction = dem_step / contact_time;
    if fraction > MAX_STEP_FRACTION {
        let key = if t.dem_step.is_some() { "time.dem_step" } else { "time.dem_step_fraction" };
        let shown = if t.dem_step.is_some() { format!("{dem_step:e}") } else { format!("{fraction}") };
        return Err(src.error(key, shown, format!(
            "the DEM step is {fraction:.3} t_c (t_c = {contact_time:.4e} s); at most {MAX_STEP_FRACTION} t_c = {:.4e} s is allowed",
            MAX_STEP_FRACTION * contact_time
        )));
    }
    if fraction > WARN_STEP_FRACTION {
        warnings.push(format!(
            "DEM step {fraction:.3} t_c is coarser than t_c/20: restitution errors of order {:.1}%",
            100.0 * fraction * 0.35
        ));
    }
    let duration_kind = exactly_one(
        src,
        &[
            ("time.duration", t.duration.is_some()),
            ("time.duration_tstar", t.duration_tstar.is_some()),
            ("time.steps", t.steps.is_some()),
        ],
    )?;
    let duration = match duration_kind {
        0 => positive(src, "time.duration", t.duration.unwrap())?,
        1 => {
            let ts = positive(src, "time.duration_tstar", t.duration_tstar.unwrap())?;
            let u_t = velocity_scale.ok_or_else(|| {
                src.error_key(
                    "time.duration_tstar",
                    "t* = t g/u_t needs a [fluid] and gravity; give `duration` in seconds",
                )
            })?;
            ts * u_t / g
        }
        _ => {
            let n = t.steps.unwrap();
            if n <= 0 {
                return Err(src.error("time.steps", n, "must be >= 1"));
            }
            n as f64 * dem_step
        }
    };
    let steps = duration / dem_step;
    if steps.is_nan() || steps.round() > MAX_STEPS as f64 {
        let key = ["time.duration", "time.duration_tstar", "time.steps"][duration_kind];
        let step_key = if t.dem_step.is_some() { "time.dem_step" } else { "time.dem_step_fraction" };
        let shown = [t.duration, t.duration_tstar, t.steps.map(|n| n as f64)][duration_kind].unwrap_or_default();
        return Err(src.error(
            key,
            shown,
            format!(
                "{duration:.4e} s at a DEM step of {dem_step:.4e} s (`{step_key}`; the contact time t_c = \
                 {contact_time:.4e} s follows from `contact.stiffness` or `contact.gamma_star` and the smallest \
                 particle) is {steps:.3e} DEM steps; at most {MAX_STEPS:.0e} are allowed: shorten the run, \
                 lengthen the step or soften the contact"
            ),
        ));
    }
    let steps = t.steps.map(|s| s as u64).unwrap_or_else(|| steps.round().max(1.0) as u64);
    Ok(TimeSpec { contact_time, dem_step, steps })
}
