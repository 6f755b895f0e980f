//! `[contact]`: the spring-dashpot and friction parameters, the stiffness given directly
//! (N/m) or through gamma* = rho_p d u_t^2 / k_n (docs/physics.md).

use super::file::ContactFile;
use super::{non_negative, positive, SceneError, Source};
use crate::dem::ContactParams;

pub(super) fn resolve(
    c: &ContactFile,
    src: &Source,
    density: f64,
    mean_diameter: f64,
    velocity_scale: Option<f64>,
) -> Result<ContactParams, SceneError> {
    let stiffness = match (c.stiffness, c.gamma_star) {
        (Some(_), Some(_)) => {
            return Err(
                src.error_key("contact.gamma_star", "give only one of `contact.stiffness`, `contact.gamma_star`")
            )
        }
        (Some(k), None) => positive(src, "contact.stiffness", k)?,
        (None, gs) => {
            let gs = positive(src, "contact.gamma_star", gs.unwrap_or(1e-3))?;
            let u_t = velocity_scale.ok_or_else(|| {
                src.error_key("contact", "give `stiffness` (N/m): `gamma_star` (the default) needs a [fluid] and gravity for the velocity scale u_t")
            })?;
            density * mean_diameter * u_t * u_t / gs
        }
    };
    let restitution = c.restitution.unwrap_or(0.9);
    if !(restitution > 0.0 && restitution <= 1.0) {
        return Err(src.error("contact.restitution", restitution, "must be in (0, 1]"));
    }
    Ok(ContactParams {
        normal_stiffness: stiffness,
        restitution,
        friction: non_negative(src, "contact.friction", c.friction.unwrap_or(0.1))?,
        tangential_stiffness_ratio: non_negative(
            src,
            "contact.tangential_stiffness_ratio",
            c.tangential_stiffness_ratio.unwrap_or(2.0 / 7.0),
        )?,
        tangential_damping_ratio: non_negative(
            src,
            "contact.tangential_damping_ratio",
            c.tangential_damping_ratio.unwrap_or(1.0),
        )?,
        rolling_friction: non_negative(src, "contact.rolling_friction", c.rolling_friction.unwrap_or(0.0))?,
    })
}
