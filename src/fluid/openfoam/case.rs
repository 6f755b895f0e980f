//! The OpenFOAM case foamdem writes for a run from the template in
//! openfoam-case/template/ (embedded in the binary), and the blockMesh call.

use crate::fluid::native::NativeSettings;
use crate::mapping::Grid;
use std::path::Path;
use std::process::Command;

const TEMPLATE: &[(&str, &str)] = &[
    ("system/controlDict", include_str!("../../../openfoam-case/template/system/controlDict")),
    ("system/fvSchemes", include_str!("../../../openfoam-case/template/system/fvSchemes")),
    ("system/fvSolution", include_str!("../../../openfoam-case/template/system/fvSolution")),
    ("system/blockMeshDict", include_str!("../../../openfoam-case/template/system/blockMeshDict")),
    ("constant/transportProperties", include_str!("../../../openfoam-case/template/constant/transportProperties")),
    ("0/U", include_str!("../../../openfoam-case/template/0/U")),
    ("0/p", include_str!("../../../openfoam-case/template/0/p")),
    ("0/voidfraction", include_str!("../../../openfoam-case/template/0/voidfraction")),
];

fn num(v: f64) -> String {
    format!("{v:.17e}")
}

/// Fill the template for `grid` and the PIMPLE settings of the native solver (the same
/// numbers reach both solvers). `write_interval`: s between OpenFOAM field writes.
pub fn write_case(
    dir: &Path,
    grid: &Grid,
    s: &NativeSettings,
    write_interval: f64,
    interpolation: super::MomentumInterpolation,
) -> Result<(), String> {
    if grid.periodic != [true; 3] {
        return Err("the OpenFOAM case template is for fully periodic boxes (cyclic patches on every axis)".into());
    }
    let l = grid.length();
    let rho_mix = s.mixture_density.unwrap_or(s.density);
    let vars: Vec<(&str, String)> = vec![
        ("NX", grid.dims[0].to_string()),
        ("NY", grid.dims[1].to_string()),
        ("NZ", grid.dims[2].to_string()),
        ("LX", num(l.x)),
        ("LY", num(l.y)),
        ("LZ", num(l.z)),
        ("NU", num(s.viscosity / s.density)),
        ("RHO_F", num(s.density)),
        ("RHO_MIX", num(rho_mix)),
        ("GX", num(s.gravity.x)),
        ("GY", num(s.gravity.y)),
        ("GZ", num(s.gravity.z)),
        ("PGX", num(s.mean_pressure_gradient.x)),
        ("PGY", num(s.mean_pressure_gradient.y)),
        ("PGZ", num(s.mean_pressure_gradient.z)),
        ("DT", num(1e-4)),
        ("WRITE_INTERVAL", num(write_interval)),
        ("DDT", if s.bdf2 { "backward".into() } else { "Euler".into() }),
        ("P_TOL", num(s.pressure_tolerance)),
        ("P_RELTOL", num(s.pressure_relative_tolerance)),
        ("U_TOL", num(s.momentum_tolerance)),
        ("OUTER", s.outer_correctors.to_string()),
        ("PISO", s.pressure_correctors.to_string()),
        ("DDT_EPS", if s.void_fraction_time_derivative { "yes".into() } else { "no".into() }),
        ("P_RELAX", num(s.pressure_relaxation)),
        ("U_RELAX", num(s.velocity_relaxation)),
        ("MOMENTUM_INTERPOLATION", interpolation.name().into()),
    ];
    for (rel, text) in TEMPLATE {
        let mut t = text.to_string();
        for (k, v) in &vars {
            t = t.replace(&format!("{{{{{k}}}}}"), v);
        }
        if let Some(at) = t.find("{{") {
            return Err(format!("template {rel}: unfilled placeholder near `{}`", &t[at..(at + 20).min(t.len())]));
        }
        let path = dir.join(rel);
        std::fs::create_dir_all(path.parent().unwrap()).map_err(|e| format!("{}: {e}", path.display()))?;
        crate::io::atomic::write(&path, t.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

/// Run blockMesh on the case (log in DIR/log.blockMesh).
pub fn block_mesh(dir: &Path, project_dir: &Path) -> Result<(), String> {
    let log = dir.join("log.blockMesh");
    let out = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let status = Command::new("blockMesh")
        .arg("-case")
        .arg(dir)
        .env("WM_PROJECT_DIR", project_dir)
        .stdout(out)
        .stderr(err)
        .status()
        .map_err(|e| format!("cannot start blockMesh ({e}): install OpenFOAM with scripts/install-openfoam.sh"))?;
    if !status.success() {
        return Err(format!("blockMesh failed ({status}); see {}", log.display()));
    }
    Ok(())
}
