//! Rolling resistance, "constant directional torque" model (Zhou et al. 1999, model A of
//! Ai et al. 2011): a couple of magnitude mu_r R_eff |F_n| opposing the relative spin.
//!
//! The bare model chatters around zero relative spin; the torque is therefore limited
//! to what stops the relative rotation within one step (|T| <= I_eff |omega_rel| / dt),
//! which makes it a pure brake and never reverses the spin. No history is kept.

use nalgebra::Vector3;

#[derive(Clone, Copy, Debug)]
pub struct RollingResistance {
    pub coefficient: f64,
}

impl RollingResistance {
    /// Torque on i (N m). `inv_inertia_*` in 1/(kg m^2); for a wall pass 0.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn torque(
        &self,
        radius_i: f64,
        radius_j: f64,
        inv_inertia_i: f64,
        inv_inertia_j: f64,
        spin_i: Vector3<f64>,
        spin_j: Vector3<f64>,
        normal_force: f64,
        dt: f64,
    ) -> Vector3<f64> {
        let rel = spin_i - spin_j;
        let speed = rel.norm();
        if speed == 0.0 {
            return Vector3::zeros();
        }
        let r_eff = if radius_j > 0.0 { radius_i * radius_j / (radius_i + radius_j) } else { radius_i };
        let inertia_eff = 1.0 / (inv_inertia_i + inv_inertia_j);
        let magnitude = (self.coefficient * r_eff * normal_force).min(inertia_eff * speed / dt);
        -rel * (magnitude / speed)
    }
}
