//! The gas phase: the `FluidSolver` seam, its native implementation (`native/`) and the
//! OpenFOAM co-simulation (`openfoam/`).
//!
//! A solver takes per cell the void fraction eps, the implicit coupling coefficient K
//! and the explicit source S (docs/physics.md section 4) and returns the cell-centred gas
//! velocity and pressure gradient.

pub mod native;
pub mod openfoam;

use crate::mapping::Grid;
use nalgebra::Vector3;

/// The tag of a gas state that holds a co-simulation peer's own state and, beside it, the
/// same gas in the native solver's form, so that either solver continues it.
const WITH_NATIVE_TAG: &[u8; 8] = b"FDGSNV01";

/// A peer's gas state `own` with its native form `native` (a native solver's checkpoint).
pub fn with_native(own: &[u8], native: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(16 + own.len() + native.len());
    b.extend_from_slice(WITH_NATIVE_TAG);
    b.extend_from_slice(&(own.len() as u64).to_le_bytes());
    b.extend_from_slice(own);
    b.extend_from_slice(native);
    b
}

/// The peer's own state and the native form of a [`with_native`] state; `None` for any
/// other gas state.
pub fn split_with_native(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let rest = bytes.strip_prefix(WITH_NATIVE_TAG.as_slice())?;
    let len = u64::from_le_bytes(rest.get(..8)?.try_into().ok()?) as usize;
    let body = &rest[8..];
    (len <= body.len()).then(|| body.split_at(len))
}

/// Per-cell coupling input for one fluid step.
#[derive(Clone, Debug)]
pub struct FluidInput<'a> {
    /// eps at the new time level
    pub void_fraction: &'a [f64],
    /// K (kg m^-3 s^-1)
    pub implicit: &'a [f64],
    /// S (N/m^3): the explicit part of the particle force on the gas
    pub explicit: &'a [Vector3<f64>],
}

/// Cell-centred results of a step.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct FluidState {
    /// interstitial gas velocity u (m/s)
    pub velocity: Vec<Vector3<f64>>,
    /// total pressure gradient grad p = grad p_dyn + rho_mix g in a periodic box (Pa/m)
    pub pressure_gradient: Vec<Vector3<f64>>,
    /// p_dyn (Pa), zero mean in a periodic box
    pub pressure: Vec<f64>,
}

/// What one step did: iterations, residuals and the continuity error.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct StepReport {
    pub time: f64,
    pub dt: f64,
    pub courant: f64,
    pub outer_iterations: usize,
    /// per pressure solve: iterations and final relative residual
    pub pressure_iterations: Vec<usize>,
    pub pressure_residuals: Vec<f64>,
    pub momentum_iterations: Vec<usize>,
    /// sum |div(eps u) + d eps/dt| V over sum |eps u . n| A: relative continuity error
    pub continuity_error: f64,
    /// mean removed from the pressure right-hand side (a periodic box needs it zero)
    pub pressure_rhs_mean: f64,
    /// the solver could not make the step (a co-simulation peer died, stalled or spoke
    /// another format); the coupled loop stops with this message
    pub failure: Option<String>,
}

/// Planes next to its own that a split gas reads of the coupling fields it is given
/// ([`FluidSolver::held_planes`]): the face void fractions, old levels and viscous links
/// of the slab's rows and of the faces just outside it (tests/parallel.rs puts NaN
/// beyond these planes and gets the same bits).
pub const INPUT_HALO: usize = 1;

pub trait FluidSolver {
    fn grid(&self) -> &Grid;
    /// Advance one fluid step of length `dt` (s) with the given coupling fields.
    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport;
    fn state(&self) -> FluidState;
    fn time(&self) -> f64;
    /// The length of the last step taken (s), `None` before the first: the coupled loop
    /// lets the next step grow by at most [`native::BDF2_MAX_STEP_RATIO`] over it, the
    /// bound inside which a variable-step BDF2 (native or OpenFOAM's backward) is stable.
    fn previous_step(&self) -> Option<f64>;
    /// Gas momentum sum rho_f eps u V (kg m/s).
    fn momentum(&self) -> Vector3<f64>;
    /// The void fraction before the first step (all stored time levels), so that the first
    /// d(eps)/dt is the particles' motion and not the switch from eps = 1.
    fn initialize_void_fraction(&mut self, eps: &[f64]);
    /// The solver's complete time-level state, to continue a run bitwise (a co-simulation
    /// peer is asked for its own, which can fail).
    fn checkpoint(&mut self) -> Result<Vec<u8>, String>;
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String>;
    /// Seconds spent in a co-simulation exchange (moving bytes, not waiting): 0 in-process.
    fn exchange_seconds(&self) -> f64 {
        0.0
    }
    /// The y-planes of the box this process holds, when the gas is split over the
    /// processes of a run and each holds its own planes (`team::slab` of ny): the coupling
    /// then gives its fields valid on them and [`INPUT_HALO`] planes either side, and
    /// reads [`Self::local_state`] there. `None`: every process holds the whole gas.
    fn held_planes(&self) -> Option<std::ops::Range<usize>> {
        None
    }
    /// The gas on the planes of [`Self::held_planes`] (undefined elsewhere): what a step
    /// leaves each process; [`Self::state`] is the whole gas (over processes, a gather:
    /// every process calls it).
    fn local_state(&self) -> FluidState {
        self.state()
    }
    /// A co-simulation peer that has died since the last step, noticed between exchanges
    /// (the coupled loop asks during the DEM substeps): `None` in-process.
    fn peer_failure(&self) -> Option<String> {
        None
    }
}
