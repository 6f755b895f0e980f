//! Beetstra, van der Hoef & Kuipers, AIChE J. 53 (2007) 489: lattice-Boltzmann fit,
//! 0.01 <= phi <= 0.6, Re <= 1000.
//! beta = 18 mu eps F / d^2,
//! F = 10 phi/eps^2 + eps^2 (1 + 1.5 sqrt(phi))
//!   + 0.413 Re / (24 eps^2) [1/eps + 3 eps phi + 8.4 Re^-0.343] / [1 + 10^(3 phi) Re^(-(1+4 phi)/2)]

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};
use wide::f64x4;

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

    /// [`Self::force`] in four lanes: the same operations in the same order, so only the
    /// lanes' exp and ln (`wide`'s polynomials, within a few ulp of libm) differ from it.
    #[inline]
    pub fn force_x4(phi: f64x4, re: f64x4) -> f64x4 {
        let one = f64x4::splat(1.0);
        let eps = one - phi;
        let eps2 = eps * eps;
        let ln_re = re.ln();
        let re_m0343 = (f64x4::splat(-0.343) * ln_re).exp();
        let denominator = (f64x4::splat(3.0) * phi * f64x4::splat(std::f64::consts::LN_10)
            - f64x4::splat(0.5) * (one + f64x4::splat(4.0) * phi) * ln_re)
            .exp();
        f64x4::splat(10.0) * phi / eps2
            + eps2 * (one + f64x4::splat(1.5) * phi.sqrt())
            + f64x4::splat(0.413) * re / (f64x4::splat(24.0) * eps * eps)
                * (one / eps + f64x4::splat(3.0) * eps * phi + f64x4::splat(8.4) * re_m0343)
                / (one + denominator)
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
    fn beta_many(&self, phi: &[f64], slip: &[f64], diameter: &[f64], fluid: &Fluid, out: &mut [f64]) {
        assert!(phi.len() == out.len() && slip.len() == out.len() && diameter.len() == out.len());
        for (start, out) in (0..out.len()).step_by(4).zip(out.chunks_mut(4)) {
            // a short last group is padded with harmless lanes, never finished in scalar
            // code: a particle's beta must not depend on where the batch ends
            let (mut ph, mut re) = ([0.0; 4], [1.0; 4]);
            for lane in 0..out.len() {
                let i = start + lane;
                (ph[lane], _, re[lane]) = clamp_inputs(phi[i], slip[i], diameter[i], fluid);
            }
            let force = Self::force_x4(f64x4::from(ph), f64x4::from(re)).to_array();
            for (lane, o) in out.iter_mut().enumerate() {
                let (eps, d) = (1.0 - ph[lane], diameter[start + lane]);
                *o = 18.0 * fluid.viscosity * eps * force[lane] / (d * d);
            }
        }
    }
}
