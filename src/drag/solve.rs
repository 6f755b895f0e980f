//! Force-balance solvers: the slip at which drag carries the buoyant weight.
//!
//! Homogeneous suspension in a periodic box (docs/physics.md section 3), per particle:
//!   beta_p(phi, w) w = (1 - phi) (rho_p - rho_f) g.
//! At phi = 0 this is the single-particle terminal velocity. The root is bracketed
//! (beta w grows monotonically with w for every law here) and found by bisection on
//! log w to relative tolerance 1e-13, so the answer does not depend on a starting guess.

use super::{DragLaw, Fluid};

#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    #[error(
        "no slip in [1e-12, 1e4] m/s balances the weight for law {law} at phi = {phi} (drag too weak or too strong)"
    )]
    NoBracket { law: String, phi: f64 },
    #[error(
        "particle density {rho_p} kg/m^3 is not above the gas density {rho_f} kg/m^3: the particles do not settle"
    )]
    NotHeavier { rho_p: f64, rho_f: f64 },
}

/// Steady interstitial slip (m/s) of a homogeneous suspension at volume fraction phi.
pub fn homogeneous_slip(
    law: &dyn DragLaw,
    phi: f64,
    diameter: f64,
    particle_density: f64,
    fluid: &Fluid,
    gravity: f64,
) -> Result<f64, SolveError> {
    if particle_density <= fluid.density {
        return Err(SolveError::NotHeavier { rho_p: particle_density, rho_f: fluid.density });
    }
    let rhs = (1.0 - phi) * (particle_density - fluid.density) * gravity.abs();
    let residual = |w: f64| law.beta(phi, w, diameter, fluid) * w - rhs;
    let (mut lo, mut hi) = (1e-12f64, 1e4f64);
    if residual(lo) > 0.0 || residual(hi) < 0.0 {
        return Err(SolveError::NoBracket { law: law.name().to_string(), phi });
    }
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if residual(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
        if hi / lo - 1.0 < 1e-13 {
            break;
        }
    }
    Ok((lo * hi).sqrt())
}

/// Single-particle terminal velocity (m/s): the phi -> 0 limit of `homogeneous_slip`.
pub fn terminal_velocity(
    law: &dyn DragLaw,
    diameter: f64,
    particle_density: f64,
    fluid: &Fluid,
    gravity: f64,
) -> Result<f64, SolveError> {
    homogeneous_slip(law, 0.0, diameter, particle_density, fluid, gravity)
}

/// One row of the homogeneous-suspension table.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SuspensionRow {
    pub phi: f64,
    /// interstitial slip (m/s)
    pub slip: f64,
    pub slip_over_terminal: f64,
    /// Re = rho_f d eps w / mu at that slip
    pub reynolds: f64,
    /// beta_p at that slip (kg m^-3 s^-1)
    pub beta: f64,
    pub in_validity_range: bool,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct SuspensionTable {
    pub law: String,
    pub diameter: f64,
    pub particle_density: f64,
    pub fluid: Fluid,
    pub gravity: f64,
    pub terminal_velocity: f64,
    pub rows: Vec<SuspensionRow>,
}

/// Terminal velocity and the steady homogeneous slip at each phi.
pub fn suspension_table(
    law: &dyn DragLaw,
    phis: &[f64],
    diameter: f64,
    particle_density: f64,
    fluid: &Fluid,
    gravity: f64,
) -> Result<SuspensionTable, SolveError> {
    let u_t = terminal_velocity(law, diameter, particle_density, fluid, gravity)?;
    let rows = phis
        .iter()
        .map(|&phi| {
            let w = homogeneous_slip(law, phi, diameter, particle_density, fluid, gravity)?;
            Ok(SuspensionRow {
                phi,
                slip: w,
                slip_over_terminal: w / u_t,
                reynolds: super::reynolds(phi, w, diameter, fluid),
                beta: law.beta(phi, w, diameter, fluid),
                in_validity_range: law.in_range(phi, w, diameter, fluid),
            })
        })
        .collect::<Result<Vec<_>, SolveError>>()?;
    Ok(SuspensionTable {
        law: law.name().to_string(),
        diameter,
        particle_density,
        fluid: *fluid,
        gravity,
        terminal_velocity: u_t,
        rows,
    })
}

impl std::fmt::Display for SuspensionTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "drag law {}: d = {:.4e} m, rho_p = {} kg/m^3, rho_f = {} kg/m^3, mu_f = {:.4e} Pa s, g = {} m/s^2",
            self.law, self.diameter, self.particle_density, self.fluid.density, self.fluid.viscosity, self.gravity
        )?;
        writeln!(f, "terminal velocity u_t = {:.6} m/s", self.terminal_velocity)?;
        writeln!(f, "{:>8} {:>12} {:>10} {:>10} {:>12}", "phi", "slip [m/s]", "slip/u_t", "Re", "beta")?;
        for r in &self.rows {
            writeln!(
                f,
                "{:>8.4} {:>12.6} {:>10.5} {:>10.4} {:>12.5e} {}",
                r.phi,
                r.slip,
                r.slip_over_terminal,
                r.reynolds,
                r.beta,
                if r.in_validity_range { "" } else { "(outside the law's fitted range)" }
            )?;
        }
        Ok(())
    }
}
