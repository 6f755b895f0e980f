//! Particle-to-grid deposition of the coupling fields of docs/physics.md section 4:
//!
//!   eps_j = 1 - sum_i w_ij V_i / V_cell
//!   K_j   = sum_i w_ij V_i beta_i / V_cell                       (implicit part)
//!   S_j   = sum_i w_ij V_i beta_i (v_i - u_i + u_j) / V_cell      (explicit part)
//!
//! with u_i the fluid velocity interpolated to particle i and u_j the cell's velocity,
//! so that Phi_j = S_j - K_j u_j. S_j = A_j + K_j u_j with A_j = sum w V beta (v - u) / V_cell.
//!
//! Parallel and deterministic without locks: particles are bucketed by the z-plane of their
//! centre, the planes are cut into a fixed number of slabs (independent of the thread
//! count), each slab deposits into its own buffer covering its planes plus the kernel's
//! reach, and the buffers are summed plane by plane in slab order.

use super::grid::{floor_i64, Grid};
use super::kernel::{Kernel, Weights1D, MAX_CELLS_PER_AXIS};
use nalgebra::Vector3;
use rayon::prelude::*;

/// What the deposition needs per particle.
pub struct ParticleSample<'a> {
    pub position: &'a [Vector3<f64>],
    pub radius: &'a [f64],
    /// beta_i (kg m^-3 s^-1); empty for a void-fraction-only deposit
    pub beta: &'a [f64],
    /// v_i - u_i (m/s), same length as beta
    pub slip: &'a [Vector3<f64>],
}

/// Per-cell results.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CouplingFields {
    /// eps
    pub void_fraction: Vec<f64>,
    /// sum w V / V_cell (solid fraction), kept to report the volume balance
    pub solid_fraction: Vec<f64>,
    /// K (kg m^-3 s^-1)
    pub implicit: Vec<f64>,
    /// A = sum w V beta (v - u) / V_cell (N/m^3); S_j = A_j + K_j u_j
    pub explicit_slip: Vec<Vector3<f64>>,
}

impl CouplingFields {
    /// S_j for the cell velocities `u` (N/m^3).
    pub fn explicit_source(&self, u: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        self.explicit_slip.iter().zip(&self.implicit).zip(u).map(|((a, k), u)| a + u * *k).collect()
    }
}

/// Slabs of z-planes: fixed, so the summation order never depends on threads.
const SLABS: usize = 64;

#[derive(Clone, Copy, Default)]
struct Cell {
    solid: f64,
    k: f64,
    a: Vector3<f64>,
}

/// Deposit the particles onto the grid.
pub fn deposit(grid: &Grid, kernel: &dyn Kernel, p: &ParticleSample) -> CouplingFields {
    let n = p.position.len();
    let with_drag = !p.beta.is_empty();
    assert!(!with_drag || (p.beta.len() == n && p.slip.len() == n));
    let [nx, ny, nz] = grid.dims;
    let plane = nx * ny;
    let vc = grid.cell_volume();

    // bucket particles by the z-plane of their centre (stable counting sort)
    let zcell: Vec<u32> = p.position.par_iter().map(|x| grid.fold(2, floor_i64(x.z / grid.cell.z)) as u32).collect();
    let (start, order) = crate::util::counting_sort(&zcell, nz);
    let start: Vec<usize> = start.iter().map(|&s| s as usize).collect();

    let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
    let halo = kernel.reach(r_max, grid.cell.z).min(nz);
    let slabs = SLABS.min(nz);
    // slab s owns planes [s nz / slabs, (s+1) nz / slabs)
    let owned = |s: usize| (s * nz / slabs, (s + 1) * nz / slabs);

    struct SlabBuffer {
        /// first global plane (may be "negative", taken mod nz) and number of planes
        first: i64,
        planes: usize,
        cells: Vec<Cell>,
    }
    let buffers: Vec<SlabBuffer> = (0..slabs)
        .into_par_iter()
        .map(|s| {
            let (z0, z1) = owned(s);
            let (first, planes) = if z1 - z0 + 2 * halo >= nz {
                (0i64, nz) // the reach covers the whole box: index planes directly
            } else {
                (z0 as i64 - halo as i64, z1 - z0 + 2 * halo)
            };
            let mut cells = vec![Cell::default(); planes * plane];
            let local_plane = |zg: usize| -> usize { ((zg as i64 - first).rem_euclid(nz as i64)) as usize };
            for &i in &order[start[z0]..start[z1]] {
                let i = i as usize;
                let (x, r) = (p.position[i], p.radius[i]);
                let wx: Weights1D = kernel.weights_1d(x.x, r, grid.cell.x);
                let wy = kernel.weights_1d(x.y, r, grid.cell.y);
                let wz = kernel.weights_1d(x.z, r, grid.cell.z);
                let volume = 4.0 / 3.0 * std::f64::consts::PI * r * r * r / vc;
                let (vb, vba) = if with_drag {
                    let vb = volume * p.beta[i];
                    (vb, p.slip[i] * vb)
                } else {
                    (0.0, Vector3::zeros())
                };
                // fold each axis once: cell offsets along x and y, local planes along z
                let ix: [usize; MAX_CELLS_PER_AXIS] =
                    std::array::from_fn(|k| if k < wx.len { grid.fold(0, wx.first + k as i64) } else { 0 });
                let iy: [usize; MAX_CELLS_PER_AXIS] =
                    std::array::from_fn(|k| if k < wy.len { nx * grid.fold(1, wy.first + k as i64) } else { 0 });
                for (cz, fz) in wz.cells() {
                    let lz = local_plane(grid.fold(2, cz));
                    for (ky, &fy) in wy.w[..wy.len].iter().enumerate() {
                        let row = lz * plane + iy[ky];
                        let fyz = fy * fz;
                        for (kx, &fx) in wx.w[..wx.len].iter().enumerate() {
                            let w = fx * fyz;
                            let c = &mut cells[row + ix[kx]];
                            c.solid += w * volume;
                            if with_drag {
                                c.k += w * vb;
                                c.a += vba * w;
                            }
                        }
                    }
                }
            }
            SlabBuffer { first, planes, cells }
        })
        .collect();

    // sum the slab buffers plane by plane, in slab order
    let mut solid = vec![0.0; grid.n_cells()];
    let mut implicit = vec![0.0; if with_drag { grid.n_cells() } else { 0 }];
    let mut explicit_slip = vec![Vector3::zeros(); if with_drag { grid.n_cells() } else { 0 }];
    let mut planes_of: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nz]; // (slab, local plane)
    for (s, b) in buffers.iter().enumerate() {
        for lp in 0..b.planes {
            let zg = (b.first + lp as i64).rem_euclid(nz as i64) as usize;
            planes_of[zg].push((s, lp));
        }
    }
    solid.par_chunks_mut(plane).enumerate().for_each(|(z, out)| {
        for &(s, lp) in &planes_of[z] {
            for (o, c) in out.iter_mut().zip(&buffers[s].cells[lp * plane..(lp + 1) * plane]) {
                *o += c.solid;
            }
        }
    });
    if with_drag {
        implicit.par_chunks_mut(plane).zip(explicit_slip.par_chunks_mut(plane)).enumerate().for_each(|(z, (k, a))| {
            for &(s, lp) in &planes_of[z] {
                for ((k, a), c) in k.iter_mut().zip(a.iter_mut()).zip(&buffers[s].cells[lp * plane..(lp + 1) * plane]) {
                    *k += c.k;
                    *a += c.a;
                }
            }
        });
    }
    let void_fraction = solid.iter().map(|s| 1.0 - s).collect();
    CouplingFields { void_fraction, solid_fraction: solid, implicit, explicit_slip }
}
