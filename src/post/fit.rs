//! Fit of the Radl-Sundaresan form H(phi, Delta) = h(phi) / (1 + a(phi) L_c / Delta) to the
//! binned normalised drag of several filter sizes (H = 1 - normalised drag), bin by bin,
//! written as the piecewise data the drag library's filtered correction reads.

use crate::drag::filtered::{CubicSegment, PiecewiseCubic, RadlSundaresanCoefficients};
use serde::Serialize;

/// One bin's fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BinFit {
    pub phi: f64,
    pub h: f64,
    pub a: f64,
    /// root-mean-square residual in H over the filters used
    pub rms_residual: f64,
    pub filters_used: usize,
    /// a ended at 0 or at A_MAX, or h at its bound H_MAX: the filters do not determine the
    /// pair (left out of the table)
    pub at_bound: bool,
}

/// h(phi) is the limit of H for a filter much wider than the clusters; H <= 1 means a
/// non-negative filtered drag, so the fit keeps h <= 1.
pub const H_MAX: f64 = 1.0;

/// The largest a(phi) the fit considers (the published values stay below 22).
pub const A_MAX: f64 = 200.0;

/// For fixed a the best h is linear least squares (kept <= H_MAX); a is found by a scan and
/// golden-section refinement on [0, A_MAX]. Points are (x = L_c / Delta, H).
pub fn fit_bin(points: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    if points.len() < 2 || points.iter().any(|p| !p.0.is_finite() || !p.1.is_finite()) {
        return None;
    }
    let best_h = |a: f64| {
        let (mut num, mut den) = (0.0, 0.0);
        for &(x, h) in points {
            let g = 1.0 / (1.0 + a * x);
            num += h * g;
            den += g * g;
        }
        (num / den).min(H_MAX)
    };
    let cost = |a: f64| {
        let h = best_h(a);
        points.iter().map(|&(x, hh)| (hh - h / (1.0 + a * x)).powi(2)).sum::<f64>()
    };
    // log-spaced scan, then golden section around the best point
    let grid: Vec<f64> =
        std::iter::once(0.0).chain((0..=120).map(|k| 1e-3 * (A_MAX / 1e-3f64).powf(k as f64 / 120.0))).collect();
    let (mut kbest, mut cbest) = (0, f64::INFINITY);
    for (k, &a) in grid.iter().enumerate() {
        let c = cost(a);
        if c < cbest {
            (kbest, cbest) = (k, c);
        }
    }
    let (mut lo, mut hi) = (grid[kbest.saturating_sub(1)], grid[(kbest + 1).min(grid.len() - 1)]);
    let r = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..80 {
        let (m1, m2) = (hi - r * (hi - lo), lo + r * (hi - lo));
        if cost(m1) < cost(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    let a = 0.5 * (lo + hi);
    let h = best_h(a);
    let rms = (cost(a) / points.len() as f64).sqrt();
    Some((h, a, rms))
}

/// Piecewise-linear data through the fitted bins (constant below the first and above the
/// last), in the drag library's format.
pub fn coefficients(fits: &[BinFit], source: String) -> Option<RadlSundaresanCoefficients> {
    if fits.is_empty() {
        return None;
    }
    let table = |value: &dyn Fn(&BinFit) -> f64| {
        let mut segments = vec![CubicSegment {
            from: 0.0,
            to: fits[0].phi,
            origin: 0.0,
            coefficients: [value(&fits[0]), 0.0, 0.0, 0.0],
        }];
        for w in fits.windows(2) {
            let slope = (value(&w[1]) - value(&w[0])) / (w[1].phi - w[0].phi);
            segments.push(CubicSegment {
                from: w[0].phi,
                to: w[1].phi,
                origin: w[0].phi,
                coefficients: [value(&w[0]), slope, 0.0, 0.0],
            });
        }
        PiecewiseCubic { segments, above: value(fits.last().unwrap()) }
    };
    Some(RadlSundaresanCoefficients { source, h: table(&|f| f.h), a: table(&|f| f.a) })
}
