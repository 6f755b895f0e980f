//! Tenneti, Garg & Subramaniam, Int. J. Multiphase Flow 37 (2011) 1072 (PUReIBM fit):
//! beta = 18 mu eps^2 F / d^2,
//! F = (1 + 0.15 Re^0.687)/eps^3 + 5.81 phi/eps^3 + 0.48 phi^(1/3)/eps^4 + phi^3 Re (0.95 + 0.61 phi^3/eps^2).
//! F includes the mean pressure gradient, hence eps^2 rather than eps.

use crate::drag::{clamp_inputs, DragLaw, Fluid, Validity};

#[derive(Clone, Copy, Debug, Default)]
pub struct Tenneti;

impl DragLaw for Tenneti {
    fn name(&self) -> &str {
        "tenneti"
    }
    fn validity(&self) -> Validity {
        Validity { max_phi: 0.5, max_reynolds: 300.0, note: "fitted for 0.1 <= phi <= 0.5, 0.01 <= Re <= 300" }
    }
    fn beta(&self, phi: f64, slip: f64, d: f64, fluid: &Fluid) -> f64 {
        let (phi, eps, re) = clamp_inputs(phi, slip, d, fluid);
        let eps3 = eps.powi(3);
        let f = (1.0 + 0.15 * re.powf(0.687)) / eps3
            + 5.81 * phi / eps3
            + 0.48 * phi.cbrt() / (eps3 * eps)
            + phi.powi(3) * re * (0.95 + 0.61 * phi.powi(3) / (eps * eps));
        18.0 * fluid.viscosity * eps * eps * f / (d * d)
    }
}
