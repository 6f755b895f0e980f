//! Time averages of a coupled run's `series.csv` over a window of t*, with standard errors
//! from contiguous time blocks: `foamdem average RUN_DIR --from-tstar T`. This is how the
//! domain-averaged slip of a run in progress (or of one whose development time differs
//! from the second-half default of the run summary) is reported. `--plot STEM` draws the
//! column against t* for one or several runs, each with its window mean.

use std::path::Path;

/// Mean and block standard error of one column over the rows with t* >= from.
#[derive(Clone, Debug, serde::Serialize)]
pub struct WindowAverage {
    pub column: String,
    pub from_tstar: f64,
    pub to_tstar: f64,
    pub rows: usize,
    pub blocks: usize,
    pub mean: f64,
    /// NaN with fewer than two blocks
    pub standard_error: f64,
}

/// The t* column and `columns` of `dir/series.csv`, for the rows with t* >= `from_tstar`.
fn read_columns(dir: &Path, columns: &[&str], from_tstar: f64) -> Result<(Vec<f64>, Vec<Vec<f64>>), String> {
    let path = dir.join("series.csv");
    let table = crate::io::series::NumericTable::read(&path)?;
    let t_col = table.column("tstar", &path)?;
    let wanted: Vec<usize> = columns.iter().map(|c| table.column(c, &path)).collect::<Result<_, _>>()?;
    let mut t = Vec::new();
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); wanted.len()];
    for row in table.rows.iter().filter(|r| r[t_col] >= from_tstar) {
        t.push(row[t_col]);
        for (v, &c) in values.iter_mut().zip(&wanted) {
            v.push(row[c]);
        }
    }
    Ok((t, values))
}

/// Average `columns` of `dir/series.csv` over t* >= `from_tstar` in `blocks` blocks.
pub fn window_average(
    dir: &Path,
    columns: &[&str],
    from_tstar: f64,
    blocks: usize,
) -> Result<Vec<WindowAverage>, String> {
    let (t, values) = read_columns(dir, columns, from_tstar)?;
    if t.is_empty() {
        let (all, _) = read_columns(dir, &[], f64::NEG_INFINITY)?;
        let end = all.last().copied().unwrap_or(0.0);
        return Err(format!(
            "{}: no rows at t* >= {from_tstar}: the run reaches t* = {end:.3}; average a later part of it with \
             --from-tstar {:.3} (its second half), or extend the run (foamdem run --resume DIR --set \
             time.duration_tstar=...)",
            dir.join("series.csv").display(),
            end / 2.0
        ));
    }
    let blocks = blocks.clamp(1, t.len());
    Ok(columns
        .iter()
        .zip(&values)
        .map(|(name, v)| {
            let (mean, standard_error) = crate::util::block_mean(v, blocks);
            WindowAverage {
                column: name.to_string(),
                from_tstar,
                to_tstar: t[t.len() - 1],
                rows: v.len(),
                blocks,
                mean,
                standard_error,
            }
        })
        .collect())
}

/// (t*, value) of every row of `column` in `dir/series.csv`.
pub fn column_history(dir: &Path, column: &str) -> Result<Vec<(f64, f64)>, String> {
    let (t, mut values) = read_columns(dir, &[column], f64::NEG_INFINITY)?;
    Ok(t.into_iter().zip(values.remove(0)).collect())
}

/// `column` against t* for each run (a line each, labelled by the run folder), and each
/// run's window mean as a dashed line over its window; writes STEM.png and STEM.svg.
pub fn plot_runs(runs: &[(&Path, &WindowAverage)], stem: &Path) -> Result<(), String> {
    use super::plot::{Plot, Series, Style};
    let column = runs.first().map(|r| r.1.column.clone()).unwrap_or_default();
    let mut plot = Plot {
        title: format!("{column} against t*: each run and its window mean +- block error"),
        x_label: "t* = t g / u_t".into(),
        y_label: column.clone(),
        series: Vec::new(),
        y_range: None,
    };
    for (k, (dir, avg)) in runs.iter().enumerate() {
        let name =
            dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| dir.display().to_string());
        let points = column_history(dir, &column)?.into_iter().map(|(t, v)| (t, v, f64::NAN)).collect();
        plot.series.push(Series { label: name.clone(), points, style: Style::Line, colour: k });
        plot.series.push(Series {
            label: format!(
                "{name}: {:.3} +- {:.3} (t* {:.1}-{:.1})",
                avg.mean, avg.standard_error, avg.from_tstar, avg.to_tstar
            ),
            points: vec![(avg.from_tstar, avg.mean, f64::NAN), (avg.to_tstar, avg.mean, f64::NAN)],
            style: Style::Dashed,
            colour: k,
        });
    }
    plot.write(stem)
}

#[cfg(test)]
mod tests {
    #[test]
    fn window_average_by_hand() {
        let dir = tempfile::tempdir().unwrap();
        // t* 0..7, values 10 x t*: the window t* >= 4 holds 40, 50, 60, 70 -> mean 55;
        // two blocks (45, 65): standard error sqrt((10^2 + 10^2) / 2) = 10
        let mut s = String::from("time,tstar,x\n");
        for k in 0..8 {
            s += &format!("{},{},{}\n", k as f64 * 0.1, k as f64, 10.0 * k as f64);
        }
        std::fs::write(dir.path().join("series.csv"), s).unwrap();
        let a = super::window_average(dir.path(), &["x"], 4.0, 2).unwrap();
        assert_eq!(a[0].rows, 4);
        assert!((a[0].mean - 55.0).abs() < 1e-12 && (a[0].standard_error - 10.0).abs() < 1e-12, "{a:?}");
        assert!(super::window_average(dir.path(), &["y"], 0.0, 2).unwrap_err().contains("no column `y`"));
        assert!(super::window_average(dir.path(), &["x"], 9.0, 2).unwrap_err().contains("no rows"));
        let h = super::column_history(dir.path(), "x").unwrap();
        assert_eq!(h.len(), 8);
        assert_eq!(h[3], (3.0, 30.0));
        let stem = dir.path().join("plot");
        super::plot_runs(&[(dir.path(), &a[0])], &stem).unwrap();
        assert!(stem.with_extension("png").metadata().unwrap().len() > 1000);
    }
}
