//! The seed study's domain-averaged slip against <phi> (docs/seed_study.md, item 1): the
//! resolved runs' slip with its standard error beside the homogeneous-suspension slip of
//! the same law, read from docs/data/seed_study/summary.json (one object per run, written
//! by scripts/seed-study-publish.sh). Runs are grouped by box width, drag law and cell
//! size, so a grid or box study appears as a series of its own.

use super::plot::{Plot, Series, Style};
use std::path::Path;

/// The fields of a summary.json row this plot reads.
#[derive(Clone, Debug, serde::Deserialize)]
pub struct SlipRow {
    pub box_width_d: f64,
    pub phi: f64,
    pub drag_law: String,
    pub cell_d: f64,
    pub slip_over_terminal: f64,
    pub slip_standard_error: f64,
    pub homogeneous_slip_over_terminal: f64,
}

/// One series per (box, law, cell) group of resolved slips, points in <phi> order, and one
/// homogeneous-slip line per drag law.
pub fn slip_series(rows: &[SlipRow]) -> Vec<Series> {
    let mut rows = rows.to_vec();
    rows.sort_by(|a, b| {
        (a.box_width_d, &a.drag_law, a.cell_d, a.phi)
            .partial_cmp(&(b.box_width_d, &b.drag_law, b.cell_d, b.phi))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut series: Vec<Series> = Vec::new();
    let mut laws: Vec<String> = Vec::new();
    for r in &rows {
        let label = format!("{} d box, {}, {} d cells", r.box_width_d, r.drag_law, r.cell_d);
        let colour = series.len();
        match series.iter_mut().find(|s| s.label == label) {
            Some(s) => s.points.push((r.phi, r.slip_over_terminal, r.slip_standard_error)),
            None => series.push(Series {
                label,
                points: vec![(r.phi, r.slip_over_terminal, r.slip_standard_error)],
                style: Style::Points,
                colour,
            }),
        }
        if !laws.contains(&r.drag_law) {
            laws.push(r.drag_law.clone());
        }
    }
    for (k, law) in laws.iter().enumerate() {
        let mut points: Vec<(f64, f64, f64)> = rows
            .iter()
            .filter(|r| &r.drag_law == law)
            .map(|r| (r.phi, r.homogeneous_slip_over_terminal, f64::NAN))
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        points.dedup_by(|a, b| a.0 == b.0);
        series.push(Series {
            label: format!("homogeneous suspension, {law}"),
            points,
            style: Style::Dashed,
            colour: 5 - k.min(5),
        });
    }
    series
}

/// Reads `summary` (a summary.json list) and writes `out`.png and `out`.svg.
pub fn plot_slips(summary: &Path, out: &Path) -> Result<usize, String> {
    let text = std::fs::read_to_string(summary).map_err(|e| format!("{}: {e}", summary.display()))?;
    let rows: Vec<SlipRow> = serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: not a seed-study summary (a list of runs with phi, slip_over_terminal, ...): {e}",
            summary.display()
        )
    })?;
    if rows.is_empty() {
        return Err(format!("{}: no runs", summary.display()));
    }
    let plot = Plot {
        title: "Domain-averaged slip against the mean volume fraction".into(),
        x_label: "<phi>".into(),
        y_label: "slip / u_t (t* 15 to the end; block standard errors)".into(),
        series: slip_series(&rows),
        y_range: Some((0.0, 1.4)),
    };
    plot.write(out)?;
    Ok(rows.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(box_d: f64, phi: f64, law: &str, cell: f64, slip: f64, hom: f64) -> SlipRow {
        SlipRow {
            box_width_d: box_d,
            phi,
            drag_law: law.into(),
            cell_d: cell,
            slip_over_terminal: slip,
            slip_standard_error: 0.01,
            homogeneous_slip_over_terminal: hom,
        }
    }

    /// Three Beetstra runs of one box and grid (given out of order), one on another grid and
    /// one Wen-Yu run: three resolved series, the first in <phi> order, and one homogeneous
    /// line per law with each <phi> once.
    #[test]
    fn runs_are_grouped_by_box_law_and_grid() {
        let rows = [
            row(53.3, 0.10, "beetstra", 3.33, 0.97, 0.45),
            row(53.3, 0.02, "beetstra", 3.33, 1.03, 0.76),
            row(53.3, 0.05, "beetstra", 6.66, 0.99, 0.61),
            row(53.3, 0.05, "beetstra", 3.33, 1.00, 0.61),
            row(53.3, 0.05, "wen-yu", 3.33, 1.23, 0.85),
        ];
        let s = slip_series(&rows);
        let resolved: Vec<&Series> = s.iter().filter(|s| s.style == Style::Points).collect();
        assert_eq!(resolved.len(), 3);
        let xs: Vec<f64> = resolved[0].points.iter().map(|p| p.0).collect();
        assert_eq!(resolved[0].label, "53.3 d box, beetstra, 3.33 d cells");
        assert_eq!(xs, [0.02, 0.05, 0.10]);
        assert_eq!(resolved[0].points[2].1, 0.97);
        let hom: Vec<&Series> = s.iter().filter(|s| s.style == Style::Dashed).collect();
        assert_eq!(hom.len(), 2);
        let beetstra: Vec<(f64, f64)> = hom[0].points.iter().map(|p| (p.0, p.1)).collect();
        assert_eq!(beetstra, [(0.02, 0.76), (0.05, 0.61), (0.10, 0.45)], "each <phi> once, in order");
    }
}
