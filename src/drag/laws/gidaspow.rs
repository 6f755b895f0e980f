//! Gidaspow (1994): Ergun for eps <= 0.8, Wen-Yu above:
//! beta = 150 phi mu / (eps d^2) + 1.75 rho_f |w| / d.
//! The switch at eps = 0.8 is discontinuous by construction (as published); no blending.

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

use super::WenYu;

#[derive(Clone, Copy, Debug, Default)]
pub struct Gidaspow;

impl DragLaw for Gidaspow {
    fn name(&self) -> &str {
        "gidaspow"
    }
    fn validity(&self) -> Validity {
        Validity {
            max_phi: 0.6,
            max_reynolds: 1000.0,
            note: "jump at eps = 0.8 between Ergun and Wen-Yu, as published",
        }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (phi_c, eps, re) = clamp_inputs(phi, slip, d, fluid);
        if eps > 0.8 {
            return WenYu.beta(phi_c, slip, d, fluid);
        }
        let w = re * fluid.viscosity / (fluid.density * d * eps);
        150.0 * phi_c * fluid.viscosity / (eps * d * d) + 1.75 * fluid.density * w / d
    }
}
