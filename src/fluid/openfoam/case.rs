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
    let l = grid.length();
    let (patches, [u, p, eps]) = boundaries(grid.periodic);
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
        ("PATCHES", patches),
        ("U_BOUNDARY", u),
        ("P_BOUNDARY", p),
        ("EPS_BOUNDARY", eps),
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

/// The blockMeshDict patches and the boundaryField entries of U, p and voidfraction: a
/// cyclic pair on each periodic axis, two no-slip walls on each other axis, as the native
/// solver has them (U = 0; zero normal gradient of p_dyn, so that the wall takes no flux,
/// foamdemFoam zeroing the predicted flux there; eps by its cell).
fn boundaries(periodic: [bool; 3]) -> (String, [String; 3]) {
    // the block's faces low and high along each axis (vertex numbers of the hex)
    const FACES: [[&str; 2]; 3] = [["(0 4 7 3)", "(1 2 6 5)"], ["(0 1 5 4)", "(3 7 6 2)"], ["(0 3 2 1)", "(4 5 6 7)"]];
    let mut patches = String::new();
    let (mut u, mut p, mut eps) = (String::new(), String::new(), String::new());
    for (a, axis) in ["x", "y", "z"].iter().enumerate() {
        let (lo, hi) = (format!("{axis}min"), format!("{axis}max"));
        let names = format!("\"({lo}|{hi})\"");
        if periodic[a] {
            patches += &format!("    {lo} {{ type cyclic; neighbourPatch {hi}; faces ({}); }}\n", FACES[a][0]);
            patches += &format!("    {hi} {{ type cyclic; neighbourPatch {lo}; faces ({}); }}\n", FACES[a][1]);
            for f in [&mut u, &mut p, &mut eps] {
                *f += &format!("    {names} {{ type cyclic; }}\n");
            }
        } else {
            patches += &format!("    {lo} {{ type wall; faces ({}); }}\n", FACES[a][0]);
            patches += &format!("    {hi} {{ type wall; faces ({}); }}\n", FACES[a][1]);
            u += &format!("    {names} {{ type noSlip; }}\n");
            p += &format!("    {names} {{ type zeroGradient; }}\n");
            eps += &format!("    {names} {{ type zeroGradient; }}\n");
        }
    }
    (patches.trim_end().into(), [u.trim_end().into(), p.trim_end().into(), eps.trim_end().into()])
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
