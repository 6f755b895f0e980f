//! Beetstra, van der Hoef & Kuipers, AIChE J. 53 (2007) 489: lattice-Boltzmann fit,
//! 0.01 <= phi <= 0.6, Re <= 1000.
//! beta = 18 mu eps F / d^2,
//! F = 10 phi/eps^2 + eps^2 (1 + 1.5 sqrt(phi))
//!   + 0.413 Re / (24 eps^2) [1/eps + 3 eps phi + 8.4 Re^-0.343] / [1 + 10^(3 phi) Re^(-(1+4 phi)/2)]

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct Beetstra;

impl Beetstra {
    /// The dimensionless force F(phi, Re).
    pub fn force(phi: f64, re: f64) -> f64 {
        let eps = 1.0 - phi;
        // the three powers share ln Re: exp(a ln Re) costs a fraction of powf, and this
        // runs for every particle at every DEM substep
        let ln_re = re.ln();
        let re_m0343 = (-0.343 * ln_re).exp();
        // 10^(3 phi) Re^(-(1 + 4 phi)/2)
        let denominator = (3.0 * phi * std::f64::consts::LN_10 - 0.5 * (1.0 + 4.0 * phi) * ln_re).exp();
        10.0 * phi / (eps * eps)
            + eps * eps * (1.0 + 1.5 * phi.sqrt())
            + 0.413 * re / (24.0 * eps * eps) * (1.0 / eps + 3.0 * eps * phi + 8.4 * re_m0343) / (1.0 + denominator)
    }
}

impl DragLaw for Beetstra {
    fn name(&self) -> &str {
        "beetstra"
    }
    fn validity(&self) -> Validity {
        Validity {
            max_phi: 0.6,
            max_reynolds: 1000.0,
            note: "LB fit of Beetstra et al. 2007; finite and smooth beyond",
        }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (phi, eps, re) = clamp_inputs(phi, slip, d, fluid);
        18.0 * fluid.viscosity * eps * Self::force(phi, re) / (d * d)
    }
}
