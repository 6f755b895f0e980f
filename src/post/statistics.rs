//! Filtered statistics of one snapshot (docs/physics.md section 6) and their accumulation into
//! volume-fraction bins over many snapshots.
//!
//! For a cube of side Delta centred on particle i:
//! - phi_bar: mean particle volume fraction (1 - eps of the grid) in the cube;
//! - u_bar: fluid-phase-weighted mean gas velocity, integral(eps u) / integral(eps);
//! - filtered slip u_bar - v_i;
//! - force along n (against gravity), per particle volume:
//!   F_i = -d_n p_i + d_n p_bar_i + beta_i (u_i - v_i)_n, the fluid force less the filtered
//!   pressure gradient that a coarse grid resolves;
//! - micro force beta_micro(phi_bar, |slip|) slip_n, so that F / micro is the normalised
//!   filtered drag (1 - H in Radl & Sundaresan's notation).

use super::box_filter::{box_integral_brute, SummedVolumeTable};
use crate::drag::{DragLaw, Fluid};
use crate::io::snapshot::Snapshot;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

/// Cell fields the filter integrates: solid fraction, eps u (3), d_n p_dyn.
const FIELDS: usize = 5;

/// What one particle's filter box gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub phi: f64,
    /// filtered gas velocity u_bar (m/s)
    pub gas_velocity: Vector3<f64>,
    /// filtered slip along n = -g/|g| (m/s)
    pub slip: f64,
    /// F_i along n (N/m^3 of particle)
    pub force: f64,
    /// beta_micro(phi_bar, |u_bar - v_i|) * slip (N/m^3)
    pub micro_force: f64,
}

/// The axis of gravity and the sign that turns components into "along n = -g".
pub fn gravity_axis(gravity: [f64; 3]) -> Result<(usize, f64), String> {
    let (axis, g) = (0..3).map(|a| (a, gravity[a])).max_by(|a, b| a.1.abs().total_cmp(&b.1.abs())).unwrap();
    let off: f64 = (0..3).filter(|&a| a != axis).map(|a| gravity[a].abs()).sum();
    if g == 0.0 || off > 1e-12 * g.abs() {
        return Err(format!("gravity {gravity:?} is not along a grid axis; the filtered drag is taken along gravity"));
    }
    Ok((axis, -g.signum()))
}

/// The uniform pressure-gradient part of a snapshot: stored (version 2), or rho_mix g for a
/// fully periodic box without imposed gradient (version 1).
pub fn uniform_pressure_gradient(s: &Snapshot) -> Vector3<f64> {
    if let Some(g) = s.uniform_pressure_gradient {
        return Vector3::from(g);
    }
    let cell_volume: f64 = s.cell.iter().product();
    let volume = cell_volume * s.void_fraction.len() as f64;
    let gas = s.void_fraction.iter().sum::<f64>() * cell_volume;
    let particles: f64 = s.diameter.iter().map(|d| std::f64::consts::PI / 6.0 * d * d * d).sum();
    let rho_mix = (s.gas_density * gas + s.particle_density * particles) / volume;
    Vector3::from(s.gravity) * rho_mix
}

/// Interleaved cell values [1 - eps, eps u_x, eps u_y, eps u_z, d_n p_dyn] with d_n p_dyn
/// by periodic central differences, as the native solver's cell-centred gradient.
fn cell_fields(s: &Snapshot, axis: usize) -> Vec<f64> {
    let [nx, ny, nz] = s.dims;
    let n = [nx, ny, nz];
    let mut v = vec![0.0; nx * ny * nz * FIELDS];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let c = i + nx * (j + ny * k);
                let e = s.void_fraction[c];
                let u = s.gas_velocity[c];
                let mut ijk = [i, j, k];
                ijk[axis] = (ijk[axis] + 1) % n[axis];
                let cp = ijk[0] + nx * (ijk[1] + ny * ijk[2]);
                ijk[axis] = ([i, j, k][axis] + n[axis] - 1) % n[axis];
                let cm = ijk[0] + nx * (ijk[1] + ny * ijk[2]);
                let dp = (s.pressure[cp] - s.pressure[cm]) / (2.0 * s.cell[axis]);
                v[c * FIELDS..(c + 1) * FIELDS].copy_from_slice(&[1.0 - e, e * u.x, e * u.y, e * u.z, dp]);
            }
        }
    }
    v
}

/// Filter boxes of `widths` metres (cubes) around every particle of `s`. `brute` sums cell
/// overlaps directly (slow; for tests). Returns one sample vector per width, in particle order.
pub fn filter_snapshot(
    s: &Snapshot,
    widths: &[f64],
    law: &dyn DragLaw,
    brute: bool,
) -> Result<Vec<Vec<Sample>>, String> {
    let (axis, sign) = gravity_axis(s.gravity)?;
    let fluid = Fluid { density: s.gas_density, viscosity: s.gas_viscosity };
    let values = cell_fields(s, axis);
    let uniform = uniform_pressure_gradient(s)[axis];
    let cell = s.cell;
    let length = [0, 1, 2].map(|a| cell[a] * s.dims[a] as f64);
    let max_width = [0, 1, 2].map(|a| widths.iter().fold(0.0f64, |m, &w| m.max(w / cell[a])));
    let table = (!brute).then(|| SummedVolumeTable::new(s.dims, FIELDS, &values, max_width));
    let mut out = Vec::with_capacity(widths.len());
    for &w in widths {
        let width = [0, 1, 2].map(|a| w / cell[a]);
        let volume: f64 = width.iter().product();
        let sample = |i: usize| -> Sample {
            let x = s.position[i];
            let lo = [0, 1, 2].map(|a| x[a].rem_euclid(length[a]) / cell[a] - 0.5 * width[a]);
            let mut acc = [0.0; FIELDS];
            match &table {
                Some(t) => t.box_integral(lo, width, &mut acc),
                None => acc.copy_from_slice(&box_integral_brute(s.dims, FIELDS, &values, lo, width)),
            }
            let phi = acc[0] / volume;
            let gas = volume - acc[0];
            let u_bar = Vector3::new(acc[1], acc[2], acc[3]) / gas;
            let dp_bar = acc[4] / volume + uniform;
            let v = s.velocity[i];
            let slip_vec = u_bar - v;
            let slip = sign * slip_vec[axis];
            let local = s.gas_velocity_at_particle[i] - v;
            let force = sign * (-s.pressure_gradient_at_particle[i][axis] + dp_bar + s.beta[i] * local[axis]);
            let beta_micro = law.beta(phi, slip_vec.norm(), s.diameter[i], &fluid);
            Sample { phi, gas_velocity: u_bar, slip, force, micro_force: beta_micro * slip }
        };
        let samples: Vec<Sample> = (0..s.position.len()).into_par_iter().with_min_len(1024).map(sample).collect();
        out.push(samples);
    }
    Ok(out)
}

/// Domain-averaged slip along n: fluid-phase-weighted mean gas velocity minus the mean
/// particle velocity (m/s).
pub fn domain_slip(s: &Snapshot) -> Result<f64, String> {
    let (axis, _) = gravity_axis(s.gravity)?;
    let v = s.velocity.iter().map(|v| v[axis]).sum::<f64>() / s.velocity.len().max(1) as f64;
    domain_slip_of(s, v)
}

/// [`domain_slip`] with the mean particle velocity along the gravity axis `v` (m/s) given
/// (of particles that `s` may not all hold).
pub fn domain_slip_of(s: &Snapshot, v: f64) -> Result<f64, String> {
    let (axis, sign) = gravity_axis(s.gravity)?;
    let (mut eu, mut e) = (0.0, 0.0);
    for (c, &eps) in s.void_fraction.iter().enumerate() {
        eu += eps * s.gas_velocity[c][axis];
        e += eps;
    }
    Ok(sign * (eu / e - v))
}

/// Sums over the samples that fell in one volume-fraction bin.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct BinSums {
    pub count: u64,
    pub phi: f64,
    pub slip: f64,
    pub slip_sq: f64,
    pub force: f64,
    pub micro_force: f64,
    pub ratio: f64,
    pub ratio_sq: f64,
}

impl BinSums {
    fn add(&mut self, s: &Sample) {
        let r = s.force / s.micro_force;
        self.count += 1;
        self.phi += s.phi;
        self.slip += s.slip;
        self.slip_sq += s.slip * s.slip;
        self.force += s.force;
        self.micro_force += s.micro_force;
        self.ratio += r;
        self.ratio_sq += r * r;
    }
    pub fn merge(&mut self, o: &BinSums) {
        self.count += o.count;
        self.phi += o.phi;
        self.slip += o.slip;
        self.slip_sq += o.slip_sq;
        self.force += o.force;
        self.micro_force += o.micro_force;
        self.ratio += o.ratio;
        self.ratio_sq += o.ratio_sq;
    }
}

/// Bins of one filter size for one snapshot.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Binned {
    pub bins: Vec<BinSums>,
    /// samples with phi_bar outside [0, phi_max)
    pub out_of_range: u64,
    /// samples whose slip or micro force is zero or not finite (no ratio defined)
    pub undefined: u64,
}

/// Bin `samples` by phi_bar into `bins` equal bins on [0, phi_max). Deterministic: fixed
/// chunks summed in order, whatever the thread count.
pub fn bin_samples(samples: &[Sample], bins: usize, phi_max: f64) -> Binned {
    let one = |chunk: &[Sample]| {
        let mut b = Binned { bins: vec![BinSums::default(); bins], out_of_range: 0, undefined: 0 };
        for s in chunk {
            let ok =
                s.slip != 0.0 && s.micro_force != 0.0 && (s.force / s.micro_force).is_finite() && s.phi.is_finite();
            if !ok {
                b.undefined += 1;
                continue;
            }
            let k = (s.phi / phi_max * bins as f64).floor();
            if !(0.0..bins as f64).contains(&k) {
                b.out_of_range += 1;
                continue;
            }
            b.bins[k as usize].add(s);
        }
        b
    };
    let parts: Vec<Binned> = samples.par_chunks(8192).map(one).collect();
    let mut total = Binned { bins: vec![BinSums::default(); bins], out_of_range: 0, undefined: 0 };
    for p in &parts {
        total.out_of_range += p.out_of_range;
        total.undefined += p.undefined;
        for (t, b) in total.bins.iter_mut().zip(&p.bins) {
            t.merge(b);
        }
    }
    total
}
