//! `[fluid]` or `[dimensionless]`: the gas, the drag law, the terminal velocity that sets
//! every scale (t*, gamma*), and the filtered drag correction a coarse-grid scene asks for.

use super::file::{self, SceneFile};
use super::{positive, required_positive, FilteredSpec, FluidSpec, SceneError, Source};
use crate::drag::{self, Fluid};
use std::path::Path;

/// The gas of a scene (None: dry) and the particle density, which `[dimensionless]` sets.
pub(super) struct Gas {
    pub fluid: Option<FluidSpec>,
    pub particle_density: f64,
}

pub(super) fn resolve(
    raw: &SceneFile,
    src: &Source,
    mean_diameter: f64,
    g: f64,
    warnings: &mut Vec<String>,
) -> Result<Gas, SceneError> {
    let mut particle_density = raw.particles.density;
    let mut fluid = None;
    let mut filtered_raw: Option<&file::FluidFile> = None;
    if let Some(dl) = &raw.dimensionless {
        let f = raw.fluid.as_ref().ok_or_else(|| {
            src.error_key("dimensionless", "needs [fluid] with `density` (the gas density that fixes the scale)")
        })?;
        let rho_f = positive(
            src,
            "fluid.density",
            f.density.ok_or_else(|| src.error_key("fluid.density", "required with [dimensionless]"))?,
        )?;
        if f.viscosity.is_some() {
            return Err(src.error_key("fluid.viscosity", "follows from dimensionless.re_p; give one or the other"));
        }
        if raw.particles.density.is_some() {
            return Err(
                src.error_key("particles.density", "follows from dimensionless.density_ratio; give one or the other")
            );
        }
        let re = positive(src, "dimensionless.re_p", dl.re_p)?;
        let fr = positive(src, "dimensionless.fr_p", dl.fr_p)?;
        let ratio = positive(src, "dimensionless.density_ratio", dl.density_ratio)?;
        if ratio <= 1.0 {
            return Err(src.error(
                "dimensionless.density_ratio",
                ratio,
                "must be > 1 (particles heavier than the gas)",
            ));
        }
        if g == 0.0 {
            return Err(src.error_key("physics.gravity", "must be non-zero with [dimensionless] (Fr_p = u_t^2/(g d))"));
        }
        let u_t = (fr * g * mean_diameter).sqrt();
        let viscosity = rho_f * mean_diameter * u_t / re;
        particle_density = Some(ratio * rho_f);
        fluid = Some((Fluid { density: rho_f, viscosity }, f.drag_law.clone()));
        filtered_raw = Some(f);
    } else if let Some(f) = &raw.fluid {
        let density = required_positive(src, "fluid.density", f.density, "kg/m^3")?;
        let viscosity = required_positive(src, "fluid.viscosity", f.viscosity, "dynamic viscosity, Pa s")?;
        fluid = Some((Fluid { density, viscosity }, f.drag_law.clone()));
        filtered_raw = Some(f);
    }
    let filtered = match filtered_raw {
        Some(f) => filtered_spec(src, f)?,
        None => None,
    };
    let density = required_positive(src, "particles.density", particle_density, "kg/m^3")?;
    let fluid = match fluid {
        None => None,
        Some((fl, law_name)) => {
            let choice = drag::law_choice(&law_name).ok_or_else(|| {
                src.error(
                    "fluid.drag_law",
                    format!("{law_name:?}"),
                    format!("unknown drag law; one of {}", drag::law_names().join(", ")),
                )
            })?;
            let law = (choice.build)();
            let (u_t, u_wy) = if g > 0.0 && density > fl.density {
                let wy = drag::law_by_name("wen-yu").unwrap();
                (
                    drag::terminal_velocity(law.as_ref(), mean_diameter, density, &fl, g)
                        .map_err(|e| src.error_key("fluid", e.to_string()))?,
                    drag::terminal_velocity(wy.as_ref(), mean_diameter, density, &fl, g)
                        .map_err(|e| src.error_key("fluid", e.to_string()))?,
                )
            } else {
                (f64::NAN, f64::NAN)
            };
            if let Some(dl) = &raw.dimensionless {
                let u_scale = (dl.fr_p * g * mean_diameter).sqrt();
                let mismatch = (u_wy - u_scale).abs() / u_scale;
                if mismatch > 0.01 {
                    warnings.push(format!(
                        "Re_p, Fr_p and rho_p/rho_f are not consistent with a settling particle: u_t = sqrt(Fr_p g d) = {u_scale:.4} m/s but the Wen-Yu terminal velocity of the resulting gas is {u_wy:.4} m/s ({:.1}% apart)",
                        100.0 * mismatch
                    ));
                }
            }
            Some(FluidSpec {
                fluid: fl,
                drag_law: choice,
                terminal_velocity: u_t,
                terminal_velocity_wen_yu: u_wy,
                filtered: filtered.clone(),
            })
        }
    };
    Ok(Gas { fluid, particle_density: density })
}

/// `[fluid] filtered_correction`, `filtered_coefficients`, `filter_size_in_cells`.
fn filtered_spec(src: &Source, f: &file::FluidFile) -> Result<Option<FilteredSpec>, SceneError> {
    use drag::filtered::{correction_choice, CORRECTIONS};
    let name = f.filtered_correction.clone().unwrap_or_else(|| "none".into());
    if name == "none" {
        for (key, set) in [
            ("fluid.filtered_coefficients", f.filtered_coefficients.is_some()),
            ("fluid.filter_size_in_cells", f.filter_size_in_cells.is_some()),
        ] {
            if set {
                return Err(src.error_key(key, "only with fluid.filtered_correction set to a correction"));
            }
        }
        return Ok(None);
    }
    let model = correction_choice(&name).ok_or_else(|| {
        let names: Vec<&str> = std::iter::once("none").chain(CORRECTIONS.iter().map(|c| c.name)).collect();
        src.error("fluid.filtered_correction", format!("{name:?}"), format!("one of {}", names.join(", ")))
    })?;
    let size = match f.filter_size_in_cells {
        Some(v) => positive(src, "fluid.filter_size_in_cells", v)?,
        None => 1.0,
    };
    let (coefficients, coefficients_file) = match &f.filtered_coefficients {
        None => (None, None),
        Some(rel) => {
            if !model.takes_coefficients {
                return Err(src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    "coefficients files hold the Radl-Sundaresan form: use filtered_correction = \"radl-sundaresan\"",
                ));
            }
            let path = src.file.parent().unwrap_or(Path::new(".")).join(rel);
            let text = std::fs::read_to_string(&path).map_err(|e| {
                src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    format!("cannot read {}: {e}", path.display()),
                )
            })?;
            let c: drag::filtered::RadlSundaresanCoefficients = serde_json::from_str(&text).map_err(|e| {
                src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    format!("{}: not Radl-Sundaresan coefficients (h and a as piecewise cubics, as `foamdem filter` writes them): {e}", path.display()),
                )
            })?;
            if c.h.segments.is_empty() || c.a.segments.is_empty() {
                return Err(src.error(
                    "fluid.filtered_coefficients",
                    format!("{rel:?}"),
                    "h and a need at least one segment each",
                ));
            }
            (Some(c), Some(path))
        }
    };
    Ok(Some(FilteredSpec { model, coefficients, coefficients_file, filter_size_in_cells: size }))
}
