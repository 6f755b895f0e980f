//! Scenes: read a TOML scene (with `--set` overrides), check every value before any work
//! starts, and resolve it into dimensional inputs ([`Scene`]) from which the stages are built.
//!
//! Keys are documented in docs/scenes.md.

mod contact;
mod coupling;
mod domain;
mod error;
mod file;
mod filter;
mod gas;
pub mod limits;
mod output;
pub mod overrides;
mod particles;
mod sizes;
mod summary;
mod time;

pub use error::{SceneError, Source};

use crate::dem::{insertion, ContactParams, Dem, Domain, Particles};
use crate::drag::{self, Fluid};
use domain::DomainSpec;
use file::SceneFile;
use nalgebra::Vector3;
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
    pub drag_law: drag::LawChoice,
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
    pub model: &'static drag::filtered::CorrectionChoice,
    /// Radl-Sundaresan coefficients read from a file (`None`: the published ones)
    pub coefficients: Option<drag::filtered::RadlSundaresanCoefficients>,
    pub coefficients_file: Option<PathBuf>,
    pub filter_size_in_cells: f64,
}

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
    pub kernel: crate::mapping::KernelChoice,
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
        /// `coupling.openfoam_processes`: 1 serial, more decomposed over mpirun
        processes: usize,
    },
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
    /// processes along x, y, z of a run over processes (`domain.process_grid`); `None`:
    /// slabs along y
    pub process_grid: Option<[usize; 3]>,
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
    let src = Source::new(path.to_path_buf(), doc.to_string()).with_overrides(overridden, text);
    non_finite_numbers(doc.as_table(), "", &src)?;
    let raw: SceneFile = toml::from_str(&src.text).map_err(|e| src.from_toml(&e))?;
    resolve(raw, &src)
}

/// The scene text `text` with the `[coupling]` keys that only the OpenFOAM solver reads
/// taken out (and `coupling.fluid_solver`), so that a run made with OpenFOAM resumes in
/// the native solver from its own scene; `text` unchanged if it does not parse (the
/// scene's reader then says why).
pub fn without_openfoam_keys(text: &str) -> String {
    let Ok(mut doc) = text.parse::<toml_edit::DocumentMut>() else { return text.to_string() };
    if let Some(c) = doc.get_mut("coupling").and_then(|c| c.as_table_like_mut()) {
        for key in coupling::OPENFOAM_ONLY_KEYS.iter().chain(&["fluid_solver"]) {
            c.remove(key);
        }
    }
    doc.to_string()
}

/// TOML allows nan and inf: refuse them anywhere in the scene, by key, before any value
/// is read (a NaN passes every `<` and `>` check a resolver makes).
fn non_finite_numbers(table: &dyn toml_edit::TableLike, prefix: &str, src: &Source) -> Result<(), SceneError> {
    fn value(v: &toml_edit::Value, key: &str, src: &Source) -> Result<(), SceneError> {
        match v {
            toml_edit::Value::Float(f) if !f.value().is_finite() => {
                Err(src.error(key, f.value(), "must be a finite number (nan and inf are not allowed)"))
            }
            toml_edit::Value::Array(a) => a.iter().try_for_each(|x| value(x, key, src)),
            toml_edit::Value::InlineTable(t) => non_finite_numbers(t, key, src),
            _ => Ok(()),
        }
    }
    for (k, item) in table.iter() {
        let key = if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
        match item {
            toml_edit::Item::Value(v) => value(v, &key, src)?,
            toml_edit::Item::Table(t) => non_finite_numbers(t, &key, src)?,
            toml_edit::Item::ArrayOfTables(a) => a.iter().try_for_each(|t| non_finite_numbers(t, &key, src))?,
            toml_edit::Item::None => {}
        }
    }
    Ok(())
}

/// A key that must be given and be a finite number > 0; `what` says what it is (its unit).
fn required_positive(src: &Source, key: &str, v: Option<f64>, what: &str) -> Result<f64, SceneError> {
    positive(src, key, v.ok_or_else(|| src.error_key(key, format!("required ({what})")))?)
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

/// One resolver per scene table, in the order their values depend on each other: sizes
/// set the length scale, the gas sets the velocity scale, both set the contact stiffness,
/// the contact sets the DEM step. Counts and memory are estimated and bounded before
/// anything of the scene's size is allocated.
fn resolve(raw: SceneFile, src: &Source) -> Result<Scene, SceneError> {
    let mut warnings = Vec::new();
    let gravity = Vector3::from(raw.physics.gravity);
    if !gravity.iter().all(|g| g.is_finite()) {
        return Err(src.error("physics.gravity", format!("{:?}", raw.physics.gravity), "must be finite"));
    }
    let g = gravity.norm();
    let max_particles = limits::max_particles();
    let sampler = sizes::resolve(&raw.particles, src, max_particles)?;
    let mean_diameter = sampler.mean();
    let gas = gas::resolve(&raw, src, mean_diameter, g, &mut warnings)?;
    let density = gas.particle_density;
    let velocity_scale = gas.fluid.as_ref().map(|f| f.terminal_velocity).filter(|u| u.is_finite());
    let contact = contact::resolve(&raw.contact, src, density, mean_diameter, velocity_scale)?;
    let dom = domain::resolve(&raw, src, mean_diameter)?;
    let placed = particles::resolve(&raw.particles, src, &sampler, &dom, max_particles, &mut warnings)?;
    let d_max = placed.diameters.iter().cloned().fold(0.0, f64::max);
    let d_min = placed.diameters.iter().cloned().fold(f64::INFINITY, f64::min);
    let time = time::resolve(&raw.time, src, &contact, density, d_min, velocity_scale, g, &mut warnings)?;
    let output = output::resolve(&raw.output, src, time.steps, time.dem_step)?;
    let coupling = match &raw.coupling {
        None => None,
        Some(c) => {
            coupling::resolve(c, src, gas.fluid.as_ref(), &dom.domain, mean_diameter, d_max, time.dem_step, gravity)?
        }
    };
    if coupling.as_ref().is_some_and(|c| matches!(c.fluid_solver, FluidChoice::OpenFoam { .. })) {
        if let Some(bad) = crate::fluid::openfoam::case::unusable_path_character(&output.directory) {
            return Err(src.error(
                "output.directory",
                format!("{:?}", output.directory.display().to_string()),
                format!(
                    "has {bad:?}: OpenFOAM (coupling.fluid_solver = \"openfoam\") cannot work in a folder whose \
                     path has whitespace, quotes, ';', '{{', '}}' or '$' (it drops them from the case path)"
                ),
            ));
        }
    }
    let filter = match &raw.filter {
        None => None,
        Some(f) => {
            let u_t = gas.fluid.as_ref().map(|f| f.terminal_velocity).unwrap_or(f64::NAN);
            filter::resolve(f, src, coupling.is_some(), &dom.domain, u_t, gravity)?
        }
    };
    let scene = Scene {
        text: src.text.clone(),
        filter,
        coupling,
        source: src.file.clone(),
        domain: dom.domain,
        gravity,
        fluid: gas.fluid,
        particles: ParticleSpec {
            diameters: placed.diameters,
            positions: placed.positions,
            density,
            placement: placed.placement,
            velocity: placed.velocity,
            mean_diameter,
        },
        contact,
        contact_time: time.contact_time,
        dem_step: time.dem_step,
        steps: time.steps,
        skin: dom.skin,
        process_grid: dom.process_grid,
        output,
        dimensionless_input: raw.dimensionless.is_some(),
        warnings,
    };
    let count_key = match (&raw.particles.volume_fraction, &raw.particles.placement_file) {
        (Some(_), _) => "particles.volume_fraction",
        (None, Some(_)) => "particles.placement_file",
        (None, None) => "particles.count",
    };
    let cells_key = match raw.coupling.as_ref().and_then(|c| c.cells) {
        Some(_) => "coupling.cells",
        None => "coupling.cell_size_in_diameters",
    };
    limits::check_memory(&scene, src, count_key, cells_key)?;
    Ok(scene)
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
        let particles = self.build_particles()?;
        Ok(Dem::new(particles, self.domain.clone(), self.contact, self.dem_step, self.gravity, self.skin))
    }

    /// The particles of the start: placed, sized and moving as the scene says (the same
    /// on every call, so every process of a decomposed run builds the same ones).
    pub fn build_particles(&self) -> Result<Particles, SceneError> {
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
        Ok(particles)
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
}
