//! Wen & Yu, Chem. Eng. Prog. Symp. Ser. 62 (1966) 100: beta = 3/4 Cd_SN(Re) rho_f |w| eps^-1.65 / d.
//! Fitted for dilute to moderate phi (eps >= ~0.8 in Gidaspow's use).

use crate::drag::{cd_schiller_naumann, clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct WenYu;

impl DragLaw for WenYu {
    fn name(&self) -> &str {
        "wen-yu"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.2, max_reynolds: 1000.0, note: "Cd jumps 0.4% at Re = 1000 (0.44 above)" }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (_, eps, re) = clamp_inputs(phi, slip, d, fluid);
        // |w| = Re mu / (rho d eps), written through Re so slip = 0 stays finite
        let w = re * fluid.viscosity / (fluid.density * d * eps);
        0.75 * cd_schiller_naumann(re) * fluid.density * w * eps.powf(-1.65) / d
    }
}
