//! `foamdem study`: one coupled scene over a grid of parameter values. Each run's wall time
//! and the error of its observables (the domain-averaged slip, the void-fraction variance)
//! against a reference (the drag law's homogeneous-suspension force balance, the finest run
//! of the study, or values from a file); the Pareto front of error against wall time tells
//! which setting buys the most accuracy for a given budget.
//!
//! The plan is checked whole before the first run starts (every combination must make a
//! valid coupled scene), each finished run is recorded in its folder so that a study
//! started again skips what it already has, and the table is rewritten after every run.

pub mod report;

use crate::pipeline::{CoupledRunSummary, RunReport};
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One `--vary key.path=V1,V2,...`: the values in the order given (coarse to fine).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Variation {
    pub key: String,
    pub values: Vec<String>,
}

impl Variation {
    /// Commas inside brackets or quotes belong to the value (`coupling.cells=[4,16,4],[8,32,8]`).
    pub fn parse(spec: &str) -> Result<Self, String> {
        let (key, list) =
            spec.split_once('=').ok_or_else(|| format!("--vary {spec:?}: expected key.path=V1,V2,..."))?;
        let key = key.trim().to_string();
        if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
            return Err(format!("--vary {spec:?}: empty key in path"));
        }
        let mut values = Vec::new();
        let (mut depth, mut quoted, mut current) = (0i32, false, String::new());
        for ch in list.chars() {
            match ch {
                '"' => quoted = !quoted,
                '[' | '{' if !quoted => depth += 1,
                ']' | '}' if !quoted => depth -= 1,
                ',' if !quoted && depth == 0 => {
                    values.push(std::mem::take(&mut current).trim().to_string());
                    continue;
                }
                _ => {}
            }
            current.push(ch);
        }
        values.push(current.trim().to_string());
        if depth != 0 || quoted {
            return Err(format!("--vary {spec:?}: unbalanced brackets or quotes"));
        }
        if let Some(i) = values.iter().position(|v| v.is_empty()) {
            return Err(format!("--vary {spec:?}: value {} is empty", i + 1));
        }
        Ok(Variation { key, values })
    }
}

/// What each run is measured against.
#[derive(Clone, Debug, PartialEq)]
pub enum Reference {
    /// the force-balance slip of a homogeneous suspension at the run's mean volume fraction
    /// and drag law (the slip only: a homogeneous suspension has no analytic variance
    /// beyond its initial one)
    Analytic,
    /// the run with the last value of every `--vary` list
    Finest,
    /// a JSON file `{"slip_over_terminal": x, "slip_standard_error": s,
    /// "void_fraction_variance": y, "void_fraction_variance_standard_error": t}` (any subset)
    File(PathBuf),
}

impl Reference {
    pub fn parse(s: &str) -> Self {
        match s {
            "analytic" => Reference::Analytic,
            "finest" => Reference::Finest,
            other => Reference::File(PathBuf::from(other)),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Reference::Analytic => "analytic (homogeneous-suspension force balance of the run's drag law)".into(),
            Reference::Finest => "finest (the run with the last value of every --vary list)".into(),
            Reference::File(p) => format!("file {}", p.display()),
        }
    }
}

/// Reference values read from a file.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceValues {
    pub slip_over_terminal: Option<f64>,
    #[serde(default)]
    pub slip_standard_error: f64,
    pub void_fraction_variance: Option<f64>,
    #[serde(default)]
    pub void_fraction_variance_standard_error: f64,
}

/// Which observable ranks the runs (the Pareto front and the advice).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Observable {
    Slip,
    VoidFractionVariance,
}

impl Observable {
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "slip" => Ok(Observable::Slip),
            "variance" | "void_fraction_variance" => Ok(Observable::VoidFractionVariance),
            other => Err(format!("--observable {other:?}: one of slip, variance")),
        }
    }
}

/// A checked study: the scene of every run, in run order (the last `--vary` varies fastest).
pub struct Plan {
    pub scene_name: String,
    pub variations: Vec<Variation>,
    pub reference: Reference,
    pub reference_values: Option<ReferenceValues>,
    pub observable: Observable,
    pub out: PathBuf,
    pub runs: Vec<PlannedRun>,
}

pub struct PlannedRun {
    pub settings: Vec<(String, String)>,
    pub scene: Scene,
}

const MAX_RUNS: usize = 1000;

/// Build and check every run before any of them starts.
#[allow(clippy::too_many_arguments)]
pub fn plan(
    scene_text: &str,
    scene_path: &Path,
    base_overrides: &[String],
    variations: Vec<Variation>,
    reference: Reference,
    observable: Observable,
    out: Option<PathBuf>,
) -> anyhow::Result<Plan> {
    if variations.is_empty() {
        anyhow::bail!("foamdem study: give at least one --vary key.path=V1,V2,...");
    }
    for (i, v) in variations.iter().enumerate() {
        if variations[..i].iter().any(|w| w.key == v.key) {
            anyhow::bail!("--vary {}: the key is varied twice", v.key);
        }
        if v.key == "output.directory" {
            anyhow::bail!("--vary output.directory: the study sets each run's folder itself");
        }
    }
    let count: usize = variations.iter().map(|v| v.values.len()).product();
    if count > MAX_RUNS {
        anyhow::bail!("foamdem study: {count} runs planned (at most {MAX_RUNS}); vary fewer values");
    }
    let base = crate::scene::from_str(scene_text, scene_path, base_overrides)?;
    if base.coupling.is_none() {
        anyhow::bail!(
            "{}: foamdem study needs a coupled scene (its observables are the domain-averaged slip and the \
             void-fraction variance); add a [coupling] table",
            scene_path.display()
        );
    }
    let out = out.unwrap_or_else(|| {
        let d = &base.output.directory;
        d.with_file_name(format!("{}-study", d.file_name().and_then(|n| n.to_str()).unwrap_or("run")))
    });
    let reference_values = match &reference {
        Reference::File(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("--reference {}: cannot read it: {e}", p.display()))?;
            let v: ReferenceValues = serde_json::from_str(&text).map_err(|e| {
                anyhow::anyhow!(
                    "--reference {}: {e}; expected {{\"slip_over_terminal\": x, \"void_fraction_variance\": y, ...}}",
                    p.display()
                )
            })?;
            let wanted = match observable {
                Observable::Slip => v.slip_over_terminal,
                Observable::VoidFractionVariance => v.void_fraction_variance,
            };
            if wanted.is_none() {
                anyhow::bail!("--reference {}: has no value for the ranking observable {observable:?}", p.display());
            }
            Some(v)
        }
        Reference::Analytic if observable == Observable::VoidFractionVariance => anyhow::bail!(
            "--reference analytic gives the slip only (a homogeneous suspension has no analytic variance); \
             rank by --observable slip or use --reference finest"
        ),
        _ => None,
    };
    let mut runs = Vec::with_capacity(count);
    for index in 0..count {
        // mixed-radix digits, the last variation fastest
        let mut rest = index;
        let mut settings = vec![(String::new(), String::new()); variations.len()];
        for (k, v) in variations.iter().enumerate().rev() {
            settings[k] = (v.key.clone(), v.values[rest % v.values.len()].clone());
            rest /= v.values.len();
        }
        let mut overrides = base_overrides.to_vec();
        overrides.extend(settings.iter().map(|(k, v)| format!("{k}={v}")));
        let dir = out.join(format!("run_{index:03}"));
        overrides.push(format!("output.directory={}", toml_string(&dir)));
        let scene = crate::scene::from_str(scene_text, scene_path, &overrides)
            .map_err(|e| anyhow::anyhow!("study run {index} ({}): {e}", describe(&settings)))?;
        runs.push(PlannedRun { settings, scene });
    }
    Ok(Plan {
        scene_name: scene_path.display().to_string(),
        variations,
        reference,
        reference_values,
        observable,
        out,
        runs,
    })
}

fn toml_string(p: &Path) -> String {
    toml::Value::String(p.display().to_string()).to_string()
}

pub fn describe(settings: &[(String, String)]) -> String {
    settings.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ")
}

/// One finished run of a study.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StudyRun {
    pub index: usize,
    pub settings: Vec<(String, String)>,
    /// FNV-1a of the run's scene text (with every override): a record is reused only for
    /// the very same scene
    #[serde(default)]
    pub scene_hash: u64,
    pub output_directory: PathBuf,
    pub wall_seconds: f64,
    pub simulated_tstar: f64,
    pub particles: usize,
    pub cells: [usize; 3],
    /// domain-averaged slip along gravity over u_t, second half of the run, +- block error
    pub slip: f64,
    pub slip_standard_error: f64,
    /// the homogeneous-suspension force-balance slip over u_t at the run's <phi>
    pub homogeneous_slip: f64,
    pub void_fraction_variance: f64,
    pub void_fraction_variance_standard_error: f64,
    pub max_momentum_drift: f64,
    pub max_continuity_error: f64,
    /// |x - x_ref| / |x_ref| and its uncertainty from both standard errors
    pub slip_error: Option<f64>,
    pub slip_error_uncertainty: Option<f64>,
    pub variance_error: Option<f64>,
    pub variance_error_uncertainty: Option<f64>,
    /// on the Pareto front of the ranking observable's error against wall time
    pub pareto: bool,
}

impl StudyRun {
    fn from_summary(index: usize, settings: Vec<(String, String)>, s: &CoupledRunSummary) -> Self {
        StudyRun {
            index,
            settings,
            scene_hash: 0,
            output_directory: s.output_directory.clone(),
            wall_seconds: s.wall_seconds,
            simulated_tstar: s.simulated_tstar,
            particles: s.particles,
            cells: s.cells,
            slip: s.mean_slip_over_terminal,
            slip_standard_error: s.mean_slip_standard_error,
            homogeneous_slip: s.homogeneous_slip_over_terminal,
            void_fraction_variance: s.mean_void_fraction_variance,
            void_fraction_variance_standard_error: s.void_fraction_variance_standard_error,
            max_momentum_drift: s.max_momentum_drift,
            max_continuity_error: s.max_continuity_error,
            slip_error: None,
            slip_error_uncertainty: None,
            variance_error: None,
            variance_error_uncertainty: None,
            pareto: false,
        }
    }

    pub fn error(&self, o: Observable) -> Option<f64> {
        match o {
            Observable::Slip => self.slip_error,
            Observable::VoidFractionVariance => self.variance_error,
        }
    }
}

/// The study's result.
#[derive(Clone, Debug, Serialize)]
pub struct StudyReport {
    pub scene: String,
    pub variations: Vec<Variation>,
    pub reference: String,
    pub observable: Observable,
    pub runs: Vec<StudyRun>,
    pub output_directory: PathBuf,
}

/// Relative error and its uncertainty (NaN standard errors count as unknown: the
/// uncertainty is then None).
fn relative_error(x: f64, se: f64, reference: f64, reference_se: f64) -> (Option<f64>, Option<f64>) {
    if !(x.is_finite() && reference.is_finite()) || reference == 0.0 {
        return (None, None);
    }
    let e = (x - reference).abs() / reference.abs();
    let u = (se * se + reference_se * reference_se).sqrt() / reference.abs();
    (Some(e), if u.is_finite() { Some(u) } else { None })
}

/// Fill in the errors and the Pareto front (also used on partial studies).
pub fn evaluate(
    runs: &mut [StudyRun],
    reference: &Reference,
    values: Option<&ReferenceValues>,
    o: Observable,
    finest: usize,
) {
    let finest_run = runs.iter().find(|r| r.index == finest).cloned();
    for r in runs.iter_mut() {
        let (slip_ref, variance_ref) = match reference {
            Reference::Analytic => (Some((r.homogeneous_slip, 0.0)), None),
            Reference::Finest => match &finest_run {
                Some(f) => (
                    Some((f.slip, if r.index == finest { 0.0 } else { f.slip_standard_error })),
                    Some((
                        f.void_fraction_variance,
                        if r.index == finest { 0.0 } else { f.void_fraction_variance_standard_error },
                    )),
                ),
                None => (None, None),
            },
            Reference::File(_) => {
                let v = values.cloned().unwrap_or_default();
                (
                    v.slip_over_terminal.map(|x| (x, v.slip_standard_error)),
                    v.void_fraction_variance.map(|x| (x, v.void_fraction_variance_standard_error)),
                )
            }
        };
        let own = matches!(reference, Reference::Finest) && r.index == finest;
        (r.slip_error, r.slip_error_uncertainty) = match slip_ref {
            Some((x, se)) => relative_error(r.slip, if own { 0.0 } else { r.slip_standard_error }, x, se),
            None => (None, None),
        };
        (r.variance_error, r.variance_error_uncertainty) = match variance_ref {
            Some((x, se)) => relative_error(
                r.void_fraction_variance,
                if own { 0.0 } else { r.void_fraction_variance_standard_error },
                x,
                se,
            ),
            None => (None, None),
        };
    }
    mark_pareto(runs, o);
}

/// A run is on the front when no run at most as slow is more accurate by more than the two
/// errors' combined uncertainty (and 1e-9, so that round-off differences between exact
/// runs do not count as accuracy).
pub fn mark_pareto(runs: &mut [StudyRun], o: Observable) {
    let uncertainty = |r: &StudyRun| {
        match o {
            Observable::Slip => r.slip_error_uncertainty,
            Observable::VoidFractionVariance => r.variance_error_uncertainty,
        }
        .unwrap_or(0.0)
    };
    let mut order: Vec<usize> = (0..runs.len()).filter(|&i| runs[i].error(o).is_some()).collect();
    order.sort_by(|&a, &b| {
        runs[a].wall_seconds.total_cmp(&runs[b].wall_seconds).then(runs[a].index.cmp(&runs[b].index))
    });
    for r in runs.iter_mut() {
        r.pareto = false;
    }
    let (mut best, mut best_u) = (f64::INFINITY, 0.0);
    for i in order {
        let (e, u) = (runs[i].error(o).unwrap_or(f64::INFINITY), uncertainty(&runs[i]));
        if e < best - (u * u + best_u * best_u).sqrt() - 1e-9 {
            runs[i].pareto = true;
            (best, best_u) = (e, u);
        }
    }
}

fn scene_hash(scene: &Scene) -> u64 {
    scene.text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Where a finished run leaves its study record.
fn record_path(dir: &Path) -> PathBuf {
    dir.join("study-run.json")
}

/// Run the plan (reusing runs a previous attempt finished with the same settings), write
/// the table, the JSON and the plot after every run.
pub fn run(plan: &Plan, progress: bool, mut on_run: impl FnMut(&StudyRun, bool)) -> anyhow::Result<StudyReport> {
    std::fs::create_dir_all(&plan.out)
        .map_err(|e| anyhow::anyhow!("{}: cannot create the study folder: {e}", plan.out.display()))?;
    let finest = plan.runs.len() - 1;
    let mut report = StudyReport {
        scene: plan.scene_name.clone(),
        variations: plan.variations.clone(),
        reference: plan.reference.describe(),
        observable: plan.observable,
        runs: Vec::with_capacity(plan.runs.len()),
        output_directory: plan.out.clone(),
    };
    for (index, p) in plan.runs.iter().enumerate() {
        let dir = &p.scene.output.directory;
        let hash = scene_hash(&p.scene);
        let previous: Option<StudyRun> = std::fs::read(record_path(dir))
            .ok()
            .and_then(|b| serde_json::from_slice::<StudyRun>(&b).ok())
            .filter(|r| r.settings == p.settings && r.scene_hash == hash);
        let reused = previous.is_some();
        let r = match previous {
            Some(r) => r,
            None => {
                let summary = match crate::pipeline::run(&p.scene, progress)? {
                    RunReport::Coupled(s) => s,
                    RunReport::Dry(_) => unreachable!("the plan holds coupled scenes only"),
                };
                let mut r = StudyRun::from_summary(index, p.settings.clone(), &summary);
                r.scene_hash = hash;
                crate::io::atomic::write(&record_path(dir), serde_json::to_string_pretty(&r)?.as_bytes())?;
                r
            }
        };
        report.runs.push(r);
        evaluate(&mut report.runs, &plan.reference, plan.reference_values.as_ref(), plan.observable, finest);
        report::write(&report).map_err(anyhow::Error::msg)?;
        on_run(report.runs.last().expect("just pushed"), reused);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variations_split_on_top_level_commas() {
        let v = Variation::parse("coupling.cells=[4,16,4], [8,32,8]").unwrap();
        assert_eq!(v.key, "coupling.cells");
        assert_eq!(v.values, vec!["[4,16,4]", "[8,32,8]"]);
        let v = Variation::parse("fluid.drag_law=\"wen-yu\",beetstra").unwrap();
        assert_eq!(v.values, vec!["\"wen-yu\"", "beetstra"]);
        assert!(Variation::parse("time.dem_step_fraction").is_err());
        assert!(Variation::parse("a.b=1,,2").is_err());
        assert!(Variation::parse("a.b=[1,2").is_err());
    }

    fn run(index: usize, wall: f64, slip: f64) -> StudyRun {
        StudyRun {
            index,
            settings: vec![],
            scene_hash: 0,
            output_directory: PathBuf::new(),
            wall_seconds: wall,
            simulated_tstar: 1.0,
            particles: 1,
            cells: [1, 1, 1],
            slip,
            slip_standard_error: 0.0,
            homogeneous_slip: 1.0,
            void_fraction_variance: 0.0,
            void_fraction_variance_standard_error: 0.0,
            max_momentum_drift: 0.0,
            max_continuity_error: 0.0,
            slip_error: None,
            slip_error_uncertainty: None,
            variance_error: None,
            variance_error_uncertainty: None,
            pareto: false,
        }
    }

    #[test]
    fn errors_and_pareto_front_by_hand() {
        // analytic reference 1.0: errors 0.10, 0.20, 0.05, 0.01, 0.01 + 1e-12 at walls 1, 2,
        // 3, 10, 20 s; run 1 is slower and worse than run 0, run 4 no better than run 3 beyond
        // round-off, so the front is runs 0, 2, 3
        let mut runs = vec![
            run(0, 1.0, 1.10),
            run(1, 2.0, 0.80),
            run(2, 3.0, 1.05),
            run(3, 10.0, 0.99),
            run(4, 20.0, 0.99 + 1e-12),
        ];
        evaluate(&mut runs, &Reference::Analytic, None, Observable::Slip, 4);
        let e: Vec<f64> = runs.iter().map(|r| r.slip_error.unwrap()).collect();
        for (got, want) in e.iter().zip([0.10, 0.20, 0.05, 0.01, 0.01]) {
            assert!((got - want).abs() < 1e-11, "{e:?}");
        }
        assert_eq!(runs.iter().map(|r| r.pareto).collect::<Vec<_>>(), vec![true, false, true, true, false]);
        // with an uncertainty of 0.06 on every error, runs 2 and 3 are no better than run 0
        for r in runs.iter_mut() {
            r.slip_standard_error = 0.06 / 2f64.sqrt();
        }
        evaluate(&mut runs, &Reference::Analytic, None, Observable::Slip, 4);
        assert_eq!(runs.iter().map(|r| r.pareto).collect::<Vec<_>>(), vec![true, false, false, true, false]);
        // finest reference: run 3 (0.99) is the reference, error 0 there
        for r in runs.iter_mut() {
            r.slip_standard_error = 0.0;
        }
        evaluate(&mut runs, &Reference::Finest, None, Observable::Slip, 3);
        assert_eq!(runs[3].slip_error, Some(0.0));
        assert!((runs[0].slip_error.unwrap() - 0.11 / 0.99).abs() < 1e-12);
    }
}
