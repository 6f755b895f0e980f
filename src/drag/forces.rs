//! Optional fluid forces beyond the drag, off by default (the reference study checked
//! both and found them small; a scene that enables them says so in its summary):
//!
//! - hydrodynamic torque on a rotating sphere, T = rho_f/2 (d/2)^5 C_R |Omega| Omega with
//!   Omega = curl(u)/2 - omega the relative rotation and Re_R = rho_f |Omega| d^2 / mu;
//!   C_R = 64 pi / Re_R (Stokes rotlet, Re_R <= 32), 12.9 / Re_R^0.5 + 128.4 / Re_R above
//!   (Dennis, Singh & Ingham 1980), as used by Hoelzer & Sommerfeld (2009);
//! - a stochastic fluctuating drag: per particle and component an Ornstein-Uhlenbeck force
//!   of standard deviation `relative_intensity` x |mean drag| and correlation time
//!   `correlation_time`, updated exactly over each step, with random numbers drawn from
//!   (seed, particle id, step) so the result does not depend on threads or ordering.

use super::Fluid;
use nalgebra::Vector3;
use std::f64::consts::PI;

/// Rotational drag coefficient C_R(Re_R).
pub fn rotational_drag_coefficient(re_r: f64) -> f64 {
    let re = re_r.max(1e-300);
    if re <= 32.0 {
        64.0 * PI / re
    } else {
        12.9 / re.sqrt() + 128.4 / re
    }
}

/// Torque (N m) of the fluid on a sphere of diameter `d` spinning at `spin` (rad/s) in a
/// flow of vorticity `vorticity` = curl u (1/s). Written through mu so Omega = 0 is exact.
pub fn hydrodynamic_torque(d: f64, spin: Vector3<f64>, vorticity: Vector3<f64>, fluid: &Fluid) -> Vector3<f64> {
    let omega = vorticity * 0.5 - spin;
    let mag = omega.norm();
    if mag == 0.0 {
        return Vector3::zeros();
    }
    let re_r = fluid.density * mag * d * d / fluid.viscosity;
    omega * (0.5 * fluid.density * (0.5 * d).powi(5) * rotational_drag_coefficient(re_r) * mag)
}

/// Ornstein-Uhlenbeck fluctuating drag, parameters as data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FluctuatingDrag {
    /// standard deviation of each component over |mean drag|
    pub relative_intensity: f64,
    /// s
    pub correlation_time: f64,
    pub seed: u64,
}

/// splitmix64: a counter-based generator, so the draw for (particle, step) is fixed.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn unit(u: u64) -> f64 {
    ((u >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Three independent standard normal numbers for (seed, id, step) (Box-Muller).
pub fn normals(seed: u64, id: u64, step: u64) -> Vector3<f64> {
    let base = splitmix(seed ^ splitmix(id ^ splitmix(step)));
    let u: [f64; 4] = std::array::from_fn(|k| unit(splitmix(base.wrapping_add(k as u64))));
    let r1 = (-2.0 * u[0].ln()).sqrt();
    let r2 = (-2.0 * u[2].ln()).sqrt();
    Vector3::new(r1 * (2.0 * PI * u[1]).cos(), r1 * (2.0 * PI * u[1]).sin(), r2 * (2.0 * PI * u[3]).cos())
}

impl FluctuatingDrag {
    /// Advance the fluctuating force `current` (N) of particle `id` over `dt`, given the
    /// magnitude of its mean drag force (N). Exact OU update:
    /// F' <- F' e^(-dt/tau) + sigma sqrt(1 - e^(-2 dt/tau)) xi.
    pub fn advance(&self, current: Vector3<f64>, mean_drag: f64, id: u64, step: u64, dt: f64) -> Vector3<f64> {
        let sigma = self.relative_intensity * mean_drag;
        let decay = (-dt / self.correlation_time).exp();
        current * decay + normals(self.seed, id, step) * (sigma * (1.0 - decay * decay).sqrt())
    }
}
