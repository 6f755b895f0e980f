//! The filtered statistics of several runs pooled bin by bin (`foamdem filter-pool`): the
//! master curve of the seed study. Each run's table (RUN/filter/summary.json, written by
//! `foamdem filter` or by the run's in-run accumulation) holds per bin its sample count
//! and estimators; the sums behind them are recovered exactly (count x mean, filtered beta
//! x summed slip, ...), added over the runs and turned back into estimators, so a pooled
//! bin is the one a single run holding every run's samples would report. Filters are
//! matched by their width in particle diameters, so runs on different grids pool.
//!
//! Uncertainties: the runs are independent, and each run's block standard error is kept;
//! the pooled ratio sum F / sum F_micro = sum_r M_r R_r / sum_r M_r has the standard error
//! sqrt(sum_r (M_r s_r)^2) / sum_r M_r (M_r a run's summed microscopic force, s_r its error),
//! and the pooled slip likewise with the counts as weights. Pooling runs of different <phi>
//! assumes what the master curve asserts: the normalised filtered drag depends on the
//! filtered volume fraction and the filter width, not on the domain's mean.

use super::fit::{self, BinFit};
use super::plot::Style;
use super::report::{correction_series, drag_and_slip_plots, published_label, push_bins, BinRow};
use super::statistics::BinSums;
use super::{BinResult, FilterResult};
use crate::drag::filtered::{RadlSundaresan, RadlSundaresanCoefficients, RadlSundaresanVariant};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Filters of two runs are the same when their widths differ by less than this (d).
const SAME_WIDTH_D: f64 = 0.05;

#[derive(Deserialize)]
struct RunSummary {
    law: String,
    mean_volume_fraction: f64,
    length_scale: f64,
    terminal_velocity: f64,
    filters: Vec<RunFilter>,
}

#[derive(Deserialize)]
struct RunFilter {
    width: f64,
    width_diameters: f64,
    bins: Vec<RunBin>,
}

/// A bin as a run wrote it; JSON writes NaN as null, hence the options.
#[derive(Deserialize)]
struct RunBin {
    phi_lo: f64,
    phi_hi: f64,
    count: u64,
    phi_mean: Option<f64>,
    slip_mean: Option<f64>,
    slip_std: Option<f64>,
    slip_uncertainty: Option<f64>,
    filtered_beta: Option<f64>,
    normalised_drag: Option<f64>,
    normalised_drag_uncertainty: Option<f64>,
    mean_ratio: Option<f64>,
    ratio_std: Option<f64>,
}

/// The sums behind one run's bin, and its errors with their weights.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Sums {
    sums: BinSums,
    /// sum of (count x slip error)^2 and of (micro force x drag error)^2
    slip_var: f64,
    drag_var: f64,
}

impl Sums {
    /// None when the bin is empty or its estimators cannot give the sums back (a zero or
    /// undefined slip or drag).
    fn of(b: &RunBin) -> Option<Self> {
        if b.count == 0 {
            return None;
        }
        let v = |x: Option<f64>| x.filter(|x| x.is_finite());
        let n = b.count as f64;
        let (phi, slip, beta, drag) = (v(b.phi_mean)?, v(b.slip_mean)?, v(b.filtered_beta)?, v(b.normalised_drag)?);
        let (slip_std, ratio, ratio_std) = (v(b.slip_std)?, v(b.mean_ratio)?, v(b.ratio_std)?);
        let force = beta * slip * n;
        let micro_force = force / drag;
        if !micro_force.is_finite() {
            return None;
        }
        // an error a run could not estimate (too few blocks) stays undefined in the pool
        let (slip_err, drag_err) =
            (b.slip_uncertainty.unwrap_or(f64::NAN), b.normalised_drag_uncertainty.unwrap_or(f64::NAN));
        let sums = BinSums {
            count: b.count,
            phi: phi * n,
            slip: slip * n,
            slip_sq: (slip_std * slip_std + slip * slip) * n,
            force,
            micro_force,
            ratio: ratio * n,
            ratio_sq: (ratio_std * ratio_std + ratio * ratio) * n,
        };
        Some(Self { sums, slip_var: (n * slip_err).powi(2), drag_var: (micro_force * drag_err).powi(2) })
    }

    fn add(&mut self, o: &Self) {
        self.sums.merge(&o.sums);
        self.slip_var += o.slip_var;
        self.drag_var += o.drag_var;
    }

    fn result(&self, lo: f64, hi: f64, min_samples: u64) -> BinResult {
        let t = &self.sums;
        let n = t.count as f64;
        let (slip_mean, ratio_mean) = (t.slip / n, t.ratio / n);
        BinResult {
            phi_lo: lo,
            phi_hi: hi,
            count: t.count,
            sparse: t.count < min_samples,
            phi_mean: t.phi / n,
            slip_mean,
            slip_std: (t.slip_sq / n - slip_mean * slip_mean).max(0.0).sqrt(),
            slip_uncertainty: self.slip_var.sqrt() / n,
            filtered_beta: t.force / t.slip,
            normalised_drag: t.force / t.micro_force,
            normalised_drag_uncertainty: self.drag_var.sqrt() / t.micro_force,
            mean_ratio: ratio_mean,
            ratio_std: (t.ratio_sq / n - ratio_mean * ratio_mean).max(0.0).sqrt(),
        }
    }
}

/// One run that went into the pool.
#[derive(Clone, Debug, Serialize)]
pub struct PooledRun {
    pub run_dir: String,
    pub mean_volume_fraction: f64,
    pub law: String,
    /// its populated bins, over the filters pooled
    pub bins: usize,
    /// populated bins left out: their estimators did not give the sums back, or their
    /// normalised drag's error was above the limit asked for
    pub bins_left_out: usize,
}

/// One filter width, pooled.
#[derive(Clone, Debug, Serialize)]
pub struct PooledFilter {
    pub width_diameters: f64,
    /// the filtered phi above the dip where the normalised drag climbs back through 1
    /// (linear between the two bins around it); None if it does not within the data
    pub critical_phi: Option<f64>,
    #[serde(flatten)]
    pub result: FilterResult,
}

#[derive(Clone, Debug, Serialize)]
pub struct PoolReport {
    pub law: String,
    pub length_scale: f64,
    pub terminal_velocity: f64,
    /// a run's bins with a larger normalised-drag error were left out (None: none were)
    pub max_error: Option<f64>,
    pub runs: Vec<PooledRun>,
    pub filters: Vec<PooledFilter>,
    pub fit: Vec<BinFit>,
    /// the fit as `fluid.filtered_coefficients` reads it
    pub fitted_coefficients: Option<RadlSundaresanCoefficients>,
}

/// Pool the runs' tables for the filter widths (d) they share, or those of `widths`; a
/// run's bin whose normalised drag has a standard error above `max_error`, or none that is
/// known, is left out (and counted in its `bins_left_out`).
pub fn pool(
    runs: &[PathBuf],
    widths: Option<&[f64]>,
    min_samples: u64,
    max_error: Option<f64>,
) -> Result<PoolReport, String> {
    if runs.len() < 2 {
        return Err("filter-pool: give at least two run folders".into());
    }
    if let Some(m) = max_error.filter(|m| m.is_nan() || *m <= 0.0) {
        return Err(format!("filter-pool --max-error {m}: must be a standard error > 0"));
    }
    let mut read = Vec::new();
    for r in runs {
        let path = r.join("filter").join("summary.json");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let s: RunSummary = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        read.push((path, s));
    }
    let (first_path, first) = &read[0];
    for (path, s) in &read[1..] {
        if s.law != first.law {
            return Err(format!(
                "{}: normalised by the {} law, {} by {}: pool runs of one law",
                path.display(),
                s.law,
                first_path.display(),
                first.law
            ));
        }
        if (s.length_scale / first.length_scale - 1.0).abs() > 1e-9 {
            return Err(format!(
                "{}: length scale {:e} m, {} has {:e} m: the runs' particles or gas differ",
                path.display(),
                s.length_scale,
                first_path.display(),
                first.length_scale
            ));
        }
    }
    let has = |s: &RunSummary, w: f64| s.filters.iter().position(|f| (f.width_diameters - w).abs() < SAME_WIDTH_D);
    let wanted: Vec<f64> = match widths {
        Some(w) => w.to_vec(),
        None => first
            .filters
            .iter()
            .map(|f| f.width_diameters)
            .filter(|&w| read.iter().all(|(_, s)| has(s, w).is_some()))
            .collect(),
    };
    if wanted.is_empty() {
        return Err("filter-pool: the runs share no filter width".into());
    }
    let mut runs_out: Vec<PooledRun> = read
        .iter()
        .zip(runs)
        .map(|((_, s), r)| PooledRun {
            run_dir: r.display().to_string(),
            mean_volume_fraction: s.mean_volume_fraction,
            law: s.law.clone(),
            bins: 0,
            bins_left_out: 0,
        })
        .collect();
    let mut filters = Vec::new();
    for &w in &wanted {
        let mut pooled: Option<Vec<(f64, f64, Sums)>> = None;
        let mut width = f64::NAN;
        for (ri, (path, s)) in read.iter().enumerate() {
            let f = &s.filters[has(s, w).ok_or_else(|| {
                let there: Vec<String> = s.filters.iter().map(|f| format!("{:.1}", f.width_diameters)).collect();
                format!("{}: no filter {w:.1} d wide (it has {} d)", path.display(), there.join(", "))
            })?];
            width = f.width;
            let bins =
                pooled.get_or_insert_with(|| f.bins.iter().map(|b| (b.phi_lo, b.phi_hi, Sums::default())).collect());
            if bins.len() != f.bins.len()
                || bins
                    .iter()
                    .zip(&f.bins)
                    .any(|(p, b)| (p.0 - b.phi_lo).abs() > 1e-12 || (p.1 - b.phi_hi).abs() > 1e-12)
            {
                return Err(format!(
                    "{}: its volume-fraction bins differ from {}'s",
                    path.display(),
                    first_path.display()
                ));
            }
            for (p, b) in bins.iter_mut().zip(&f.bins) {
                if b.count == 0 {
                    continue;
                }
                runs_out[ri].bins += 1;
                // an error that is not known (too few blocks: NaN, or none) is not below
                // the limit either
                let too_uncertain = max_error.is_some_and(|m| !b.normalised_drag_uncertainty.is_some_and(|e| e <= m));
                match Sums::of(b).filter(|_| !too_uncertain) {
                    Some(sums) => p.2.add(&sums),
                    None => runs_out[ri].bins_left_out += 1,
                }
            }
        }
        let bins: Vec<BinResult> = pooled
            .unwrap_or_default()
            .iter()
            .map(|(lo, hi, s)| if s.sums.count > 0 { s.result(*lo, *hi, min_samples) } else { empty_bin(*lo, *hi) })
            .collect();
        let result =
            FilterResult { width, width_cells: f64::NAN, width_diameters: w, out_of_range: 0, undefined: 0, bins };
        filters.push(PooledFilter { width_diameters: w, critical_phi: critical_phi(&result.bins), result });
    }
    let results: Vec<FilterResult> = filters.iter().map(|f| f.result.clone()).collect();
    let fits = super::report::fit_bins(&results, first.length_scale);
    let reliable: Vec<BinFit> = fits.iter().filter(|f| !f.at_bound && f.filters_used >= 3).cloned().collect();
    let phis: Vec<String> = runs_out.iter().map(|r| format!("{:.3}", r.mean_volume_fraction)).collect();
    let fitted = fit::coefficients(
        &reliable,
        format!("foamdem filter-pool: {} runs at <phi> = {}, {} law", runs_out.len(), phis.join(", "), first.law),
    );
    Ok(PoolReport {
        law: first.law.clone(),
        length_scale: first.length_scale,
        terminal_velocity: first.terminal_velocity,
        max_error,
        runs: runs_out,
        filters,
        fit: fits,
        fitted_coefficients: fitted,
    })
}

fn empty_bin(lo: f64, hi: f64) -> BinResult {
    BinResult {
        phi_lo: lo,
        phi_hi: hi,
        count: 0,
        sparse: true,
        phi_mean: f64::NAN,
        slip_mean: f64::NAN,
        slip_std: f64::NAN,
        slip_uncertainty: f64::NAN,
        filtered_beta: f64::NAN,
        normalised_drag: f64::NAN,
        normalised_drag_uncertainty: f64::NAN,
        mean_ratio: f64::NAN,
        ratio_std: f64::NAN,
    }
}

/// The critical phi looks only at bins whose normalised drag is known to this (its
/// standard error): a wide filter's few samples at the edges of its range scatter by more
/// than the dip is deep.
pub const CRITICAL_MAX_ERROR: f64 = 0.05;

/// Past the lowest normalised drag of the populated bins known to [`CRITICAL_MAX_ERROR`],
/// the first rise through 1 among them, interpolated linearly between the two bins around it.
fn critical_phi(bins: &[BinResult]) -> Option<f64> {
    let dense: Vec<&BinResult> = bins
        .iter()
        .filter(|b| !b.sparse && b.normalised_drag.is_finite() && b.normalised_drag_uncertainty <= CRITICAL_MAX_ERROR)
        .collect();
    let low = (0..dense.len()).min_by(|&i, &j| dense[i].normalised_drag.total_cmp(&dense[j].normalised_drag))?;
    dense[low..].windows(2).find(|w| w[0].normalised_drag < 1.0 && w[1].normalised_drag >= 1.0).map(|w| {
        let (a, b) = (w[0], w[1]);
        a.phi_mean + (1.0 - a.normalised_drag) / (b.normalised_drag - a.normalised_drag) * (b.phi_mean - a.phi_mean)
    })
}

/// The filter's part of its file names: its width in diameters (`bins_10d.csv`).
fn label(width_diameters: f64) -> String {
    let n = format!("{width_diameters:.1}");
    format!("{}d", n.trim_end_matches('0').trim_end_matches('.'))
}

/// Writes summary.json (which runs were pooled, every bin, the critical phi per filter),
/// bins_<W>d.csv, fit.csv, fitted_radl_sundaresan.json and drag.{png,svg} and
/// slip.{png,svg} into `out`; returns the files written.
pub fn write(report: &PoolReport, out: &Path) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let io = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
    let mut files = Vec::new();
    let summary = out.join("summary.json");
    let json = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    crate::io::atomic::write(&summary, json.as_bytes()).map_err(|e| io(&summary, e))?;
    files.push(summary);
    let curve = |f: &PooledFilter, c: Option<&RadlSundaresanCoefficients>| {
        c.map(|c| {
            let diameter = f.result.width / f.width_diameters;
            let mut rs = RadlSundaresan::new(c.clone(), diameter, 1.0, f.result.width);
            rs.length_scale = report.length_scale;
            rs
        })
    };
    let published = RadlSundaresanCoefficients::published(RadlSundaresanVariant::Continuous);
    for f in &report.filters {
        let (fitted, publ) = (curve(f, report.fitted_coefficients.as_ref()), curve(f, Some(&published)).unwrap());
        let rows = f.result.bins.iter().map(|b| {
            let phi = if b.phi_mean.is_finite() { b.phi_mean } else { 0.5 * (b.phi_lo + b.phi_hi) };
            let fit = fitted.as_ref().map_or(f64::NAN, |r| 1.0 - r.h_total(phi));
            BinRow::new(b, Some(fit), 1.0 - publ.h_total(phi))
        });
        let t = crate::io::series::records_to_csv(rows)?;
        let p = out.join(format!("bins_{}.csv", label(f.width_diameters)));
        crate::io::atomic::write(&p, &t).map_err(|e| io(&p, e))?;
        files.push(p);
    }
    let t = crate::io::series::records_to_csv(report.fit.iter().cloned())?;
    let p = out.join("fit.csv");
    crate::io::atomic::write(&p, &t).map_err(|e| io(&p, e))?;
    files.push(p);
    if let Some(c) = &report.fitted_coefficients {
        let p = out.join("fitted_radl_sundaresan.json");
        let j = serde_json::to_string_pretty(c).map_err(|e| e.to_string())?;
        crate::io::atomic::write(&p, j.as_bytes()).map_err(|e| io(&p, e))?;
        files.push(p);
    }
    let phis: Vec<String> = report.runs.iter().map(|r| format!("{:.2}", r.mean_volume_fraction)).collect();
    let (mut drag, mut slip) = drag_and_slip_plots(
        format!("Pooled filtered drag, {} runs (<phi> {})", report.runs.len(), phis.join(", ")),
        "Pooled filtered slip along -g",
        &report.law,
    );
    let ut = report.terminal_velocity;
    for (c, f) in report.filters.iter().enumerate() {
        push_bins(&mut drag, &mut slip, &f.result.bins, format!("{:.1} d", f.width_diameters), c, ut);
        if let Some(rs) = curve(f, report.fitted_coefficients.as_ref()) {
            let label = if c == 0 { "fit (line)".into() } else { String::new() };
            drag.series.push(correction_series(&rs, label, Style::Line, c));
        }
        let rs = curve(f, Some(&published)).unwrap();
        drag.series.push(correction_series(&rs, published_label(c), Style::Dashed, c));
    }
    for (plot, stem) in [(&drag, "drag"), (&slip, "slip")] {
        plot.write(&out.join(stem))?;
        files.push(out.join(format!("{stem}.png")));
        files.push(out.join(format!("{stem}.svg")));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bin(count: u64, phi: f64, slip: f64, force: f64, micro: f64, slip_err: f64, drag_err: f64) -> serde_json::Value {
        let n = count as f64;
        serde_json::json!({
            "phi_lo": 0.0, "phi_hi": 0.1, "count": count, "phi_mean": phi, "slip_mean": slip / n,
            "slip_std": 0.0, "slip_uncertainty": slip_err, "filtered_beta": force / slip,
            "normalised_drag": force / micro, "normalised_drag_uncertainty": drag_err,
            "mean_ratio": force / micro, "ratio_std": 0.0,
        })
    }

    fn run(dir: &Path, name: &str, phi: f64, bins: Vec<serde_json::Value>, width_d: f64) -> PathBuf {
        let r = dir.join(name);
        std::fs::create_dir_all(r.join("filter")).unwrap();
        let s = serde_json::json!({
            "law": "beetstra", "mean_volume_fraction": phi, "length_scale": 1e-3, "terminal_velocity": 0.232,
            "filters": [{"width": width_d * 75e-6, "width_diameters": width_d, "bins": bins}],
        });
        std::fs::write(r.join("filter/summary.json"), s.to_string()).unwrap();
        r
    }

    /// Two runs' bins pooled by hand. Run A: 100 samples, phi_mean 0.04, summed slip 20
    /// m/s, summed force 50, summed microscopic force 200 (normalised drag 0.25, error
    /// 0.02); run B: 300 samples, phi_mean 0.06, slip 90, force 240, micro force 300 (0.8,
    /// error 0.01). Pooled: phi (4 + 18)/400 = 0.055; slip 110/400 = 0.275 m/s; normalised
    /// drag (50 + 240)/(200 + 300) = 0.58 (the count-weighted mean of 0.25 and 0.8 would be
    /// 0.6625); its error sqrt((200 x 0.02)^2 + (300 x 0.01)^2)/500 = 5/500 = 0.01; the
    /// filtered beta 290/110. A run of another law, or one without the filter, is refused.
    #[test]
    fn two_runs_pool_as_their_summed_samples() {
        let dir = tempfile::tempdir().unwrap();
        let a = run(dir.path(), "a", 0.05, vec![bin(100, 0.04, 20.0, 50.0, 200.0, 0.001, 0.02)], 10.0);
        let b = run(dir.path(), "b", 0.10, vec![bin(300, 0.06, 90.0, 240.0, 300.0, 0.002, 0.01)], 10.02);
        let r = pool(&[a.clone(), b.clone()], None, 100, None).unwrap();
        let p = &r.filters[0].result.bins[0];
        approx::assert_relative_eq!(p.phi_mean, 0.055, max_relative = 1e-14);
        approx::assert_relative_eq!(p.slip_mean, 0.275, max_relative = 1e-14);
        approx::assert_relative_eq!(p.normalised_drag, 0.58, max_relative = 1e-14);
        approx::assert_relative_eq!(p.normalised_drag_uncertainty, 0.01, max_relative = 1e-12);
        approx::assert_relative_eq!(p.filtered_beta, 290.0 / 110.0, max_relative = 1e-14);
        // (100 x 0.001)^2 + (300 x 0.002)^2 = 0.37: sqrt / 400
        approx::assert_relative_eq!(p.slip_uncertainty, 0.37f64.sqrt() / 400.0, max_relative = 1e-12);
        assert_eq!((p.count, r.runs[0].bins, r.runs[1].bins), (400, 1, 1));
        let c = run(dir.path(), "c", 0.1, vec![bin(10, 0.05, 1.0, 1.0, 1.0, 0.0, 0.0)], 16.7);
        let e = pool(&[a.clone(), c], None, 100, None).unwrap_err();
        assert!(e.contains("share no filter width"), "{e}");
        let e = pool(&[a.clone(), b.clone()], Some(&[16.7]), 100, None).unwrap_err();
        assert!(e.contains("no filter 16.7 d wide"), "{e}");
        // with an error limit of 0.015 run A's bin (error 0.02) is left out: B's 0.8 alone
        let r = pool(&[a, b.clone()], None, 100, Some(0.015)).unwrap();
        let p = &r.filters[0].result.bins[0];
        approx::assert_relative_eq!(p.normalised_drag, 0.8, max_relative = 1e-14);
        assert_eq!((p.count, r.runs[0].bins_left_out, r.runs[1].bins_left_out), (300, 1, 0));
        // a bin whose error is unknown (NaN in the table: too few blocks) is left out too,
        // and the pooled error stays known
        let mut unknown = bin(17, 0.05, 5.0, 60.0, 20.0, 0.001, 0.0);
        unknown["normalised_drag_uncertainty"] = serde_json::Value::Null;
        let d = run(dir.path(), "d", 0.05, vec![unknown], 10.0);
        let r = pool(&[d.clone(), b.clone()], None, 100, Some(0.015)).unwrap();
        let p = &r.filters[0].result.bins[0];
        assert_eq!((p.count, r.runs[0].bins_left_out), (300, 1));
        assert!(p.normalised_drag_uncertainty.is_finite());
        let r = pool(&[d, b], None, 100, None).unwrap();
        assert_eq!(r.filters[0].result.bins[0].count, 317, "kept without a limit");
    }

    /// The critical phi: normalised drag 1.05, 0.6, 0.8, 0.95, 1.15 at phi 0.01-0.05 rises
    /// through 1 between 0.04 (0.95) and 0.05 (1.15): 0.04 + 0.05/0.2 x 0.01 = 0.0425; the
    /// first bin above 1 (before the dip) does not count, nor does a bin whose error is
    /// above CRITICAL_MAX_ERROR (a noisy 0.3 among them moves nothing).
    #[test]
    fn critical_phi_is_the_rise_after_the_dip() {
        let bin = |k: usize, d: f64, err: f64| BinResult {
            phi_mean: 0.01 * (k + 1) as f64,
            normalised_drag: d,
            normalised_drag_uncertainty: err,
            sparse: false,
            ..empty_bin(0.0, 0.1)
        };
        let mut bins: Vec<BinResult> =
            [1.05, 0.6, 0.8, 0.95, 1.15].iter().enumerate().map(|(k, &d)| bin(k, d, 0.01)).collect();
        approx::assert_relative_eq!(critical_phi(&bins).unwrap(), 0.0425, max_relative = 1e-12);
        assert_eq!(critical_phi(&bins[..4]), None);
        bins.insert(3, bin(2, 0.3, 0.2));
        approx::assert_relative_eq!(critical_phi(&bins).unwrap(), 0.0425, max_relative = 1e-12);
    }
}
