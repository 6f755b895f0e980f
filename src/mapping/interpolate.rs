//! Trilinear interpolation of cell-centred fields to particle positions (physics.md
//! section 5): periodic axes wrap; next to a wall the boundary cell's value is held over
//! the half cell between its centre and the wall.

use super::grid::{floor_i64, Grid};
use nalgebra::Vector3;
use rayon::prelude::*;

/// The 8 cells and weights around position `x`.
#[inline]
pub fn stencil(grid: &Grid, x: &Vector3<f64>) -> ([usize; 8], [f64; 8]) {
    // per axis: the two cell indices (folded once) and the weight of the upper one
    let mut idx = [[0usize; 2]; 3];
    let mut f = [0.0; 3];
    for k in 0..3 {
        let c = x[k] / grid.cell[k] - 0.5;
        let mut lo = floor_i64(c);
        f[k] = c - lo as f64;
        if !grid.periodic[k] {
            let n = grid.dims[k] as i64;
            if lo < 0 {
                lo = 0;
                f[k] = 0.0;
            } else if lo >= n - 1 {
                lo = n - 1;
                f[k] = 0.0;
            }
        }
        idx[k] = [grid.fold(k, lo), grid.fold(k, lo + 1)];
    }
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
