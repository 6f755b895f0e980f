//! Seven-point stencils on the structured grid, addressed by rows: for a row (j, k) the
//! start of that row and of its four neighbour rows (wrapped), so the inner loop over i
//! runs over contiguous memory with no index arrays (the wrap along x is handled at the
//! two ends of a row). Parallel work is split into whole z-planes (fixed groups for rayon
//! loops, fixed blocks per thread in a team region), and partial sums are added in plane
//! order, so results never depend on the thread count. Also the stacked momentum CG.

use crate::team::{self, Shared};

/// The `nx` values of a row starting at `start`.
#[inline(always)]
fn rs(v: &[f64], start: usize, nx: usize) -> &[f64] {
    &v[start..start + nx]
}

/// Start offsets of row (j, k) and of the rows at j -/+ 1 and k -/+ 1 (periodic wrap;
/// walls are zero coefficients, so the wrapped link carries nothing there).
#[derive(Clone, Copy, Debug)]
pub struct Row {
    pub base: usize,
    pub ym: usize,
    pub yp: usize,
    pub zm: usize,
    pub zp: usize,
}

#[inline(always)]
pub fn row(dims: [usize; 3], j: usize, k: usize) -> Row {
    let (nx, ny, nz) = (dims[0], dims[1], dims[2]);
    let at = |j: usize, k: usize| nx * (j + ny * k);
    let (jm, jp) = (if j == 0 { ny - 1 } else { j - 1 }, if j + 1 == ny { 0 } else { j + 1 });
    let (km, kp) = (if k == 0 { nz - 1 } else { k - 1 }, if k + 1 == nz { 0 } else { k + 1 });
    Row { base: at(j, k), ym: at(jm, k), yp: at(jp, k), zm: at(j, km), zp: at(j, kp) }
}

/// Sum of f(i) over 0..n in four interleaved partial sums: a single running sum waits on
/// each addition's latency. The order is fixed, so the result is too. `f` may update
/// element i as it goes (fused vector updates and inner products).
#[inline(always)]
pub fn sum4(n: usize, mut f: impl FnMut(usize) -> f64) -> f64 {
    let mut acc = [0.0; 4];
    let full = n / 4 * 4;
    let mut i = 0;
    while i < full {
        for (l, a) in acc.iter_mut().enumerate() {
            *a += f(i + l);
        }
        i += 4;
    }
    let mut tail = 0.0;
    for i in full..n {
        tail += f(i);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Two sums at once, as `sum4`.
#[inline(always)]
pub fn sum4x2(n: usize, mut f: impl FnMut(usize) -> (f64, f64)) -> (f64, f64) {
    let mut acc = [[0.0; 2]; 4];
    let full = n / 4 * 4;
    let mut i = 0;
    while i < full {
        for (l, a) in acc.iter_mut().enumerate() {
            let (x, y) = f(i + l);
            a[0] += x;
            a[1] += y;
        }
        i += 4;
    }
    let mut tail = [0.0; 2];
    for i in full..n {
        let (x, y) = f(i);
        tail[0] += x;
        tail[1] += y;
    }
    let total = |m: usize| (acc[0][m] + acc[1][m]) + (acc[2][m] + acc[3][m]) + tail[m];
    (total(0), total(1))
}

/// Fixed partition of the cells into groups of whole z-planes of about `target` cells.
pub fn plane_groups(dims: [usize; 3], target: usize) -> Vec<std::ops::Range<usize>> {
    let plane = dims[0] * dims[1];
    let per = (target / plane).max(1);
    (0..dims[2]).step_by(per).map(|k0| k0 * plane..(k0 + per).min(dims[2]) * plane).collect()
}

/// A symmetric seven-point operator with its off-diagonal links stored at the lower cell:
/// (A v)_c = diag_c v_c - sum_a (link_a[c] v[c + e_a] + link_a[c - e_a] v[c - e_a]).
pub struct LowLinks<'a> {
    pub dims: [usize; 3],
    pub diag: &'a [f64],
    pub link: [&'a [f64]; 3],
}

impl LowLinks<'_> {
    /// (A v) on the cells `range` (whole planes) into `out` (the same length).
    #[inline]
    pub fn apply_range(&self, v: &[f64], range: std::ops::Range<usize>, out: &mut [f64]) {
        let diag = self.diag;
        self.map_range(v, range, out, |c, vc, links| diag[c] * vc - links);
    }

    /// out[c] = f(c, v[c], sum_a (link_a[c] v[c + e_a] + link_a[c - e_a] v[c - e_a])) on the
    /// cells `range` (whole planes); `out` has the length of the range.
    #[inline(always)]
    pub fn map_range(
        &self,
        v: &[f64],
        range: std::ops::Range<usize>,
        out: &mut [f64],
        f: impl Fn(usize, f64, f64) -> f64,
    ) {
        let d = self.dims;
        let nx = d[0];
        let plane = nx * d[1];
        let (k0, k1) = (range.start / plane, range.end / plane);
        let [lx, ly, lz] = self.link;
        for k in k0..k1 {
            for j in 0..d[1] {
                let r = row(d, j, k);
                let o = &mut out[r.base - range.start..r.base - range.start + nx];
                let (v0, vym, vyp, vzm, vzp) =
                    (rs(v, r.base, nx), rs(v, r.ym, nx), rs(v, r.yp, nx), rs(v, r.zm, nx), rs(v, r.zp, nx));
                let (lx0, ly0, lym, lz0, lzm) =
                    (rs(lx, r.base, nx), rs(ly, r.base, nx), rs(ly, r.ym, nx), rs(lz, r.base, nx), rs(lz, r.zm, nx));
                // y and z links of cell i, the same at the row ends
                let yz = |i: usize| (ly0[i] * vyp[i] + lym[i] * vym[i]) + (lz0[i] * vzp[i] + lzm[i] * vzm[i]);
                let b = r.base;
                if nx == 1 {
                    o[0] = f(b, v0[0], 2.0 * lx0[0] * v0[0] + yz(0));
                    continue;
                }
                o[0] = f(b, v0[0], (lx0[0] * v0[1] + lx0[nx - 1] * v0[nx - 1]) + yz(0));
                for i in 1..nx - 1 {
                    let links = (lx0[i] * v0[i + 1] + lx0[i - 1] * v0[i - 1])
                        + ((ly0[i] * vyp[i] + lym[i] * vym[i]) + (lz0[i] * vzp[i] + lzm[i] * vzm[i]));
                    o[i] = f(b + i, v0[i], links);
                }
                o[nx - 1] = f(b + nx - 1, v0[nx - 1], (lx0[nx - 1] * v0[0] + lx0[nx - 2] * v0[nx - 2]) + yz(nx - 1));
            }
        }
    }
}

/// Work vectors of `solve_jacobi_cg`, kept between calls (no allocation per solve).
#[derive(Default, Clone)]
pub struct CgWork {
    r: Vec<f64>,
    z: Vec<f64>,
    w: Vec<f64>,
    p: Vec<f64>,
    s: Vec<f64>,
    inv_diag: Vec<f64>,
}

/// Most systems `solve_jacobi_cg` takes at once (two inner products each per reduction).
pub const MAX_SYSTEMS: usize = team::MAX_SUMS / 2;

/// Solve A_m x_m = b_m for several independent systems at once (the velocity components)
/// by Jacobi-preconditioned conjugate gradients in the single-reduction form of
/// Chronopoulos and Gear (J. Comput. Appl. Math. 25 (1989) 153): one operator
/// application and one pass of vector updates per iteration, with both inner products
/// taken in the operator pass, so an iteration has two reductions instead of three.
/// It runs as one team region (`team`): each thread owns a block of z-planes of all the
/// systems, which balances three components over any number of threads.
/// Each system stops on its own at |r| <= tolerance |b|. Returns the iterations per system.
///
/// With `spread` (the processes of a run, each holding the whole grid), the z-planes are
/// split over the processes as well, with a one-plane halo brought before each operator
/// application and the solution gathered at the end: every process gets the bits of one
/// process alone.
pub fn solve_jacobi_cg(
    ops: &[LowLinks],
    b: &[&[f64]],
    x: &mut [&mut [f64]],
    work: &mut [CgWork],
    tolerance: f64,
    max_iterations: usize,
    spread: Option<&dyn crate::parallel::Communicator>,
) -> Vec<usize> {
    let m = ops.len();
    assert!(m <= MAX_SYSTEMS && b.len() == m && x.len() == m && work.len() >= m);
    let n = b[0].len();
    let dims = ops[0].dims;
    let (plane, nz) = (dims[0] * dims[1], dims[2]);
    assert_eq!(plane * nz, n);
    for wk in work.iter_mut() {
        for v in [&mut wk.r, &mut wk.z, &mut wk.w, &mut wk.p, &mut wk.s, &mut wk.inv_diag] {
            v.resize(n, 0.0);
        }
    }
    struct Views<'a> {
        x: Shared<'a>,
        r: Shared<'a>,
        z: Shared<'a>,
        w: Shared<'a>,
        p: Shared<'a>,
        s: Shared<'a>,
        inv: Shared<'a>,
    }
    let views: Vec<Views> = work
        .iter_mut()
        .zip(x.iter_mut())
        .map(|(wk, x)| Views {
            x: Shared::new(x),
            r: Shared::new(&mut wk.r),
            z: Shared::new(&mut wk.z),
            w: Shared::new(&mut wk.w),
            p: Shared::new(&mut wk.p),
            s: Shared::new(&mut wk.s),
            inv: Shared::new(&mut wk.inv_diag),
        })
        .collect();
    let result = std::sync::Mutex::new(vec![0usize; m]);
    let spread = spread.filter(|c| team::spreads(nz, c.size()));
    team::run_spread(nz, spread, |team| {
        let halo = |active: &[bool]| {
            if team.spread() {
                for (v, _) in views.iter().zip(active).filter(|(_, a)| **a) {
                    team.halo(&v.z, plane, nz);
                }
            }
        };
        let planes = |k: usize| k * plane..(k + 1) * plane;
        // r = b - A x, z = r / diag, |r|^2 and |b|^2 per system. SAFETY (all blocks below):
        // a thread writes only the planes of its own block; what it reads of other planes
        // was written before the barrier that ends the previous `sum_planes`.
        let sums = team.sum_planes::<{ team::MAX_SUMS }>(nz, |k| {
            let mut out = [0.0; team::MAX_SUMS];
            for (sys, v) in views.iter().enumerate() {
                let g = planes(k);
                let (r, z, inv) = unsafe { (v.r.write(g.clone()), v.z.write(g.clone()), v.inv.write(g.clone())) };
                ops[sys].apply_range(unsafe { v.x.read() }, g.clone(), r);
                let (bg, dg) = (&b[sys][g.clone()], &ops[sys].diag[g]);
                let (rr, bb) = sum4x2(r.len(), |o| {
                    r[o] = bg[o] - r[o];
                    inv[o] = 1.0 / dg[o];
                    z[o] = r[o] * inv[o];
                    (r[o] * r[o], bg[o] * bg[o])
                });
                (out[2 * sys], out[2 * sys + 1]) = (rr, bb);
            }
            out
        });
        let b_norm: Vec<f64> = (0..m).map(|s| sums[2 * s + 1].sqrt().max(f64::MIN_POSITIVE)).collect();
        let mut active: Vec<bool> = (0..m).map(|s| sums[2 * s].sqrt() / b_norm[s] > tolerance).collect();
        halo(&active);
        let mut iterations = vec![0usize; m];
        let (mut gamma_old, mut alpha_old) = (vec![0.0; m], vec![0.0; m]);
        let (mut alpha, mut beta) = (vec![0.0; m], vec![0.0; m]);
        while active.iter().any(|&a| a) {
            // w = A z, gamma = (r, z), delta = (w, z)
            let sums = team.sum_planes::<{ team::MAX_SUMS }>(nz, |k| {
                let mut out = [0.0; team::MAX_SUMS];
                for (sys, v) in views.iter().enumerate().filter(|(s, _)| active[*s]) {
                    let g = planes(k);
                    let w = unsafe { v.w.write(g.clone()) };
                    let z = unsafe { v.z.read() };
                    ops[sys].apply_range(z, g.clone(), w);
                    let (rg, zg) = (unsafe { &v.r.read()[g.clone()] }, &z[g]);
                    let (gamma, delta) = sum4x2(w.len(), |o| (rg[o] * zg[o], w[o] * zg[o]));
                    (out[2 * sys], out[2 * sys + 1]) = (gamma, delta);
                }
                out
            });
            for sys in (0..m).filter(|&s| active[s]) {
                let (gamma, delta) = (sums[2 * sys], sums[2 * sys + 1]);
                if iterations[sys] == 0 {
                    beta[sys] = 0.0;
                    alpha[sys] = gamma / delta;
                } else {
                    beta[sys] = gamma / gamma_old[sys];
                    alpha[sys] = gamma / (delta - beta[sys] * gamma / alpha_old[sys]);
                }
                gamma_old[sys] = gamma;
                alpha_old[sys] = alpha[sys];
            }
            // p = z + beta p, s = w + beta s, x += alpha p, r -= alpha s, z = r / diag
            let sums = team.sum_planes::<{ team::MAX_SUMS }>(nz, |k| {
                let mut out = [0.0; team::MAX_SUMS];
                for (sys, v) in views.iter().enumerate().filter(|(s, _)| active[*s]) {
                    let g = planes(k);
                    let (r, z, p, s, x) = unsafe {
                        (
                            v.r.write(g.clone()),
                            v.z.write(g.clone()),
                            v.p.write(g.clone()),
                            v.s.write(g.clone()),
                            v.x.write(g.clone()),
                        )
                    };
                    let (w, inv) = unsafe { (&v.w.read()[g.clone()], &v.inv.read()[g]) };
                    let (a, be) = (alpha[sys], beta[sys]);
                    out[2 * sys] = sum4(r.len(), |o| {
                        p[o] = z[o] + be * p[o];
                        s[o] = w[o] + be * s[o];
                        x[o] += a * p[o];
                        r[o] -= a * s[o];
                        z[o] = r[o] * inv[o];
                        r[o] * r[o]
                    });
                }
                out
            });
            for sys in 0..m {
                if !active[sys] {
                    continue;
                }
                iterations[sys] += 1;
                if sums[2 * sys].sqrt() / b_norm[sys] <= tolerance || iterations[sys] >= max_iterations {
                    active[sys] = false;
                }
            }
            halo(&active);
        }
        if team.spread() {
            for v in &views {
                team.gather_planes(&v.x, plane, nz);
            }
        }
        if team.index == 0 {
            *result.lock().unwrap() = iterations;
        }
    });
    result.into_inner().unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random diagonally dominant operator on a 5 x 4 x 3 grid (odd and even extents,
    /// wrap on every axis): the stencil against a dense product with the same links, and
    /// the CG solution against the known x (A x computed densely).
    #[test]
    fn stencil_and_cg_against_dense_arithmetic() {
        let dims = [5, 4, 3];
        let n = 60;
        let mut seed = 12345u64;
        let mut rnd = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let links: [Vec<f64>; 3] = std::array::from_fn(|_| (0..n).map(|_| rnd()).collect());
        let idx = |i: usize, j: usize, k: usize| i % 5 + 5 * (j % 4 + 4 * (k % 3));
        let mut dense = vec![vec![0.0; n]; n];
        let mut diag = vec![0.0; n];
        for k in 0..3 {
            for j in 0..4 {
                for i in 0..5 {
                    let c = idx(i, j, k);
                    let up = [idx(i + 1, j, k), idx(i, j + 1, k), idx(i, j, k + 1)];
                    for a in 0..3 {
                        dense[c][up[a]] -= links[a][c];
                        dense[up[a]][c] -= links[a][c];
                        diag[c] += links[a][c];
                        diag[up[a]] += links[a][c];
                    }
                }
            }
        }
        for c in 0..n {
            diag[c] += 1.0 + rnd();
            dense[c][c] += diag[c];
        }
        let op = LowLinks { dims, diag: &diag, link: [&links[0], &links[1], &links[2]] };
        let truth: Vec<f64> = (0..n).map(|_| rnd() - 0.5).collect();
        let b: Vec<f64> = (0..n).map(|r| (0..n).map(|c| dense[r][c] * truth[c]).sum()).collect();
        let mut ax = vec![0.0; n];
        op.apply_range(&truth, 0..n, &mut ax);
        for c in 0..n {
            assert!((ax[c] - b[c]).abs() < 1e-13 * b[c].abs().max(1.0), "row {c}: {} vs {}", ax[c], b[c]);
        }
        let mut x1 = vec![0.0; n];
        let mut x2: Vec<f64> = truth.iter().map(|v| v + 1e-3).collect();
        let mut work = vec![CgWork::default(), CgWork::default()];
        let b2: Vec<f64> = b.clone();
        let its = solve_jacobi_cg(
            &[op, LowLinks { dims, diag: &diag, link: [&links[0], &links[1], &links[2]] }],
            &[&b, &b2],
            &mut [&mut x1, &mut x2],
            &mut work,
            1e-12,
            200,
            None,
        );
        for c in 0..n {
            assert!((x1[c] - truth[c]).abs() < 1e-10, "x1[{c}] {} vs {}", x1[c], truth[c]);
            assert!((x2[c] - truth[c]).abs() < 1e-10, "x2[{c}] {} vs {}", x2[c], truth[c]);
        }
        // a good start needs fewer iterations: each system stopped on its own
        assert!(its[1] < its[0], "iterations {its:?}");
    }
}
