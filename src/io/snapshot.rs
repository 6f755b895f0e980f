//! Binary snapshots of a coupled run with everything the filtered statistics of
//! physics.md section 6 need (docs/snapshots.md has the byte layout):
//! per particle position, velocity, diameter, beta, interpolated u and grad p; per cell
//! eps, u and p_dyn. Little-endian, fixed header, written atomically.

use nalgebra::Vector3;
use std::path::Path;

pub const MAGIC: &[u8; 8] = b"FDSNAP01";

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
        if b.len() < 8 + 32 || &b[..8] != MAGIC {
            return Err("not a foamdem snapshot (magic FDSNAP01 missing)".into());
        }
        let mut at = 8;
        let u = |at: &mut usize| -> u64 {
            let v = u64::from_le_bytes(b[*at..*at + 8].try_into().unwrap());
            *at += 8;
            v
        };
        let n = u(&mut at) as usize;
        let dims = [u(&mut at) as usize, u(&mut at) as usize, u(&mut at) as usize];
        let cells = dims.iter().product::<usize>();
        let expected = 8 + 32 + 8 * (1 + 3 + 3 + 4) + 8 * (n * (3 + 3 + 1 + 1 + 3 + 3) + cells * (1 + 3 + 1));
        if b.len() != expected {
            return Err(format!(
                "snapshot of {} bytes, expected {expected} for {n} particles and {cells} cells",
                b.len()
            ));
        }
        let mut f = |at: &mut usize| -> f64 {
            let v = f64::from_le_bytes(b[*at..*at + 8].try_into().unwrap());
            *at += 8;
            v
        };
        let time = f(&mut at);
        let cell = [f(&mut at), f(&mut at), f(&mut at)];
        let gravity = [f(&mut at), f(&mut at), f(&mut at)];
        let (terminal_velocity, particle_density, gas_density, gas_viscosity) =
            (f(&mut at), f(&mut at), f(&mut at), f(&mut at));
        let mut vecs = |at: &mut usize, m: usize| -> Vec<Vector3<f64>> {
            (0..m).map(|_| Vector3::new(f(at), f(at), f(at))).collect()
        };
        let position = vecs(&mut at, n);
        let velocity = vecs(&mut at, n);
        let mut scal = |at: &mut usize, m: usize| -> Vec<f64> {
            (0..m)
                .map(|_| {
                    let v = f64::from_le_bytes(b[*at..*at + 8].try_into().unwrap());
                    *at += 8;
                    v
                })
                .collect()
        };
        let diameter = scal(&mut at, n);
        let beta = scal(&mut at, n);
        let mut vecs = |at: &mut usize, m: usize| -> Vec<Vector3<f64>> {
            (0..m)
                .map(|_| {
                    let g = |at: &mut usize| {
                        let v = f64::from_le_bytes(b[*at..*at + 8].try_into().unwrap());
                        *at += 8;
                        v
                    };
                    Vector3::new(g(at), g(at), g(at))
                })
                .collect()
        };
        let gas_velocity_at_particle = vecs(&mut at, n);
        let pressure_gradient_at_particle = vecs(&mut at, n);
        let void_fraction = scal(&mut at, cells);
        let gas_velocity = vecs(&mut at, cells);
        let pressure = scal(&mut at, cells);
        Ok(Self {
            time,
            dims,
            cell,
            gravity,
            terminal_velocity,
            particle_density,
            gas_density,
            gas_viscosity,
            position,
            velocity,
            diameter,
            beta,
            gas_velocity_at_particle,
            pressure_gradient_at_particle,
            void_fraction,
            gas_velocity,
            pressure,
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
