//! Particle-grid mapping: kernels (run-time selectable by name), deposition of the
//! coupling fields (void fraction, K, S), and trilinear interpolation back to particles.

pub mod deposit;
pub mod grid;
pub mod interpolate;
pub mod kernel;

pub use deposit::{deposit, CouplingFields, ParticleSample};
pub use grid::Grid;
pub use interpolate::{interpolate_scalars, interpolate_vectors, CornerTable};
pub use kernel::{
    kernel_by_name, kernel_choice, kernel_names, Centre, Kernel, KernelChoice, Quartic, Trilinear, KERNELS,
};
