//! `[coupling]`: the gas grid, the coupling mode, the fluid step, the PIMPLE settings and
//! which gas solver runs (native or OpenFOAM).

use super::file::CouplingFile;
use super::{non_negative, positive, CouplingSpec, FluidChoice, FluidSpec, SceneError, Source};
use crate::coupling::coupled::CouplingMode;
use crate::dem::Domain;
use nalgebra::Vector3;

/// Most DEM steps in one fluid step: beyond this the gas is frozen for so long that the
/// coupling means nothing, and the count would not fit the substep arithmetic.
pub const MAX_SUBSTEPS: usize = 10_000_000;

#[allow(clippy::too_many_arguments)]
pub(super) fn resolve(
    c: &CouplingFile,
    src: &Source,
    fluid: Option<&FluidSpec>,
    domain: &Domain,
    mean_diameter: f64,
    d_max: f64,
    dem_step: f64,
    gravity: Vector3<f64>,
) -> Result<Option<CouplingSpec>, SceneError> {
    if c.mode == "none" {
        return Ok(None);
    }
    let mode = coupling_mode(c, src, domain)?;
    let f = fluid.ok_or_else(|| {
        src.error_key("coupling", "a coupled scene needs a [fluid] table (density, viscosity, drag_law)")
    })?;
    if !f.terminal_velocity.is_finite() {
        return Err(src.error_key("coupling", "a coupled scene needs gravity (the fluid step and t* scale with u_t)"));
    }
    let cells = grid_cells(c, src, domain, mean_diameter)?;
    let h_min = (0..3).map(|k| domain.length[k] / cells[k] as f64).fold(f64::INFINITY, f64::min);
    if d_max / h_min > 14.0 {
        return Err(src.error_key("coupling.cells", format!("fluid cells of {h_min:.3e} m are smaller than a 14th of a particle ({d_max:.3e} m): the mapping kernels handle at most 16 cells per particle and axis")));
    }
    let kernel = crate::mapping::kernel_choice(&c.kernel).ok_or_else(|| {
        src.error(
            "coupling.kernel",
            format!("{:?}", c.kernel),
            format!("one of {}", crate::mapping::kernel_names().join(", ")),
        )
    })?;
    let (courant, substeps) = fluid_step(c, src, h_min, f.terminal_velocity, dem_step)?;
    let settings = pimple_settings(c, src, f, gravity)?;
    let fluctuating_drag = match &c.fluctuating_drag {
        None => None,
        Some(fd) => Some(crate::drag::forces::FluctuatingDrag {
            relative_intensity: non_negative(
                src,
                "coupling.fluctuating_drag.relative_intensity",
                fd.relative_intensity,
            )?,
            correlation_time: positive(src, "coupling.fluctuating_drag.correlation_time", fd.correlation_time)?,
            seed: fd.seed,
        }),
    };
    let fluid_solver = fluid_solver(c, src, cells)?;
    Ok(Some(CouplingSpec {
        fluid_solver,
        mode,
        cells,
        kernel,
        substeps,
        courant,
        fluid: settings,
        hydrodynamic_torque: c.hydrodynamic_torque.unwrap_or(false),
        fluctuating_drag,
        momentum_correction: c.momentum_correction.unwrap_or(true),
        min_void_fraction: match c.min_void_fraction {
            Some(v) if (0.0..1.0).contains(&v) => v,
            Some(v) => {
                return Err(src.error(
                    "coupling.min_void_fraction",
                    format!("{v}"),
                    "a void fraction in [0, 1) (the run stops when a cell's eps falls below it)",
                ))
            }
            None => 0.2,
        },
        drag_update_interval: match c.drag_update_interval {
            None => crate::coupling::coupled::DEFAULT_DRAG_UPDATE_INTERVAL,
            Some(n) if (1..=100_000).contains(&n) => n as usize,
            Some(n) => {
                return Err(src.error(
                    "coupling.drag_update_interval",
                    n,
                    "DEM substeps between evaluations of beta: an integer from 1 (every substep) to 100000",
                ))
            }
        },
    }))
}

/// `coupling.mode`; one- and two-way coupling need a fully periodic box.
fn coupling_mode(c: &CouplingFile, src: &Source, domain: &Domain) -> Result<CouplingMode, SceneError> {
    let mode = match c.mode.as_str() {
        "one-way" => CouplingMode::OneWay,
        "two-way" => CouplingMode::TwoWay,
        "four-way" => CouplingMode::FourWay,
        other => {
            return Err(src.error(
                "coupling.mode",
                format!("{other:?}"),
                "one of \"none\", \"one-way\", \"two-way\", \"four-way\"",
            ))
        }
    };
    if !mode.collisions() && domain.periodic.iter().any(|p| !p) {
        return Err(src.error(
            "coupling.mode",
            format!("{:?}", c.mode),
            format!(
                "\"four-way\" in a box with walls (domain.periodic = {:?}): one- and two-way coupling \
                 switch contacts off, wall contacts included, so particles would leave through the walls",
                domain.periodic
            ),
        ));
    }
    Ok(mode)
}

/// The gas grid: `coupling.cells`, or `coupling.cell_size_in_diameters` (default 3.33 d).
fn grid_cells(c: &CouplingFile, src: &Source, domain: &Domain, mean_diameter: f64) -> Result<[usize; 3], SceneError> {
    let cells: [usize; 3] = match (c.cells, c.cell_size_in_diameters) {
        (Some(_), Some(_)) => {
            return Err(src.error_key(
                "coupling.cell_size_in_diameters",
                "give only one of `coupling.cells`, `coupling.cell_size_in_diameters`",
            ))
        }
        (Some(n), None) => {
            if n.iter().any(|v| !(1..=4096).contains(v)) {
                return Err(src.error("coupling.cells", format!("{n:?}"), "every count must be between 1 and 4096"));
            }
            [n[0] as usize, n[1] as usize, n[2] as usize]
        }
        (None, h) => {
            let given = h.unwrap_or(3.33);
            let h = positive(src, "coupling.cell_size_in_diameters", given)? * mean_diameter;
            if let Some(k) = (0..3).find(|&k| h > domain.length[k]) {
                return Err(src.error(
                    "coupling.cell_size_in_diameters",
                    given,
                    format!(
                        "a fluid cell of {given} d is larger than the box side {k} ({:.4} d): at most {:.4}",
                        domain.length[k] / mean_diameter,
                        domain.length.min() / mean_diameter
                    ),
                ));
            }
            std::array::from_fn(|k| ((domain.length[k] / h).round() as usize).max(1))
        }
    };
    Ok(cells)
}

/// The adaptive Courant number (None for a fixed `coupling.fluid_step`) and the DEM substeps
/// of the longest fluid step.
fn fluid_step(
    c: &CouplingFile,
    src: &Source,
    h_min: f64,
    terminal_velocity: f64,
    dem_step: f64,
) -> Result<(Option<f64>, usize), SceneError> {
    let courant = match (c.fluid_step, c.courant) {
        (Some(_), Some(_)) => {
            return Err(src.error_key(
                "coupling.courant",
                "give only one of `coupling.fluid_step` (fixed) and `coupling.courant` (adaptive)",
            ))
        }
        (Some(_), None) => None,
        (None, co) => {
            let co = co.unwrap_or(0.3);
            if !(co > 0.0 && co <= 1.0) {
                return Err(src.error("coupling.courant", co, "must be in (0, 1]"));
            }
            Some(co)
        }
    };
    let fluid_step = match c.fluid_step {
        Some(v) => positive(src, "coupling.fluid_step", v)?,
        // the longest step: the Courant limit at the terminal velocity
        None => courant.unwrap() * h_min / terminal_velocity,
    };
    if fluid_step < dem_step {
        return Err(src.error(
            "coupling.fluid_step",
            fluid_step,
            format!("must not be shorter than the DEM step {dem_step:.4e} s"),
        ));
    }
    let substeps = (fluid_step / dem_step).round().max(1.0);
    if substeps > MAX_SUBSTEPS as f64 {
        return Err(src.error(
            "coupling.fluid_step",
            fluid_step,
            format!("is {substeps:.3e} DEM steps of {dem_step:.4e} s; at most {MAX_SUBSTEPS} DEM steps per fluid step"),
        ));
    }
    Ok((courant, substeps as usize))
}

/// The PIMPLE loop of the gas step (correctors, relaxation, d(eps)/dt), native or OpenFOAM.
fn pimple_settings(
    c: &CouplingFile,
    src: &Source,
    f: &FluidSpec,
    gravity: Vector3<f64>,
) -> Result<crate::fluid::native::NativeSettings, SceneError> {
    let count = |key: &str, v: Option<i64>, default: usize| -> Result<usize, SceneError> {
        match v {
            None => Ok(default),
            Some(n) if (1..=100).contains(&n) => Ok(n as usize),
            Some(n) => Err(src.error(key, n, "must be between 1 and 100")),
        }
    };
    let relax = |key: &str, v: Option<f64>, default: f64| -> Result<f64, SceneError> {
        match v {
            None => Ok(default),
            Some(x) if x > 0.0 && x <= 1.0 => Ok(x),
            Some(x) => Err(src.error(key, x, "must be in (0, 1]")),
        }
    };
    let settings = crate::fluid::native::NativeSettings {
        density: f.fluid.density,
        viscosity: f.fluid.viscosity,
        gravity,
        mixture_density: None, // set when the particles are placed
        outer_correctors: count("coupling.outer_correctors", c.outer_correctors, 6)?,
        pressure_correctors: count("coupling.pressure_correctors", c.pressure_correctors, 2)?,
        velocity_relaxation: relax("coupling.velocity_relaxation", c.velocity_relaxation, 0.6)?,
        pressure_relaxation: relax("coupling.pressure_relaxation", c.pressure_relaxation, 0.3)?,
        void_fraction_time_derivative: c.void_fraction_time_derivative.unwrap_or(true),
        ..Default::default()
    };
    Ok(settings)
}

/// The `[coupling]` keys only the OpenFOAM solver reads.
pub(crate) const OPENFOAM_ONLY_KEYS: [&str; 4] =
    ["exchange", "exchange_timeout", "openfoam_momentum_interpolation", "openfoam_processes"];

/// `coupling.fluid_solver` and the keys only the OpenFOAM solver reads.
fn fluid_solver(c: &CouplingFile, src: &Source, cells: [usize; 3]) -> Result<FluidChoice, SceneError> {
    let choice = match c.fluid_solver.as_deref().unwrap_or("native") {
        "native" => {
            for (key, set) in [
                ("coupling.exchange", c.exchange.is_some()),
                ("coupling.exchange_timeout", c.exchange_timeout.is_some()),
                ("coupling.openfoam_momentum_interpolation", c.openfoam_momentum_interpolation.is_some()),
                ("coupling.openfoam_processes", c.openfoam_processes.is_some()),
            ] {
                if set {
                    return Err(src.error_key(key, "only with coupling.fluid_solver = \"openfoam\""));
                }
            }
            FluidChoice::Native
        }
        "openfoam" => {
            let name = c.exchange.clone().unwrap_or_else(|| "file".into());
            let transport = crate::fluid::openfoam::exchange::Transport::parse(&name)
                .ok_or_else(|| src.error("coupling.exchange", format!("{name:?}"), "one of file, shm"))?;
            let timeout = match c.exchange_timeout {
                Some(v) => positive(src, "coupling.exchange_timeout", v)?,
                None => 600.0,
            };
            let name = c.openfoam_momentum_interpolation.clone().unwrap_or_else(|| "face".into());
            let interpolation = crate::fluid::openfoam::MomentumInterpolation::from_name(&name).ok_or_else(|| {
                src.error("coupling.openfoam_momentum_interpolation", format!("{name:?}"), "one of face, cell")
            })?;
            // slabs along the longest axis (fluid::openfoam::case::decompose): at least
            // one plane of cells each
            let longest = cells.iter().copied().max().unwrap_or(1);
            let processes = match c.openfoam_processes {
                None => 1,
                Some(n) if n >= 1 && n as usize <= longest.min(1024) => n as usize,
                Some(n) => {
                    return Err(src.error(
                        "coupling.openfoam_processes",
                        n,
                        format!(
                            "must be between 1 and {} (the cells along the longest axis, at most 1024)",
                            longest.min(1024)
                        ),
                    ))
                }
            };
            FluidChoice::OpenFoam { transport, timeout, interpolation, processes }
        }
        other => return Err(src.error("coupling.fluid_solver", format!("{other:?}"), "one of native, openfoam")),
    };
    Ok(choice)
}
