//! The scene file as written: TOML tables read with serde. Unknown keys are refused
//! (`deny_unknown_fields`); the meaning of every key is in docs/scenes.md.

use serde::{Deserialize, Deserializer};

/// A vector of exactly N values: serde's fixed arrays take the first N of a longer TOML
/// array and drop the rest without a word, so the length is checked here.
fn exactly<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(d: D) -> Result<[T; N], D::Error> {
    let v: Vec<T> = Vec::deserialize(d)?;
    let n = v.len();
    v.try_into().map_err(|_| serde::de::Error::custom(format!("expected exactly {N} values (x, y, z), found {n}")))
}

fn exactly_opt<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(
    d: D,
) -> Result<Option<[T; N]>, D::Error> {
    match Option::<Vec<T>>::deserialize(d)? {
        None => Ok(None),
        Some(v) => {
            let n = v.len();
            v.try_into()
                .map(Some)
                .map_err(|_| serde::de::Error::custom(format!("expected exactly {N} values (x, y, z), found {n}")))
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub domain: DomainFile,
    #[serde(default)]
    pub physics: PhysicsFile,
    pub fluid: Option<FluidFile>,
    pub dimensionless: Option<DimensionlessFile>,
    pub particles: ParticlesFile,
    #[serde(default)]
    pub contact: ContactFile,
    #[serde(default)]
    pub neighbor: NeighborFile,
    pub time: TimeFile,
    #[serde(default)]
    pub output: OutputFile,
    pub coupling: Option<CouplingFile>,
    /// filtered statistics accumulated during the run (docs/filtered.md)
    pub filter: Option<FilterFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterFile {
    /// "3" (cells) or "10d" (particle diameters)
    pub filters: Option<Vec<String>>,
    /// s between accumulated states (default: 0.5 t*)
    pub interval: Option<f64>,
    pub from_tstar: Option<f64>,
    pub bins: Option<i64>,
    pub phi_max: Option<f64>,
    pub blocks: Option<i64>,
    pub min_samples: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CouplingFile {
    /// "none", "one-way", "two-way", "four-way"
    #[serde(default = "default_mode")]
    pub mode: String,
    /// fluid cells per axis
    #[serde(default, deserialize_with = "exactly_opt")]
    pub cells: Option<[i64; 3]>,
    /// or the fluid cell size in mean particle diameters
    pub cell_size_in_diameters: Option<f64>,
    #[serde(default = "default_kernel")]
    pub kernel: String,
    /// s, fixed; default: adaptive with `courant`
    pub fluid_step: Option<f64>,
    /// Courant limit of the adaptive fluid step (default 0.3)
    pub courant: Option<f64>,
    pub outer_correctors: Option<i64>,
    pub pressure_correctors: Option<i64>,
    pub velocity_relaxation: Option<f64>,
    pub pressure_relaxation: Option<f64>,
    pub void_fraction_time_derivative: Option<bool>,
    /// torque of the gas on spinning particles (off by default)
    pub hydrodynamic_torque: Option<bool>,
    /// return each coupling step's momentum imbalance to the gas at the next step
    /// (fully periodic boxes; on by default)
    pub momentum_correction: Option<bool>,
    /// the run stops when a cell's mapped void fraction falls below this (default 0.2)
    pub min_void_fraction: Option<f64>,
    /// u, grad p, eps at the particles and beta re-evaluated every this many DEM substeps
    /// (default 1: every substep)
    pub drag_update_interval: Option<i64>,
    /// stochastic fluctuating drag (off by default)
    pub fluctuating_drag: Option<FluctuatingDragFile>,
    /// "native" (default) or "openfoam" (the foamdemFoam co-simulation)
    pub fluid_solver: Option<String>,
    /// OpenFOAM exchange transport: "file" (default) or "shm"
    pub exchange: Option<String>,
    /// s the OpenFOAM peer may stay silent before the run stops (default 600)
    pub exchange_timeout: Option<f64>,
    /// foamdemFoam's momentum interpolation: "face" (default) or "cell" (pimpleFoam's)
    pub openfoam_momentum_interpolation: Option<String>,
    /// OpenFOAM processors foamdemFoam runs on (default 1; more: decomposePar and mpirun)
    pub openfoam_processes: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluctuatingDragFile {
    /// standard deviation per component over |mean drag|
    pub relative_intensity: f64,
    /// s
    pub correlation_time: f64,
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_mode() -> String {
    "four-way".into()
}
fn default_kernel() -> String {
    "quartic".into()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainFile {
    /// m
    #[serde(default, deserialize_with = "exactly_opt")]
    pub size: Option<[f64; 3]>,
    /// in particle diameters (the mean diameter for polydisperse scenes)
    #[serde(default, deserialize_with = "exactly_opt")]
    pub size_in_diameters: Option<[f64; 3]>,
    #[serde(default = "all_true", deserialize_with = "exactly")]
    pub periodic: [bool; 3],
    /// processes along x, y, z in a run over processes (their product is the process
    /// count); unset: slabs along y
    #[serde(default, deserialize_with = "exactly_opt")]
    pub process_grid: Option<[usize; 3]>,
}

fn all_true() -> [bool; 3] {
    [true; 3]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsFile {
    /// m/s^2
    #[serde(default = "default_gravity", deserialize_with = "exactly")]
    pub gravity: [f64; 3],
}

impl Default for PhysicsFile {
    fn default() -> Self {
        Self { gravity: default_gravity() }
    }
}

fn default_gravity() -> [f64; 3] {
    [0.0, -9.81, 0.0]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidFile {
    /// kg/m^3
    pub density: Option<f64>,
    /// dynamic viscosity, Pa s
    pub viscosity: Option<f64>,
    #[serde(default = "default_drag_law")]
    pub drag_law: String,
    /// coarse-grid correction of the drag law: "none", "radl-sundaresan",
    /// "radl-sundaresan-alternative", "igci2012", "sarkar2016"
    pub filtered_correction: Option<String>,
    /// JSON coefficients for "radl-sundaresan" (e.g. fitted_radl_sundaresan.json of
    /// `foamdem filter`), relative to the scene file
    pub filtered_coefficients: Option<String>,
    /// filter size Delta_f in fluid cells (default 1: the coarse grid's cell)
    pub filter_size_in_cells: Option<f64>,
}

fn default_drag_law() -> String {
    "beetstra".into()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DimensionlessFile {
    pub re_p: f64,
    pub fr_p: f64,
    pub density_ratio: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticlesFile {
    pub count: Option<i64>,
    pub volume_fraction: Option<f64>,
    /// m, monodisperse
    pub diameter: Option<f64>,
    /// m, a discrete list of sizes ...
    pub diameters: Option<Vec<f64>>,
    /// ... drawn with these number fractions (default equal)
    pub number_fractions: Option<Vec<f64>>,
    pub distribution: Option<DistributionFile>,
    /// kg/m^3
    pub density: Option<f64>,
    #[serde(default = "default_placement")]
    pub placement: String,
    pub placement_file: Option<String>,
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default = "default_velocity")]
    pub velocity: String,
    #[serde(default, deserialize_with = "exactly_opt")]
    pub velocity_value: Option<[f64; 3]>,
    /// granular temperature, m^2/s^2 (per-component variance)
    pub temperature: Option<f64>,
}

fn default_placement() -> String {
    "random".into()
}
fn default_seed() -> u64 {
    1
}
fn default_velocity() -> String {
    "zero".into()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistributionFile {
    /// "lognormal" or "uniform"
    pub kind: String,
    /// lognormal: median diameter (m); uniform: lower bound
    pub median: Option<f64>,
    /// lognormal: standard deviation of ln d
    pub sigma: Option<f64>,
    /// truncation (m)
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub seed: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactFile {
    /// k_n, N/m
    pub stiffness: Option<f64>,
    /// k_n = rho_p d u_t^2 / gamma_star
    pub gamma_star: Option<f64>,
    pub restitution: Option<f64>,
    pub friction: Option<f64>,
    pub tangential_stiffness_ratio: Option<f64>,
    pub tangential_damping_ratio: Option<f64>,
    pub rolling_friction: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeighborFile {
    /// Verlet skin in (mean) particle diameters
    pub skin: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeFile {
    /// s
    pub dem_step: Option<f64>,
    /// of the contact time t_c
    pub dem_step_fraction: Option<f64>,
    /// s
    pub duration: Option<f64>,
    /// in t* = t g / u_t
    pub duration_tstar: Option<f64>,
    pub steps: Option<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputFile {
    pub directory: Option<String>,
    /// s between VTK particle snapshots (absent: none)
    pub vtk_interval: Option<f64>,
    /// s between rows of the CSV time series (absent: 100 rows over the run)
    pub series_interval: Option<f64>,
    /// s between checkpoints of a coupled run (absent: 10 over the run; one at the end always)
    pub checkpoint_interval: Option<f64>,
    /// s between binary snapshots for the filtered statistics (absent: none)
    pub snapshot_interval: Option<f64>,
}
