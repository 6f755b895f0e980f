//! Helpers shared by the OpenFOAM test files.

/// The installation, or None (test skipped) unless FOAMDEM_REQUIRE_OPENFOAM is set (as
/// scripts/test sets it, so in CI a missing solver fails the suite).
pub fn installed() -> Option<foamdem::fluid::openfoam::Installation> {
    match foamdem::fluid::openfoam::find_installation() {
        Ok(i) => Some(i),
        Err(e) if std::env::var_os("FOAMDEM_REQUIRE_OPENFOAM").is_some() => panic!("{e}"),
        Err(e) => {
            eprintln!("SKIPPED (OpenFOAM): {e}");
            None
        }
    }
}
