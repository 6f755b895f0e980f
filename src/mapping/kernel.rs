//! Particle-to-grid kernels. All three are separable products of 1-D weights, each 1-D
//! set summing to one, so the 3-D weights sum to one for any position: no particle
//! volume is lost or created, at periodic corners and for particles larger than a cell.
//!
//! - `centre`: the whole particle in the cell holding its centre;
//! - `trilinear` (cloud-in-cell): linear weights to the two nearest cell centres per axis;
//! - `quartic`: the 4th-order polynomial kernel K(s) = 15/(16 r) (1 - (s/r)^2)^2 on |s| <= r
//!   with the particle radius r as smoothing length; a cell's weight is the exact integral
//!   of K over the cell, from the closed-form integral
//!   C(u) = 1/2 + 15/16 (u - 2u^3/3 + u^5/5), u = s/r clamped to [-1, 1].
//!   Its moments per axis: zeroth 1, second r^2/7.

use super::grid::floor_i64;

/// Largest number of cells a particle may touch along one axis.
pub const MAX_CELLS_PER_AXIS: usize = 16;

/// 1-D weights: (cell index along the axis, unwrapped, weight).
#[derive(Clone, Copy, Debug)]
pub struct Weights1D {
    pub first: i64,
    pub len: usize,
    pub w: [f64; MAX_CELLS_PER_AXIS],
}

impl Weights1D {
    pub fn cells(&self) -> impl Iterator<Item = (i64, f64)> + '_ {
        (0..self.len).map(move |k| (self.first + k as i64, self.w[k]))
    }
}

pub trait Kernel: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &str;
    /// Weights along one axis for a particle centre at `x` (m) of radius `radius` on
    /// cells of width `h` starting at 0 (cell c spans [c h, (c+1) h]).
    fn weights_1d(&self, x: f64, radius: f64, h: f64) -> Weights1D;
    /// How many cells beyond its own a particle of this radius can reach along an axis.
    fn reach(&self, radius: f64, h: f64) -> usize;
}

#[derive(Clone, Copy, Debug, Default)]
pub struct Centre;

#[derive(Clone, Copy, Debug, Default)]
pub struct Trilinear;

#[derive(Clone, Copy, Debug, Default)]
pub struct Quartic;

impl Kernel for Centre {
    fn name(&self) -> &str {
        "centre"
    }
    fn weights_1d(&self, x: f64, _radius: f64, h: f64) -> Weights1D {
        let mut w = [0.0; MAX_CELLS_PER_AXIS];
        w[0] = 1.0;
        Weights1D { first: floor_i64(x / h), len: 1, w }
    }
    fn reach(&self, _radius: f64, _h: f64) -> usize {
        0
    }
}

impl Kernel for Trilinear {
    fn name(&self) -> &str {
        "trilinear"
    }
    fn weights_1d(&self, x: f64, _radius: f64, h: f64) -> Weights1D {
        let c = x / h - 0.5;
        let i0 = floor_i64(c);
        let f = c - i0 as f64;
        let mut w = [0.0; MAX_CELLS_PER_AXIS];
        w[0] = 1.0 - f;
        w[1] = f;
        Weights1D { first: i0, len: 2, w }
    }
    fn reach(&self, _radius: f64, _h: f64) -> usize {
        1
    }
}

/// C(u): the integral of the quartic kernel from -1 to u (u clamped to [-1, 1]).
#[inline(always)]
pub fn quartic_cdf(u: f64) -> f64 {
    // exact at and beyond the ends of the support
    if u <= -1.0 {
        return 0.0;
    }
    if u >= 1.0 {
        return 1.0;
    }
    let u2 = u * u;
    0.5 + 15.0 / 16.0 * u * (1.0 - u2 * (2.0 / 3.0 - u2 / 5.0))
}

impl Kernel for Quartic {
    fn name(&self) -> &str {
        "quartic"
    }
    fn weights_1d(&self, x: f64, radius: f64, h: f64) -> Weights1D {
        let first = floor_i64((x - radius) / h);
        let last = floor_i64((x + radius) / h);
        let len = (last - first + 1) as usize;
        assert!(len <= MAX_CELLS_PER_AXIS, "a particle spans {len} cells along an axis (at most {MAX_CELLS_PER_AXIS})");
        let mut w = [0.0; MAX_CELLS_PER_AXIS];
        let mut lower = 0.0; // C at the lower edge of the first cell: u <= -1
        let mut sum = 0.0;
        for (k, wk) in w.iter_mut().enumerate().take(len) {
            let upper_edge = (first + k as i64 + 1) as f64 * h;
            let upper = if k + 1 == len { 1.0 } else { quartic_cdf((upper_edge - x) / radius) };
            *wk = upper - lower;
            sum += *wk;
            lower = upper;
        }
        // the differences telescope to C(1) - C(-1) = 1; dividing by their sum makes the
        // weights sum to one to round-off whatever the rounding of C
        for wk in w.iter_mut().take(len) {
            *wk /= sum;
        }
        Weights1D { first, len, w }
    }
    fn reach(&self, radius: f64, h: f64) -> usize {
        (radius / h).ceil() as usize + 1
    }
}

/// The mapping kernels, by scene name (`coupling.kernel`).
pub const KERNELS: &[crate::util::Choice<dyn Kernel>] = &[
    crate::util::Choice { name: "centre", build: || Box::new(Centre) },
    crate::util::Choice { name: "trilinear", build: || Box::new(Trilinear) },
    crate::util::Choice { name: "quartic", build: || Box::new(Quartic) },
];

/// A checked choice of kernel.
pub type KernelChoice = &'static crate::util::Choice<dyn Kernel>;

pub fn kernel_choice(name: &str) -> Option<KernelChoice> {
    crate::util::Choice::find(KERNELS, name)
}

pub fn kernel_by_name(name: &str) -> Option<Box<dyn Kernel>> {
    kernel_choice(name).map(|c| (c.build)())
}

pub fn kernel_names() -> Vec<&'static str> {
    crate::util::Choice::names(KERNELS)
}
