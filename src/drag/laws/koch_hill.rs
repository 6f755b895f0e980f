//! Koch & Hill, Annu. Rev. Fluid Mech. 33 (2001) 619 (with Hill, Koch & Ladd 2001):
//! beta = 18 mu eps^2 (F0 + F3 Re/2) / d^2,
//! F0 = [1 + 3 sqrt(phi/2) + 135/64 phi ln phi + 16.14 phi] / [1 + 0.681 phi - 8.48 phi^2 + 8.16 phi^3]
//!      for phi < 0.4, 10 phi / eps^3 above;  F3 = 0.0673 + 0.212 phi + 0.0232 / eps^5.
//! The two F0 branches do not meet exactly at phi = 0.4 (as published).

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct KochHill;

impl KochHill {
    pub fn f0(phi: f64) -> f64 {
        let eps = 1.0 - phi;
        if phi < 0.4 {
            let phi_ln_phi = if phi > 0.0 { phi * phi.ln() } else { 0.0 };
            (1.0 + 3.0 * (phi / 2.0).sqrt() + 135.0 / 64.0 * phi_ln_phi + 16.14 * phi)
                / (1.0 + 0.681 * phi - 8.48 * phi * phi + 8.16 * phi.powi(3))
        } else {
            10.0 * phi / eps.powi(3)
        }
    }
}

impl DragLaw for KochHill {
    fn name(&self) -> &str {
        "koch-hill"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.6, max_reynolds: 100.0, note: "moderate Re; F0 has a small jump at phi = 0.4" }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (phi, eps, re) = clamp_inputs(phi, slip, d, fluid);
        let f3 = 0.0673 + 0.212 * phi + 0.0232 / eps.powi(5);
        18.0 * fluid.viscosity * eps * eps * (Self::f0(phi) + f3 * re / 2.0) / (d * d)
    }
}
