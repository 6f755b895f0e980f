//! Di Felice, Int. J. Multiphase Flow 20 (1994) 153:
//! beta = 3/4 Cd rho_f |w| eps^(2 - chi) / d, Cd = (0.63 + 4.8/sqrt(Re))^2,
//! chi = 3.7 - 0.65 exp(-(1.5 - log10 Re)^2 / 2).

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct DiFelice;

impl DragLaw for DiFelice {
    fn name(&self) -> &str {
        "di-felice"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.6, max_reynolds: 1000.0, note: "Dallavalle Cd; smooth in Re" }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (_, eps, re) = clamp_inputs(phi, slip, d, fluid);
        let sq = re.sqrt();
        // 3/4 Cd rho |w| / d with |w| = Re mu/(rho d eps):  Cd |w| = (0.63 sqrt(Re) + 4.8)^2 mu/(rho d eps)
        let cd_w = (0.63 * sq + 4.8).powi(2) * fluid.viscosity / (fluid.density * d * eps);
        let chi = 3.7 - 0.65 * (-(1.5 - re.log10()).powi(2) / 2.0).exp();
        0.75 * fluid.density * cd_w * eps.powf(2.0 - chi) / d
    }
}
