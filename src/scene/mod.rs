//! Scenes: read a TOML scene (with `--set` overrides), check every value before any work
//! starts, and resolve it into dimensional inputs ([`Scene`]) from which the stages are built.
//!
//! Keys are documented in docs/scenes.md.

mod error;
mod file;
pub mod overrides;

pub use error::{SceneError, Source};

use crate::dem::{insertion, ContactParams, Dem, Domain, Particles};
use crate::drag::{self, Fluid};
use file::SceneFile;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Largest DEM step accepted, as a fraction of the contact time. Velocity Verlet on a
/// linear spring is unstable above 2/pi t_c for one contact and lower for many; t_c/5 is
/// the edge where restitution errors reach several percent.
pub const MAX_STEP_FRACTION: f64 = 0.2;
/// Steps coarser than this are accepted with a warning in the summary.
pub const WARN_STEP_FRACTION: f64 = 0.05;

/// Gas properties with the velocity scale they imply.
#[derive(Clone, Debug)]
pub struct FluidSpec {
    pub fluid: Fluid,
    pub drag_law: String,
    /// single-particle terminal velocity of `drag_law` (m/s): the scale of t* and gamma*
    pub terminal_velocity: f64,
    /// terminal velocity with Wen-Yu / Schiller-Naumann, the scale of Re_p and Fr_p (docs/physics.md)
    pub terminal_velocity_wen_yu: f64,
    /// a coarse-grid correction applied to `drag_law` in the coupling (t* and gamma* keep
    /// the microscopic u_t)
    pub filtered: Option<FilteredSpec>,
}

/// The filtered drag correction a coarse-grid scene asks for.
#[derive(Clone, Debug)]
pub struct FilteredSpec {
    /// one of [`FILTERED_CORRECTIONS`]
    pub model: String,
    /// Radl-Sundaresan coefficients read from a file (`None`: the published ones)
    pub coefficients: Option<drag::filtered::RadlSundaresanCoefficients>,
    pub coefficients_file: Option<PathBuf>,
    pub filter_size_in_cells: f64,
}

pub const FILTERED_CORRECTIONS: &[&str] =
    &["none", "radl-sundaresan", "radl-sundaresan-alternative", "igci2012", "sarkar2016"];

#[derive(Clone, Debug, PartialEq)]
pub enum Placement {
    Random { seed: u64 },
    Lattice,
    File(PathBuf),
}

#[derive(Clone, Debug, PartialEq)]
pub enum VelocityInit {
    Zero,
    Uniform(Vector3<f64>),
    Random { temperature: f64, seed: u64 },
}

#[derive(Clone, Debug)]
pub struct ParticleSpec {
    /// per particle (m)
    pub diameters: Vec<f64>,
    /// positions for file placement
    pub positions: Option<Vec<Vector3<f64>>>,
    /// kg/m^3
    pub density: f64,
    pub placement: Placement,
    pub velocity: VelocityInit,
    /// the mean diameter, scale of `size_in_diameters` and `neighbor.skin`
    pub mean_diameter: f64,
}

#[derive(Clone, Debug)]
pub struct OutputSpec {
    pub directory: PathBuf,
    pub vtk_interval: Option<f64>,
    pub series_interval: f64,
    pub checkpoint_interval: f64,
    pub snapshot_interval: Option<f64>,
}

/// The coupled gas phase of a scene.
#[derive(Clone, Debug)]
pub struct CouplingSpec {
    pub mode: crate::coupling::coupled::CouplingMode,
    pub cells: [usize; 3],
    pub kernel: String,
    /// DEM steps per fluid step; the fluid step is substeps x dem_step
    pub substeps: usize,
    /// Some(Co): shrink the fluid step when the gas is fast so that max|u| dt / h <= Co
    pub courant: Option<f64>,
    pub fluid: crate::fluid::native::NativeSettings,
    pub hydrodynamic_torque: bool,
    pub fluctuating_drag: Option<crate::drag::forces::FluctuatingDrag>,
    pub fluid_solver: FluidChoice,
    /// feed each step's momentum imbalance back to the gas (fully periodic, two/four-way)
    pub momentum_correction: bool,
    /// stop when a cell's mapped eps falls below this
    pub min_void_fraction: f64,
    /// u, grad p, eps at the particles and beta re-evaluated every this many DEM substeps
    /// (and at every neighbour rebuild)
    pub drag_update_interval: usize,
}

/// Heap per stage (bytes), from [`Scene::memory_estimate`].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct MemoryEstimate {
    pub dem: f64,
    pub fluid: f64,
    pub coupling: f64,
    pub filter: f64,
    /// transient, while an output file is written
    pub output: f64,
}

impl MemoryEstimate {
    pub fn total(&self) -> f64 {
        self.dem + self.fluid + self.coupling + self.filter + self.output
    }
}

/// Writing a VTK file or a snapshot (measured, tests/stages.rs). The peaks of writing and of
/// a coupling step do not coincide, so the per-particle coupling constant is what the
/// measured coupled peak adds beyond the DEM state and the output buffers.
const OUTPUT_BYTES_PER_PARTICLE: f64 = 500.0;
const OUTPUT_BYTES_PER_CELL: f64 = 150.0;

/// Native solver: face velocities at three time levels, eps at three, p, neighbour tables
/// (~130 B), the multigrid hierarchy and its CG (~140 B), the step's workspace kept between
/// steps so that a step allocates no per-cell arrays (~440 B: face eps, a_P, b, their fixed parts,
/// viscous links, HbyA, ...) and the momentum CG's vectors (~145 B); measured in
/// tests/stages.rs.
const NATIVE_FLUID_BYTES_PER_CELL: f64 = 880.0;
/// foamdem's side of an OpenFOAM co-simulation: the fields it keeps and the messages.
const OPENFOAM_SIDE_BYTES_PER_CELL: f64 = 200.0;
/// Gas at the particles (u, grad p, beta), the slip and deposition buffers.
const COUPLING_BYTES_PER_PARTICLE: f64 = 50.0;
/// eps, K, S, the gas state handed to the particles, deposition slabs, and the packed
/// corner table the substeps read the gas from (56 values per cell, 448 bytes).
const COUPLING_BYTES_PER_CELL: f64 = 100.0 + 448.0;

/// Which gas solver a coupled scene runs.
#[derive(Clone, Debug, PartialEq)]
pub enum FluidChoice {
    Native,
    OpenFoam {
        transport: crate::fluid::openfoam::exchange::Transport,
        timeout: f64,
        interpolation: crate::fluid::openfoam::MomentumInterpolation,
    },
}

impl Scene {
    /// The drag law the coupling evaluates: the microscopic `fluid.drag_law`, wrapped in the
    /// scene's filtered correction if it asks for one (filter size in fluid cells).
    pub fn coupling_drag_law(&self) -> Option<Box<dyn drag::DragLaw>> {
        use drag::filtered::*;
        let f = self.fluid.as_ref()?;
        let base = drag::law_by_name(&f.drag_law)?;
        let (Some(spec), Some(c)) = (&f.filtered, &self.coupling) else {
            return Some(base);
        };
        let l = self.domain.length;
        let cell = (l.x * l.y * l.z / (c.cells[0] * c.cells[1] * c.cells[2]) as f64).cbrt();
        let delta = spec.filter_size_in_cells * cell;
        let d = self.particles.mean_diameter;
        let g = self.gravity.norm();
        let v_t = stokes_settling_velocity(d, self.particles.density, &f.fluid, g);
        let correction: Box<dyn FilteredCorrection> = match spec.model.as_str() {
            "radl-sundaresan" | "radl-sundaresan-alternative" => {
                let coefficients = spec.coefficients.clone().unwrap_or_else(|| {
                    RadlSundaresanCoefficients::published(if spec.model == "radl-sundaresan" {
                        RadlSundaresanVariant::Continuous
                    } else {
                        RadlSundaresanVariant::Alternative
                    })
                });
                let froude = f.terminal_velocity_wen_yu.powi(2) / (g * d);
                Box::new(RadlSundaresan::new(coefficients, d, froude, delta))
            }
            "igci2012" => Box::new(Igci2012::new(delta, v_t, g)),
            "sarkar2016" => Box::new(Sarkar2016::new(delta, v_t, g)),
            _ => return Some(base),
        };
        Some(Box::new(Filtered::new(base, correction)))
    }
}

/// A checked scene in SI units.
#[derive(Clone, Debug)]
pub struct Scene {
    pub source: PathBuf,
    pub domain: Domain,
    pub gravity: Vector3<f64>,
    pub fluid: Option<FluidSpec>,
    pub particles: ParticleSpec,
    pub contact: ContactParams,
    /// shortest contact time over the pairs of the size distribution (s)
    pub contact_time: f64,
    /// s
    pub dem_step: f64,
    pub steps: u64,
    /// Verlet skin (m)
    pub skin: f64,
    pub output: OutputSpec,
    /// given as Re_p, Fr_p, rho_p/rho_f
    pub dimensionless_input: bool,
    pub warnings: Vec<String>,
    /// None: a dry granular scene (no fluid grid, no mapping)
    pub coupling: Option<CouplingSpec>,
    /// filtered statistics accumulated during a coupled run, and the interval (s)
    pub filter: Option<(crate::post::FilterSettings, f64)>,
    /// the scene text with the overrides applied (what a checkpoint stores)
    pub text: String,
}

/// Read, override, check and resolve a scene file.
pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError {
        file: path.to_path_buf(),
        key: None,
        value: None,
        location: None,
        message: format!("cannot read scene file: {e}"),
    })?;
    from_str(&text, path, overrides)
}

/// As [`load`], from text; `path` names the file in messages and anchors relative paths.
pub fn from_str(text: &str, path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
    let bare =
        |message: String| SceneError { file: path.to_path_buf(), key: None, value: None, location: None, message };
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| {
        let src = Source::new(path.to_path_buf(), text.to_string());
        let mut err = bare(e.message().to_string());
        if let Some(span) = e.span() {
            let before = &src.text[..span.start.min(src.text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map(|p| p + 1).unwrap_or(0) + 1;
            err.location = Some((line, col));
        }
        err
    })?;
    let mut overridden = Vec::new();
    for spec in overrides {
        let (key, value) = overrides::parse_override(spec).map_err(bare)?;
        overrides::apply(&mut doc, &key, value).map_err(bare)?;
        overridden.push(key.join("."));
    }
    let src = Source::new(path.to_path_buf(), doc.to_string()).with_overrides(overridden);
    let raw: SceneFile = toml::from_str(&src.text).map_err(|e| src.from_toml(&e))?;
    resolve(raw, &src)
}

/// `[fluid] filtered_correction`, `filtered_coefficients`, `filter_size_in_cells`.
fn filtered_spec(src: &Source, f: &file::FluidFile) -> Result<Option<FilteredSpec>, SceneError> {
    let model = f.filtered_correction.clone().unwrap_or_else(|| "none".into());
    if !FILTERED_CORRECTIONS.contains(&model.as_str()) {
        return Err(src.error(
            "fluid.filtered_correction",
            format!("{model:?}"),
            format!("one of {}", FILTERED_CORRECTIONS.join(", ")),
        ));
    }
    if model == "none" {
        for (key, set) in [
            ("fluid.filtered_coefficients", f.filtered_coefficients.is_some()),
            ("fluid.filter_size_in_cells", f.filter_size_in_cells.is_some()),
        ] {
            if set {
                return Err(src.error_key(key, "only with fluid.filtered_correction set to a correction"));
            }
        }
        return Ok(None);
    }
    let size = match f.filter_size_in_cells {
        Some(v) => positive(src, "fluid.filter_size_in_cells", v)?,
        None => 1.0,
    };
    let (coefficients, coefficients_file) = match &f.filtered_coefficients {
        None => (None, None),
        Some(rel) => {
            if model != "radl-sundaresan" {
                return Err(src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    "coefficients files hold the Radl-Sundaresan form: use filtered_correction = \"radl-sundaresan\"",
                ));
            }
            let path = src.file.parent().unwrap_or(Path::new(".")).join(rel);
            let text = std::fs::read_to_string(&path).map_err(|e| {
                src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    format!("cannot read {}: {e}", path.display()),
                )
            })?;
            let c: drag::filtered::RadlSundaresanCoefficients = serde_json::from_str(&text).map_err(|e| {
                src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    format!("{}: not Radl-Sundaresan coefficients (h and a as piecewise cubics, as `foamdem filter` writes them): {e}", path.display()),
                )
            })?;
            if c.h.segments.is_empty() || c.a.segments.is_empty() {
                return Err(src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    "h and a need at least one segment each",
                ));
            }
            (Some(c), Some(path))
        }
    };
    Ok(Some(FilteredSpec { model, coefficients, coefficients_file, filter_size_in_cells: size }))
}

fn positive(src: &Source, key: &str, v: f64) -> Result<f64, SceneError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(src.error(key, v, "must be a finite number > 0"))
    }
}

fn non_negative(src: &Source, key: &str, v: f64) -> Result<f64, SceneError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(src.error(key, v, "must be a finite number >= 0"))
    }
}

fn exactly_one(src: &Source, keys: &[(&str, bool)]) -> Result<usize, SceneError> {
    let given: Vec<usize> = (0..keys.len()).filter(|&i| keys[i].1).collect();
    let names: Vec<String> = keys.iter().map(|k| format!("`{}`", k.0)).collect();
    match given.len() {
        1 => Ok(given[0]),
        0 => Err(src.error_key(
            keys[0].0.rsplit_once('.').map(|p| p.0).unwrap_or(keys[0].0),
            format!("give one of {}", names.join(", ")),
        )),
        _ => Err(src.error_key(keys[given[1]].0, format!("give only one of {}", names.join(", ")))),
    }
}

fn resolve(raw: SceneFile, src: &Source) -> Result<Scene, SceneError> {
    let mut warnings = Vec::new();
    let gravity = Vector3::from(raw.physics.gravity);
    if !gravity.iter().all(|g| g.is_finite()) {
        return Err(src.error("physics.gravity", format!("{:?}", raw.physics.gravity), "must be finite"));
    }
    let g = gravity.norm();
    let p = &raw.particles;

    // --- sizes --------------------------------------------------------------------
    let size_kind = exactly_one(
        src,
        &[
            ("particles.diameter", p.diameter.is_some()),
            ("particles.diameters", p.diameters.is_some()),
            ("particles.distribution", p.distribution.is_some()),
            ("particles.placement_file", p.placement == "file"),
        ],
    )?;
    let sampler = size_sampler(p, size_kind, src)?;
    let mean_diameter = sampler.mean();

    // --- gas and the velocity scale ----------------------------------------------
    let mut particle_density = p.density;
    let mut fluid = None;
    let mut filtered_raw: Option<&file::FluidFile> = None;
    let dimensionless_input = raw.dimensionless.is_some();
    if let Some(dl) = &raw.dimensionless {
        let f = raw.fluid.as_ref().ok_or_else(|| {
            src.error_key("dimensionless", "needs [fluid] with `density` (the gas density that fixes the scale)")
        })?;
        let rho_f = positive(
            src,
            "fluid.density",
            f.density.ok_or_else(|| src.error_key("fluid.density", "required with [dimensionless]"))?,
        )?;
        if f.viscosity.is_some() {
            return Err(src.error_key("fluid.viscosity", "follows from dimensionless.re_p; give one or the other"));
        }
        if p.density.is_some() {
            return Err(
                src.error_key("particles.density", "follows from dimensionless.density_ratio; give one or the other")
            );
        }
        let re = positive(src, "dimensionless.re_p", dl.re_p)?;
        let fr = positive(src, "dimensionless.fr_p", dl.fr_p)?;
        let ratio = positive(src, "dimensionless.density_ratio", dl.density_ratio)?;
        if ratio <= 1.0 {
            return Err(src.error(
                "dimensionless.density_ratio",
                ratio,
                "must be > 1 (particles heavier than the gas)",
            ));
        }
        if g == 0.0 {
            return Err(src.error_key("physics.gravity", "must be non-zero with [dimensionless] (Fr_p = u_t^2/(g d))"));
        }
        let u_t = (fr * g * mean_diameter).sqrt();
        let viscosity = rho_f * mean_diameter * u_t / re;
        particle_density = Some(ratio * rho_f);
        fluid = Some((Fluid { density: rho_f, viscosity }, f.drag_law.clone()));
        filtered_raw = Some(f);
    } else if let Some(f) = &raw.fluid {
        let density = positive(
            src,
            "fluid.density",
            f.density.ok_or_else(|| src.error_key("fluid.density", "required (kg/m^3)"))?,
        )?;
        let viscosity = positive(
            src,
            "fluid.viscosity",
            f.viscosity.ok_or_else(|| src.error_key("fluid.viscosity", "required (dynamic viscosity, Pa s)"))?,
        )?;
        fluid = Some((Fluid { density, viscosity }, f.drag_law.clone()));
        filtered_raw = Some(f);
    }
    let filtered = match filtered_raw {
        Some(f) => filtered_spec(src, f)?,
        None => None,
    };
    let density = positive(
        src,
        "particles.density",
        particle_density.ok_or_else(|| src.error_key("particles.density", "required (kg/m^3)"))?,
    )?;
    let fluid = match fluid {
        None => None,
        Some((fl, law_name)) => {
            let law = drag::law_by_name(&law_name).ok_or_else(|| {
                src.error(
                    "fluid.drag_law",
                    format!("{law_name:?}"),
                    format!("unknown drag law; one of {}", drag::LAW_NAMES.join(", ")),
                )
            })?;
            let (u_t, u_wy) = if g > 0.0 && density > fl.density {
                let wy = drag::law_by_name("wen-yu").unwrap();
                (
                    drag::terminal_velocity(law.as_ref(), mean_diameter, density, &fl, g)
                        .map_err(|e| src.error_key("fluid", e.to_string()))?,
                    drag::terminal_velocity(wy.as_ref(), mean_diameter, density, &fl, g)
                        .map_err(|e| src.error_key("fluid", e.to_string()))?,
                )
            } else {
                (f64::NAN, f64::NAN)
            };
            if let Some(dl) = &raw.dimensionless {
                let u_scale = (dl.fr_p * g * mean_diameter).sqrt();
                let mismatch = (u_wy - u_scale).abs() / u_scale;
                if mismatch > 0.01 {
                    warnings.push(format!(
                        "Re_p, Fr_p and rho_p/rho_f are not consistent with a settling particle: u_t = sqrt(Fr_p g d) = {u_scale:.4} m/s but the Wen-Yu terminal velocity of the resulting gas is {u_wy:.4} m/s ({:.1}% apart)",
                        100.0 * mismatch
                    ));
                }
            }
            Some(FluidSpec {
                fluid: fl,
                drag_law: law_name,
                terminal_velocity: u_t,
                terminal_velocity_wen_yu: u_wy,
                filtered: filtered.clone(),
            })
        }
    };
    let velocity_scale = fluid.as_ref().map(|f| f.terminal_velocity).filter(|u| u.is_finite());

    // --- contact ---------------------------------------------------------------------
    let c = &raw.contact;
    let stiffness = match (c.stiffness, c.gamma_star) {
        (Some(_), Some(_)) => {
            return Err(
                src.error_key("contact.gamma_star", "give only one of `contact.stiffness`, `contact.gamma_star`")
            )
        }
        (Some(k), None) => positive(src, "contact.stiffness", k)?,
        (None, gs) => {
            let gs = positive(src, "contact.gamma_star", gs.unwrap_or(1e-3))?;
            let u_t = velocity_scale.ok_or_else(|| {
                src.error_key("contact", "give `stiffness` (N/m): `gamma_star` (the default) needs a [fluid] and gravity for the velocity scale u_t")
            })?;
            density * mean_diameter * u_t * u_t / gs
        }
    };
    let restitution = c.restitution.unwrap_or(0.9);
    if !(restitution > 0.0 && restitution <= 1.0) {
        return Err(src.error("contact.restitution", restitution, "must be in (0, 1]"));
    }
    let contact = ContactParams {
        normal_stiffness: stiffness,
        restitution,
        friction: non_negative(src, "contact.friction", c.friction.unwrap_or(0.1))?,
        tangential_stiffness_ratio: non_negative(
            src,
            "contact.tangential_stiffness_ratio",
            c.tangential_stiffness_ratio.unwrap_or(2.0 / 7.0),
        )?,
        tangential_damping_ratio: non_negative(
            src,
            "contact.tangential_damping_ratio",
            c.tangential_damping_ratio.unwrap_or(1.0),
        )?,
        rolling_friction: non_negative(src, "contact.rolling_friction", c.rolling_friction.unwrap_or(0.0))?,
    };

    // --- domain ----------------------------------------------------------------------
    let d = &raw.domain;
    let size_key = ["domain.size", "domain.size_in_diameters"][exactly_one(
        src,
        &[("domain.size", d.size.is_some()), ("domain.size_in_diameters", d.size_in_diameters.is_some())],
    )?];
    let given = format!("{:?}", d.size.or(d.size_in_diameters).unwrap_or_default());
    let length = match (d.size, d.size_in_diameters) {
        (Some(s), _) => Vector3::from(s),
        (_, Some(s)) => Vector3::from(s) * mean_diameter,
        _ => unreachable!(),
    };
    for k in 0..3 {
        if !(length[k].is_finite() && length[k] > 0.0) {
            return Err(src.error(size_key, &given, "every side must be > 0"));
        }
    }
    let skin = raw.neighbor.skin.unwrap_or(0.1);
    if !(skin > 0.0 && skin <= 2.0) {
        return Err(src.error("neighbor.skin", skin, "must be in (0, 2] particle diameters"));
    }
    let skin = skin * mean_diameter;
    let domain = Domain::new(length, d.periodic);

    // --- particles -------------------------------------------------------------------
    let volume = domain.volume();
    let (diameters, positions) = if let SizeSampler::File { positions, diameters } = &sampler {
        if p.count.is_some() || p.volume_fraction.is_some() {
            return Err(src.error_key(
                "particles.count",
                "the particle count comes from `placement_file`; remove `count` / `volume_fraction`",
            ));
        }
        (diameters.clone(), Some(positions.clone()))
    } else {
        let which = exactly_one(
            src,
            &[("particles.count", p.count.is_some()), ("particles.volume_fraction", p.volume_fraction.is_some())],
        )?;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(sampler.seed());
        let mut dia = Vec::new();
        if which == 0 {
            let n = p.count.unwrap();
            if n <= 0 || n > u32::MAX as i64 / 2 {
                return Err(src.error("particles.count", n, "must be between 1 and 2^31"));
            }
            for _ in 0..n {
                dia.push(sampler.sample(&mut rng));
            }
        } else {
            let phi = p.volume_fraction.unwrap();
            if !(phi > 0.0 && phi < 0.74) {
                return Err(src.error("particles.volume_fraction", phi, "must be in (0, 0.74)"));
            }
            let target = phi * volume;
            let mut solid = 0.0;
            // add particles while that brings the solid volume closer to the target
            loop {
                let next = sampler.sample(&mut rng);
                let v = PI / 6.0 * next.powi(3);
                if solid + 0.5 * v > target {
                    break;
                }
                solid += v;
                dia.push(next);
            }
            if dia.is_empty() {
                return Err(src.error("particles.volume_fraction", phi, "gives no particle in this box"));
            }
        }
        (dia, None)
    };
    let d_max = diameters.iter().cloned().fold(0.0, f64::max);
    let d_min = diameters.iter().cloned().fold(f64::INFINITY, f64::min);
    for k in 0..3 {
        if length[k] < d_max {
            return Err(src.error(
                size_key,
                &given,
                format!("side {k} ({:.4e} m) is smaller than a particle ({d_max:.4e} m)", length[k]),
            ));
        }
        if domain.periodic[k] && length[k] <= 2.0 * (d_max + skin) {
            return Err(src.error(
                size_key,
                &given,
                format!("periodic side {k} ({:.4e} m) must exceed 2 (d_max + skin) = {:.4e} m for the minimum-image convention", length[k], 2.0 * (d_max + skin)),
            ));
        }
    }
    let solid: f64 = diameters.iter().map(|d| PI / 6.0 * d.powi(3)).sum();
    let phi = solid / volume;
    let placement = match p.placement.as_str() {
        "random" => {
            if phi > insertion::RANDOM_INSERTION_MAX_PHI {
                let key = if p.volume_fraction.is_some() { "particles.volume_fraction" } else { "particles.count" };
                return Err(src.error(key, format!("{phi:.4} (volume fraction)"), format!(
                    "random insertion cannot reach volume fraction {phi:.3} (limit {}); use placement = \"lattice\" (up to {:.3})",
                    insertion::RANDOM_INSERTION_MAX_PHI, insertion::LATTICE_MAX_PHI
                )));
            }
            Placement::Random { seed: p.seed }
        }
        "lattice" => {
            if phi > insertion::LATTICE_MAX_PHI {
                return Err(src.error(
                    "particles.placement",
                    "\"lattice\"",
                    format!(
                        "volume fraction {phi:.3} exceeds the simple-cubic limit {:.3}",
                        insertion::LATTICE_MAX_PHI
                    ),
                ));
            }
            insertion::lattice_positions(&domain, diameters.len(), d_max / 2.0)
                .map_err(|e| src.error("particles.placement", "\"lattice\"", e.to_string()))?;
            let sites = insertion::lattice_sites(&domain, diameters.len());
            let total = sites[0] * sites[1] * sites[2];
            if total != diameters.len() {
                warnings.push(format!(
                    "placement \"lattice\": {} x {} x {} = {total} sites for {} particles, so {} sites stay empty \
                     and the packing is not uniform; a particles.count of {} fills this box",
                    sites[0],
                    sites[1],
                    sites[2],
                    diameters.len(),
                    total - diameters.len(),
                    {
                        // the nearest full lattice below n for the box's aspect ratio
                        let mut below = insertion::lattice_sites(&domain, diameters.len());
                        while below.iter().product::<usize>() > diameters.len() && below.iter().all(|&c| c > 1) {
                            let k = (0..3).max_by(|&a, &b| below[a].cmp(&below[b])).unwrap_or(0);
                            below[k] -= 1;
                        }
                        below.iter().product::<usize>()
                    }
                ));
            }
            Placement::Lattice
        }
        "file" => Placement::File(PathBuf::from(p.placement_file.clone().unwrap_or_default())),
        other => {
            return Err(src.error(
                "particles.placement",
                format!("{other:?}"),
                "one of \"random\", \"lattice\", \"file\"",
            ))
        }
    };
    let velocity =
        match p.velocity.as_str() {
            "zero" => VelocityInit::Zero,
            "uniform" => VelocityInit::Uniform(Vector3::from(p.velocity_value.ok_or_else(|| {
                src.error_key("particles.velocity_value", "required with velocity = \"uniform\" (m/s)")
            })?)),
            "random" => VelocityInit::Random {
                temperature: non_negative(
                    src,
                    "particles.temperature",
                    p.temperature.ok_or_else(|| {
                        src.error_key("particles.temperature", "required with velocity = \"random\" (m^2/s^2)")
                    })?,
                )?,
                seed: p.seed.wrapping_add(1),
            },
            other => {
                return Err(src.error(
                    "particles.velocity",
                    format!("{other:?}"),
                    "one of \"zero\", \"uniform\", \"random\"",
                ))
            }
        };

    // --- time ------------------------------------------------------------------------
    let m_min = density * PI / 6.0 * d_min.powi(3);
    let contact_time = contact.contact_time(m_min / 2.0);
    let t = &raw.time;
    let dem_step = match exactly_one(
        src,
        &[("time.dem_step", t.dem_step.is_some()), ("time.dem_step_fraction", t.dem_step_fraction.is_some())],
    ) {
        Ok(0) => positive(src, "time.dem_step", t.dem_step.unwrap())?,
        Ok(_) => positive(src, "time.dem_step_fraction", t.dem_step_fraction.unwrap())? * contact_time,
        Err(_) if t.dem_step.is_none() && t.dem_step_fraction.is_none() => contact_time / 50.0,
        Err(e) => return Err(e),
    };
    let fraction = dem_step / contact_time;
    if fraction > MAX_STEP_FRACTION {
        let key = if t.dem_step.is_some() { "time.dem_step" } else { "time.dem_step_fraction" };
        let shown = if t.dem_step.is_some() { format!("{dem_step:e}") } else { format!("{fraction}") };
        return Err(src.error(key, shown, format!(
            "the DEM step is {fraction:.3} t_c (t_c = {contact_time:.4e} s); at most {MAX_STEP_FRACTION} t_c = {:.4e} s is allowed",
            MAX_STEP_FRACTION * contact_time
        )));
    }
    if fraction > WARN_STEP_FRACTION {
        warnings.push(format!(
            "DEM step {fraction:.3} t_c is coarser than t_c/20: restitution errors of order {:.1}%",
            100.0 * fraction * 0.35
        ));
    }
    let duration = match exactly_one(
        src,
        &[
            ("time.duration", t.duration.is_some()),
            ("time.duration_tstar", t.duration_tstar.is_some()),
            ("time.steps", t.steps.is_some()),
        ],
    )? {
        0 => positive(src, "time.duration", t.duration.unwrap())?,
        1 => {
            let ts = positive(src, "time.duration_tstar", t.duration_tstar.unwrap())?;
            let u_t = velocity_scale.ok_or_else(|| {
                src.error_key(
                    "time.duration_tstar",
                    "t* = t g/u_t needs a [fluid] and gravity; give `duration` in seconds",
                )
            })?;
            ts * u_t / g
        }
        _ => {
            let n = t.steps.unwrap();
            if n <= 0 {
                return Err(src.error("time.steps", n, "must be >= 1"));
            }
            n as f64 * dem_step
        }
    };
    let steps = t.steps.map(|s| s as u64).unwrap_or_else(|| (duration / dem_step).round().max(1.0) as u64);

    // --- output ----------------------------------------------------------------------
    let o = &raw.output;
    let stem = src.file.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "scene".into());
    let directory = o.directory.clone().map(PathBuf::from).unwrap_or_else(|| PathBuf::from("out").join(stem));
    let vtk_interval = o.vtk_interval.map(|v| positive(src, "output.vtk_interval", v)).transpose()?;
    let checkpoint_interval = match o.checkpoint_interval {
        Some(v) => positive(src, "output.checkpoint_interval", v)?,
        None => (steps as f64 * dem_step / 10.0).max(dem_step),
    };
    let series_interval = match o.series_interval {
        Some(v) => positive(src, "output.series_interval", v)?,
        None => (steps as f64 * dem_step / 100.0).max(dem_step),
    };

    // --- coupling ------------------------------------------------------------------------
    let coupling = match &raw.coupling {
        None => None,
        Some(c) if c.mode == "none" => None,
        Some(c) => {
            use crate::coupling::coupled::CouplingMode;
            let mode = match c.mode.as_str() {
                "one-way" => CouplingMode::OneWay,
                "two-way" => CouplingMode::TwoWay,
                "four-way" => CouplingMode::FourWay,
                other => {
                    return Err(src.error(
                        "coupling.mode",
                        format!("{other:?}"),
                        "one of \"none\", \"one-way\", \"two-way\", \"four-way\"",
                    ))
                }
            };
            if !mode.collisions() && domain.periodic.iter().any(|p| !p) {
                return Err(src.error(
                    "coupling.mode",
                    format!("{:?}", c.mode),
                    format!(
                        "\"four-way\" in a box with walls (domain.periodic = {:?}): one- and two-way coupling \
                         switch contacts off, wall contacts included, so particles would leave through the walls",
                        domain.periodic
                    ),
                ));
            }
            let f = fluid.as_ref().ok_or_else(|| {
                src.error_key("coupling", "a coupled scene needs a [fluid] table (density, viscosity, drag_law)")
            })?;
            if !f.terminal_velocity.is_finite() {
                return Err(
                    src.error_key("coupling", "a coupled scene needs gravity (the fluid step and t* scale with u_t)")
                );
            }
            let cells: [usize; 3] = match (c.cells, c.cell_size_in_diameters) {
                (Some(_), Some(_)) => {
                    return Err(src.error_key(
                        "coupling.cell_size_in_diameters",
                        "give only one of `coupling.cells`, `coupling.cell_size_in_diameters`",
                    ))
                }
                (Some(n), None) => {
                    if n.iter().any(|v| !(1..=4096).contains(v)) {
                        return Err(src.error(
                            "coupling.cells",
                            format!("{n:?}"),
                            "every count must be between 1 and 4096",
                        ));
                    }
                    [n[0] as usize, n[1] as usize, n[2] as usize]
                }
                (None, h) => {
                    let h = positive(src, "coupling.cell_size_in_diameters", h.unwrap_or(3.33))? * mean_diameter;
                    std::array::from_fn(|k| ((length[k] / h).round() as usize).max(1))
                }
            };
            let h_min = (0..3).map(|k| length[k] / cells[k] as f64).fold(f64::INFINITY, f64::min);
            if d_max / h_min > 14.0 {
                return Err(src.error_key("coupling.cells", format!("fluid cells of {h_min:.3e} m are smaller than a 14th of a particle ({d_max:.3e} m): the mapping kernels handle at most 16 cells per particle and axis")));
            }
            if crate::mapping::kernel_by_name(&c.kernel).is_none() {
                return Err(src.error(
                    "coupling.kernel",
                    format!("{:?}", c.kernel),
                    format!("one of {}", crate::mapping::KERNEL_NAMES.join(", ")),
                ));
            }
            let courant = match (c.fluid_step, c.courant) {
                (Some(_), Some(_)) => {
                    return Err(src.error_key(
                        "coupling.courant",
                        "give only one of `coupling.fluid_step` (fixed) and `coupling.courant` (adaptive)",
                    ))
                }
                (Some(_), None) => None,
                (None, co) => {
                    let co = co.unwrap_or(0.3);
                    if !(co > 0.0 && co <= 1.0) {
                        return Err(src.error("coupling.courant", co, "must be in (0, 1]"));
                    }
                    Some(co)
                }
            };
            let fluid_step = match c.fluid_step {
                Some(v) => positive(src, "coupling.fluid_step", v)?,
                // the longest step: the Courant limit at the terminal velocity
                None => courant.unwrap() * h_min / f.terminal_velocity,
            };
            if fluid_step < dem_step {
                return Err(src.error(
                    "coupling.fluid_step",
                    fluid_step,
                    format!("must not be shorter than the DEM step {dem_step:.4e} s"),
                ));
            }
            let substeps = (fluid_step / dem_step).round().max(1.0) as usize;
            let count = |key: &str, v: Option<i64>, default: usize| -> Result<usize, SceneError> {
                match v {
                    None => Ok(default),
                    Some(n) if (1..=100).contains(&n) => Ok(n as usize),
                    Some(n) => Err(src.error(key, n, "must be between 1 and 100")),
                }
            };
            let relax = |key: &str, v: Option<f64>, default: f64| -> Result<f64, SceneError> {
                match v {
                    None => Ok(default),
                    Some(x) if x > 0.0 && x <= 1.0 => Ok(x),
                    Some(x) => Err(src.error(key, x, "must be in (0, 1]")),
                }
            };
            let settings = crate::fluid::native::NativeSettings {
                density: f.fluid.density,
                viscosity: f.fluid.viscosity,
                gravity,
                mixture_density: None, // set when the particles are placed
                outer_correctors: count("coupling.outer_correctors", c.outer_correctors, 6)?,
                pressure_correctors: count("coupling.pressure_correctors", c.pressure_correctors, 2)?,
                velocity_relaxation: relax("coupling.velocity_relaxation", c.velocity_relaxation, 0.6)?,
                pressure_relaxation: relax("coupling.pressure_relaxation", c.pressure_relaxation, 0.3)?,
                void_fraction_time_derivative: c.void_fraction_time_derivative.unwrap_or(true),
                ..Default::default()
            };
            let fluctuating_drag = match &c.fluctuating_drag {
                None => None,
                Some(fd) => Some(crate::drag::forces::FluctuatingDrag {
                    relative_intensity: non_negative(
                        src,
                        "coupling.fluctuating_drag.relative_intensity",
                        fd.relative_intensity,
                    )?,
                    correlation_time: positive(src, "coupling.fluctuating_drag.correlation_time", fd.correlation_time)?,
                    seed: fd.seed,
                }),
            };
            let fluid_solver = match c.fluid_solver.as_deref().unwrap_or("native") {
                "native" => {
                    for (key, set) in [
                        ("coupling.exchange", c.exchange.is_some()),
                        ("coupling.exchange_timeout", c.exchange_timeout.is_some()),
                        ("coupling.openfoam_momentum_interpolation", c.openfoam_momentum_interpolation.is_some()),
                    ] {
                        if set {
                            return Err(src.error_key(key, "only with coupling.fluid_solver = \"openfoam\""));
                        }
                    }
                    FluidChoice::Native
                }
                "openfoam" => {
                    if domain.periodic != [true; 3] {
                        return Err(src.error_key(
                            "coupling.fluid_solver",
                            "the OpenFOAM case template is for fully periodic boxes (cyclic patches on every axis)",
                        ));
                    }
                    let name = c.exchange.clone().unwrap_or_else(|| "file".into());
                    let transport = crate::fluid::openfoam::exchange::Transport::parse(&name)
                        .ok_or_else(|| src.error("coupling.exchange", format!("{name:?}"), "one of file, shm"))?;
                    let timeout = match c.exchange_timeout {
                        Some(v) => positive(src, "coupling.exchange_timeout", v)?,
                        None => 600.0,
                    };
                    let name = c.openfoam_momentum_interpolation.clone().unwrap_or_else(|| "face".into());
                    let interpolation =
                        crate::fluid::openfoam::MomentumInterpolation::from_name(&name).ok_or_else(|| {
                            src.error(
                                "coupling.openfoam_momentum_interpolation",
                                format!("{name:?}"),
                                "one of face, cell",
                            )
                        })?;
                    FluidChoice::OpenFoam { transport, timeout, interpolation }
                }
                other => {
                    return Err(src.error("coupling.fluid_solver", format!("{other:?}"), "one of native, openfoam"))
                }
            };
            Some(CouplingSpec {
                fluid_solver,
                mode,
                cells,
                kernel: c.kernel.clone(),
                substeps,
                courant,
                fluid: settings,
                hydrodynamic_torque: c.hydrodynamic_torque.unwrap_or(false),
                fluctuating_drag,
                momentum_correction: c.momentum_correction.unwrap_or(true),
                min_void_fraction: match c.min_void_fraction {
                    Some(v) if (0.0..1.0).contains(&v) => v,
                    Some(v) => {
                        return Err(src.error(
                            "coupling.min_void_fraction",
                            format!("{v}"),
                            "a void fraction in [0, 1) (the run stops when a cell's eps falls below it)",
                        ))
                    }
                    None => 0.2,
                },
                drag_update_interval: match c.drag_update_interval {
                    None => crate::coupling::coupled::DEFAULT_DRAG_UPDATE_INTERVAL,
                    Some(n) if (1..=100_000).contains(&n) => n as usize,
                    Some(n) => {
                        return Err(src.error(
                            "coupling.drag_update_interval",
                            n,
                            "DEM substeps between evaluations of beta: an integer from 1 (every substep) to 100000",
                        ))
                    }
                },
            })
        }
    };

    // --- in-run filtered statistics ---------------------------------------------------
    let filter = match &raw.filter {
        None => None,
        Some(f) => {
            if coupling.is_none() {
                return Err(src.error_key("filter", "filtered statistics need a coupled scene ([coupling])"));
            }
            if domain.periodic.iter().any(|p| !p) {
                return Err(src.error(
                    "domain.periodic",
                    format!("{:?}", domain.periodic),
                    "filtered statistics ([filter]) wrap their boxes periodically: every axis must be periodic",
                ));
            }
            let mut st = crate::post::FilterSettings::default();
            if let Some(list) = &f.filters {
                if list.is_empty() {
                    return Err(src.error_key("filter.filters", "give at least one filter size"));
                }
                st.filters = list
                    .iter()
                    .map(|x| {
                        crate::post::FilterSize::parse(x).map_err(|m| src.error("filter.filters", format!("{x:?}"), m))
                    })
                    .collect::<Result<_, _>>()?;
            }
            let count = |key: &str, v: Option<i64>, default: usize| -> Result<usize, SceneError> {
                match v {
                    None => Ok(default),
                    Some(n) if n >= 1 => Ok(n as usize),
                    Some(n) => Err(src.error(key, n, "must be at least 1")),
                }
            };
            st.bins = count("filter.bins", f.bins, 100)?;
            st.blocks = count("filter.blocks", f.blocks, 5)?;
            st.min_samples = count("filter.min_samples", f.min_samples, 100)? as u64;
            if let Some(p) = f.phi_max {
                if !(p > 0.0 && p <= 1.0) {
                    return Err(src.error("filter.phi_max", p, "must be in (0, 1]"));
                }
                st.phi_max = p;
            }
            if let Some(t) = f.from_tstar {
                if !(t >= 0.0 && t.is_finite()) {
                    return Err(src.error("filter.from_tstar", t, "must be >= 0"));
                }
                st.from_tstar = t;
            }
            let u_t = fluid.as_ref().map(|f| f.terminal_velocity).unwrap_or(f64::NAN);
            let interval = match f.interval {
                Some(v) => positive(src, "filter.interval", v)?,
                None => 0.5 * u_t / gravity.norm(),
            };
            Some((st, interval))
        }
    };

    Ok(Scene {
        text: src.text.clone(),
        filter,
        coupling,
        source: src.file.clone(),
        domain,
        gravity,
        fluid,
        particles: ParticleSpec { diameters, positions, density, placement, velocity, mean_diameter },
        contact,
        contact_time,
        dem_step,
        steps,
        skin,
        output: OutputSpec {
            directory,
            vtk_interval,
            series_interval,
            checkpoint_interval,
            snapshot_interval: o.snapshot_interval.map(|v| positive(src, "output.snapshot_interval", v)).transpose()?,
        },
        dimensionless_input,
        warnings,
    })
}

enum SizeSampler {
    Mono(f64),
    List { values: Vec<f64>, cumulative: Vec<f64>, seed: u64 },
    LogNormal { median: f64, sigma: f64, min: f64, max: f64, seed: u64 },
    Uniform { min: f64, max: f64, seed: u64 },
    File { positions: Vec<Vector3<f64>>, diameters: Vec<f64> },
}

impl SizeSampler {
    fn seed(&self) -> u64 {
        match self {
            Self::List { seed, .. } | Self::LogNormal { seed, .. } | Self::Uniform { seed, .. } => *seed,
            _ => 0,
        }
    }
    fn mean(&self) -> f64 {
        match self {
            Self::Mono(d) => *d,
            Self::List { values, cumulative, .. } => {
                let mut prev = 0.0;
                values
                    .iter()
                    .zip(cumulative)
                    .map(|(v, c)| {
                        let w = c - prev;
                        prev = *c;
                        v * w
                    })
                    .sum()
            }
            Self::LogNormal { median, .. } => *median,
            Self::Uniform { min, max, .. } => 0.5 * (min + max),
            Self::File { diameters, .. } => diameters.iter().sum::<f64>() / diameters.len() as f64,
        }
    }
    fn sample(&self, rng: &mut Xoshiro256PlusPlus) -> f64 {
        match self {
            Self::Mono(d) => *d,
            Self::List { values, cumulative, .. } => {
                let u: f64 = rng.gen();
                values[cumulative.iter().position(|&c| u < c).unwrap_or(values.len() - 1)]
            }
            Self::LogNormal { median, sigma, min, max, .. } => {
                let n = Normal::new(median.ln(), *sigma).unwrap();
                loop {
                    let d = n.sample(rng).exp();
                    if d >= *min && d <= *max {
                        return d;
                    }
                }
            }
            Self::Uniform { min, max, .. } => min + (max - min) * rng.gen::<f64>(),
            Self::File { .. } => unreachable!("file sizes are not sampled"),
        }
    }
}

fn size_sampler(p: &file::ParticlesFile, kind: usize, src: &Source) -> Result<SizeSampler, SceneError> {
    Ok(match kind {
        0 => SizeSampler::Mono(positive(src, "particles.diameter", p.diameter.unwrap())?),
        1 => {
            let values = p.diameters.clone().unwrap();
            if values.is_empty() {
                return Err(src.error_key("particles.diameters", "must list at least one diameter"));
            }
            for &v in &values {
                positive(src, "particles.diameters", v)?;
            }
            let fr = p.number_fractions.clone().unwrap_or_else(|| vec![1.0; values.len()]);
            if fr.len() != values.len() || fr.iter().any(|&f| f.is_nan() || f < 0.0) || fr.iter().sum::<f64>() <= 0.0 {
                return Err(src.error(
                    "particles.number_fractions",
                    format!("{fr:?}"),
                    format!("needs {} non-negative numbers with a positive sum", values.len()),
                ));
            }
            let total: f64 = fr.iter().sum();
            let mut acc = 0.0;
            let cumulative = fr
                .iter()
                .map(|f| {
                    acc += f / total;
                    acc
                })
                .collect();
            SizeSampler::List { values, cumulative, seed: p.seed }
        }
        2 => {
            let dist = p.distribution.as_ref().unwrap();
            let seed = dist.seed.unwrap_or(p.seed);
            match dist.kind.as_str() {
                "lognormal" => {
                    let median = positive(
                        src,
                        "particles.distribution.median",
                        dist.median.ok_or_else(|| src.error_key("particles.distribution.median", "required (m)"))?,
                    )?;
                    let sigma = positive(
                        src,
                        "particles.distribution.sigma",
                        dist.sigma.ok_or_else(|| {
                            src.error_key("particles.distribution.sigma", "required (std. dev. of ln d)")
                        })?,
                    )?;
                    let min = dist.min.unwrap_or(median * (-3.0 * sigma).exp());
                    let max = dist.max.unwrap_or(median * (3.0 * sigma).exp());
                    if !(min > 0.0 && min < max) {
                        return Err(src.error("particles.distribution.min", min, "must be > 0 and below `max`"));
                    }
                    SizeSampler::LogNormal { median, sigma, min, max, seed }
                }
                "uniform" => {
                    let min = positive(
                        src,
                        "particles.distribution.min",
                        dist.min.ok_or_else(|| src.error_key("particles.distribution.min", "required (m)"))?,
                    )?;
                    let max = positive(
                        src,
                        "particles.distribution.max",
                        dist.max.ok_or_else(|| src.error_key("particles.distribution.max", "required (m)"))?,
                    )?;
                    if min >= max {
                        return Err(src.error("particles.distribution.max", max, "must exceed `min`"));
                    }
                    SizeSampler::Uniform { min, max, seed }
                }
                other => {
                    return Err(src.error(
                        "particles.distribution.kind",
                        format!("{other:?}"),
                        "one of \"lognormal\", \"uniform\"",
                    ))
                }
            }
        }
        _ => {
            let rel = p
                .placement_file
                .as_ref()
                .ok_or_else(|| src.error_key("particles.placement_file", "required with placement = \"file\""))?;
            let path = src.file.parent().unwrap_or(Path::new(".")).join(rel);
            let (positions, diameters) =
                read_particle_file(&path).map_err(|m| src.error("particles.placement_file", format!("{rel:?}"), m))?;
            SizeSampler::File { positions, diameters }
        }
    })
}

/// CSV with header `x,y,z,diameter` (m), one particle per line.
fn read_particle_file(path: &Path) -> Result<(Vec<Vector3<f64>>, Vec<f64>), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut pos = Vec::new();
    let mut dia = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || (n == 0 && line.starts_with('x')) {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split(',').map(|s| s.trim().parse::<f64>()).collect();
        match v {
            Ok(v) if v.len() == 4 && v.iter().all(|x| x.is_finite()) && v[3] > 0.0 => {
                pos.push(Vector3::new(v[0], v[1], v[2]));
                dia.push(v[3]);
            }
            _ => {
                return Err(format!(
                    "{}:{}: expected `x,y,z,diameter` with diameter > 0, got {line:?}",
                    path.display(),
                    n + 1
                ))
            }
        }
    }
    if pos.is_empty() {
        return Err(format!("{} holds no particles", path.display()));
    }
    Ok((pos, dia))
}

impl Scene {
    pub fn particle_count(&self) -> usize {
        self.particles.diameters.len()
    }

    pub fn volume_fraction(&self) -> f64 {
        self.particles.diameters.iter().map(|d| PI / 6.0 * d.powi(3)).sum::<f64>() / self.domain.volume()
    }

    /// Place the particles and build the DEM stage. Fails (before any step) when random
    /// insertion jams.
    pub fn build_dem(&self) -> Result<Dem, SceneError> {
        let radii: Vec<f64> = self.particles.diameters.iter().map(|d| 0.5 * d).collect();
        let err = |m: String| SceneError {
            file: self.source.clone(),
            key: Some("particles.placement".into()),
            value: None,
            location: None,
            message: m,
        };
        let positions = match &self.particles.placement {
            Placement::Random { seed } => {
                insertion::random_positions(&self.domain, &radii, *seed).map_err(|e| err(e.to_string()))?
            }
            Placement::Lattice => {
                let r_max = radii.iter().cloned().fold(0.0, f64::max);
                insertion::lattice_positions(&self.domain, radii.len(), r_max).map_err(|e| err(e.to_string()))?
            }
            Placement::File(_) => self.particles.positions.clone().unwrap(),
        };
        let mut particles = Particles::new(positions, radii, self.particles.density);
        match &self.particles.velocity {
            VelocityInit::Zero => {}
            VelocityInit::Uniform(v) => particles.velocity.iter_mut().for_each(|x| *x = *v),
            VelocityInit::Random { temperature, seed } => {
                particles.velocity = insertion::thermal_velocities(particles.len(), *temperature, *seed)
            }
        }
        Ok(Dem::new(particles, self.domain.clone(), self.contact, self.dem_step, self.gravity, self.skin))
    }

    /// Bytes the DEM stage will take, estimated before it is built: particle arrays,
    /// the half neighbour list at this phi and skin (an entry and its spring slot, 8 B,
    /// per pair within reach; the contact stage's hit buffer, 16 B per entry, while it
    /// runs), contact histories and force records, cells.
    pub fn estimated_dem_bytes(&self) -> f64 {
        let n = self.particle_count() as f64;
        let phi = self.volume_fraction();
        let d = self.particles.mean_diameter;
        let reach = 1.0 + self.skin / d;
        // pairs within reach per particle: half of 8 phi (1 + skin/d)^3 neighbours
        let pairs = 4.0 * phi * reach.powi(3);
        let cell = 2.0 * self.particles.diameters.iter().cloned().fold(0.0, f64::max) / 2.0 + self.skin;
        let cells = self.domain.volume() / cell.powi(3);
        n * (140.0 + 4.0 + (8.0 + 16.0) * pairs + 0.6 * 48.0) + 4.0 * cells
    }

    /// Heap the run will take, per stage (bytes). Per-particle and per-cell constants are
    /// measured (tests/stages.rs counts the real heap of runs against this estimate);
    /// the OpenFOAM solver's own memory is in its process and not counted.
    pub fn memory_estimate(&self) -> MemoryEstimate {
        let dem = self.estimated_dem_bytes();
        let n = self.particle_count() as f64;
        let cells = self.coupling.as_ref().map(|c| (c.cells[0] * c.cells[1] * c.cells[2]) as f64).unwrap_or(0.0);
        // while a VTK or snapshot file is written: a synchronized copy of the particles and
        // the encoded file
        let output = if self.output.vtk_interval.is_some() || self.output.snapshot_interval.is_some() {
            OUTPUT_BYTES_PER_PARTICLE * n + OUTPUT_BYTES_PER_CELL * cells
        } else {
            0.0
        };
        let Some(c) = &self.coupling else {
            return MemoryEstimate { dem, output, ..Default::default() };
        };
        let fluid = match c.fluid_solver {
            FluidChoice::Native => NATIVE_FLUID_BYTES_PER_CELL * cells,
            // the fields foamdem keeps of the peer and the exchange buffers
            FluidChoice::OpenFoam { .. } => OPENFOAM_SIDE_BYTES_PER_CELL * cells,
        };
        let mut coupling = COUPLING_BYTES_PER_PARTICLE * n + COUPLING_BYTES_PER_CELL * cells;
        if c.fluctuating_drag.is_some() {
            coupling += 48.0 * n;
        }
        if c.hydrodynamic_torque {
            coupling += 48.0 * n + 24.0 * cells;
        }
        let filter = match &self.filter {
            // summed-volume tables of the filtered fields and the per-particle samples
            Some((f, _)) => 200.0 * cells + 100.0 * n + 64.0 * (f.bins * f.filters.len()) as f64,
            None => 0.0,
        };
        MemoryEstimate { dem, fluid, coupling, filter, output }
    }

    /// What the run will contain, for `foamdem check` and the top of `foamdem run`.
    pub fn summary(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let n = self.particle_count();
        let l = self.domain.length;
        let d = self.particles.mean_diameter;
        let periodic: Vec<&str> = self.domain.periodic.iter().map(|&p| if p { "periodic" } else { "walls" }).collect();
        let _ = writeln!(s, "scene        {}", self.source.display());
        let _ = writeln!(
            s,
            "domain       {:.4e} x {:.4e} x {:.4e} m ({:.1} x {:.1} x {:.1} d), x {}, y {}, z {}",
            l.x,
            l.y,
            l.z,
            l.x / d,
            l.y / d,
            l.z / d,
            periodic[0],
            periodic[1],
            periodic[2]
        );
        let dmin = self.particles.diameters.iter().cloned().fold(f64::INFINITY, f64::min);
        let dmax = self.particles.diameters.iter().cloned().fold(0.0, f64::max);
        let sizes = if dmin == dmax {
            format!("d = {d:.4e} m")
        } else {
            format!("d = {dmin:.3e}..{dmax:.3e} m (mean {d:.3e})")
        };
        let _ = writeln!(
            s,
            "particles    {n}, {sizes}, rho_p = {} kg/m^3, phi = {:.4}, placement {:?}, velocity {:?}",
            self.particles.density,
            self.volume_fraction(),
            self.particles.placement,
            self.particles.velocity
        );
        if let Some(f) = &self.fluid {
            let _ = writeln!(
                s,
                "gas          rho_f = {:.4} kg/m^3, mu_f = {:.4e} Pa s, rho_p/rho_f = {:.1}{}",
                f.fluid.density,
                f.fluid.viscosity,
                self.particles.density / f.fluid.density,
                if self.dimensionless_input { " (from Re_p, Fr_p, density ratio)" } else { "" }
            );
            if f.terminal_velocity.is_finite() {
                let re = f.fluid.density * d * f.terminal_velocity_wen_yu / f.fluid.viscosity;
                let fr = f.terminal_velocity_wen_yu.powi(2) / (self.gravity.norm() * d);
                let _ = writeln!(
                    s,
                    "scales       u_t = {:.4} m/s ({}), Wen-Yu u_t = {:.4} m/s, Re_p = {re:.4}, Fr_p = {fr:.3}",
                    f.terminal_velocity, f.drag_law, f.terminal_velocity_wen_yu
                );
            } else {
                let _ = writeln!(s, "scales       no terminal velocity (no gravity): u_t, Re_p, Fr_p and t* undefined");
            }
        }
        let c = &self.contact;
        let _ = writeln!(
            s,
            "contact      k_n = {:.4e} N/m, e = {}, mu = {}, k_t/k_n = {:.4}, gamma_t/gamma_n = {}, rolling mu_r = {}",
            c.normal_stiffness,
            c.restitution,
            c.friction,
            c.tangential_stiffness_ratio,
            c.tangential_damping_ratio,
            c.rolling_friction
        );
        let _ = writeln!(
            s,
            "time         t_c = {:.4e} s, dt = {:.4e} s = t_c/{:.1}, {} steps = {:.4e} s{}",
            self.contact_time,
            self.dem_step,
            self.contact_time / self.dem_step,
            self.steps,
            self.steps as f64 * self.dem_step,
            self.fluid
                .as_ref()
                .filter(|f| f.terminal_velocity.is_finite())
                .map(|f| format!(
                    " = {:.2} t*",
                    self.steps as f64 * self.dem_step * self.gravity.norm() / f.terminal_velocity
                ))
                .unwrap_or_default()
        );
        let _ = writeln!(s, "stages:");
        let tangential = c.friction > 0.0 && c.tangential_stiffness_ratio > 0.0;
        let _ = writeln!(
            s,
            "  dem        normal spring-dashpot{}{}{}, Verlet skin {:.3} d",
            if tangential {
                " + tangential spring/slider (per-contact history)"
            } else {
                " (frictionless: no tangential history)"
            },
            if c.rolling_friction > 0.0 { " + rolling resistance" } else { "" },
            if self.domain.periodic.iter().any(|p| !p) { " + walls" } else { "" },
            self.skin / d
        );
        let _ = writeln!(s, "  gravity    {:?} m/s^2", self.gravity.as_slice());
        match &self.coupling {
            None => {
                let _ = writeln!(s, "  fluid      none (dry granular scene: no fluid grid, no mapping)");
            }
            Some(c) => {
                let l = self.domain.length;
                let _ = writeln!(
                    s,
                    "  fluid      {}, {}x{}x{} cells of {:.3} d, PIMPLE {} outer / {} pressure correctors, fluid step {}{:.4e} s = {} DEM steps{}",
                    match &c.fluid_solver {
                        FluidChoice::Native => "native finite volume".to_string(),
                        FluidChoice::OpenFoam { transport, timeout, interpolation } => format!(
                            "OpenFOAM foamdemFoam co-simulation ({} exchange, {} momentum interpolation, peer timeout {timeout} s, case in {}; {})",
                            transport.name(),
                            interpolation.name(),
                            self.output.directory.join("openfoam").display(),
                            match crate::fluid::openfoam::find_installation() {
                                Ok(i) => format!("solver {}", i.solver.display()),
                                Err(e) => format!("NOT READY: {e}"),
                            }
                        ),
                    },
                    c.cells[0], c.cells[1], c.cells[2], l.x / c.cells[0] as f64 / d, c.fluid.outer_correctors, c.fluid.pressure_correctors,
                    if c.courant.is_some() { "up to " } else { "" },
                    c.substeps as f64 * self.dem_step, c.substeps,
                    c.courant.map(|co| format!(", shortened to keep the gas Courant number <= {co}")).unwrap_or_default()
                );
                let _ = writeln!(
                    s,
                    "  coupling   {:?}: {} kernel, drag {} ({}), mixture-weight pressure split{}",
                    c.mode,
                    c.kernel,
                    self.fluid.as_ref().map(|f| f.drag_law.as_str()).unwrap_or("?"),
                    if c.drag_update_interval == 1 {
                        "beta at every DEM step".to_string()
                    } else {
                        format!(
                            "gas at the particles and beta every {} DEM steps and at neighbour rebuilds",
                            c.drag_update_interval
                        )
                    },
                    if c.mode.collisions() { "" } else { ", no collisions" }
                );
                let mut on = Vec::new();
                let mut off = vec![];
                match self.fluid.as_ref().and_then(|f| f.filtered.as_ref()) {
                    Some(fs) => on.push(format!(
                        "filtered drag correction {} on {} ({}), filter {} cell(s)",
                        fs.model,
                        self.fluid.as_ref().map(|f| f.drag_law.as_str()).unwrap_or("?"),
                        fs.coefficients_file
                            .as_ref()
                            .map(|p| format!("coefficients from {}", p.display()))
                            .unwrap_or_else(|| "published coefficients".into()),
                        fs.filter_size_in_cells
                    )),
                    None => off.push("filtered drag correction"),
                }
                if c.hydrodynamic_torque {
                    on.push("hydrodynamic torque (Dennis et al. C_R; reaction on the gas neglected)".to_string());
                } else {
                    off.push("hydrodynamic torque");
                }
                match &c.fluctuating_drag {
                    Some(fd) => on.push(format!(
                        "fluctuating drag (Ornstein-Uhlenbeck, {} x |mean drag|, correlation time {:.3e} s, seed {})",
                        fd.relative_intensity, fd.correlation_time, fd.seed
                    )),
                    None => off.push("fluctuating drag"),
                }
                for o in on {
                    let _ = writeln!(s, "  ON         {o}");
                }
                let _ = writeln!(s, "  off        {} (not requested)", off.join(", "));
            }
        }
        let _ = writeln!(
            s,
            "  output     {} (series every {:.3e} s{})",
            self.output.directory.display(),
            self.output.series_interval,
            self.output.vtk_interval.map(|v| format!(", VTK every {v:.3e} s")).unwrap_or_else(|| ", no VTK".into())
        );
        let m = self.memory_estimate();
        let mut parts = vec![format!("DEM {:.1} MB ({:.0} bytes/particle)", m.dem / 1e6, m.dem / n.max(1) as f64)];
        if let Some(c) = &self.coupling {
            let cells = (c.cells[0] * c.cells[1] * c.cells[2]) as f64;
            parts.push(format!(
                "gas {:.1} MB ({:.0} bytes/cell{})",
                m.fluid / 1e6,
                m.fluid / cells,
                if matches!(c.fluid_solver, FluidChoice::OpenFoam { .. }) {
                    "; OpenFOAM's own process not counted"
                } else {
                    ""
                }
            ));
            parts.push(format!("coupling {:.1} MB", m.coupling / 1e6));
        }
        if self.filter.is_some() {
            parts.push(format!("filter {:.1} MB", m.filter / 1e6));
        }
        if m.output > 0.0 {
            parts.push(format!("output buffers {:.1} MB while writing", m.output / 1e6));
        }
        let _ = writeln!(s, "memory       about {:.1} MB: {}", m.total() / 1e6, parts.join(", "));
        for w in &self.warnings {
            let _ = writeln!(s, "warning      {w}");
        }
        s
    }
}
