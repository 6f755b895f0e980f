//! Helpers shared by the OpenFOAM test files.

/// The installation; a test that needs it fails (with how to install it) when it is
/// missing. The OpenFOAM tests are `#[ignore]`d so a plain `cargo test` skips them visibly;
/// scripts/test installs OpenFOAM and runs them with `--ignored`.
pub fn installed() -> foamdem::fluid::openfoam::Installation {
    foamdem::fluid::openfoam::find_installation().unwrap_or_else(|e| panic!("{e}"))
}

/// foamdemFoam on `grid` with the native solver's settings, its case in `dir` (a peer
/// silent for 120 s fails the test).
#[allow(dead_code)] // not every test file that includes this module starts a solver
pub fn openfoam_solver(
    grid: &foamdem::mapping::Grid,
    settings: &foamdem::fluid::native::NativeSettings,
    dir: &std::path::Path,
    transport: foamdem::fluid::openfoam::exchange::Transport,
    interpolation: foamdem::fluid::openfoam::MomentumInterpolation,
) -> foamdem::fluid::openfoam::OpenFoamSolver {
    let o = foamdem::fluid::openfoam::OpenFoamOptions {
        transport,
        case_dir: dir.to_path_buf(),
        timeout: std::time::Duration::from_secs(120),
        write_interval: 1e9,
        installation: installed(),
        momentum_interpolation: interpolation,
        processes: 1,
    };
    foamdem::fluid::openfoam::OpenFoamSolver::new(grid.clone(), settings.clone(), o).unwrap()
}
