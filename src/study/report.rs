//! The study's outputs: study.csv, study.json, study.png/.svg (error against wall time on
//! log-log axes, the Pareto front joined) and a text table.

use super::{describe, Observable, StudyReport, StudyRun};
use crate::post::plot::{Plot, Series, Style};
use std::fmt::Write as _;

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.6e}")).unwrap_or_default()
}

/// study.csv: one row per run, the varied keys as columns after `run` (an empty field is
/// an error that does not exist, such as the reference run's own).
pub fn csv(r: &StudyReport) -> Result<Vec<u8>, String> {
    let mut header = vec!["run".to_string()];
    header.extend(r.variations.iter().map(|v| v.key.clone()));
    header.extend(
        [
            "wall_seconds",
            "simulated_tstar",
            "particles",
            "cells",
            "slip_over_terminal",
            "slip_standard_error",
            "homogeneous_slip_over_terminal",
            "void_fraction_variance",
            "void_fraction_variance_standard_error",
            "slip_error",
            "slip_error_uncertainty",
            "variance_error",
            "variance_error_uncertainty",
            "max_momentum_drift",
            "max_continuity_error",
            "pareto",
        ]
        .map(String::from),
    );
    let e = |x: f64| format!("{x:.6e}");
    let rows: Vec<Vec<String>> = r
        .runs
        .iter()
        .map(|run| {
            let mut row = vec![run.index.to_string()];
            row.extend(run.settings.iter().map(|(_, v)| v.clone()));
            row.extend([
                format!("{:.3}", run.wall_seconds),
                format!("{:.4}", run.simulated_tstar),
                run.particles.to_string(),
                format!("{}x{}x{}", run.cells[0], run.cells[1], run.cells[2]),
                e(run.slip),
                e(run.slip_standard_error),
                e(run.homogeneous_slip),
                e(run.void_fraction_variance),
                e(run.void_fraction_variance_standard_error),
                opt(run.slip_error),
                opt(run.slip_error_uncertainty),
                opt(run.variance_error),
                opt(run.variance_error_uncertainty),
                e(run.max_momentum_drift),
                e(run.max_continuity_error),
                run.pareto.to_string(),
            ]);
            row
        })
        .collect();
    crate::io::series::rows_to_csv(&header, &rows)
}

/// log10 error against log10 wall time for the ranking observable; runs with zero error
/// (the finest run measured against itself) cannot sit on a log axis and are left out.
pub fn plot(r: &StudyReport) -> Plot {
    let o = r.observable;
    let point = |run: &StudyRun| -> Option<(f64, f64, f64)> {
        let e = run.error(o)?;
        (e > 0.0 && run.wall_seconds > 0.0).then(|| (run.wall_seconds.log10(), e.log10(), f64::NAN))
    };
    let all: Vec<_> = r.runs.iter().filter_map(point).collect();
    let mut front: Vec<(f64, f64, f64)> = r.runs.iter().filter(|x| x.pareto).filter_map(point).collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    // the front as a staircase: an error holds until a slower run improves on it
    let mut stairs = Vec::with_capacity(2 * front.len());
    for (k, p) in front.iter().enumerate() {
        if k > 0 {
            stairs.push((p.0, front[k - 1].1, f64::NAN));
        }
        stairs.push(*p);
    }
    // room above the points for the legend (log10 units)
    let (lo, hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let y_range =
        (lo.is_finite() && hi.is_finite()).then_some((lo - 0.1 * (hi - lo) - 0.2, hi + 0.3 * (hi - lo) + 0.5));
    let name = match o {
        Observable::Slip => "slip",
        Observable::VoidFractionVariance => "void-fraction variance",
    };
    Plot {
        title: format!("{}: error of the {name} against wall time", r.scene),
        x_label: "log10 wall time (s)".into(),
        y_label: format!("log10 relative error of the {name}"),
        series: vec![
            Series { label: "runs".into(), points: all, style: Style::Hollow, colour: 0 },
            Series { label: "Pareto front".into(), points: stairs, style: Style::Line, colour: 1 },
            Series { label: String::new(), points: front, style: Style::Points, colour: 1 },
        ],
        y_range,
    }
}

pub fn text(r: &StudyReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "study of {} against {}", r.scene, r.reference);
    let _ = writeln!(
        s,
        "{:>4}  {:<50} {:>10} {:>16} {:>18} {:>20} {:>6}",
        "run", "settings", "wall (s)", "slip / u_t", "relative error", "eps variance", "front"
    );
    for run in &r.runs {
        let err = match (run.slip_error, run.slip_error_uncertainty) {
            (Some(e), Some(u)) => format!("{e:.2e} +- {u:.1e}"),
            (Some(e), None) => format!("{e:.2e}"),
            _ => "-".into(),
        };
        let _ = writeln!(
            s,
            "{:>4}  {:<50} {:>10.2} {:>9.4} +- {:<5.4} {:>18} {:>11.3e} +- {:.1e} {:>6}",
            run.index,
            describe(&run.settings),
            run.wall_seconds,
            run.slip,
            run.slip_standard_error,
            err,
            run.void_fraction_variance,
            run.void_fraction_variance_standard_error,
            if run.pareto { "*" } else { "" }
        );
    }
    if let Some(a) = advice(r) {
        let _ = writeln!(s, "{a}");
    }
    let _ = write!(s, "tables and plot in {}", r.output_directory.display());
    s
}

/// For each front run: below what error it is the cheapest choice.
pub fn advice(r: &StudyReport) -> Option<String> {
    let mut front: Vec<&StudyRun> = r.runs.iter().filter(|x| x.pareto).collect();
    front.sort_by(|a, b| a.wall_seconds.total_cmp(&b.wall_seconds));
    if front.is_empty() {
        return None;
    }
    let mut s = String::from("cheapest setting for a budget (Pareto front, ranking by the error of the ");
    s += match r.observable {
        Observable::Slip => "slip):",
        Observable::VoidFractionVariance => "void-fraction variance):",
    };
    for f in front {
        let _ = write!(
            s,
            "\n  up to {:.1} s: {} (error {})",
            f.wall_seconds,
            describe(&f.settings),
            f.error(r.observable).map(|e| format!("{e:.2e}")).unwrap_or_else(|| "-".into())
        );
    }
    Some(s)
}

impl std::fmt::Display for StudyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&text(self))
    }
}

pub fn write(r: &StudyReport) -> Result<(), String> {
    let dir = &r.output_directory;
    let io = |e: std::io::Error| format!("{}: {e}", dir.display());
    crate::io::atomic::write(&dir.join("study.csv"), &csv(r)?).map_err(io)?;
    let json = serde_json::to_string_pretty(r).map_err(|e| e.to_string())?;
    crate::io::atomic::write(&dir.join("study.json"), json.as_bytes()).map_err(io)?;
    plot(r).write(&dir.join("study"))
}
