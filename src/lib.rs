//! foamdem: a CFD-DEM (Euler-Lagrange) simulator for dense gas-particle flows.
pub mod bench;
pub mod coupling;
pub mod dem;
pub mod drag;
pub mod fluid;
pub mod io;
pub mod mapping;
pub mod scene;
