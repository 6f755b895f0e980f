//! Tang, Peters, Kuipers et al., AIChE J. 61 (2015) 688 (fixed random arrays, IBM):
//! beta = 18 mu eps F / d^2,
//! F = 10 phi/eps^2 + eps^2 (1 + 1.5 sqrt(phi))
//!   + [0.11 phi (1 + phi) - 0.00456/eps^4 + (0.169 eps + 0.0644/eps^4) Re^-0.343] Re.
//!
//! Far outside the fit (dense and Re of several thousand) the -0.00456/eps^4 term turns the
//! inertial correction negative; F is then held at its Re -> 0 value (never below
//! Stokes-Carman drag), rather than returning a negative drag.

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct Tang;

impl DragLaw for Tang {
    fn name(&self) -> &str {
        "tang"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.6, max_reynolds: 1000.0, note: "fitted for 0.1 <= phi <= 0.6, Re <= 1000" }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (phi, eps, re) = clamp_inputs(phi, slip, d, fluid);
        let eps4 = eps.powi(4);
        let viscous = 10.0 * phi / (eps * eps) + eps * eps * (1.0 + 1.5 * phi.sqrt());
        let inertial =
            (0.11 * phi * (1.0 + phi) - 0.00456 / eps4 + (0.169 * eps + 0.0644 / eps4) * re.powf(-0.343)) * re;
        let f = viscous + inertial.max(0.0);
        18.0 * fluid.viscosity * eps * f / (d * d)
    }
}
