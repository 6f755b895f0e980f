//! The pressure equation -div(c grad p) = rhs on a uniform grid, with c the
//! face coefficient eps_f^2 / (a_P + K)_f: conjugate gradients preconditioned by one
//! geometric-multigrid V-cycle (red-black Gauss-Seidel, forward before and backward after
//! the coarse correction, so the preconditioner is symmetric), coarse levels re-discretised
//! with face-averaged coefficients. The constant null space of the periodic problem is
//! removed from the right-hand side and every preconditioned residual. Walls are zero
//! face coefficients on the wall faces (a Neumann boundary; the same constant null space),
//! and coarse wall faces average only fine wall faces, so every level keeps them.

use super::stencil::{self, sum4, LowLinks};
use rayon::prelude::*;

/// Operator on one level: face coefficients c_d[cell] for the face between cell - e_d and
/// cell (what the caller gives and what coarsening averages), and the same operator as
/// links stored at the lower cell and scaled by 1/h^2 (what the stencils read).
#[derive(Clone, Debug)]
struct Level {
    dims: [usize; 3],
    inv_h2: [f64; 3],
    coef: [Vec<f64>; 3],
    /// link[a][c]: coupling of cell c and c + e_a, coef[a][c + e_a] / h_a^2
    link: [Vec<f64>; 3],
    diag: Vec<f64>,
    /// 1 / diag (0 where a cell has no coupling at all)
    inv_diag: Vec<f64>,
    /// coarsening factor to the next level per axis (1 or 2)
    factor: [usize; 3],
    periodic: [bool; 3],
    /// fixed groups of z-planes for parallel passes
    groups: Vec<std::ops::Range<usize>>,
    // work vectors
    x: Vec<f64>,
    b: Vec<f64>,
    r: Vec<f64>,
}

#[inline(always)]
fn idx(d: &[usize; 3], i: usize, j: usize, k: usize) -> usize {
    i + d[0] * (j + d[1] * k)
}

impl Level {
    fn n(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    fn operator(&self) -> LowLinks<'_> {
        LowLinks { dims: self.dims, diag: &self.diag, link: [&self.link[0], &self.link[1], &self.link[2]] }
    }

    fn build_links(&mut self) {
        let d = self.dims;
        let n = self.n();
        for a in 0..3 {
            self.link[a].resize(n, 0.0);
        }
        self.diag.resize(n, 0.0);
        self.inv_diag.resize(n, 0.0);
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let c = idx(&d, i, j, k);
                    let up =
                        [idx(&d, (i + 1) % d[0], j, k), idx(&d, i, (j + 1) % d[1], k), idx(&d, i, j, (k + 1) % d[2])];
                    for a in 0..3 {
                        self.link[a][c] = self.coef[a][up[a]] * self.inv_h2[a];
                    }
                }
            }
        }
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let c = idx(&d, i, j, k);
                    let down = [
                        idx(&d, (i + d[0] - 1) % d[0], j, k),
                        idx(&d, i, (j + d[1] - 1) % d[1], k),
                        idx(&d, i, j, (k + d[2] - 1) % d[2]),
                    ];
                    let s: f64 = (0..3).map(|a| self.link[a][c] + self.link[a][down[a]]).sum();
                    self.diag[c] = s;
                    self.inv_diag[c] = if s > 0.0 { 1.0 / s } else { 0.0 };
                }
            }
        }
    }

    /// y = A x, in parallel over groups of z-planes on large levels
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let op = self.operator();
        if self.n() >= PARALLEL_CELLS {
            let mut parts = Vec::with_capacity(self.groups.len());
            let mut rest = y;
            for g in &self.groups {
                let (head, tail) = rest.split_at_mut(g.len());
                parts.push((g.clone(), head));
                rest = tail;
            }
            parts.into_par_iter().for_each(|(g, out)| op.apply_range(x, g, out));
        } else {
            let n = self.n();
            op.apply_range(x, 0..n, y);
        }
    }

    /// One red-black Gauss-Seidel sweep on (x, b); `reverse` runs black before red.
    /// Cells of one colour depend only on the other colour, so each colour is updated in
    /// parallel over planes, and the result is the same for any thread count.
    fn smooth(x: &mut [f64], b: &[f64], lv: &Level, reverse: bool) {
        let d = lv.dims;
        let colors = if reverse { [1, 0] } else { [0, 1] };
        let nx = d[0];
        let [lx, ly, lz] = [&lv.link[0], &lv.link[1], &lv.link[2]];
        let inv = &lv.inv_diag;
        for color in colors {
            assert_eq!(x.len(), lv.n());
            assert_eq!(b.len(), lv.n());
            let ptr = SharedMut(x.as_mut_ptr());
            let body = |k: usize| {
                for j in 0..d[1] {
                    let r = stencil::row(d, j, k);
                    // SAFETY: every index below is a cell of the level (row starts from
                    // `stencil::row`, 0 <= i < nx). This pass writes only cells of `color`
                    // and reads only cells of the other colour (and the written cell itself),
                    // so no cell is written while another task reads it; each plane k is
                    // written by one task. Raw pointers because the neighbour rows and the
                    // written row are parts of the same vector (and the same row when an
                    // extent is 1).
                    unsafe {
                        let xp = ptr.get();
                        let (x0, xym, xyp, xzm, xzp) =
                            (xp.add(r.base), xp.add(r.ym), xp.add(r.yp), xp.add(r.zm), xp.add(r.zp));
                        let (lx0, ly0, lym) = (lx.as_ptr().add(r.base), ly.as_ptr().add(r.base), ly.as_ptr().add(r.ym));
                        let (lz0, lzm) = (lz.as_ptr().add(r.base), lz.as_ptr().add(r.zm));
                        let (b0, inv0) = (b.as_ptr().add(r.base), inv.as_ptr().add(r.base));
                        let update = |i: usize, im: usize, ip: usize| {
                            let links = (*lx0.add(i) * *x0.add(ip) + *lx0.add(im) * *x0.add(im))
                                + (*ly0.add(i) * *xyp.add(i) + *lym.add(i) * *xym.add(i))
                                + (*lz0.add(i) * *xzp.add(i) + *lzm.add(i) * *xzm.add(i));
                            *x0.add(i) = (*b0.add(i) + links) * *inv0.add(i);
                        };
                        let first = (color + j + k) % 2;
                        if nx == 1 {
                            if first == 0 {
                                update(0, 0, 0);
                            }
                            continue;
                        }
                        if first == 0 {
                            update(0, nx - 1, 1);
                        }
                        let mut i = if first == 0 { 2 } else { 1 };
                        while i + 1 < nx {
                            update(i, i - 1, i + 1);
                            i += 2;
                        }
                        if i == nx - 1 {
                            update(i, i - 1, 0);
                        }
                    }
                }
            };
            // red-black independence needs even extents on periodic axes (a walled axis has
            // no coupling across its wrap)
            if lv.n() >= PARALLEL_CELLS && (0..3).all(|a| d[a] % 2 == 0 || !lv.periodic[a]) {
                (0..d[2]).into_par_iter().for_each(body);
            } else {
                (0..d[2]).for_each(body);
            }
        }
    }
}

/// Levels at least this large run their sweeps in parallel.
const PARALLEL_CELLS: usize = 4096;

#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}
impl SharedMut {
    fn get(self) -> *mut f64 {
        self.0
    }
}

fn remove_mean(v: &mut [f64]) -> f64 {
    let m = sum4(v.len(), |i| v[i]) / v.len() as f64;
    v.iter_mut().for_each(|x| *x -= m);
    m
}

/// Work vectors of the outer CG, kept between solves.
#[derive(Clone, Debug, Default)]
struct PressureCg {
    b: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    d: Vec<f64>,
    ad: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct PressureSolver {
    levels: Vec<Level>,
    pub relative_tolerance: f64,
    pub absolute_tolerance: f64,
    pub max_iterations: usize,
    pub smoothing_sweeps: usize,
    pub coarse_sweeps: usize,
    cg: PressureCg,
}

impl PressureSolver {
    /// A solver for a periodic grid of `dims` cells of size `h` (m).
    pub fn new(dims: [usize; 3], h: [f64; 3]) -> Self {
        Self::with_walls(dims, h, [true; 3])
    }

    /// As `new`, with walls on the axes that are not periodic: the caller gives those wall
    /// faces (the low face of the first cell) a zero coefficient.
    pub fn with_walls(dims: [usize; 3], h: [f64; 3], periodic: [bool; 3]) -> Self {
        let mut levels = Vec::new();
        let (mut d, mut hh) = (dims, h);
        loop {
            let n = d[0] * d[1] * d[2];
            let factor: [usize; 3] = std::array::from_fn(|a| if d[a] % 2 == 0 && d[a] >= 2 { 2 } else { 1 });
            levels.push(Level {
                dims: d,
                inv_h2: std::array::from_fn(|a| 1.0 / (hh[a] * hh[a])),
                coef: std::array::from_fn(|_| vec![1.0; n]),
                link: std::array::from_fn(|_| vec![0.0; n]),
                diag: vec![0.0; n],
                inv_diag: vec![0.0; n],
                groups: stencil::plane_groups(d, super::par::CHUNK),
                factor,
                periodic,
                x: vec![0.0; n],
                b: vec![0.0; n],
                r: vec![0.0; n],
            });
            if factor == [1, 1, 1] || n <= 8 {
                levels.last_mut().unwrap().factor = [1, 1, 1];
                break;
            }
            d = std::array::from_fn(|a| d[a] / factor[a]);
            hh = std::array::from_fn(|a| hh[a] * factor[a] as f64);
        }
        Self {
            levels,
            relative_tolerance: 1e-10,
            absolute_tolerance: 0.0,
            max_iterations: 200,
            smoothing_sweeps: 2,
            coarse_sweeps: 30,
            cg: PressureCg::default(),
        }
    }

    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// Set the fine-level face coefficients; coarse levels average the fine faces that
    /// make up each coarse face.
    pub fn set_coefficients(&mut self, coef: [&[f64]; 3]) {
        for a in 0..3 {
            self.levels[0].coef[a].copy_from_slice(coef[a]);
        }
        for l in 0..self.levels.len() - 1 {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let (f, c) = (&fine[l], &mut coarse[0]);
            let (fd, cd, fac) = (f.dims, c.dims, f.factor);
            for a in 0..3 {
                for k in 0..cd[2] {
                    for j in 0..cd[1] {
                        for i in 0..cd[0] {
                            // the coarse face on the low side of coarse cell (i,j,k) along a
                            // is tiled by the low faces of the fine children with the lowest
                            // index along a
                            let mut s = 0.0;
                            let mut n = 0.0;
                            for dk in 0..fac[2] {
                                for dj in 0..fac[1] {
                                    for di in 0..fac[0] {
                                        let off = [di, dj, dk];
                                        if off[a] != 0 {
                                            continue;
                                        }
                                        s += f.coef[a][idx(&fd, i * fac[0] + di, j * fac[1] + dj, k * fac[2] + dk)];
                                        n += 1.0;
                                    }
                                }
                            }
                            c.coef[a][idx(&cd, i, j, k)] = s / n;
                        }
                    }
                }
            }
        }
        for lv in &mut self.levels {
            lv.build_links();
        }
    }

    fn vcycle(&mut self, l: usize) {
        let last = self.levels.len() - 1;
        if l == last {
            let lv = &mut self.levels[l];
            let (mut x, b) = (std::mem::take(&mut lv.x), std::mem::take(&mut lv.b));
            for _ in 0..self.coarse_sweeps {
                Level::smooth(&mut x, &b, lv, false);
                Level::smooth(&mut x, &b, lv, true);
            }
            remove_mean(&mut x);
            lv.x = x;
            lv.b = b;
            return;
        }
        {
            let lv = &mut self.levels[l];
            let (mut x, b) = (std::mem::take(&mut lv.x), std::mem::take(&mut lv.b));
            for _ in 0..self.smoothing_sweeps {
                Level::smooth(&mut x, &b, lv, false);
            }
            let mut r = std::mem::take(&mut lv.r);
            lv.apply(&x, &mut r);
            for (r, b) in r.iter_mut().zip(&b) {
                *r = b - *r;
            }
            lv.x = x;
            lv.b = b;
            lv.r = r;
        }
        // restrict: mean of the children
        {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let (f, c) = (&fine[l], &mut coarse[0]);
            let (fd, cd, fac) = (f.dims, c.dims, f.factor);
            let w = 1.0 / (fac[0] * fac[1] * fac[2]) as f64;
            for k in 0..cd[2] {
                for j in 0..cd[1] {
                    for i in 0..cd[0] {
                        let mut s = 0.0;
                        for dk in 0..fac[2] {
                            for dj in 0..fac[1] {
                                for di in 0..fac[0] {
                                    s += f.r[idx(&fd, i * fac[0] + di, j * fac[1] + dj, k * fac[2] + dk)];
                                }
                            }
                        }
                        c.b[idx(&cd, i, j, k)] = s * w;
                    }
                }
            }
            c.x.iter_mut().for_each(|x| *x = 0.0);
        }
        self.vcycle(l + 1);
        // prolong (piecewise constant) and post-smooth in reverse order
        {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let (f, c) = (&mut fine[l], &coarse[0]);
            let (fd, cd, fac) = (f.dims, c.dims, f.factor);
            for k in 0..fd[2] {
                for j in 0..fd[1] {
                    for i in 0..fd[0] {
                        f.x[idx(&fd, i, j, k)] += c.x[idx(&cd, i / fac[0], j / fac[1], k / fac[2])];
                    }
                }
            }
        }
        let lv = &mut self.levels[l];
        let (mut x, b) = (std::mem::take(&mut lv.x), std::mem::take(&mut lv.b));
        for _ in 0..self.smoothing_sweeps {
            Level::smooth(&mut x, &b, lv, true);
        }
        lv.x = x;
        lv.b = b;
    }

    /// z = M^-1 r (one V-cycle from zero, mean removed); returns (r, z)
    fn precondition(&mut self, r: &[f64], z: &mut [f64]) -> f64 {
        self.levels[0].b.copy_from_slice(r);
        self.levels[0].x.iter_mut().for_each(|x| *x = 0.0);
        self.vcycle(0);
        let x = &self.levels[0].x;
        let mean = sum4(x.len(), |i| x[i]) / x.len() as f64;
        sum4(x.len(), |i| {
            z[i] = x[i] - mean;
            r[i] * z[i]
        })
    }

    /// Solve A p = rhs (A = -div(c grad)); `p` holds the initial guess and the result.
    /// Stops at |r| <= max(relative_tolerance |b|, relative_to_initial |r0|).
    /// Returns (iterations, final residual / initial right-hand-side norm, removed rhs mean).
    pub fn solve(&mut self, rhs: &[f64], p: &mut [f64]) -> (usize, f64, f64) {
        self.solve_with(rhs, p, 0.0)
    }

    /// As `solve`, also stopping once the residual fell by `relative_to_initial` (OpenFOAM's
    /// relTol, used on non-final PIMPLE correctors).
    pub fn solve_with(&mut self, rhs: &[f64], p: &mut [f64], relative_to_initial: f64) -> (usize, f64, f64) {
        let n = rhs.len();
        let mut cg = std::mem::take(&mut self.cg);
        for v in [&mut cg.b, &mut cg.r, &mut cg.z, &mut cg.d, &mut cg.ad] {
            v.resize(n, 0.0);
        }
        let PressureCg { b, r, z, d, ad } = &mut cg;
        let mean = sum4(n, |i| rhs[i]) / n as f64;
        let bb = sum4(n, |i| {
            b[i] = rhs[i] - mean;
            b[i] * b[i]
        });
        let b_norm = bb.sqrt();
        if b_norm == 0.0 {
            remove_mean(p);
            self.cg = cg;
            return (0, 0.0, mean);
        }
        self.levels[0].apply(p, r);
        let r_mean = sum4(n, |i| {
            r[i] = b[i] - r[i];
            r[i]
        }) / n as f64;
        let rr = sum4(n, |i| {
            r[i] -= r_mean;
            r[i] * r[i]
        });
        let mut rz = self.precondition(r, z);
        d.copy_from_slice(z);
        let mut iterations = 0;
        let mut res = rr.sqrt() / b_norm;
        let target = self.relative_tolerance.max(relative_to_initial * res);
        while iterations < self.max_iterations && res > target && res * b_norm > self.absolute_tolerance {
            self.levels[0].apply(d, ad);
            let alpha = rz / sum4(n, |i| d[i] * ad[i]);
            let rr = sum4(n, |i| {
                p[i] += alpha * d[i];
                r[i] -= alpha * ad[i];
                r[i] * r[i]
            });
            iterations += 1;
            res = rr.sqrt() / b_norm;
            if res <= target {
                break;
            }
            let rz_new = self.precondition(r, z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                d[i] = z[i] + beta * d[i];
            }
        }
        remove_mean(p);
        self.cg = cg;
        (iterations, res, mean)
    }

    /// y = A x on the fine level (for residual checks).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.levels[0].apply(x, y);
    }
}
