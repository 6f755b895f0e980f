//! Helpers shared by the OpenFOAM test files.

/// The installation; a test that needs it fails (with how to install it) when it is
/// missing. The OpenFOAM tests are `#[ignore]`d so a plain `cargo test` skips them visibly;
/// scripts/test installs OpenFOAM and runs them with `--ignored`.
pub fn installed() -> foamdem::fluid::openfoam::Installation {
    foamdem::fluid::openfoam::find_installation().unwrap_or_else(|e| panic!("{e}"))
}
