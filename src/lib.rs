//! foamdem: a CFD-DEM (Euler-Lagrange) simulator for dense gas-particle flows.
//!
//! Stencil and particle loops index several parallel arrays with one cell or particle
//! index; clippy's iterator rewrite would obscure them.
#![allow(clippy::needless_range_loop)]
pub mod bench;
pub mod coupling;
pub mod dem;
pub mod drag;
pub mod fluid;
pub mod io;
pub mod mapping;
pub mod parallel;
pub mod pipeline;
pub mod post;
pub mod scene;
pub mod study;
pub mod team;
pub mod util;
