//! Helpers shared by the test files: the OpenFOAM installation and solver, and cases that
//! the native and the OpenFOAM tests both run.

/// The installation; a test that needs it fails (with how to install it) when it is
/// missing. The OpenFOAM tests are `#[ignore]`d so a plain `cargo test` skips them visibly;
/// scripts/test installs OpenFOAM and runs them with `--ignored`.
#[allow(dead_code)] // the native tests that share the cases below need no installation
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

/// A gas at rest under gravity between walls on y: a 4 x 16 x 4 grid of a 0.01 x 0.04 x
/// 0.01 m box (periodic x and z), the gas (rho 1.3 kg/m^3, mu 1.8e-5 Pa s, gravity -9.81
/// m/s^2 along y; `mixture` the mixture density of the pressure split, kg/m^3), and eps
/// and K that vary along y and x, so that any imbalance of the wall treatment with them
/// would set the gas moving. Returns the grid, the settings, eps and K.
#[allow(dead_code)] // not every test file that includes this module runs this case
pub fn resting_gas_between_walls(
    mixture: Option<f64>,
) -> (foamdem::mapping::Grid, foamdem::fluid::native::NativeSettings, Vec<f64>, Vec<f64>) {
    let g = nalgebra::Vector3::new(0.0, -9.81, 0.0);
    let grid = foamdem::mapping::Grid::new(nalgebra::Vector3::new(0.01, 0.04, 0.01), [4, 16, 4], [true, false, true]);
    let settings = foamdem::fluid::native::NativeSettings {
        density: 1.3,
        viscosity: 1.8e-5,
        gravity: g,
        mixture_density: mixture,
        ..Default::default()
    };
    let n = grid.n_cells();
    let (mut eps, mut k_implicit) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..4 {
        for j in 0..16 {
            for i in 0..4 {
                let c = grid.index(i, j, k);
                eps[c] = 0.7 + 0.25 * (0.4 * j as f64).sin() + 0.02 * i as f64;
                k_implicit[c] = 1e3 * (1.0 + (0.7 * j as f64).cos().powi(2));
            }
        }
    }
    (grid, settings, eps, k_implicit)
}
