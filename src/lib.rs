//! foamdem: a CFD-DEM (Euler-Lagrange) simulator for dense gas-particle flows.
pub mod dem;
