//! Filtered statistics (docs/physics.md section 6): from the snapshots of a resolved run to
//! binned filtered slip and drag per filter size, time-averaged with block uncertainties,
//! and a fit of the Radl-Sundaresan correction. `foamdem filter RUN_DIR` drives it.
//!
//! Stages as plain functions: [`statistics::filter_snapshot`] (per-particle boxes via
//! [`box_filter`]), [`statistics::bin_samples`], [`accumulate`] (time blocks), [`fit`], then
//! [`report`] writes CSV, JSON and the [`plot`]s.

pub mod box_filter;
pub mod compare;
pub mod fit;
pub mod plot;
pub mod pool;
pub mod report;
pub mod series;
pub mod slips;
pub mod statistics;

use crate::drag::Fluid;
use crate::io::snapshot::Snapshot;
use serde::Serialize;
use statistics::{BinSums, Binned};
use std::path::{Path, PathBuf};

/// A filter side, as the user gave it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub enum FilterSize {
    /// multiples of the fluid cell (the cube root of the cell volume)
    Cells(f64),
    /// multiples of the mean particle diameter
    Diameters(f64),
}

impl FilterSize {
    /// "3", "3cells", "10d": a number of cells, or of diameters with a `d` suffix.
    pub fn parse(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let (num, d) =
            if let Some(v) = t.strip_suffix('d') { (v, true) } else { (t.strip_suffix("cells").unwrap_or(t), false) };
        let v: f64 = num.trim().parse().map_err(|_| {
            format!("filter size `{s}`: expected a number of cells (\"3\") or of particle diameters (\"10d\")")
        })?;
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("filter size `{s}`: must be > 0"));
        }
        Ok(if d { Self::Diameters(v) } else { Self::Cells(v) })
    }

    pub fn metres(&self, cell: f64, diameter: f64) -> f64 {
        match *self {
            Self::Cells(n) => n * cell,
            Self::Diameters(n) => n * diameter,
        }
    }
}

#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct FilterSettings {
    pub filters: Vec<FilterSize>,
    pub bins: usize,
    pub phi_max: f64,
    /// snapshots before this t* are skipped (development time)
    pub from_tstar: f64,
    /// contiguous time blocks for the uncertainty
    pub blocks: usize,
    /// bins with fewer samples are marked sparse (and left out of the fit)
    pub min_samples: u64,
    /// the microscopic law that normalises; `None`: the one the snapshots name
    pub law: Option<String>,
    /// sum cell overlaps directly instead of the summed-volume tables (tests)
    pub brute_force: bool,
}

impl Default for FilterSettings {
    fn default() -> Self {
        Self {
            filters: [3.0, 5.0, 8.0, 16.0].map(FilterSize::Cells).to_vec(),
            bins: 100,
            phi_max: 0.64,
            from_tstar: 15.0,
            blocks: 5,
            min_samples: 100,
            law: None,
            brute_force: false,
        }
    }
}

/// Time-accumulated bins of one filter size: the total, and one per snapshot (for blocks).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Accumulator {
    pub width: f64,
    pub per_snapshot: Vec<Binned>,
}

/// The drag law named `name`, or a message listing the names allowed.
pub(crate) fn law_named(name: &str) -> Result<Box<dyn crate::drag::DragLaw>, String> {
    crate::drag::law_by_name(name)
        .ok_or_else(|| format!("drag law `{name}`: not one of {}", crate::drag::law_names().join(", ")))
}

/// Everything gathered from the snapshots, before the estimators.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Accumulated {
    pub settings: FilterSettings,
    pub law: String,
    pub diameter: f64,
    pub cell: f64,
    pub particle_density: f64,
    pub fluid: Fluid,
    pub gravity: f64,
    pub terminal_velocity: f64,
    pub times: Vec<f64>,
    pub tstars: Vec<f64>,
    pub domain_slip: Vec<f64>,
    pub mean_phi: f64,
    pub filters: Vec<Accumulator>,
    pub skipped_early: usize,
}

/// The drag law the filtered drag is normalised by: the settings', or the snapshot's.
fn drag_law_name(s: &Snapshot, settings: &FilterSettings) -> Result<String, String> {
    settings
        .law
        .clone()
        .or(s.drag_law.clone())
        .ok_or("the snapshots (format version 1) do not name their drag law: give --law".to_string())
}

/// One process's part of a sample of the in-run filtered statistics: its particles
/// filtered (every process holds the whole gas, so each particle's filtered values are
/// those of a gathered snapshot) and binned per filter size, and the sums the domain slip
/// needs. Rank 0 merges the parts ([`Accumulated::add_parts`]); no particle is gathered.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct SamplePart {
    /// per filter size of the settings, in their order
    pub binned: Vec<Binned>,
    pub particles: u64,
    /// the particles' velocity component along gravity, summed (m/s)
    pub velocity_sum: f64,
}

impl SamplePart {
    /// The part of `s` (this process's particles with the whole gas) for the filter sizes
    /// of `settings`, `mean_diameter` (m, over every process's particles) setting the
    /// sizes given in diameters.
    pub fn of(s: &Snapshot, settings: &FilterSettings, mean_diameter: f64) -> Result<Self, String> {
        let law = law_named(&drag_law_name(s, settings)?)?;
        let cell = s.cell.iter().product::<f64>().cbrt();
        let (axis, _) = statistics::gravity_axis(s.gravity)?;
        let mut binned = Vec::with_capacity(settings.filters.len());
        for f in &settings.filters {
            let w = f.metres(cell, mean_diameter);
            let smp = statistics::filter_snapshot(s, &[w], law.as_ref(), settings.brute_force)?;
            binned.push(statistics::bin_samples(&smp[0], settings.bins, settings.phi_max));
        }
        Ok(Self { binned, particles: s.velocity.len() as u64, velocity_sum: s.velocity.iter().map(|v| v[axis]).sum() })
    }
}

/// The snapshot files of a run folder, in time order.
pub fn snapshot_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let rd = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut v: Vec<PathBuf> =
        rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "fdsnap")).collect();
    v.sort();
    if v.is_empty() {
        return Err(format!(
            "{}: no snapshot_*.fdsnap files; run the scene with output.snapshot_interval set",
            dir.display()
        ));
    }
    Ok(v)
}

impl Accumulated {
    /// An empty accumulation whose scales come from snapshot `s` (the first one used).
    pub fn start(s: &Snapshot, settings: &FilterSettings) -> Result<Self, String> {
        let d = s.diameter.iter().sum::<f64>() / s.diameter.len().max(1) as f64;
        let solid: f64 = s.diameter.iter().map(|d| std::f64::consts::PI / 6.0 * d * d * d).sum();
        Self::start_with(s, settings, d, solid)
    }

    /// As [`Self::start`] with the particles' mean diameter (m) and solid volume (m^3)
    /// given, not taken from `s` (whose particles may be one process's).
    pub fn start_with(s: &Snapshot, settings: &FilterSettings, d: f64, solid: f64) -> Result<Self, String> {
        let name = drag_law_name(s, settings)?;
        law_named(&name)?;
        let g = nalgebra::Vector3::from(s.gravity).norm();
        let cell = s.cell.iter().product::<f64>().cbrt();
        let volume = s.cell.iter().product::<f64>() * s.void_fraction.len() as f64;
        Ok(Self {
            settings: settings.clone(),
            law: name,
            diameter: d,
            cell,
            particle_density: s.particle_density,
            fluid: Fluid { density: s.gas_density, viscosity: s.gas_viscosity },
            gravity: g,
            terminal_velocity: s.terminal_velocity,
            times: vec![],
            tstars: vec![],
            domain_slip: vec![],
            mean_phi: solid / volume,
            filters: settings
                .filters
                .iter()
                .map(|f| Accumulator { width: f.metres(cell, d), per_snapshot: vec![] })
                .collect(),
            skipped_early: 0,
        })
    }

    /// The microscopic law the drag is normalised by. `start` checked the name, but an
    /// accumulation can also come back from a checkpoint, so the lookup stays fallible.
    pub fn drag_law(&self) -> Result<Box<dyn crate::drag::DragLaw>, String> {
        law_named(&self.law)
    }

    /// One more sample made of the parts of several processes ([`SamplePart::of`], in
    /// rank order): their bins merged in that order, the domain slip from their sums.
    pub fn add_parts(&mut self, s: &Snapshot, parts: &[SamplePart]) -> Result<(), String> {
        for (k, f) in self.filters.iter_mut().enumerate() {
            let mut total = parts.first().ok_or("no parts")?.binned[k].clone();
            for part in &parts[1..] {
                let b = &part.binned[k];
                total.out_of_range += b.out_of_range;
                total.undefined += b.undefined;
                for (t, x) in total.bins.iter_mut().zip(&b.bins) {
                    t.merge(x);
                }
            }
            f.per_snapshot.push(total);
        }
        let (n, v): (u64, f64) = parts.iter().fold((0, 0.0), |(n, v), p| (n + p.particles, v + p.velocity_sum));
        self.times.push(s.time);
        self.tstars.push(s.time * self.gravity / self.terminal_velocity);
        self.domain_slip.push(statistics::domain_slip_of(s, v / n.max(1) as f64)?);
        Ok(())
    }

    /// Filter and bin one more snapshot.
    pub fn add(&mut self, s: &Snapshot) -> Result<(), String> {
        let law = self.drag_law()?;
        let widths: Vec<f64> = self.filters.iter().map(|f| f.width).collect();
        // one filter size at a time keeps the samples of only one in memory
        for (f, w) in self.filters.iter_mut().zip(widths) {
            let smp = statistics::filter_snapshot(s, &[w], law.as_ref(), self.settings.brute_force)?;
            f.per_snapshot.push(statistics::bin_samples(&smp[0], self.settings.bins, self.settings.phi_max));
        }
        self.times.push(s.time);
        self.tstars.push(s.time * self.gravity / self.terminal_velocity);
        self.domain_slip.push(statistics::domain_slip(s)?);
        Ok(())
    }

    /// Forget what was added after time `t` (s): a resumed run repeats those snapshots.
    pub fn truncate_after(&mut self, t: f64) {
        let keep = self.times.iter().take_while(|&&x| x <= t).count();
        self.times.truncate(keep);
        self.tstars.truncate(keep);
        self.domain_slip.truncate(keep);
        for f in &mut self.filters {
            f.per_snapshot.truncate(keep);
        }
    }
}

/// Filter, bin and accumulate a sequence of snapshots (loaded one at a time).
pub fn accumulate<I>(snapshots: I, settings: &FilterSettings) -> Result<Accumulated, String>
where
    I: IntoIterator<Item = Result<Snapshot, String>>,
{
    let mut acc: Option<Accumulated> = None;
    let mut skipped = 0;
    for snap in snapshots {
        let s = snap?;
        let g = nalgebra::Vector3::from(s.gravity).norm();
        if s.time * g / s.terminal_velocity < settings.from_tstar {
            skipped += 1;
            continue;
        }
        if acc.is_none() {
            acc = Some(Accumulated::start(&s, settings)?);
        }
        acc.as_mut().unwrap().add(&s)?;
    }
    let mut a = acc.ok_or(format!(
        "no snapshot at t* >= {} ({skipped} earlier ones skipped): lower --from-tstar or run longer",
        settings.from_tstar
    ))?;
    a.skipped_early = skipped;
    Ok(a)
}

/// Mean and standard error of the mean over contiguous blocks of a per-snapshot series of
/// (numerator, denominator) pairs: the block estimate is sum(num) / sum(den).
pub fn block_ratio(pairs: &[(f64, f64)], blocks: usize) -> (f64, f64) {
    let (num, den) = pairs.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let total = num / den;
    let nb = blocks.min(pairs.len());
    if nb < 2 {
        return (total, f64::NAN);
    }
    let mut est = Vec::with_capacity(nb);
    for b in 0..nb {
        let (lo, hi) = (b * pairs.len() / nb, (b + 1) * pairs.len() / nb);
        let (n, d) = pairs[lo..hi].iter().fold((0.0, 0.0), |(a, c), p| (a + p.0, c + p.1));
        if d != 0.0 {
            est.push(n / d);
        }
    }
    if est.len() < 2 {
        return (total, f64::NAN);
    }
    let m = est.iter().sum::<f64>() / est.len() as f64;
    let var = est.iter().map(|e| (e - m).powi(2)).sum::<f64>() / (est.len() - 1) as f64;
    (total, (var / est.len() as f64).sqrt())
}

/// One bin of one filter size, time-averaged.
#[derive(Clone, Debug, Serialize)]
pub struct BinResult {
    pub phi_lo: f64,
    pub phi_hi: f64,
    pub count: u64,
    /// fewer than `min_samples` samples: shown, not fitted
    pub sparse: bool,
    pub phi_mean: f64,
    /// filtered slip along -g (m/s): mean, spread over samples, standard error from blocks
    pub slip_mean: f64,
    pub slip_std: f64,
    pub slip_uncertainty: f64,
    /// sum F / sum slip (kg m^-3 s^-1)
    pub filtered_beta: f64,
    /// sum F / sum micro force: the normalised filtered drag, with its block standard error
    pub normalised_drag: f64,
    pub normalised_drag_uncertainty: f64,
    /// mean of the per-particle ratios F_i / micro_i and their spread
    pub mean_ratio: f64,
    pub ratio_std: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FilterResult {
    pub width: f64,
    pub width_cells: f64,
    pub width_diameters: f64,
    pub out_of_range: u64,
    pub undefined: u64,
    pub bins: Vec<BinResult>,
}

/// Bin estimators for one filter size.
pub fn estimate(acc: &Accumulated, f: &Accumulator) -> FilterResult {
    let st = &acc.settings;
    let nb = st.bins;
    let mut bins = Vec::with_capacity(nb);
    for k in 0..nb {
        let mut t = BinSums::default();
        for b in &f.per_snapshot {
            t.merge(&b.bins[k]);
        }
        let n = t.count as f64;
        let force: Vec<(f64, f64)> = f.per_snapshot.iter().map(|b| (b.bins[k].force, b.bins[k].micro_force)).collect();
        let slip: Vec<(f64, f64)> = f.per_snapshot.iter().map(|b| (b.bins[k].slip, b.bins[k].count as f64)).collect();
        let (_, unc_drag) = block_ratio(&force, st.blocks);
        let (_, unc_slip) = block_ratio(&slip, st.blocks);
        let slip_mean = t.slip / n;
        let ratio_mean = t.ratio / n;
        bins.push(BinResult {
            phi_lo: k as f64 * st.phi_max / nb as f64,
            phi_hi: (k + 1) as f64 * st.phi_max / nb as f64,
            count: t.count,
            sparse: t.count < st.min_samples,
            phi_mean: t.phi / n,
            slip_mean,
            slip_std: (t.slip_sq / n - slip_mean * slip_mean).max(0.0).sqrt(),
            slip_uncertainty: unc_slip,
            filtered_beta: t.force / t.slip,
            normalised_drag: t.force / t.micro_force,
            normalised_drag_uncertainty: unc_drag,
            mean_ratio: ratio_mean,
            ratio_std: (t.ratio_sq / n - ratio_mean * ratio_mean).max(0.0).sqrt(),
        });
    }
    FilterResult {
        width: f.width,
        width_cells: f.width / acc.cell,
        width_diameters: f.width / acc.diameter,
        out_of_range: f.per_snapshot.iter().map(|b| b.out_of_range).sum(),
        undefined: f.per_snapshot.iter().map(|b| b.undefined).sum(),
        bins,
    }
}

/// `foamdem filter RUN_DIR`: all snapshots of the folder, the report written to `out`
/// (default RUN_DIR/filter).
pub fn filter_run(
    dir: &Path,
    settings: &FilterSettings,
    out: Option<&Path>,
) -> Result<(report::FilterReport, Vec<PathBuf>), String> {
    if settings.bins == 0 || !(settings.phi_max > 0.0 && settings.phi_max <= 1.0) {
        return Err(format!(
            "--bins {} / --phi-max {}: need at least one bin and 0 < phi_max <= 1",
            settings.bins, settings.phi_max
        ));
    }
    if settings.filters.is_empty() {
        return Err("--filters: give at least one filter size".into());
    }
    let files = snapshot_files(dir)?;
    let last_file = files.last().cloned();
    // snapshots of one run only: another run's (other particles, grid, gas or drag law)
    // would be pooled silently into statistics that are not of either run
    let mut first: Option<(PathBuf, Snapshot)> = None;
    let loaded = files.iter().map(|p| {
        let s = Snapshot::read(p)?;
        match &first {
            None => first = Some((p.clone(), s.clone())),
            Some((fp, f)) => f.same_run_as(&s).map_err(|why| {
                format!(
                    "{}: not of the run of {}: {why}; `foamdem filter` reads the snapshots of one run",
                    p.display(),
                    fp.display()
                )
            })?,
        }
        Ok(s)
    });
    let acc = accumulate(loaded, settings)?;
    let rep = report::build(&acc)?;
    let out = out.map(Path::to_path_buf).unwrap_or_else(|| dir.join("filter"));
    let mut files = report::write(&rep, &acc, &out)?;
    // a picture of the last state, to see the clusters the statistics describe
    if let Some(last) = last_file {
        let s = Snapshot::read(&last)?;
        let g = nalgebra::Vector3::from(s.gravity).norm();
        let title =
            format!("last snapshot: t* = {:.2}, {} particles", s.time * g / s.terminal_velocity, s.position.len());
        let p = out.join("clusters.png");
        plot::snapshot_picture(&s, &p, &title)?;
        files.push(p);
    }
    Ok((rep, files))
}
