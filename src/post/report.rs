//! The filtered-statistics report: estimators per filter, the domain-averaged slip, the
//! Radl-Sundaresan fit beside the published coefficients, written as CSV, JSON and plots.

use super::fit::{self, BinFit};
use super::plot::{Plot, Series, Style};
use super::{block_ratio, estimate, Accumulated, BinResult, FilterResult};
use crate::drag::filtered::{RadlSundaresan, RadlSundaresanCoefficients, RadlSundaresanVariant};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize)]
pub struct FilterReport {
    pub law: String,
    pub snapshots: usize,
    pub skipped_before_from_tstar: usize,
    pub tstar_first: f64,
    pub tstar_last: f64,
    pub mean_volume_fraction: f64,
    pub terminal_velocity: f64,
    /// domain-averaged slip along -g (m/s), time mean and block standard error
    pub domain_slip: f64,
    pub domain_slip_uncertainty: f64,
    /// the slip of a homogeneous suspension at the mean volume fraction (m/s)
    pub homogeneous_slip: f64,
    /// L_c = d_p Fr_p^(1/3) with the Wen-Yu u_t, as in Radl & Sundaresan (m)
    pub length_scale: f64,
    pub filters: Vec<FilterResult>,
    pub fit: Vec<BinFit>,
    /// the fit as the drag library reads it (`fluid.filtered_correction_file`)
    pub fitted_coefficients: Option<RadlSundaresanCoefficients>,
}

pub fn build(acc: &Accumulated) -> Result<FilterReport, String> {
    let law = acc.drag_law()?;
    let filters: Vec<FilterResult> = acc.filters.iter().map(|f| estimate(acc, f)).collect();
    let pairs: Vec<(f64, f64)> = acc.domain_slip.iter().map(|&s| (s, 1.0)).collect();
    let (slip, slip_unc) = block_ratio(&pairs, acc.settings.blocks);
    let hom = crate::drag::homogeneous_slip(
        law.as_ref(),
        acc.mean_phi,
        acc.diameter,
        acc.particle_density,
        &acc.fluid,
        acc.gravity,
    )
    .map_err(|e| e.to_string())?;
    let length_scale = length_scale(acc)?;
    let fits = fit_bins(&filters, length_scale);
    // the table takes bins fitted from at least three filter sizes, away from the bounds
    let reliable: Vec<BinFit> = fits.iter().filter(|f| !f.at_bound && f.filters_used >= 3).cloned().collect();
    let fitted = fit::coefficients(
        &reliable,
        format!(
            "foamdem filter: {} snapshots, t* {:.1} to {:.1}, <phi> = {:.3}, {} law",
            acc.times.len(),
            acc.tstars.first().unwrap_or(&f64::NAN),
            acc.tstars.last().unwrap_or(&f64::NAN),
            acc.mean_phi,
            acc.law
        ),
    );
    Ok(FilterReport {
        law: acc.law.clone(),
        snapshots: acc.times.len(),
        skipped_before_from_tstar: acc.skipped_early,
        tstar_first: *acc.tstars.first().unwrap_or(&f64::NAN),
        tstar_last: *acc.tstars.last().unwrap_or(&f64::NAN),
        mean_volume_fraction: acc.mean_phi,
        terminal_velocity: acc.terminal_velocity,
        domain_slip: slip,
        domain_slip_uncertainty: slip_unc,
        homogeneous_slip: hom,
        length_scale,
        filters,
        fit: fits,
        fitted_coefficients: fitted,
    })
}

/// The Radl-Sundaresan fit of every bin that at least two filters populate enough
/// (sparse bins and undefined drags left out), with the length scale L_c.
pub fn fit_bins(filters: &[FilterResult], length_scale: f64) -> Vec<BinFit> {
    let mut fits = Vec::new();
    for k in 0..filters.first().map_or(0, |f| f.bins.len()) {
        let used: Vec<&FilterResult> =
            filters.iter().filter(|f| !f.bins[k].sparse && f.bins[k].normalised_drag.is_finite()).collect();
        let pts: Vec<(f64, f64)> =
            used.iter().map(|f| (length_scale / f.width, 1.0 - f.bins[k].normalised_drag)).collect();
        if pts.len() >= 2 {
            if let Some((h, a, rms)) = fit::fit_bin(&pts) {
                let phi = used.iter().map(|f| f.bins[k].phi_mean).sum::<f64>() / used.len() as f64;
                let at_bound = a <= 0.0 || a >= fit::A_MAX * 0.999 || h >= fit::H_MAX;
                fits.push(BinFit { phi, h, a, rms_residual: rms, filters_used: pts.len(), at_bound });
            }
        }
    }
    fits
}

/// L_c = d_p Fr_p^(1/3), Fr_p = u_t^2 / (g d_p) with the Wen-Yu terminal velocity.
pub fn length_scale(acc: &Accumulated) -> Result<f64, String> {
    let wy = crate::drag::law_by_name("wen-yu").unwrap();
    let ut = crate::drag::terminal_velocity(wy.as_ref(), acc.diameter, acc.particle_density, &acc.fluid, acc.gravity)
        .map_err(|e| e.to_string())?;
    let fr = ut * ut / (acc.gravity * acc.diameter);
    Ok(acc.diameter * fr.cbrt())
}

fn published(report: &FilterReport, width: f64, diameter: f64) -> RadlSundaresan {
    let mut r = RadlSundaresan::new(
        RadlSundaresanCoefficients::published(RadlSundaresanVariant::Continuous),
        diameter,
        1.0,
        width,
    );
    r.length_scale = report.length_scale;
    r
}

/// The filter's part of its file names: `bins_<label>.csv` (its width in cells).
pub fn label(f: &FilterResult) -> String {
    let n = format!("{:.2}", f.width_cells);
    format!("{}cells", n.trim_end_matches('0').trim_end_matches('.'))
}

/// One row of bins_<filter>.csv (the columns are the field names; docs/filtered.md), and
/// of `foamdem filter-pool`'s bins_<W>d.csv, which adds the fit's value.
#[derive(Serialize)]
pub(super) struct BinRow {
    phi_lo: f64,
    phi_hi: f64,
    count: u64,
    /// 1: fewer samples than the bin needs for an estimate
    sparse: u8,
    phi_mean: f64,
    slip_mean: f64,
    slip_std: f64,
    slip_uncertainty: f64,
    filtered_beta: f64,
    normalised_drag: f64,
    normalised_drag_uncertainty: f64,
    mean_ratio: f64,
    ratio_std: f64,
    /// 1 - H of a fit at the bin (a pool's own; no column without one)
    #[serde(skip_serializing_if = "Option::is_none")]
    fitted: Option<f64>,
    /// 1 - H of the published Radl-Sundaresan fit at the bin
    published_radl_sundaresan: f64,
}

impl BinRow {
    pub(super) fn new(b: &BinResult, fitted: Option<f64>, published_radl_sundaresan: f64) -> Self {
        Self {
            phi_lo: b.phi_lo,
            phi_hi: b.phi_hi,
            count: b.count,
            sparse: b.sparse as u8,
            phi_mean: b.phi_mean,
            slip_mean: b.slip_mean,
            slip_std: b.slip_std,
            slip_uncertainty: b.slip_uncertainty,
            filtered_beta: b.filtered_beta,
            normalised_drag: b.normalised_drag,
            normalised_drag_uncertainty: b.normalised_drag_uncertainty,
            mean_ratio: b.mean_ratio,
            ratio_std: b.ratio_std,
            fitted,
            published_radl_sundaresan,
        }
    }
}

/// One row of fit.csv.
#[derive(Serialize)]
struct FitRow {
    phi: f64,
    h_fit: f64,
    a_fit: f64,
    h_published: f64,
    a_published: f64,
    rms_residual: f64,
    filters_used: usize,
    /// 1: the fit ended at a bound and is left out of the coefficient table
    a_at_bound: u8,
}

/// Writes summary.json, bins_<filter>.csv, fit.csv, fitted_radl_sundaresan.json and the
/// plots drag.{png,svg} and slip.{png,svg} into `out`; returns the files written.
pub fn write(report: &FilterReport, acc: &Accumulated, out: &Path) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let io = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
    let mut files = Vec::new();
    let summary = out.join("summary.json");
    let json = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    crate::io::atomic::write(&summary, json.as_bytes()).map_err(|e| io(&summary, e))?;
    files.push(summary);
    for f in &report.filters {
        let rs = published(report, f.width, acc.diameter);
        let rows = f.bins.iter().map(|b| BinRow::new(b, None, 1.0 - rs.h_total(0.5 * (b.phi_lo + b.phi_hi))));
        let t = crate::io::series::records_to_csv(rows)?;
        let p = out.join(format!("bins_{}.csv", label(f)));
        crate::io::atomic::write(&p, &t).map_err(|e| io(&p, e))?;
        files.push(p);
    }
    let pub_c = RadlSundaresanCoefficients::published(RadlSundaresanVariant::Continuous);
    let rows = report.fit.iter().map(|b| FitRow {
        phi: b.phi,
        h_fit: b.h,
        a_fit: b.a,
        h_published: pub_c.h.eval(b.phi),
        a_published: pub_c.a.eval(b.phi),
        rms_residual: b.rms_residual,
        filters_used: b.filters_used,
        a_at_bound: b.at_bound as u8,
    });
    let t = crate::io::series::records_to_csv(rows)?;
    let p = out.join("fit.csv");
    crate::io::atomic::write(&p, &t).map_err(|e| io(&p, e))?;
    files.push(p);
    if let Some(c) = &report.fitted_coefficients {
        let p = out.join("fitted_radl_sundaresan.json");
        let j = serde_json::to_string_pretty(c).map_err(|e| e.to_string())?;
        crate::io::atomic::write(&p, j.as_bytes()).map_err(|e| io(&p, e))?;
        files.push(p);
    }
    // plots
    let (mut drag, mut slip) = drag_and_slip_plots(
        format!("Filtered drag, {} snapshots t* {:.0}-{:.0}", report.snapshots, report.tstar_first, report.tstar_last),
        "Filtered slip along -g",
        &report.law,
    );
    let ut = report.terminal_velocity;
    for (c, f) in report.filters.iter().enumerate() {
        let name = format!("{:.1} d ({:.1} cells)", f.width_diameters, f.width_cells);
        push_bins(&mut drag, &mut slip, &f.bins, name, c, ut);
        let rs = published(report, f.width, acc.diameter);
        drag.series.push(correction_series(&rs, published_label(c), Style::Dashed, c));
    }
    let law = super::law_named(&report.law)?;
    let phi_top =
        report.filters.iter().flat_map(|f| f.bins.iter()).filter(|b| !b.sparse).fold(0.1f64, |m, b| m.max(b.phi_hi));
    let hom: Vec<(f64, f64, f64)> = (0..=50)
        .map(|k| k as f64 / 50.0 * phi_top)
        .filter_map(|p| {
            crate::drag::homogeneous_slip(law.as_ref(), p, acc.diameter, acc.particle_density, &acc.fluid, acc.gravity)
                .ok()
                .map(|w| (p, w / ut, f64::NAN))
        })
        .collect();
    slip.series.push(Series { label: "homogeneous suspension".into(), points: hom, style: Style::Line, colour: 5 });
    for (plot, stem) in [(&drag, "drag"), (&slip, "slip")] {
        plot.write(&out.join(stem))?;
        files.push(out.join(format!("{stem}.png")));
        files.push(out.join(format!("{stem}.svg")));
    }
    Ok(files)
}

/// The drag and slip plots of filtered statistics against filtered phi, without series.
pub(super) fn drag_and_slip_plots(drag_title: String, slip_title: &str, law: &str) -> (Plot, Plot) {
    let drag = Plot {
        title: drag_title,
        x_label: "filtered particle volume fraction".into(),
        y_label: format!("filtered drag / {law} drag"),
        series: vec![],
        y_range: Some((0.0, 1.6)),
    };
    let slip = Plot {
        title: slip_title.into(),
        x_label: "filtered particle volume fraction".into(),
        y_label: "filtered slip / u_t".into(),
        series: vec![],
        y_range: None,
    };
    (drag, slip)
}

/// One filter's bins on the two plots, in colour `colour`: the populated bins as points
/// with their block errors (the slip over the terminal velocity `ut`, m/s), the sparse
/// ones hollow on the drag plot.
pub(super) fn push_bins(drag: &mut Plot, slip: &mut Plot, bins: &[BinResult], name: String, colour: usize, ut: f64) {
    let dense: Vec<&BinResult> = bins.iter().filter(|b| !b.sparse).collect();
    let sparse = bins.iter().filter(|b| b.sparse && b.count > 0);
    drag.series.push(Series {
        label: name.clone(),
        points: dense.iter().map(|b| (b.phi_mean, b.normalised_drag, b.normalised_drag_uncertainty)).collect(),
        style: Style::Points,
        colour,
    });
    drag.series.push(Series {
        label: String::new(),
        points: sparse.map(|b| (b.phi_mean, b.normalised_drag, f64::NAN)).collect(),
        style: Style::Hollow,
        colour,
    });
    slip.series.push(Series {
        label: name,
        points: dense.iter().map(|b| (b.phi_mean, b.slip_mean / ut, b.slip_uncertainty / ut)).collect(),
        style: Style::Points,
        colour,
    });
}

/// The normalised drag 1 - H that a Radl-Sundaresan correction gives at filtered phi
/// 0.01-0.59, as a curve.
pub(super) fn correction_series(rs: &RadlSundaresan, label: String, style: Style, colour: usize) -> Series {
    Series {
        label,
        points: (1..60).map(|k| k as f64 * 0.01).map(|p| (p, 1.0 - rs.h_total(p), f64::NAN)).collect(),
        style,
        colour,
    }
}

/// The legend entry of the published curves: on the first filter's only.
pub(super) fn published_label(colour: usize) -> String {
    if colour == 0 {
        "Radl & Sundaresan (dashed)".into()
    } else {
        String::new()
    }
}

/// A short human-readable summary.
pub fn text(report: &FilterReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "snapshots    {} (t* {:.2} to {:.2}; {} before the development time skipped)",
        report.snapshots, report.tstar_first, report.tstar_last, report.skipped_before_from_tstar
    );
    let _ = writeln!(
        s,
        "domain slip  {:.4} +- {:.4} m/s = {:.3} +- {:.3} u_t (homogeneous suspension {:.3} u_t), {} law",
        report.domain_slip,
        report.domain_slip_uncertainty,
        report.domain_slip / report.terminal_velocity,
        report.domain_slip_uncertainty / report.terminal_velocity,
        report.homogeneous_slip / report.terminal_velocity,
        report.law
    );
    for f in &report.filters {
        let pop: Vec<_> = f.bins.iter().filter(|b| !b.sparse).collect();
        let n: u64 = f.bins.iter().map(|b| b.count).sum();
        let (lo, hi) = (pop.first().map_or(f64::NAN, |b| b.phi_lo), pop.last().map_or(f64::NAN, |b| b.phi_hi));
        // the sample-weighted mean normalised drag over populated bins
        let (num, den) =
            pop.iter().fold((0.0, 0.0), |(a, c), b| (a + b.normalised_drag * b.count as f64, c + b.count as f64));
        let _ = writeln!(
            s,
            "filter       {:6.2} d ({:5.2} cells): {} samples, {} bins populated (phi {:.3}-{:.3}), mean normalised drag {:.3}, {} out of range, {} undefined",
            f.width_diameters, f.width_cells, n, pop.len(), lo, hi, num / den, f.out_of_range, f.undefined
        );
    }
    let _ = writeln!(s, "fit          {} bins fitted to h/(1 + a L_c/Delta): {} in the table; left out: {} at a bound (a = 0 or {}, h = {}), {} from two filters only; L_c = {:.3e} m",
        report.fit.len(),
        report.fit.iter().filter(|f| !f.at_bound && f.filters_used >= 3).count(),
        report.fit.iter().filter(|f| f.at_bound).count(),
        fit::A_MAX,
        fit::H_MAX,
        report.fit.iter().filter(|f| !f.at_bound && f.filters_used < 3).count(),
        report.length_scale
    );
    s
}
