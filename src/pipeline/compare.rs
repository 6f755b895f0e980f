//! `foamdem compare SCENE`: the scene with the native and with the OpenFOAM gas solver from
//! the same initial state (the same seed places the same particles), reported side by
//! side: the observables over time, field-wise differences at the snapshot times, and the
//! wall time of each. The comparison users run when they choose a solver.

use super::{run, CoupledRunSummary, RunReport, COUPLED_SERIES_COLUMNS};
use crate::io::snapshot::Snapshot;
use crate::scene::{FluidChoice, Scene};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize)]
pub struct CompareRow {
    pub tstar: f64,
    /// domain-averaged slip along -g over u_t
    pub slip_native: f64,
    pub slip_openfoam: f64,
    pub variance_native: f64,
    pub variance_openfoam: f64,
    pub gas_velocity_y_native: f64,
    pub gas_velocity_y_openfoam: f64,
    pub particle_velocity_y_native: f64,
    pub particle_velocity_y_openfoam: f64,
}

/// Relative L2 differences ||a - b|| / ||a|| of one snapshot pair.
#[derive(Clone, Debug, Serialize)]
pub struct FieldDifference {
    pub time_native: f64,
    pub time_openfoam: f64,
    pub void_fraction: f64,
    pub gas_velocity: f64,
    pub pressure: f64,
    pub particle_velocity: f64,
}

/// One series column averaged over the same window of both runs, with block errors.
#[derive(Clone, Debug, Serialize)]
pub struct WindowComparison {
    pub column: String,
    pub from_tstar: f64,
    pub to_tstar: f64,
    pub native: crate::post::series::WindowAverage,
    pub openfoam: crate::post::series::WindowAverage,
    /// openfoam - native
    pub difference: f64,
    /// (openfoam - native) / native
    pub relative_difference: f64,
    /// the difference in units of the combined standard error sqrt(se_a^2 + se_b^2)
    pub combined_errors: f64,
}

/// The window statistics of two runs (`foamdem compare`, or any two run folders): each of
/// `columns` averaged over t* >= `from_tstar` in `blocks` time blocks per run.
pub fn window_comparison(
    native: &Path,
    openfoam: &Path,
    columns: &[&str],
    from_tstar: f64,
    blocks: usize,
) -> Result<Vec<WindowComparison>, String> {
    let a = crate::post::series::window_average(native, columns, from_tstar, blocks)?;
    let b = crate::post::series::window_average(openfoam, columns, from_tstar, blocks)?;
    Ok(a.into_iter()
        .zip(b)
        .map(|(a, b)| {
            let difference = b.mean - a.mean;
            let sigma = (a.standard_error.powi(2) + b.standard_error.powi(2)).sqrt();
            WindowComparison {
                column: a.column.clone(),
                from_tstar,
                to_tstar: a.to_tstar.min(b.to_tstar),
                relative_difference: difference / a.mean,
                combined_errors: difference / sigma,
                difference,
                native: a,
                openfoam: b,
            }
        })
        .collect())
}

/// The columns `foamdem compare` averages over its window.
pub const WINDOW_COLUMNS: [&str; 2] = ["slip_along_gravity_over_terminal", "void_fraction_variance"];

#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    pub native: CoupledRunSummary,
    pub openfoam: CoupledRunSummary,
    pub rows: Vec<CompareRow>,
    pub fields: Vec<FieldDifference>,
    /// max over time of |slip_native - slip_openfoam| / max(|slip_native|), and the same
    /// for the void-fraction variance
    pub max_slip_difference: f64,
    pub max_variance_difference: f64,
    /// the developed-state statistics over the window (default: the second half)
    pub window: Vec<WindowComparison>,
    pub output_directory: PathBuf,
}

fn read_series(path: &Path) -> anyhow::Result<Vec<Vec<f64>>> {
    Ok(crate::io::series::NumericTable::read(path).map_err(anyhow::Error::msg)?.rows)
}

/// Linear interpolation of column `col` of `rows` at time `t` (column 0).
fn at(rows: &[Vec<f64>], t: f64, col: usize) -> f64 {
    match rows.iter().position(|r| r[0] >= t) {
        None => rows.last().map_or(f64::NAN, |r| r[col]),
        Some(0) => rows[0][col],
        Some(k) => {
            let (a, b) = (&rows[k - 1], &rows[k]);
            let w = (t - a[0]) / (b[0] - a[0]);
            a[col] + w * (b[col] - a[col])
        }
    }
}

fn rel_l2(a: impl Iterator<Item = f64>, b: impl Iterator<Item = f64>) -> f64 {
    let (mut d, mut n) = (0.0, 0.0);
    for (x, y) in a.zip(b) {
        d += (x - y) * (x - y);
        n += x * x;
    }
    (d / n.max(f64::MIN_POSITIVE)).sqrt()
}

/// Run `scene` twice, into OUT/native and OUT/openfoam, with snapshots every
/// `snapshot_interval` seconds for the field-wise differences.
/// `window_from_tstar`: where the window statistics start (None: half the run).
pub fn compare(
    scene: &Scene,
    snapshot_interval: f64,
    window_from_tstar: Option<f64>,
    progress: bool,
) -> anyhow::Result<CompareReport> {
    let spec = scene.coupling.as_ref().ok_or_else(|| anyhow::anyhow!("compare needs a coupled scene"))?;
    let openfoam = match &spec.fluid_solver {
        c @ FluidChoice::OpenFoam { .. } => c.clone(),
        FluidChoice::Native => FluidChoice::OpenFoam {
            transport: crate::fluid::openfoam::exchange::Transport::File,
            timeout: 600.0,
            interpolation: Default::default(),
            processes: 1,
        },
    };
    let base = scene.output.directory.clone();
    let mut summaries = Vec::new();
    for (name, choice) in [("native", FluidChoice::Native), ("openfoam", openfoam)] {
        let mut s = scene.clone();
        s.output.directory = base.join(name);
        s.output.snapshot_interval = Some(snapshot_interval);
        s.coupling.as_mut().unwrap().fluid_solver = choice;
        match run(&s, progress)? {
            RunReport::Coupled(c) => summaries.push(c),
            RunReport::Dry(_) => unreachable!("coupled scene"),
        }
    }
    let a = read_series(&base.join("native/series.csv"))?;
    let b = read_series(&base.join("openfoam/series.csv"))?;
    let col = |name: &str| COUPLED_SERIES_COLUMNS.iter().position(|c| *c == name).unwrap();
    let (slip, var, ug, vp) = (
        col("slip_along_gravity_over_terminal"),
        col("void_fraction_variance"),
        col("gas_velocity_y"),
        col("particle_velocity_y"),
    );
    let rows: Vec<CompareRow> = a
        .iter()
        .map(|r| CompareRow {
            tstar: r[1],
            slip_native: r[slip],
            slip_openfoam: at(&b, r[0], slip),
            variance_native: r[var],
            variance_openfoam: at(&b, r[0], var),
            gas_velocity_y_native: r[ug],
            gas_velocity_y_openfoam: at(&b, r[0], ug),
            particle_velocity_y_native: r[vp],
            particle_velocity_y_openfoam: at(&b, r[0], vp),
        })
        .collect();
    let slip_scale = rows.iter().fold(0.0f64, |m, r| m.max(r.slip_native.abs())).max(f64::MIN_POSITIVE);
    let var_scale = rows.iter().fold(0.0f64, |m, r| m.max(r.variance_native.abs())).max(f64::MIN_POSITIVE);
    let max_slip_difference =
        rows.iter().fold(0.0f64, |m, r| m.max((r.slip_native - r.slip_openfoam).abs())) / slip_scale;
    let max_variance_difference =
        rows.iter().fold(0.0f64, |m, r| m.max((r.variance_native - r.variance_openfoam).abs())) / var_scale;
    let mut fields = Vec::new();
    for k in 0.. {
        let name = format!("snapshot_{k:06}.fdsnap");
        let (pa, pb) = (base.join("native").join(&name), base.join("openfoam").join(&name));
        if !pa.exists() || !pb.exists() {
            break;
        }
        let (sa, sb) =
            (Snapshot::read(&pa).map_err(anyhow::Error::msg)?, Snapshot::read(&pb).map_err(anyhow::Error::msg)?);
        let vec3 = |v: &[nalgebra::Vector3<f64>]| v.iter().flat_map(|x| [x.x, x.y, x.z]).collect::<Vec<f64>>();
        // eps as its deviation from 1 (the particle part), else the difference drowns in the mean
        fields.push(FieldDifference {
            time_native: sa.time,
            time_openfoam: sb.time,
            void_fraction: rel_l2(sa.void_fraction.iter().map(|e| 1.0 - e), sb.void_fraction.iter().map(|e| 1.0 - e)),
            gas_velocity: rel_l2(vec3(&sa.gas_velocity).into_iter(), vec3(&sb.gas_velocity).into_iter()),
            pressure: rel_l2(sa.pressure.iter().copied(), sb.pressure.iter().copied()),
            particle_velocity: rel_l2(vec3(&sa.velocity).into_iter(), vec3(&sb.velocity).into_iter()),
        });
    }
    let openfoam = summaries.pop().unwrap();
    let native = summaries.pop().unwrap();
    let from = window_from_tstar.unwrap_or(0.5 * native.simulated_tstar);
    let window = window_comparison(&base.join("native"), &base.join("openfoam"), &WINDOW_COLUMNS, from, 10)
        .map_err(|e| anyhow::anyhow!(e))?;
    let report = CompareReport {
        native,
        openfoam,
        rows,
        fields,
        max_slip_difference,
        max_variance_difference,
        window,
        output_directory: base.clone(),
    };
    let csv = crate::io::series::records_to_csv(&report.rows).map_err(anyhow::Error::msg)?;
    crate::io::atomic::write(&base.join("compare.csv"), &csv)?;
    crate::io::atomic::write(&base.join("compare.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    Ok(report)
}

impl std::fmt::Display for CompareReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (a, b) = (&self.native, &self.openfoam);
        writeln!(
            f,
            "compare: native vs OpenFOAM ({}), {} particles on {:?} cells",
            b.fluid_solver, a.particles, a.cells
        )?;
        writeln!(f, "  {:<38} {:>14} {:>14}", "", "native", "openfoam")?;
        let line =
            |f: &mut std::fmt::Formatter<'_>, k: &str, x: String, y: String| writeln!(f, "  {k:<38} {x:>14} {y:>14}");
        line(f, "wall time (s)", format!("{:.1}", a.wall_seconds), format!("{:.1}", b.wall_seconds))?;
        line(f, "fluid steps", a.fluid_steps.to_string(), b.fluid_steps.to_string())?;
        line(f, "fluid share of the wall time", pct(a), pct(b))?;
        line(
            f,
            "slip / u_t (second half)",
            format!("{:.4}", a.mean_slip_over_terminal),
            format!("{:.4}", b.mean_slip_over_terminal),
        )?;
        line(
            f,
            "eps variance at the end",
            format!("{:.3e}", a.void_fraction_variance_end),
            format!("{:.3e}", b.void_fraction_variance_end),
        )?;
        line(
            f,
            "max momentum drift (of M_p u_t)",
            format!("{:.2e}", a.max_momentum_drift),
            format!("{:.2e}", b.max_momentum_drift),
        )?;
        line(
            f,
            "max continuity error",
            format!("{:.2e}", a.max_continuity_error),
            format!("{:.2e}", b.max_continuity_error),
        )?;
        writeln!(
            f,
            "  slip history: max difference {:.2}% of the largest slip; eps variance {:.2}%",
            100.0 * self.max_slip_difference,
            100.0 * self.max_variance_difference
        )?;
        for w in &self.window {
            writeln!(
                f,
                "  {} over t* {:.2}-{:.2} ({} blocks): native {:.4e} +- {:.1e}, OpenFOAM {:.4e} +- {:.1e}; \
                 difference {:+.2}% = {:+.1} combined standard errors",
                w.column,
                w.from_tstar,
                w.to_tstar,
                w.native.blocks,
                w.native.mean,
                w.native.standard_error,
                w.openfoam.mean,
                w.openfoam.standard_error,
                100.0 * w.relative_difference,
                w.combined_errors
            )?;
        }
        for d in &self.fields {
            writeln!(
                f,
                "  fields at t = {:.4e} s: relative L2 difference eps {:.2e}, u {:.2e}, p_dyn {:.2e}, particle velocity {:.2e}",
                d.time_native, d.void_fraction, d.gas_velocity, d.pressure, d.particle_velocity
            )?;
        }
        write!(f, "  tables in {}/compare.csv and compare.json", self.output_directory.display())
    }
}

fn pct(s: &CoupledRunSummary) -> String {
    let t = &s.timing;
    let total = (t.mapping + t.fluid + t.interpolation_and_drag + t.dem).max(1e-12);
    format!("{:.1}%", 100.0 * t.fluid / total)
}
