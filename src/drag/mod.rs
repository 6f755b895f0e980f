//! Drag closures: microscopic drag laws (one file per law under `laws/`), the force-balance
//! solvers for terminal and homogeneous-suspension slip, and run-time selection by name.
//!
//! Convention (docs/physics.md section 3): the drag force on a particle is
//! f_d = V_p beta_p (u - v); it excludes the mean-pressure-gradient (buoyancy) force.
//! Re = rho_f d eps |w| / mu_f uses the superficial slip, w = u - v the interstitial slip.
//! beta_p is in kg m^-3 s^-1 (force per particle volume per unit slip).

pub mod filtered;
pub mod forces;
pub mod laws;
pub mod solve;

use crate::util::Choice;
pub use solve::{homogeneous_slip, suspension_table, terminal_velocity, SuspensionTable};

/// Gas properties.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fluid {
    /// rho_f (kg/m^3)
    pub density: f64,
    /// mu_f, dynamic (Pa s)
    pub viscosity: f64,
}

/// Where a law's authors fitted or validated it, and what it does outside.
#[derive(Clone, Copy, Debug)]
pub struct Validity {
    pub max_phi: f64,
    pub max_reynolds: f64,
    pub note: &'static str,
}

/// Volume fractions above this are evaluated at this value (random close packing is
/// ~0.64; no law is meaningful beyond). Counted as out of range by callers.
pub const PHI_EVAL_MAX: f64 = 0.70;
/// Re below this is evaluated at this value: every law has a finite Re -> 0 limit, and the
/// floor keeps negative powers of Re finite at exactly zero slip.
pub const RE_FLOOR: f64 = 1e-12;

/// How far (relative) [`DragLaw::beta_many`] may be from [`DragLaw::beta`]: the round-off of
/// a vectorised exp and ln. Measured (tests/drag.rs): 5.5e-15 at most at slips of 0.01-1 m/s,
/// 6.9e-14 over the whole range of Re (the logarithm splits ln 2 less finely than libm).
pub const MANY_TOLERANCE: f64 = 1e-13;

/// A microscopic drag law: beta_p from the local volume fraction and slip.
pub trait DragLaw: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &str;
    /// the microscopic law underneath (itself, except for filtered wrappers)
    fn microscopic_name(&self) -> &str {
        self.name()
    }
    fn validity(&self) -> Validity;
    /// beta_p (kg m^-3 s^-1) at particle volume fraction `phi`, interstitial slip speed
    /// `slip` = |u - v| (m/s), particle diameter `diameter` (m).
    /// Finite for every finite input: phi is clamped to [0, PHI_EVAL_MAX], Re floored at
    /// RE_FLOOR; callers that care count the clamped evaluations via `in_range`.
    fn beta(&self, phi: f64, slip: f64, diameter: f64, fluid: &Fluid) -> f64;

    /// beta for many particles at once: `out[i]` for `phi[i]`, `slip[i]`, `diameter[i]` (all
    /// of one length). A law may evaluate it in SIMD lanes with its own exp and ln, within
    /// [`MANY_TOLERANCE`] (relative) of [`Self::beta`]; each value depends on its own inputs
    /// alone, never on how the particles are batched, so results do not depend on the
    /// threads. The default calls `beta` one by one.
    fn beta_many(&self, phi: &[f64], slip: &[f64], diameter: &[f64], fluid: &Fluid, out: &mut [f64]) {
        assert!(phi.len() == out.len() && slip.len() == out.len() && diameter.len() == out.len());
        for i in 0..out.len() {
            out[i] = self.beta(phi[i], slip[i], diameter[i], fluid);
        }
    }

    fn in_range(&self, phi: f64, slip: f64, diameter: f64, fluid: &Fluid) -> bool {
        let v = self.validity();
        let re = reynolds(phi, slip, diameter, fluid);
        (0.0..=v.max_phi).contains(&phi) && re <= v.max_reynolds
    }
}

/// Re = rho_f d eps |w| / mu_f, eps = 1 - phi (superficial slip).
#[inline]
pub fn reynolds(phi: f64, slip: f64, diameter: f64, fluid: &Fluid) -> f64 {
    fluid.density * diameter * (1.0 - phi) * slip.abs() / fluid.viscosity
}

/// Clamp inputs as the trait documents; returns (phi, eps, Re).
#[inline]
pub(crate) fn clamp_inputs(phi: f64, slip: f64, diameter: f64, fluid: &Fluid) -> (f64, f64, f64) {
    let phi = if phi.is_nan() { 0.0 } else { phi.clamp(0.0, PHI_EVAL_MAX) };
    let re = reynolds(phi, slip, diameter, fluid).max(RE_FLOOR);
    (phi, 1.0 - phi, re)
}

/// Schiller-Naumann drag coefficient: 24/Re (1 + 0.15 Re^0.687) below Re = 1000, 0.44 above.
#[inline]
pub fn cd_schiller_naumann(re: f64) -> f64 {
    if re < 1000.0 {
        24.0 / re * (1.0 + 0.15 * re.powf(0.687))
    } else {
        0.44
    }
}

/// All laws by their scene name.
/// The drag laws, by scene name (`fluid.drag_law`): adding one is its file under laws/
/// and one entry here.
pub const LAWS: &[Choice<dyn DragLaw>] = &[
    Choice { name: "beetstra", build: || Box::new(laws::Beetstra) },
    Choice { name: "wen-yu", build: || Box::new(laws::WenYu) },
    Choice { name: "gidaspow", build: || Box::new(laws::Gidaspow) },
    Choice { name: "di-felice", build: || Box::new(laws::DiFelice) },
    Choice { name: "koch-hill", build: || Box::new(laws::KochHill) },
    Choice { name: "tenneti", build: || Box::new(laws::Tenneti) },
    Choice { name: "tang", build: || Box::new(laws::Tang) },
    Choice { name: "schiller-naumann", build: || Box::new(laws::SchillerNaumann) },
];

/// A checked choice of drag law.
pub type LawChoice = &'static Choice<dyn DragLaw>;

/// The choice named `name` (one scene key picks the law).
pub fn law_choice(name: &str) -> Option<LawChoice> {
    Choice::find(LAWS, name)
}

/// Run-time selection: the law named `name`.
pub fn law_by_name(name: &str) -> Option<Box<dyn DragLaw>> {
    law_choice(name).map(|c| (c.build)())
}

/// The names of [`LAWS`].
pub fn law_names() -> Vec<&'static str> {
    Choice::names(LAWS)
}
