//! Binary snapshots of a coupled run with everything the filtered statistics of
//! docs/physics.md section 6 need (docs/snapshots.md has the byte layout):
//! per particle position, velocity, diameter, beta, interpolated u and grad p; per cell
//! eps, u and p_dyn. Little-endian, fixed header, written atomically.

use nalgebra::Vector3;
use std::path::Path;

pub const MAGIC: &[u8; 8] = b"FDSNAP02";
/// Version 1 lacked the uniform pressure gradient and the drag law; still read.
pub const MAGIC_V1: &[u8; 8] = b"FDSNAP01";
/// Bytes of the NUL-padded drag-law name.
const LAW_BYTES: usize = 32;

#[derive(Clone, Debug, PartialEq)]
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
        b
    }

    pub fn from_bytes(b: &[u8]) -> Result<Self, String> {
        if b.len() < 8 + 32 || (&b[..8] != MAGIC && &b[..8] != MAGIC_V1) {
            return Err("not a foamdem snapshot (magic FDSNAP02 or FDSNAP01 missing)".into());
        }
        let v2 = &b[..8] == MAGIC;
        let mut r = Reader { b, at: 8 };
        let n = r.u64() as usize;
        let dims = [r.u64() as usize, r.u64() as usize, r.u64() as usize];
        let cells = dims.iter().product::<usize>();
        let extra = if v2 { 24 + LAW_BYTES } else { 0 };
        let expected = 8 + 32 + 8 * (1 + 3 + 3 + 4) + extra + 8 * (n * (3 + 3 + 1 + 1 + 3 + 3) + cells * (1 + 3 + 1));
        if b.len() != expected {
            return Err(format!(
                "snapshot of {} bytes, expected {expected} for {n} particles and {cells} cells",
                b.len()
            ));
        }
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
        Ok(Self {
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
        })
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        super::atomic::write(path, &self.to_bytes())
    }

    pub fn read(path: &Path) -> Result<Self, String> {
        let b = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::from_bytes(&b).map_err(|e| format!("{}: {e}", path.display()))
    }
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
