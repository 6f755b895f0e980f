//! Filtered (coarse-grid) drag corrections, as data-driven wrappers around a microscopic
//! law: beta_filtered = factor(phi, slip) * beta_micro(phi, slip).
//!
//! - Radl & Sundaresan (2014): factor = 1 - H, H = h(phi) / (1 + a(phi) L_c / Delta_f),
//!   L_c = d_p Fr_p^(1/3); h and a piecewise cubics kept as data ([`PiecewiseCubic`]),
//!   serialisable so that `foamdem filter` fits can be read back.
//! - Igci et al. (2012), with Wen-Yu: factor = 1 - h(phi) G(phi) f(Delta*).
//! - Sarkar et al. (2016), with Wen-Yu: factor = 1 - H(phi, V*, Delta*).
//!
//! v_t is the Stokes settling velocity (rho_p - rho_f) g d^2 / (18 mu), Delta* = Delta_f g / v_t^2,
//! V* = |w| / v_t (docs/physics.md section 3).

use super::{laws::WenYu, DragLaw, Fluid, Validity};
use serde::{Deserialize, Serialize};

/// c0 + c1 x + c2 x^2 + c3 x^3 with x = phi - origin, on [from, to).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CubicSegment {
    pub from: f64,
    pub to: f64,
    pub origin: f64,
    pub coefficients: [f64; 4],
}

/// A piecewise cubic in phi; `above` applies from the last segment's end on (and the
/// first segment is extended down to phi = 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PiecewiseCubic {
    pub segments: Vec<CubicSegment>,
    pub above: f64,
}

impl PiecewiseCubic {
    pub fn eval(&self, phi: f64) -> f64 {
        let phi = if phi.is_nan() { 0.0 } else { phi.max(0.0) };
        for s in &self.segments {
            if phi < s.to {
                let x = phi - s.origin;
                let c = &s.coefficients;
                return c[0] + x * (c[1] + x * (c[2] + x * c[3]));
            }
        }
        // the last segment is closed on the right: [0.55, 0.60] for h
        if let Some(s) = self.segments.last() {
            if phi == s.to {
                let x = phi - s.origin;
                let c = &s.coefficients;
                return c[0] + x * (c[1] + x * (c[2] + x * c[3]));
            }
        }
        self.above
    }

    /// Interior switch points.
    pub fn breakpoints(&self) -> Vec<f64> {
        self.segments.iter().map(|s| s.to).collect()
    }
}

/// Which published variant of a(phi)'s linear coefficient on [0.25, 0.40) to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RadlSundaresanVariant {
    /// c1 = -8.82: a(phi) is continuous at phi = 0.40 (the default)
    Continuous,
    /// c1 = -8.20, also in use in public implementations; a jumps by ~0.09 at 0.40
    Alternative,
}

/// h(phi) and a(phi) of Radl & Sundaresan (2014), as in docs/physics.md section 3.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RadlSundaresanCoefficients {
    pub source: String,
    pub h: PiecewiseCubic,
    pub a: PiecewiseCubic,
}

fn seg(from: f64, to: f64, origin: f64, c: [f64; 4]) -> CubicSegment {
    CubicSegment { from, to, origin, coefficients: c }
}

impl RadlSundaresanCoefficients {
    pub fn published(variant: RadlSundaresanVariant) -> Self {
        let a_c1 = match variant {
            RadlSundaresanVariant::Continuous => -8.82,
            RadlSundaresanVariant::Alternative => -8.20,
        };
        Self {
            source: format!(
                "Radl & Sundaresan, Chem. Eng. Sci. 117 (2014) 416, docs/physics.md; a(phi) c1 on [0.25, 0.40) = {a_c1}"
            ),
            h: PiecewiseCubic {
                segments: vec![
                    seg(0.0, 0.03, 0.0, [0.0, 7.97, 0.0, 0.0]),
                    seg(0.03, 0.08, 0.03, [0.239, 4.640, -4.410, 253.630]),
                    seg(0.08, 0.12, 0.08, [0.492, 6.100, 33.630, -789.600]),
                    seg(0.12, 0.18, 0.12, [0.739, 5.010, -61.100, 310.800]),
                    seg(0.18, 0.34, 0.18, [0.887, 1.030, -5.170, 5.990]),
                    seg(0.34, 0.48, 0.34, [0.943, -0.170, -2.290, -9.120]),
                    seg(0.48, 0.55, 0.48, [0.850, -1.350, -6.130, -132.600]),
                    seg(0.55, 0.60, 0.55, [0.680, -2.340, -225.200, 0.0]),
                ],
                above: 0.0,
            },
            a: PiecewiseCubic {
                segments: vec![
                    seg(0.0, 0.016, 0.0, [21.51, 0.0, 0.0, 0.0]),
                    seg(0.016, 0.10, 0.0, [1.96, 29.40, 164.91, -1923.0]),
                    seg(0.10, 0.18, 0.10, [4.63, 4.68, -412.04, 2254.0]),
                    seg(0.18, 0.25, 0.18, [3.52, -17.99, 128.80, -603.0]),
                    seg(0.25, 0.40, 0.25, [2.68, a_c1, 2.18, 112.33]),
                ],
                above: 1.79,
            },
        }
    }
}

/// What a filtered correction is built from: the filter size and the particle scales of
/// the scene (docs/physics.md section 5).
#[derive(Clone, Debug)]
pub struct FilterSetup {
    /// Delta_f (m)
    pub filter_size: f64,
    /// d_p (m)
    pub diameter: f64,
    /// Fr_p = u_t^2 / (g d_p) with the Wen-Yu u_t
    pub froude: f64,
    /// Stokes settling velocity v_t (m/s)
    pub settling_velocity: f64,
    /// |g| (m/s^2)
    pub gravity: f64,
    /// Radl-Sundaresan coefficients from a file (`None`: the published ones)
    pub coefficients: Option<RadlSundaresanCoefficients>,
}

/// A filtered correction by scene name (`fluid.filtered_correction`), and whether it reads
/// coefficients from a file (`fluid.filtered_coefficients`).
pub struct CorrectionChoice {
    pub name: &'static str,
    pub takes_coefficients: bool,
    pub build: fn(&FilterSetup) -> Box<dyn FilteredCorrection>,
}

impl std::fmt::Debug for CorrectionChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

impl std::fmt::Display for CorrectionChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

fn radl_sundaresan(s: &FilterSetup, variant: RadlSundaresanVariant) -> Box<dyn FilteredCorrection> {
    let c = s.coefficients.clone().unwrap_or_else(|| RadlSundaresanCoefficients::published(variant));
    Box::new(RadlSundaresan::new(c, s.diameter, s.froude, s.filter_size))
}

/// The filtered corrections: adding one is its type in this file and one entry here.
pub const CORRECTIONS: &[CorrectionChoice] = &[
    CorrectionChoice {
        name: "radl-sundaresan",
        takes_coefficients: true,
        build: |s| radl_sundaresan(s, RadlSundaresanVariant::Continuous),
    },
    CorrectionChoice {
        name: "radl-sundaresan-alternative",
        takes_coefficients: false,
        build: |s| radl_sundaresan(s, RadlSundaresanVariant::Alternative),
    },
    CorrectionChoice {
        name: "igci2012",
        takes_coefficients: false,
        build: |s| Box::new(Igci2012::new(s.filter_size, s.settling_velocity, s.gravity)),
    },
    CorrectionChoice {
        name: "sarkar2016",
        takes_coefficients: false,
        build: |s| Box::new(Sarkar2016::new(s.filter_size, s.settling_velocity, s.gravity)),
    },
];

pub fn correction_choice(name: &str) -> Option<&'static CorrectionChoice> {
    CORRECTIONS.iter().find(|c| c.name == name)
}

/// The multiplier that turns a microscopic beta into a filtered one.
pub trait FilteredCorrection: Send + Sync + std::fmt::Debug {
    fn name(&self) -> String;
    /// beta_filtered / beta_micro at (phi, |w|): in [0, 1] for the corrections here
    fn factor(&self, phi: f64, slip: f64) -> f64;
}

/// Radl & Sundaresan: 1 - h / (1 + a L_c / Delta_f).
#[derive(Clone, Debug)]
pub struct RadlSundaresan {
    pub coefficients: RadlSundaresanCoefficients,
    /// L_c = d_p Fr_p^(1/3) (m)
    pub length_scale: f64,
    /// Delta_f (m)
    pub filter_size: f64,
}

impl RadlSundaresan {
    /// `froude` = Fr_p = u_t^2 / (g d_p) with the Wen-Yu u_t (docs/physics.md).
    pub fn new(coefficients: RadlSundaresanCoefficients, diameter: f64, froude: f64, filter_size: f64) -> Self {
        Self { coefficients, length_scale: diameter * froude.cbrt(), filter_size }
    }

    pub fn h_total(&self, phi: f64) -> f64 {
        let h = self.coefficients.h.eval(phi);
        let a = self.coefficients.a.eval(phi);
        h / (1.0 + a * self.length_scale / self.filter_size)
    }
}

impl FilteredCorrection for RadlSundaresan {
    fn name(&self) -> String {
        "radl-sundaresan".into()
    }
    fn factor(&self, phi: f64, _slip: f64) -> f64 {
        1.0 - self.h_total(phi)
    }
}

/// Stokes settling velocity (m/s).
pub fn stokes_settling_velocity(diameter: f64, particle_density: f64, fluid: &Fluid, gravity: f64) -> f64 {
    (particle_density - fluid.density) * gravity.abs() * diameter * diameter / (18.0 * fluid.viscosity)
}

/// Igci et al. (2012), meant for Wen-Yu.
#[derive(Clone, Debug)]
pub struct Igci2012 {
    /// Delta* = Delta_f g / v_t^2
    pub filter_size_star: f64,
}

impl Igci2012 {
    pub fn new(filter_size: f64, settling_velocity: f64, gravity: f64) -> Self {
        Self { filter_size_star: filter_size * gravity.abs() / (settling_velocity * settling_velocity) }
    }

    pub fn h(phi: f64) -> f64 {
        if phi < 0.0012 {
            2.7 * phi.max(0.0).powf(0.234)
        } else if phi < 0.014 {
            -0.019 * phi.powf(-0.455) + 0.963
        } else if phi < 0.25 {
            0.868 * (-0.38 * phi).exp() - 0.176 * (-119.2 * phi).exp()
        } else if phi < 0.455 {
            -4.59e-5 * (19.75 * phi).exp() + 0.852 * (-0.268 * phi).exp()
        } else if phi <= 0.59 {
            (phi - 0.59) * (-1501.0 * phi.powi(3) + 2203.0 * phi * phi - 1054.0 * phi + 162.0)
        } else {
            0.0
        }
    }

    pub fn g(phi: f64) -> f64 {
        if phi < 0.18 {
            phi.max(0.0).powf(0.24) * (1.48 + (-18.0 * phi).exp())
        } else {
            1.0
        }
    }

    pub fn f(&self) -> f64 {
        let d = self.filter_size_star.powf(1.6);
        d / (d + 0.4)
    }
}

impl FilteredCorrection for Igci2012 {
    fn name(&self) -> String {
        "igci-2012".into()
    }
    fn factor(&self, phi: f64, _slip: f64) -> f64 {
        let phi = if phi.is_nan() { 0.0 } else { phi };
        1.0 - Self::h(phi) * Self::g(phi) * self.f()
    }
}

/// Sarkar et al. (2016), meant for Wen-Yu: H = min(0.97, (a + b/V*) phi^(c + d/V*)), H >= 0.
#[derive(Clone, Debug)]
pub struct Sarkar2016 {
    pub filter_size_star: f64,
    pub settling_velocity: f64,
}

impl Sarkar2016 {
    pub const A: f64 = 0.9506;
    pub const B: f64 = 0.1708;
    pub const D: f64 = 0.3358;

    pub fn new(filter_size: f64, settling_velocity: f64, gravity: f64) -> Self {
        Self {
            filter_size_star: filter_size * gravity.abs() / (settling_velocity * settling_velocity),
            settling_velocity,
        }
    }

    pub fn h(&self, phi: f64, slip: f64) -> f64 {
        let phi = if phi.is_nan() { 0.0 } else { phi.clamp(0.0, 1.0) };
        let v = slip.abs() / self.settling_velocity;
        // V* -> 0: the exponent c + d/V* grows without bound and phi^exponent -> 0 faster
        // than b/V* grows, so H -> 0 (evaluated in logs to stay finite)
        if phi == 0.0 || v.is_nan() || v <= 0.0 {
            return 0.0;
        }
        let delta = self.filter_size_star.max(0.5);
        let c = 0.049 * (1.0 / delta - 1.0);
        let log_h = (Self::A + Self::B / v).ln() + (c + Self::D / v) * phi.ln();
        log_h.exp().clamp(0.0, 0.97)
    }
}

impl FilteredCorrection for Sarkar2016 {
    fn name(&self) -> String {
        "sarkar-2016".into()
    }
    fn factor(&self, phi: f64, slip: f64) -> f64 {
        1.0 - self.h(phi, slip)
    }
}

/// A microscopic law with a filtered correction: itself a [`DragLaw`].
#[derive(Debug)]
pub struct Filtered {
    pub base: Box<dyn DragLaw>,
    pub correction: Box<dyn FilteredCorrection>,
    name: String,
}

impl Filtered {
    pub fn new(base: Box<dyn DragLaw>, correction: Box<dyn FilteredCorrection>) -> Self {
        let name = format!("{}({})", correction.name(), base.name());
        Self { base, correction, name }
    }

    /// Igci 2012 or Sarkar 2016 with Wen-Yu, as published.
    pub fn with_wen_yu(correction: Box<dyn FilteredCorrection>) -> Self {
        Self::new(Box::new(WenYu), correction)
    }
}

impl DragLaw for Filtered {
    fn name(&self) -> &str {
        &self.name
    }
    fn microscopic_name(&self) -> &str {
        self.base.microscopic_name()
    }
    fn validity(&self) -> Validity {
        self.base.validity()
    }
    fn beta(&self, phi: f64, slip: f64, diameter: f64, fluid: &Fluid) -> f64 {
        self.correction.factor(phi, slip) * self.base.beta(phi, slip, diameter, fluid)
    }
}
