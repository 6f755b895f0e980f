//! The uniform Cartesian fluid grid: cells numbered x fastest, then y, then z (the order
//! blockMesh uses), periodic or walled per axis, origin at 0.

use nalgebra::Vector3;

#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub dims: [usize; 3],
    /// cell size per axis (m)
    pub cell: Vector3<f64>,
    pub periodic: [bool; 3],
}

impl Grid {
    /// `dims` cells over a box of side `length`.
    pub fn new(length: Vector3<f64>, dims: [usize; 3], periodic: [bool; 3]) -> Self {
        let cell = Vector3::new(length.x / dims[0] as f64, length.y / dims[1] as f64, length.z / dims[2] as f64);
        Self { dims, cell, periodic }
    }

    pub fn n_cells(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn length(&self) -> Vector3<f64> {
        Vector3::new(
            self.cell.x * self.dims[0] as f64,
            self.cell.y * self.dims[1] as f64,
            self.cell.z * self.dims[2] as f64,
        )
    }

    /// m^3
    pub fn cell_volume(&self) -> f64 {
        self.cell.x * self.cell.y * self.cell.z
    }

    #[inline(always)]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    pub fn centre(&self, i: usize, j: usize, k: usize) -> Vector3<f64> {
        Vector3::new((i as f64 + 0.5) * self.cell.x, (j as f64 + 0.5) * self.cell.y, (k as f64 + 0.5) * self.cell.z)
    }

    /// A cell index along `axis` that may lie outside the grid, mapped back: wrapped on
    /// periodic axes, folded onto the boundary cell next to a wall (so nothing is lost).
    #[inline(always)]
    pub fn fold(&self, axis: usize, c: i64) -> usize {
        let n = self.dims[axis] as i64;
        if self.periodic[axis] {
            // kernels reach at most a few cells past the box: add or subtract, and fall
            // back to the division only when a particle is larger than the box
            if c < 0 {
                if c >= -n {
                    (c + n) as usize
                } else {
                    c.rem_euclid(n) as usize
                }
            } else if c >= n {
                if c < 2 * n {
                    (c - n) as usize
                } else {
                    c.rem_euclid(n) as usize
                }
            } else {
                c as usize
            }
        } else {
            c.clamp(0, n - 1) as usize
        }
    }
}

/// floor(x) as an integer without a libm call (exact for |x| < 2^62).
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t - 1
    } else {
        t
    }
}
