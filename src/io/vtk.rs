//! VTK XML unstructured grid (.vtu) of particles, binary appended data, plus a .pvd
//! collection so ParaView opens the whole series with its times.

use crate::dem::Particles;
use std::fmt::Write as _;
use std::path::Path;

fn push_f64s(buf: &mut Vec<u8>, v: impl Iterator<Item = f64>, count: usize) {
    buf.extend_from_slice(&((count * 8) as u64).to_le_bytes());
    for x in v {
        buf.extend_from_slice(&x.to_le_bytes());
    }
}

/// Particles as VTK vertices with id, diameter, velocity and angular velocity.
pub fn particles_vtu(p: &Particles) -> Vec<u8> {
    let n = p.len();
    let mut data = Vec::new();
    let mut offset = 0usize;
    let mut add = |name: &str, comps: usize, ty: &str, data_len: usize, section: &mut String| {
        let _ = writeln!(
            section,
            r#"        <DataArray type="{ty}" Name="{name}" NumberOfComponents="{comps}" format="appended" offset="{offset}"/>"#
        );
        offset += 8 + data_len;
    };
    // point data
    let mut point_data = String::new();
    add("id", 1, "Int64", n * 8, &mut point_data);
    data.extend_from_slice(&((n * 8) as u64).to_le_bytes());
    for &id in &p.id {
        data.extend_from_slice(&(id as i64).to_le_bytes());
    }
    add("diameter", 1, "Float64", n * 8, &mut point_data);
    push_f64s(&mut data, p.radius.iter().map(|r| 2.0 * r), n);
    add("velocity", 3, "Float64", n * 24, &mut point_data);
    push_f64s(&mut data, p.velocity.iter().flat_map(|v| [v.x, v.y, v.z]), 3 * n);
    add("angular_velocity", 3, "Float64", n * 24, &mut point_data);
    push_f64s(&mut data, p.angular_velocity.iter().flat_map(|v| [v.x, v.y, v.z]), 3 * n);
    // points
    let mut points = String::new();
    add("Points", 3, "Float64", n * 24, &mut points);
    push_f64s(&mut data, p.position.iter().flat_map(|v| [v.x, v.y, v.z]), 3 * n);
    // one vertex cell per particle
    let mut cells = String::new();
    add("connectivity", 1, "Int64", n * 8, &mut cells);
    data.extend_from_slice(&((n * 8) as u64).to_le_bytes());
    (0..n as i64).for_each(|i| data.extend_from_slice(&i.to_le_bytes()));
    add("offsets", 1, "Int64", n * 8, &mut cells);
    data.extend_from_slice(&((n * 8) as u64).to_le_bytes());
    (1..=n as i64).for_each(|i| data.extend_from_slice(&i.to_le_bytes()));
    add("types", 1, "UInt8", n, &mut cells);
    data.extend_from_slice(&(n as u64).to_le_bytes());
    data.extend(std::iter::repeat_n(1u8, n));

    let mut xml = String::new();
    let _ = writeln!(xml, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(
        xml,
        r#"<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">"#
    );
    let _ = writeln!(xml, "  <UnstructuredGrid>\n    <Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{n}\">");
    let _ =
        write!(xml, "      <PointData Scalars=\"diameter\" Vectors=\"velocity\">\n{point_data}      </PointData>\n");
    let _ = write!(xml, "      <Points>\n{points}      </Points>\n");
    let _ = write!(xml, "      <Cells>\n{cells}      </Cells>\n");
    let _ = writeln!(xml, "    </Piece>\n  </UnstructuredGrid>");
    let _ = write!(xml, "  <AppendedData encoding=\"raw\">\n   _");
    let mut out = xml.into_bytes();
    out.extend_from_slice(&data);
    out.extend_from_slice(b"\n  </AppendedData>\n</VTKFile>\n");
    out
}

/// The ParaView index (.pvtu) of particle pieces written by [`particles_vtu`], one per
/// process of a run over processes (`pieces`: their file names, relative to the index).
pub fn particles_pvtu(pieces: &[String]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PUnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" \
         header_type=\"UInt64\">\n  <PUnstructuredGrid GhostLevel=\"0\">\n",
    );
    s.push_str("    <PPointData Scalars=\"diameter\" Vectors=\"velocity\">\n");
    for (name, ty, comps) in
        [("id", "Int64", 1), ("diameter", "Float64", 1), ("velocity", "Float64", 3), ("angular_velocity", "Float64", 3)]
    {
        let _ = writeln!(s, "      <PDataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\"/>");
    }
    s.push_str("    </PPointData>\n    <PPoints>\n      <PDataArray type=\"Float64\" Name=\"Points\" NumberOfComponents=\"3\"/>\n    </PPoints>\n");
    for f in pieces {
        let _ = writeln!(s, "    <Piece Source=\"{f}\"/>");
    }
    s.push_str("  </PUnstructuredGrid>\n</VTKFile>\n");
    s
}

/// A ParaView collection listing (time, file) pairs.
pub fn pvd(entries: &[(f64, String)]) -> String {
    let mut s =
        String::from("<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n  <Collection>\n");
    for (t, f) in entries {
        let _ = writeln!(s, "    <DataSet timestep=\"{t:e}\" part=\"0\" file=\"{f}\"/>");
    }
    s.push_str("  </Collection>\n</VTKFile>\n");
    s
}

pub fn write_particles(path: &Path, p: &Particles) -> std::io::Result<()> {
    super::atomic::write(path, &particles_vtu(p))
}

/// Cell fields on the uniform fluid grid as VTK ImageData (.vti), binary appended:
/// scalars and vectors per cell, origin 0, spacing = cell size. ParaView opens it
/// together with the particle .vtu files (same coordinates).
pub fn grid_vti(
    dims: [usize; 3],
    spacing: [f64; 3],
    scalars: &[(&str, &[f64])],
    vectors: &[(&str, &[nalgebra::Vector3<f64>])],
) -> Vec<u8> {
    let n = dims[0] * dims[1] * dims[2];
    let mut data = Vec::new();
    let mut arrays = String::new();
    let mut offset = 0usize;
    for (name, v) in scalars {
        let _ = writeln!(
            arrays,
            r#"        <DataArray type="Float64" Name="{name}" NumberOfComponents="1" format="appended" offset="{offset}"/>"#
        );
        push_f64s(&mut data, v.iter().cloned(), n);
        offset += 8 + 8 * n;
    }
    for (name, v) in vectors {
        let _ = writeln!(
            arrays,
            r#"        <DataArray type="Float64" Name="{name}" NumberOfComponents="3" format="appended" offset="{offset}"/>"#
        );
        push_f64s(&mut data, v.iter().flat_map(|x| [x.x, x.y, x.z]), 3 * n);
        offset += 8 + 24 * n;
    }
    let mut xml = String::new();
    let extent = format!("0 {} 0 {} 0 {}", dims[0], dims[1], dims[2]);
    let _ = writeln!(xml, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(xml, r#"<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">"#);
    let _ = writeln!(
        xml,
        r#"  <ImageData WholeExtent="{extent}" Origin="0 0 0" Spacing="{:e} {:e} {:e}">"#,
        spacing[0], spacing[1], spacing[2]
    );
    let _ = writeln!(xml, r#"    <Piece Extent="{extent}">"#);
    let _ = write!(xml, "      <CellData>\n{arrays}      </CellData>\n");
    let _ = writeln!(xml, "    </Piece>\n  </ImageData>");
    let _ = write!(xml, "  <AppendedData encoding=\"raw\">\n   _");
    let mut out = xml.into_bytes();
    out.extend_from_slice(&data);
    out.extend_from_slice(b"\n  </AppendedData>\n</VTKFile>\n");
    out
}
