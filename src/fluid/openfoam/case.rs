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

/// The first character of `path` that OpenFOAM's file names drop or misread (whitespace,
/// quotes and the dictionary syntax: `;`, `{`, `}`, `$`); a case there would not be found
/// by its own utilities.
pub fn unusable_path_character(path: &Path) -> Option<char> {
    path.to_string_lossy().chars().find(|c| c.is_whitespace() || matches!(c, '"' | '\'' | ';' | '{' | '}' | '$'))
}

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
    run_utility("blockMesh", dir, project_dir)
}

/// Run the OpenFOAM utility `name` on the case, its output in DIR/log.NAME.
fn run_utility(name: &str, dir: &Path, project_dir: &Path) -> Result<(), String> {
    let log = dir.join(format!("log.{name}"));
    let out = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let status = Command::new(name)
        .arg("-case")
        .arg(dir)
        .env("WM_PROJECT_DIR", project_dir)
        .stdout(out)
        .stderr(err)
        .status()
        .map_err(|e| format!("cannot start {name} ({e}): install OpenFOAM with scripts/install-openfoam.sh"))?;
    if !status.success() {
        return Err(format!("{name} failed ({status}); see {}", log.display()));
    }
    Ok(())
}

/// The axis the case is cut along over `processes` OpenFOAM processors: the one with the
/// most cells (y, the long axis of the study's boxes, on ties), so that each processor's
/// slab is as thick as it can be.
pub fn decomposition_axis(grid: &Grid) -> usize {
    let d = grid.dims;
    if d[1] >= d[0] && d[1] >= d[2] {
        1
    } else if d[0] >= d[2] {
        0
    } else {
        2
    }
}

/// Decompose the meshed case over `processes` processors (decomposePar, method simple:
/// slabs along [`decomposition_axis`]; log in DIR/log.decomposePar) and return every
/// processor's cellProcAddressing: the whole grid's cell of each of its local cells, in
/// its local order.
pub fn decompose(dir: &Path, project_dir: &Path, grid: &Grid, processes: usize) -> Result<Vec<Vec<usize>>, String> {
    let mut n = [1usize; 3];
    n[decomposition_axis(grid)] = processes;
    let dict = format!(
        "FoamFile\n{{\n    version 2.0;\n    format ascii;\n    class dictionary;\n    object decomposeParDict;\n}}\n\
         // written by foamdem (src/fluid/openfoam/case.rs): slabs along the longest axis\n\
         numberOfSubdomains {processes};\nmethod simple;\nsimpleCoeffs\n{{\n    n ({} {} {});\n    delta 0.001;\n}}\n",
        n[0], n[1], n[2]
    );
    let path = dir.join("system/decomposeParDict");
    crate::io::atomic::write(&path, dict.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    run_utility("decomposePar", dir, project_dir)?;
    let n_cells = grid.n_cells();
    let mut seen = vec![false; n_cells];
    let mut pieces = Vec::with_capacity(processes);
    for p in 0..processes {
        let file = dir.join(format!("processor{p}/constant/polyMesh/cellProcAddressing"));
        let bytes = std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))?;
        let cells = read_label_list(&bytes).map_err(|e| format!("{}: {e}", file.display()))?;
        for &c in &cells {
            if c >= n_cells || std::mem::replace(&mut seen[c], true) {
                return Err(format!("{}: cell {c} out of range or on two processors", file.display()));
            }
        }
        pieces.push(cells);
    }
    if let Some(c) = seen.iter().position(|s| !s) {
        return Err(format!(
            "decomposePar left cell {c} on no processor (see {})",
            dir.join("log.decomposePar").display()
        ));
    }
    Ok(pieces)
}

/// Every processor's faceProcAddressing after [`decompose`]: for each of its local faces
/// (internal, then each patch's, processor patches included), the whole mesh's face + 1,
/// negative where the local face points the other way.
pub fn face_addressing(dir: &Path, processes: usize, faces: usize) -> Result<Vec<Vec<i64>>, String> {
    (0..processes)
        .map(|p| {
            let file = dir.join(format!("processor{p}/constant/polyMesh/faceProcAddressing"));
            let bytes = std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))?;
            let list = read_signed_label_list(&bytes).map_err(|e| format!("{}: {e}", file.display()))?;
            if let Some(a) = list.iter().find(|&&a| a == 0 || a.unsigned_abs() as usize > faces) {
                return Err(format!("{}: face {a} is not +-(1..={faces})", file.display()));
            }
            Ok(list)
        })
        .collect()
}

/// An OpenFOAM labelList file (FoamFile header, then `N (a b c ...)`), ascii or binary
/// with 32-bit labels, as `writeFormat` made it.
pub fn read_label_list(bytes: &[u8]) -> Result<Vec<usize>, String> {
    read_signed_label_list(bytes)?
        .into_iter()
        .map(|v| usize::try_from(v).map_err(|_| format!("negative label {v}")))
        .collect()
}

/// [`read_label_list`] of labels that may be negative.
pub fn read_signed_label_list(bytes: &[u8]) -> Result<Vec<i64>, String> {
    let text_end = bytes.len().min(4096);
    let head = String::from_utf8_lossy(&bytes[..text_end]);
    let start = head.find("FoamFile").ok_or("no FoamFile header")?;
    let close = start + head[start..].find('}').ok_or("unterminated FoamFile header")?;
    let header = &head[start..close];
    let binary = header.contains("binary");
    if header.contains("label=64") {
        return Err("64-bit labels (this foamdem reads the Int32 build)".into());
    }
    // the count: the first number after the header that is not in a comment
    let mut at = close + 1;
    loop {
        while at < bytes.len() && bytes[at].is_ascii_whitespace() {
            at += 1;
        }
        if bytes[at..].starts_with(b"//") {
            while at < bytes.len() && bytes[at] != b'\n' {
                at += 1;
            }
            continue;
        }
        break;
    }
    let digits = bytes[at..].iter().take_while(|b| b.is_ascii_digit()).count();
    let count: usize = std::str::from_utf8(&bytes[at..at + digits])
        .ok()
        .and_then(|s| s.parse().ok())
        .ok_or("no list length after the header")?;
    at += digits;
    while at < bytes.len() && bytes[at].is_ascii_whitespace() {
        at += 1;
    }
    if bytes.get(at) != Some(&b'(') {
        return Err(format!("expected `(` after the length {count}"));
    }
    at += 1;
    let mut out = Vec::with_capacity(count);
    if binary {
        let body = bytes.get(at..at + 4 * count).ok_or(format!("{count} labels announced, the file is shorter"))?;
        for c in body.chunks_exact(4) {
            out.push(i64::from(i32::from_le_bytes(c.try_into().expect("4 bytes"))));
        }
        at += 4 * count;
        if bytes.get(at) != Some(&b')') {
            return Err("binary list not closed by `)`".into());
        }
    } else {
        let rest = std::str::from_utf8(&bytes[at..]).map_err(|_| "ascii list with non-text bytes")?;
        let body = &rest[..rest.find(')').ok_or("list not closed by `)`")?];
        for w in body.split_whitespace() {
            out.push(w.parse().map_err(|_| format!("`{w}` is not a label"))?);
        }
        if out.len() != count {
            return Err(format!("{count} labels announced, {} found", out.len()));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::read_label_list;

    const HEADER: &str =
        "FoamFile\n{\n    version 2.0;\n    format FORMAT;\n    arch \"LSB;label=32;scalar=64\";\n    \
                          class labelList;\n    object cellProcAddressing;\n}\n// * * //\n\n";

    #[test]
    fn label_lists_are_read_in_both_formats() {
        let ascii = HEADER.replace("FORMAT", "ascii") + "4\n(\n7\n0\n12\n3\n)\n";
        assert_eq!(read_label_list(ascii.as_bytes()).unwrap(), vec![7, 0, 12, 3]);
        let mut binary = (HEADER.replace("FORMAT", "binary") + "3\n(").into_bytes();
        for v in [5i32, 1, 70000] {
            binary.extend(v.to_le_bytes());
        }
        binary.extend(b")\n");
        assert_eq!(read_label_list(&binary).unwrap(), vec![5, 1, 70000]);
        // a short file, a wrong count, a missing header are refused with the cause
        let short = HEADER.replace("FORMAT", "ascii") + "5\n(\n1 2 3\n)\n";
        assert!(read_label_list(short.as_bytes()).unwrap_err().contains("5 labels announced, 3 found"));
        assert!(read_label_list(&binary[..binary.len() - 6]).is_err());
        assert!(read_label_list(b"3(1 2 3)").unwrap_err().contains("FoamFile"));
    }
}
