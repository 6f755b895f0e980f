//! Binary snapshots of a coupled run with everything the filtered statistics of
//! docs/physics.md section 6 need (docs/snapshots.md has the byte layout):
//! per particle position, velocity, diameter, beta, interpolated u and grad p; per cell
//! eps, u and p_dyn. Little-endian, fixed header, a checksum trailer, written atomically.
//! Reading checks every size with overflow-checked arithmetic before allocating, the
//! checksum, and that every value is finite, naming the file and the field.

use nalgebra::Vector3;
use std::path::Path;

pub const MAGIC: &[u8; 8] = b"FDSNAP03";
/// Version 2: version 3 without the checksum trailer; still read.
pub const MAGIC_V2: &[u8; 8] = b"FDSNAP02";
/// Version 1 lacked the uniform pressure gradient and the drag law; still read.
pub const MAGIC_V1: &[u8; 8] = b"FDSNAP01";
/// Bytes of the NUL-padded drag-law name.
const LAW_BYTES: usize = 32;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Snapshot {
    pub time: f64,
    pub dims: [usize; 3],
    /// cell size per axis (m)
    pub cell: [f64; 3],
    pub gravity: [f64; 3],
    /// drag-law terminal velocity u_t (m/s)
    pub terminal_velocity: f64,
    pub particle_density: f64,
    pub gas_density: f64,
    pub gas_viscosity: f64,
    /// the uniform part of the total pressure gradient (Pa/m): rho_mix g plus any imposed
    /// mean gradient; `None` in version-1 files
    pub uniform_pressure_gradient: Option<[f64; 3]>,
    /// the microscopic drag law of the run; `None` in version-1 files
    pub drag_law: Option<String>,
    pub position: Vec<Vector3<f64>>,
    pub velocity: Vec<Vector3<f64>>,
    pub diameter: Vec<f64>,
    pub beta: Vec<f64>,
    pub gas_velocity_at_particle: Vec<Vector3<f64>>,
    pub pressure_gradient_at_particle: Vec<Vector3<f64>>,
    pub void_fraction: Vec<f64>,
    pub gas_velocity: Vec<Vector3<f64>>,
    pub pressure: Vec<f64>,
}

fn put(buf: &mut Vec<u8>, v: f64) {
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_vecs(buf: &mut Vec<u8>, v: &[Vector3<f64>]) {
    for x in v {
        put(buf, x.x);
        put(buf, x.y);
        put(buf, x.z);
    }
}

impl Snapshot {
    pub fn to_bytes(&self) -> Vec<u8> {
        let n = self.position.len();
        let cells = self.dims.iter().product::<usize>();
        let mut b = Vec::with_capacity(128 + n * 12 * 8 + cells * 5 * 8);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&(n as u64).to_le_bytes());
        for d in self.dims {
            b.extend_from_slice(&(d as u64).to_le_bytes());
        }
        put(&mut b, self.time);
        self.cell.iter().for_each(|&v| put(&mut b, v));
        self.gravity.iter().for_each(|&v| put(&mut b, v));
        for v in [self.terminal_velocity, self.particle_density, self.gas_density, self.gas_viscosity] {
            put(&mut b, v);
        }
        self.uniform_pressure_gradient.unwrap_or([f64::NAN; 3]).iter().for_each(|&v| put(&mut b, v));
        let mut law = [0u8; LAW_BYTES];
        let name = self.drag_law.as_deref().unwrap_or("").as_bytes();
        law[..name.len().min(LAW_BYTES)].copy_from_slice(&name[..name.len().min(LAW_BYTES)]);
        b.extend_from_slice(&law);
        put_vecs(&mut b, &self.position);
        put_vecs(&mut b, &self.velocity);
        self.diameter.iter().for_each(|&v| put(&mut b, v));
        self.beta.iter().for_each(|&v| put(&mut b, v));
        put_vecs(&mut b, &self.gas_velocity_at_particle);
        put_vecs(&mut b, &self.pressure_gradient_at_particle);
        self.void_fraction.iter().for_each(|&v| put(&mut b, v));
        put_vecs(&mut b, &self.gas_velocity);
        self.pressure.iter().for_each(|&v| put(&mut b, v));
        let sum = crate::util::fnv1a(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }

    pub fn from_bytes(b: &[u8]) -> Result<Self, String> {
        let version = match b.get(..8) {
            Some(m) if m == MAGIC => 3,
            Some(m) if m == MAGIC_V2 => 2,
            Some(m) if m == MAGIC_V1 => 1,
            _ => return Err("not a foamdem snapshot (magic FDSNAP03, FDSNAP02 or FDSNAP01 missing)".into()),
        };
        if b.len() < 8 + 32 {
            return Err(format!("snapshot of {} bytes: shorter than its header", b.len()));
        }
        let v2 = version >= 2;
        let mut r = Reader { b, at: 8 };
        let (n, dims) = (r.u64(), [r.u64(), r.u64(), r.u64()]);
        let extra = if v2 { 24 + LAW_BYTES as u64 } else { 0 };
        let trailer = if version >= 3 { 8 } else { 0 };
        // sizes from the header, in checked arithmetic: a damaged header must not overflow
        let expected = dims
            .iter()
            .try_fold(1u64, |c, &d| c.checked_mul(d))
            .and_then(|cells| Some((cells, cells.checked_mul(5)?)))
            .and_then(|(cells, per_cell)| {
                let per_particle = n.checked_mul(14)?;
                let words = per_particle.checked_add(per_cell)?.checked_add(1 + 3 + 3 + 4)?;
                Some((cells, words.checked_mul(8)?.checked_add(8 + 32 + extra + trailer)?))
            });
        let Some((cells, _)) = expected.filter(|&(_, e)| e == b.len() as u64) else {
            return Err(format!(
                "snapshot of {} bytes does not hold the {n} particles and {dims:?} cells its header announces \
                 (truncated or damaged)",
                b.len()
            ));
        };
        if version >= 3 {
            let body = &b[..b.len() - 8];
            let sum = u64::from_le_bytes(b[b.len() - 8..].try_into().unwrap());
            if crate::util::fnv1a(body) != sum {
                return Err("snapshot corrupt: its checksum does not match its contents".into());
            }
        }
        let (n, cells) = (n as usize, cells as usize);
        let dims = dims.map(|d| d as usize);
        let time = r.f64();
        let cell = [r.f64(), r.f64(), r.f64()];
        let gravity = [r.f64(), r.f64(), r.f64()];
        let [terminal_velocity, particle_density, gas_density, gas_viscosity] = [r.f64(), r.f64(), r.f64(), r.f64()];
        let (uniform_pressure_gradient, drag_law) = if v2 {
            let g = [r.f64(), r.f64(), r.f64()];
            let raw = &r.b[r.at..r.at + LAW_BYTES];
            r.at += LAW_BYTES;
            let name = String::from_utf8_lossy(raw).trim_end_matches('\0').to_string();
            (g.iter().all(|v| v.is_finite()).then_some(g), (!name.is_empty()).then_some(name))
        } else {
            (None, None)
        };
        let snapshot = Self {
            time,
            dims,
            cell,
            gravity,
            terminal_velocity,
            particle_density,
            gas_density,
            gas_viscosity,
            uniform_pressure_gradient,
            drag_law,
            position: r.vectors(n),
            velocity: r.vectors(n),
            diameter: r.scalars(n),
            beta: r.scalars(n),
            gas_velocity_at_particle: r.vectors(n),
            pressure_gradient_at_particle: r.vectors(n),
            void_fraction: r.scalars(cells),
            gas_velocity: r.vectors(cells),
            pressure: r.scalars(cells),
        };
        snapshot.check_finite()?;
        Ok(snapshot)
    }

    /// Every value of a snapshot is finite (the uniform gradient may be unknown): a NaN
    /// would pass into every filtered statistic.
    fn check_finite(&self) -> Result<(), String> {
        let scalars: [(&str, &[f64]); 5] = [
            (
                "header",
                &[self.time, self.terminal_velocity, self.particle_density, self.gas_density, self.gas_viscosity],
            ),
            ("diameter", &self.diameter),
            ("beta", &self.beta),
            ("void_fraction", &self.void_fraction),
            ("pressure", &self.pressure),
        ];
        for (name, v) in scalars {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("non-finite {name} value {} at index {i}", v[i]));
            }
        }
        let vectors: [(&str, &[Vector3<f64>]); 5] = [
            ("position", &self.position),
            ("velocity", &self.velocity),
            ("gas_velocity_at_particle", &self.gas_velocity_at_particle),
            ("pressure_gradient_at_particle", &self.pressure_gradient_at_particle),
            ("gas_velocity", &self.gas_velocity),
        ];
        for (name, v) in vectors {
            if let Some(i) = v.iter().position(|x| !x.iter().all(|c| c.is_finite())) {
                return Err(format!("non-finite {name} {:?} at index {i}", v[i].as_slice()));
            }
        }
        if !self.cell.iter().chain(&self.gravity).all(|x| x.is_finite()) {
            return Err("non-finite cell size or gravity in the header".into());
        }
        Ok(())
    }

    /// Whether `other` comes from the same run setup (particles, grid, gas, drag law), so
    /// that the two may be pooled; the differing quantity if not.
    pub fn same_run_as(&self, other: &Snapshot) -> Result<(), String> {
        let differs = |what: &str, a: String, b: String| Err(format!("{what} {b} differs from {a}"));
        if self.position.len() != other.position.len() {
            return differs("particle count", self.position.len().to_string(), other.position.len().to_string());
        }
        if self.dims != other.dims || self.cell != other.cell {
            return differs(
                "grid",
                format!("{:?} of {:?} m", self.dims, self.cell),
                format!("{:?} of {:?} m", other.dims, other.cell),
            );
        }
        if self.drag_law != other.drag_law {
            return differs("drag law", format!("{:?}", self.drag_law), format!("{:?}", other.drag_law));
        }
        let a = [self.particle_density, self.gas_density, self.gas_viscosity, self.terminal_velocity];
        let b = [other.particle_density, other.gas_density, other.gas_viscosity, other.terminal_velocity];
        if a != b {
            return differs("rho_p, rho_f, mu_f, u_t", format!("{a:?}"), format!("{b:?}"));
        }
        if self.diameter != other.diameter {
            return Err("particle diameters differ (another seed or size distribution)".into());
        }
        Ok(())
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        super::atomic::write(path, &self.to_bytes())
    }

    /// A snapshot file: one in the layout of docs/snapshots.md, or the index of a snapshot
    /// in pieces (a run over processes) with its pieces beside it, merged in id order.
    pub fn read(path: &Path) -> Result<Self, String> {
        let b = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        if b.starts_with(INDEX_TAG) {
            return read_pieces(path, &b);
        }
        Self::from_bytes(&b).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The same snapshot without its particles (the header and the gas of an index).
    fn without_particles(&self) -> Snapshot {
        Snapshot {
            position: vec![],
            velocity: vec![],
            diameter: vec![],
            beta: vec![],
            gas_velocity_at_particle: vec![],
            pressure_gradient_at_particle: vec![],
            ..self.clone()
        }
    }
}

/// The tag of the index of a snapshot written in pieces (`STEM.fdsnap`, sealed bincode).
const INDEX_TAG: &[u8; 8] = b"FDSNPX01";
/// The tag of one process's piece (`STEM_pRANK.fdsnap-piece`, sealed bincode).
const PIECE_TAG: &[u8; 8] = b"FDSNPC01";

#[derive(serde::Serialize, serde::Deserialize)]
struct SnapshotIndex {
    /// the header and the gas; no particles
    snapshot: Snapshot,
    /// each piece's file name (beside the index) and particle count, in rank order
    pieces: Vec<(String, usize)>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct SnapshotPiece {
    /// the particles' ids, ascending
    id: Vec<u32>,
    /// the particles (no gas)
    particles: Snapshot,
}

/// The file name of process `rank`'s piece of the snapshot `stem` (`snapshot_NNNNNN`).
pub fn piece_name(stem: &str, rank: usize) -> String {
    format!("{stem}_p{rank:04}.fdsnap-piece")
}

/// One process's part of a snapshot in pieces: its particles (`particles`, any header, no
/// gas needed) with their ids, ascending, written atomically to `path`.
pub fn write_piece(path: &Path, id: &[u32], particles: &Snapshot) -> std::io::Result<()> {
    let piece = SnapshotPiece {
        id: id.to_vec(),
        particles: Snapshot { void_fraction: vec![], gas_velocity: vec![], pressure: vec![], ..particles.clone() },
    };
    let payload = bincode::serialize(&piece).map_err(std::io::Error::other)?;
    super::atomic::write(path, &super::sealed::seal(PIECE_TAG, &payload))
}

/// The index of a snapshot in pieces: `snapshot`'s header and gas (its particles are left
/// out) and the pieces (file names beside `path`, particle counts), written atomically
/// once every piece is on disk.
pub fn write_index(path: &Path, snapshot: &Snapshot, pieces: &[(String, usize)]) -> std::io::Result<()> {
    let index = SnapshotIndex { snapshot: snapshot.without_particles(), pieces: pieces.to_vec() };
    let payload = bincode::serialize(&index).map_err(std::io::Error::other)?;
    super::atomic::write(path, &super::sealed::seal(INDEX_TAG, &payload))
}

/// The snapshot whose index `bytes` was read from `path`: every piece read and checked
/// (seal, count), the particles merged in id order as a gathered snapshot has them.
fn read_pieces(path: &Path, bytes: &[u8]) -> Result<Snapshot, String> {
    let named = |e: String| format!("{}: {e}", path.display());
    let payload = super::sealed::unseal(bytes, INDEX_TAG, path, "snapshot index")?;
    let index: SnapshotIndex =
        bincode::deserialize(payload).map_err(|e| named(format!("not a snapshot index ({e})")))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut rows: Vec<(u32, usize, usize)> = Vec::new();
    let mut pieces = Vec::with_capacity(index.pieces.len());
    for (k, (file, count)) in index.pieces.iter().enumerate() {
        let piece_path = dir.join(file);
        let b = std::fs::read(&piece_path).map_err(|e| {
            format!("{}: cannot read this piece of the snapshot {}: {e}", piece_path.display(), path.display())
        })?;
        let payload = super::sealed::unseal(&b, PIECE_TAG, &piece_path, "snapshot piece")?;
        let piece: SnapshotPiece = bincode::deserialize(payload)
            .map_err(|e| format!("{}: not a snapshot piece ({e})", piece_path.display()))?;
        let p = &piece.particles;
        let n = piece.id.len();
        let lengths = [p.position.len(), p.velocity.len(), p.diameter.len(), p.beta.len()];
        let more = [p.gas_velocity_at_particle.len(), p.pressure_gradient_at_particle.len()];
        if n != *count || lengths.iter().chain(&more).any(|&l| l != n) {
            return Err(format!(
                "{}: a piece of {n} ids and fields of {lengths:?} {more:?} values where {} names {count} particles",
                piece_path.display(),
                path.display()
            ));
        }
        rows.extend(piece.id.iter().enumerate().map(|(i, &id)| (id, k, i)));
        pieces.push(piece);
    }
    rows.sort_unstable();
    let mut s = index.snapshot;
    for &(_, k, i) in &rows {
        let p = &pieces[k].particles;
        s.position.push(p.position[i]);
        s.velocity.push(p.velocity[i]);
        s.diameter.push(p.diameter[i]);
        s.beta.push(p.beta[i]);
        s.gas_velocity_at_particle.push(p.gas_velocity_at_particle[i]);
        s.pressure_gradient_at_particle.push(p.pressure_gradient_at_particle[i]);
    }
    s.check_finite().map_err(named)?;
    Ok(s)
}

/// Sequential little-endian reads (lengths checked by the caller).
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn bytes8(&mut self) -> [u8; 8] {
        let v: [u8; 8] = self.b[self.at..self.at + 8].try_into().unwrap();
        self.at += 8;
        v
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.bytes8())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.bytes8())
    }
    fn scalars(&mut self, m: usize) -> Vec<f64> {
        (0..m).map(|_| self.f64()).collect()
    }
    fn vectors(&mut self, m: usize) -> Vec<Vector3<f64>> {
        (0..m).map(|_| Vector3::new(self.f64(), self.f64(), self.f64())).collect()
    }
}
