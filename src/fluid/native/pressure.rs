//! The pressure equation -div(c grad p) = rhs on a periodic uniform grid, with c the
//! face coefficient eps_f^2 / (a_P + K)_f: conjugate gradients preconditioned by one
//! geometric-multigrid V-cycle (red-black Gauss-Seidel, forward before and backward after
//! the coarse correction, so the preconditioner is symmetric), coarse levels re-discretised
//! with face-averaged coefficients. The constant null space of the periodic problem is
//! removed from the right-hand side and every preconditioned residual.

/// Operator on one level: face coefficients c_d[cell] for the face between cell - e_d and cell.
#[derive(Clone, Debug)]
struct Level {
    dims: [usize; 3],
    inv_h2: [f64; 3],
    coef: [Vec<f64>; 3],
    diag: Vec<f64>,
    /// coarsening factor to the next level per axis (1 or 2)
    factor: [usize; 3],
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

    fn build_diag(&mut self) {
        let d = self.dims;
        self.diag = vec![0.0; self.n()];
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let c = idx(&d, i, j, k);
                    let up =
                        [idx(&d, (i + 1) % d[0], j, k), idx(&d, i, (j + 1) % d[1], k), idx(&d, i, j, (k + 1) % d[2])];
                    let mut s = 0.0;
                    for a in 0..3 {
                        s += (self.coef[a][c] + self.coef[a][up[a]]) * self.inv_h2[a];
                    }
                    self.diag[c] = s;
                }
            }
        }
    }

    /// y = A x
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let d = self.dims;
        for k in 0..d[2] {
            let (km, kp) = ((k + d[2] - 1) % d[2], (k + 1) % d[2]);
            for j in 0..d[1] {
                let (jm, jp) = ((j + d[1] - 1) % d[1], (j + 1) % d[1]);
                for i in 0..d[0] {
                    let (im, ip) = ((i + d[0] - 1) % d[0], (i + 1) % d[0]);
                    let c = idx(&d, i, j, k);
                    let (cxp, cyp, czp) = (idx(&d, ip, j, k), idx(&d, i, jp, k), idx(&d, i, j, kp));
                    let (cxm, cym, czm) = (idx(&d, im, j, k), idx(&d, i, jm, k), idx(&d, i, j, km));
                    let xc = x[c];
                    y[c] = (self.coef[0][c] * (xc - x[cxm]) + self.coef[0][cxp] * (xc - x[cxp])) * self.inv_h2[0]
                        + (self.coef[1][c] * (xc - x[cym]) + self.coef[1][cyp] * (xc - x[cyp])) * self.inv_h2[1]
                        + (self.coef[2][c] * (xc - x[czm]) + self.coef[2][czp] * (xc - x[czp])) * self.inv_h2[2];
                }
            }
        }
    }

    /// One red-black Gauss-Seidel sweep on (x, b); `reverse` runs black before red.
    fn smooth(x: &mut [f64], b: &[f64], lv: &Level, reverse: bool) {
        let d = lv.dims;
        let colors = if reverse { [1, 0] } else { [0, 1] };
        for color in colors {
            for k in 0..d[2] {
                let (km, kp) = ((k + d[2] - 1) % d[2], (k + 1) % d[2]);
                for j in 0..d[1] {
                    let (jm, jp) = ((j + d[1] - 1) % d[1], (j + 1) % d[1]);
                    let start = (color + j + k) % 2;
                    let mut i = start;
                    while i < d[0] {
                        let (im, ip) = ((i + d[0] - 1) % d[0], (i + 1) % d[0]);
                        let c = idx(&d, i, j, k);
                        let (cxp, cyp, czp) = (idx(&d, ip, j, k), idx(&d, i, jp, k), idx(&d, i, j, kp));
                        let (cxm, cym, czm) = (idx(&d, im, j, k), idx(&d, i, jm, k), idx(&d, i, j, km));
                        let off = (lv.coef[0][c] * x[cxm] + lv.coef[0][cxp] * x[cxp]) * lv.inv_h2[0]
                            + (lv.coef[1][c] * x[cym] + lv.coef[1][cyp] * x[cyp]) * lv.inv_h2[1]
                            + (lv.coef[2][c] * x[czm] + lv.coef[2][czp] * x[czp]) * lv.inv_h2[2];
                        x[c] = (b[c] + off) / lv.diag[c];
                        i += 2;
                    }
                }
            }
        }
    }
}

fn remove_mean(v: &mut [f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    v.iter_mut().for_each(|x| *x -= m);
    m
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[derive(Clone, Debug)]
pub struct PressureSolver {
    levels: Vec<Level>,
    pub relative_tolerance: f64,
    pub absolute_tolerance: f64,
    pub max_iterations: usize,
    pub smoothing_sweeps: usize,
    pub coarse_sweeps: usize,
}

impl PressureSolver {
    /// A solver for a periodic grid of `dims` cells of size `h` (m).
    pub fn new(dims: [usize; 3], h: [f64; 3]) -> Self {
        let mut levels = Vec::new();
        let (mut d, mut hh) = (dims, h);
        loop {
            let n = d[0] * d[1] * d[2];
            let factor: [usize; 3] = std::array::from_fn(|a| if d[a] % 2 == 0 && d[a] >= 4 { 2 } else { 1 });
            levels.push(Level {
                dims: d,
                inv_h2: std::array::from_fn(|a| 1.0 / (hh[a] * hh[a])),
                coef: std::array::from_fn(|_| vec![1.0; n]),
                diag: vec![0.0; n],
                factor,
                x: vec![0.0; n],
                b: vec![0.0; n],
                r: vec![0.0; n],
            });
            if factor == [1, 1, 1] || n <= 64 {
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
            lv.build_diag();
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

    /// z = M^-1 r (one V-cycle from zero)
    fn precondition(&mut self, r: &[f64], z: &mut [f64]) {
        self.levels[0].b.copy_from_slice(r);
        self.levels[0].x.iter_mut().for_each(|x| *x = 0.0);
        self.vcycle(0);
        z.copy_from_slice(&self.levels[0].x);
        remove_mean(z);
    }

    /// Solve A p = rhs (A = -div(c grad)); `p` holds the initial guess and the result.
    /// Returns (iterations, final residual / initial right-hand-side norm, removed rhs mean).
    pub fn solve(&mut self, rhs: &[f64], p: &mut [f64]) -> (usize, f64, f64) {
        let n = rhs.len();
        let mut b = rhs.to_vec();
        let mean = remove_mean(&mut b);
        let b_norm = dot(&b, &b).sqrt();
        if b_norm == 0.0 {
            remove_mean(p);
            return (0, 0.0, mean);
        }
        let mut r = vec![0.0; n];
        self.levels[0].apply(p, &mut r);
        for (r, b) in r.iter_mut().zip(&b) {
            *r = b - *r;
        }
        remove_mean(&mut r);
        let mut z = vec![0.0; n];
        self.precondition(&r, &mut z);
        let mut d = z.clone();
        let mut rz = dot(&r, &z);
        let mut ad = vec![0.0; n];
        let mut iterations = 0;
        let mut res = dot(&r, &r).sqrt() / b_norm;
        while iterations < self.max_iterations
            && res > self.relative_tolerance
            && res * b_norm > self.absolute_tolerance
        {
            self.levels[0].apply(&d, &mut ad);
            let alpha = rz / dot(&d, &ad);
            for i in 0..n {
                p[i] += alpha * d[i];
                r[i] -= alpha * ad[i];
            }
            iterations += 1;
            res = dot(&r, &r).sqrt() / b_norm;
            if res <= self.relative_tolerance {
                break;
            }
            self.precondition(&r, &mut z);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                d[i] = z[i] + beta * d[i];
            }
        }
        remove_mean(p);
        (iterations, res, mean)
    }

    /// y = A x on the fine level (for residual checks).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.levels[0].apply(x, y);
    }
}
