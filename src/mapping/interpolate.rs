//! Trilinear interpolation of cell-centred fields to particle positions (docs/physics.md
//! section 5): periodic axes wrap; next to a wall the boundary cell's value is held over
//! the half cell between its centre and the wall.

use super::grid::{floor_i64, Grid};
use nalgebra::Vector3;
use rayon::prelude::*;
use wide::f64x4;

/// Per axis the lower cell of the trilinear stencil around `x` (not folded) and the weight
/// of the upper one; next to a wall the boundary cell is held (weight 0 for its neighbour).
#[inline]
fn lower_corner(grid: &Grid, x: &Vector3<f64>) -> ([i64; 3], [f64; 3]) {
    let mut lo = [0i64; 3];
    let mut f = [0.0; 3];
    for k in 0..3 {
        let c = x[k] / grid.cell[k] - 0.5;
        lo[k] = floor_i64(c);
        f[k] = c - lo[k] as f64;
        if !grid.periodic[k] {
            let n = grid.dims[k] as i64;
            if lo[k] < 0 {
                lo[k] = 0;
                f[k] = 0.0;
            } else if lo[k] >= n - 1 {
                lo[k] = n - 1;
                f[k] = 0.0;
            }
        }
    }
    (lo, f)
}

/// The 8 cells and weights around position `x`.
#[inline]
pub fn stencil(grid: &Grid, x: &Vector3<f64>) -> ([usize; 8], [f64; 8]) {
    // per axis: the two cell indices (folded once) and the weight of the upper one
    let (lo, f) = lower_corner(grid, x);
    let idx: [[usize; 2]; 3] = std::array::from_fn(|k| [grid.fold(k, lo[k]), grid.fold(k, lo[k] + 1)]);
    let nx = grid.dims[0];
    let nxy = nx * grid.dims[1];
    let mut cells = [0usize; 8];
    let mut w = [0.0; 8];
    for corner in 0..8 {
        let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        cells[corner] = idx[0][dx] + nx * idx[1][dy] + nxy * idx[2][dz];
        let wx = if dx == 1 { f[0] } else { 1.0 - f[0] };
        let wy = if dy == 1 { f[1] } else { 1.0 - f[1] };
        let wz = if dz == 1 { f[2] } else { 1.0 - f[2] };
        w[corner] = wx * wy * wz;
    }
    (cells, w)
}

/// Interpolate a cell-centred vector field at every position (in parallel; each output
/// depends only on its own position, so the result is thread-independent).
pub fn interpolate_vectors(grid: &Grid, field: &[Vector3<f64>], positions: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    positions
        .par_iter()
        .map(|x| {
            let (c, w) = stencil(grid, x);
            (0..8).fold(Vector3::zeros(), |acc, k| acc + field[c[k]] * w[k])
        })
        .collect()
}

pub fn interpolate_scalars(grid: &Grid, field: &[f64], positions: &[Vector3<f64>]) -> Vec<f64> {
    positions
        .par_iter()
        .map(|x| {
            let (c, w) = stencil(grid, x);
            (0..8).map(|k| field[c[k]] * w[k]).sum()
        })
        .collect()
}

/// The gas at the particles during a fluid step: u, grad p and eps of every cell packed
/// in one cache line (7 values and a pad), so a trilinear stencil reads 8 lines instead of
/// 24 scattered values. The gas is frozen for the step's DEM substeps, so the table is
/// built once per fluid step. One record per cell keeps it small (64 B per cell: 1 MB for
/// the reference box), so it stays in cache between the DEM substeps that separate two
/// evaluations; a record per stencil (the 56 corner values of each dual cell) was 7 times
/// larger and was read from memory each time. The sums run in the corner order of
/// `stencil`, so the results are bitwise those of three separate interpolations.
#[derive(Clone, Debug, Default)]
pub struct CornerTable {
    /// per cell (x fastest): u_x, u_y, u_z, (grad p)_x, (grad p)_y, (grad p)_z, eps, 0
    values: Vec<GasCell>,
}

/// One cell's gas values on a cache line of its own.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct GasCell([f64; 8]);

impl CornerTable {
    /// Refill the table for `grid` from cell-centred u, grad p and eps.
    pub fn fill(&mut self, grid: &Grid, velocity: &[Vector3<f64>], pressure_gradient: &[Vector3<f64>], eps: &[f64]) {
        let [nx, ny, nz] = grid.dims;
        let n = nx * ny * nz;
        assert!(velocity.len() == n && pressure_gradient.len() == n && eps.len() == n);
        self.values.resize(n, GasCell::default());
        self.values.par_iter_mut().with_min_len(1024).enumerate().for_each(|(c, cell)| {
            let (u, g) = (velocity[c], pressure_gradient[c]);
            cell.0 = [u.x, u.y, u.z, g.x, g.y, g.z, eps[c], 0.0];
        });
    }

    /// u, grad p and eps at `x` (the same stencil, weights and summation order as
    /// `stencil` and the interpolations above).
    #[inline]
    pub fn sample(&self, grid: &Grid, x: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>, f64) {
        let (l, f) = lower_corner(grid, x);
        let idx: [[usize; 2]; 3] = std::array::from_fn(|k| [grid.fold(k, l[k]), grid.fold(k, l[k] + 1)]);
        let nx = grid.dims[0];
        let nxy = nx * grid.dims[1];
        // the record as two four-lane halves: the same product and sum per component as
        // the scalar interpolations, four components at a time
        let (mut lo, mut hi) = (f64x4::ZERO, f64x4::ZERO);
        for corner in 0..8 {
            let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
            let wx = if dx == 1 { f[0] } else { 1.0 - f[0] };
            let wy = if dy == 1 { f[1] } else { 1.0 - f[1] };
            let wz = if dz == 1 { f[2] } else { 1.0 - f[2] };
            let w = f64x4::splat(wx * wy * wz);
            let b = &self.values[idx[0][dx] + nx * idx[1][dy] + nxy * idx[2][dz]].0;
            lo += f64x4::new([b[0], b[1], b[2], b[3]]) * w;
            hi += f64x4::new([b[4], b[5], b[6], b[7]]) * w;
        }
        let (lo, hi) = (lo.to_array(), hi.to_array());
        (Vector3::new(lo[0], lo[1], lo[2]), Vector3::new(lo[3], hi[0], hi[1]), hi[2])
    }

    /// Heap bytes held.
    pub fn bytes(&self) -> usize {
        self.values.capacity() * std::mem::size_of::<GasCell>()
    }
}
