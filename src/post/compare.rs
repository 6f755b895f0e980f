//! Filtered statistics of several runs side by side (`foamdem filter-compare`): the binned
//! tables that `foamdem filter` (or a run's in-run accumulation) wrote under RUN/filter/,
//! read back and drawn together, one colour per run, so that runs that differ in one thing
//! (the drag law, the box, the grid) can be compared bin by bin.

use super::plot::{Plot, Series, Style};
use std::path::{Path, PathBuf};

/// One bin of a run's table for one filter size.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ComparedBin {
    pub run: String,
    pub law: String,
    pub filter_cells: f64,
    pub filter_diameters: f64,
    pub phi_mean: f64,
    pub count: u64,
    pub sparse: u8,
    /// filtered slip over the run's terminal velocity
    pub slip_over_terminal: f64,
    pub slip_uncertainty_over_terminal: f64,
    pub normalised_drag: f64,
    pub normalised_drag_uncertainty: f64,
}

#[derive(serde::Deserialize)]
struct CsvBin {
    count: u64,
    sparse: u8,
    phi_mean: f64,
    slip_mean: f64,
    slip_uncertainty: f64,
    normalised_drag: f64,
    normalised_drag_uncertainty: f64,
}

/// The bins of `run`'s tables for the filter sizes `cells` (a size the run has no table
/// for is an error naming the file).
pub fn read_bins(run: &Path, cells: &[usize]) -> Result<Vec<ComparedBin>, String> {
    let dir = run.join("filter");
    let summary_path = dir.join("summary.json");
    let text = std::fs::read_to_string(&summary_path).map_err(|e| format!("{}: {e}", summary_path.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", summary_path.display()))?;
    let field = |key: &str| summary.get(key).ok_or_else(|| format!("{}: no `{key}`", summary_path.display()));
    let law = field("law")?.as_str().unwrap_or("?").to_string();
    let u_t =
        field("terminal_velocity")?.as_f64().ok_or_else(|| format!("{}: terminal_velocity", summary_path.display()))?;
    let filters = field("filters")?.as_array().cloned().unwrap_or_default();
    let name = run.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| run.display().to_string());
    let mut out = Vec::new();
    for &c in cells {
        let width = filters
            .iter()
            .find(|f| f.get("width_cells").and_then(|w| w.as_f64()).is_some_and(|w| (w - c as f64).abs() < 1e-9))
            .and_then(|f| f.get("width_diameters").and_then(|w| w.as_f64()))
            .ok_or_else(|| format!("{}: no filter of {c} cells", summary_path.display()))?;
        let path = dir.join(format!("bins_{c}cells.csv"));
        let mut reader = csv::Reader::from_path(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        for row in reader.deserialize::<CsvBin>() {
            let b = row.map_err(|e| format!("{}: {e}", path.display()))?;
            if b.count == 0 {
                continue;
            }
            out.push(ComparedBin {
                run: name.clone(),
                law: law.clone(),
                filter_cells: c as f64,
                filter_diameters: width,
                phi_mean: b.phi_mean,
                count: b.count,
                sparse: b.sparse,
                slip_over_terminal: b.slip_mean / u_t,
                slip_uncertainty_over_terminal: b.slip_uncertainty / u_t,
                normalised_drag: b.normalised_drag,
                normalised_drag_uncertainty: b.normalised_drag_uncertainty,
            });
        }
    }
    Ok(out)
}

/// Write STEM.csv (every bin of every run), STEM_drag.png/.svg (normalised filtered drag
/// against filtered phi) and STEM_slip.png/.svg (filtered slip over u_t); open symbols
/// are the bins with too few samples.
pub fn write(runs: &[PathBuf], cells: &[usize], stem: &Path) -> Result<Vec<PathBuf>, String> {
    let mut all = Vec::new();
    for r in runs {
        all.extend(read_bins(r, cells)?);
    }
    let csv_path = stem.with_extension("csv");
    let text = crate::io::series::records_to_csv(all.iter().cloned())?;
    crate::io::atomic::write(&csv_path, &text).map_err(|e| format!("{}: {e}", csv_path.display()))?;
    let series = |value: fn(&ComparedBin) -> (f64, f64)| {
        let mut out = Vec::new();
        for (ri, r) in runs.iter().enumerate() {
            let name = r.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            for &c in cells {
                let of = |sparse: u8| {
                    all.iter()
                        .filter(|b| b.run == name && b.filter_cells == c as f64 && b.sparse == sparse)
                        .map(|b| {
                            let (y, e) = value(b);
                            (b.phi_mean, y, e)
                        })
                        .collect::<Vec<_>>()
                };
                let first = all.iter().find(|b| b.run == name && b.filter_cells == c as f64);
                let label =
                    first.map_or(name.clone(), |b| format!("{} ({}), {:.1} d", name, b.law, b.filter_diameters));
                let style =
                    if cells.iter().position(|&x| x == c).unwrap_or(0) == 0 { Style::Points } else { Style::Line };
                out.push(Series { label, points: of(0), style, colour: ri });
                out.push(Series { label: String::new(), points: of(1), style: Style::Hollow, colour: ri });
            }
        }
        out
    };
    let drag = Plot {
        title: "normalised filtered drag".into(),
        x_label: "filtered volume fraction".into(),
        y_label: "filtered drag / microscopic drag at the filtered state".into(),
        series: series(|b| (b.normalised_drag, b.normalised_drag_uncertainty)),
        y_range: Some((0.0, 1.3)),
    };
    let slip = Plot {
        title: "filtered slip".into(),
        x_label: "filtered volume fraction".into(),
        y_label: "filtered slip / u_t".into(),
        series: series(|b| (b.slip_over_terminal, b.slip_uncertainty_over_terminal)),
        y_range: None,
    };
    let mut files = vec![csv_path];
    for (plot, suffix) in [(drag, "drag"), (slip, "slip")] {
        let s = PathBuf::from(format!("{}_{suffix}", stem.display()));
        plot.write(&s)?;
        files.push(s.with_extension("png"));
        files.push(s.with_extension("svg"));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder with a filter/ of one 3-cell table: the bins come back with the slip
    /// over the run's u_t, empty bins left out; a filter size the run lacks is refused
    /// naming the file; the CSV holds one row per bin of every run.
    #[test]
    fn tables_of_two_runs_read_back_and_combine() {
        let dir = tempfile::tempdir().unwrap();
        let run = |name: &str, law: &str, u_t: f64| {
            let f = dir.path().join(name).join("filter");
            std::fs::create_dir_all(&f).unwrap();
            let summary = format!(
                r#"{{"law": "{law}", "terminal_velocity": {u_t}, "filters": [{{"width_cells": 3.0, "width_diameters": 9.99}}]}}"#
            );
            std::fs::write(f.join("summary.json"), summary).unwrap();
            std::fs::write(
                f.join("bins_3cells.csv"),
                "phi_lo,phi_hi,count,sparse,phi_mean,slip_mean,slip_std,slip_uncertainty,filtered_beta,normalised_drag,\
                 normalised_drag_uncertainty,mean_ratio,ratio_std,published_radl_sundaresan\n\
                 0.0,0.1,10,1,0.05,0.4,0.1,0.02,1e4,0.9,0.05,0.9,0.1,0.95\n\
                 0.1,0.2,0,1,0,0,0,0,0,0,0,0,0,0.9\n\
                 0.2,0.3,500,0,0.25,0.2,0.1,0.01,1e5,0.5,0.02,0.5,0.1,0.6\n",
            )
            .unwrap();
            dir.path().join(name)
        };
        let (a, b) = (run("a", "beetstra", 0.2), run("b", "wen-yu", 0.25));
        let bins = read_bins(&a, &[3]).unwrap();
        assert_eq!(bins.len(), 2, "the empty bin is left out");
        assert_eq!((bins[0].slip_over_terminal, bins[0].slip_uncertainty_over_terminal), (0.4 / 0.2, 0.02 / 0.2));
        assert_eq!((bins[1].phi_mean, bins[1].normalised_drag, bins[1].sparse), (0.25, 0.5, 0));
        assert_eq!((bins[0].law.as_str(), bins[0].filter_diameters), ("beetstra", 9.99));
        let err = read_bins(&a, &[5]).unwrap_err();
        assert!(err.contains("no filter of 5 cells") && err.contains("summary.json"), "{err}");
        let stem = dir.path().join("out").join("cmp");
        let files = write(&[a, b], &[3], &stem).unwrap();
        assert_eq!(files.len(), 5);
        let text = std::fs::read_to_string(stem.with_extension("csv")).unwrap();
        let rows: Vec<&str> = text.lines().skip(1).collect();
        assert_eq!(rows.len(), 4);
        assert!(rows[2].starts_with("b,wen-yu,3.0,9.99,0.05,10,1,1.6,"), "{}", rows[2]);
    }
}
