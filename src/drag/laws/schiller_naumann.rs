//! Schiller & Naumann (1933) single-sphere drag, no voidage function:
//! beta = 3/4 Cd_SN(Re) rho_f |w| / d, with Re = rho_f d |w| / mu (phi ignored).

use crate::drag::{cd_schiller_naumann, DragLaw, Fluid, Validity, RE_FLOOR};

#[derive(Clone, Copy, Debug, Default)]
pub struct SchillerNaumann;

impl DragLaw for SchillerNaumann {
    fn name(&self) -> &str {
        "schiller-naumann"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.0, max_reynolds: 1000.0, note: "isolated sphere; phi is ignored" }
    }
    fn beta(&self, _phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let re = (fluid.density * d * slip.abs() / fluid.viscosity).max(RE_FLOOR);
        // 3/4 Cd rho |w| / d = 18 mu / d^2 * Cd Re / 24
        18.0 * fluid.viscosity / (d * d) * cd_schiller_naumann(re) * re / 24.0
    }
}
