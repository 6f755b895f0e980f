//! The pressure equation -div(c grad p) = rhs on a uniform grid, with c the
//! face coefficient eps_f^2 / (a_P + K)_f: conjugate gradients preconditioned by one
//! geometric-multigrid V-cycle (red-black Gauss-Seidel, forward before and backward after
//! the coarse correction, so the preconditioner is symmetric), coarse levels re-discretised
//! with face-averaged coefficients. The constant null space of the periodic problem is
//! removed from the right-hand side and every preconditioned residual. Walls are zero
//! face coefficients on the wall faces (a Neumann boundary; the same constant null space),
//! and coarse wall faces average only fine wall faces, so every level keeps them.
//!
//! A solve, V-cycles included, is one team region (`team`): each thread owns a block of
//! z-planes of every level large enough to share; smaller levels run on one thread.

use super::stencil::{self, sum4, sum4x2, LowLinks};
use crate::team::{self, Shared, Team};
use rayon::prelude::*;
use std::ops::Range;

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

    /// The red-black colours are independent across every wrap (even extents on periodic
    /// axes).
    fn red_black(&self) -> bool {
        (0..3).all(|a| self.dims[a].is_multiple_of(2) || !self.periodic[a])
    }

    fn operator(&self) -> LowLinks<'_> {
        LowLinks { dims: self.dims, diag: &self.diag, link: [&self.link[0], &self.link[1], &self.link[2]] }
    }

    fn build_links(&mut self) {
        self.build_links_on(&|_| true, &|_| true);
    }

    /// The links on the planes `links_on` accepts and the diagonal on those `diag_on`
    /// accepts: a level split over processes builds its links on its slab and the plane
    /// below it (the diagonal of the slab's first plane reads that plane's z links), its
    /// diagonal on its slab. Each value depends on its own cell's coefficients alone.
    fn build_links_on(&mut self, links_on: &(dyn Fn(usize) -> bool + Sync), diag_on: &(dyn Fn(usize) -> bool + Sync)) {
        let d = self.dims;
        let n = self.n();
        let (nx, plane) = (d[0], d[0] * d[1]);
        for a in 0..3 {
            self.link[a].resize(n, 0.0);
        }
        self.diag.resize(n, 0.0);
        self.inv_diag.resize(n, 0.0);
        // per plane, row by row (the wrap along x at the row ends), in parallel on large
        // levels: every value is a function of its cell alone, so the split is free
        let parallel = n >= PARALLEL_CELLS;
        let (coef, ih2) = (&self.coef, self.inv_h2);
        let links_of_plane = |k: usize, (lx, (ly, lz)): (&mut [f64], (&mut [f64], &mut [f64]))| {
            if !links_on(k) {
                return;
            }
            for j in 0..d[1] {
                let r = stencil::row(d, j, k);
                let o = r.base - k * plane;
                for i in 0..nx {
                    let ip = if i + 1 == nx { 0 } else { i + 1 };
                    lx[o + i] = coef[0][r.base + ip] * ih2[0];
                    ly[o + i] = coef[1][r.yp + i] * ih2[1];
                    lz[o + i] = coef[2][r.zp + i] * ih2[2];
                }
            }
        };
        {
            let [lx, ly, lz] = &mut self.link;
            if parallel {
                lx.par_chunks_mut(plane)
                    .zip(ly.par_chunks_mut(plane).zip(lz.par_chunks_mut(plane)))
                    .enumerate()
                    .for_each(|(k, parts)| links_of_plane(k, parts));
            } else {
                lx.chunks_mut(plane)
                    .zip(ly.chunks_mut(plane).zip(lz.chunks_mut(plane)))
                    .enumerate()
                    .for_each(|(k, parts)| links_of_plane(k, parts));
            }
        }
        let [lx, ly, lz] = [&self.link[0], &self.link[1], &self.link[2]];
        let diag_of_plane = |k: usize, (diag, inv): (&mut [f64], &mut [f64])| {
            if !diag_on(k) {
                return;
            }
            for j in 0..d[1] {
                let r = stencil::row(d, j, k);
                let o = r.base - k * plane;
                for i in 0..nx {
                    let im = if i == 0 { nx - 1 } else { i - 1 };
                    let c = r.base + i;
                    let s = (lx[c] + lx[r.base + im]) + (ly[c] + ly[r.ym + i]) + (lz[c] + lz[r.zm + i]);
                    diag[o + i] = s;
                    inv[o + i] = if s > 0.0 { 1.0 / s } else { 0.0 };
                }
            }
        };
        if parallel {
            self.diag
                .par_chunks_mut(plane)
                .zip(self.inv_diag.par_chunks_mut(plane))
                .enumerate()
                .for_each(|(k, parts)| diag_of_plane(k, parts));
        } else {
            self.diag
                .chunks_mut(plane)
                .zip(self.inv_diag.chunks_mut(plane))
                .enumerate()
                .for_each(|(k, parts)| diag_of_plane(k, parts));
        }
    }
}

/// One level's operator and work vectors, as the team's threads see them during a solve.
struct LevelView<'a> {
    dims: [usize; 3],
    op: LowLinks<'a>,
    inv_diag: &'a [f64],
    factor: [usize; 3],
    /// red-black colours are independent across every wrap (even extents on periodic axes)
    red_black: bool,
    /// split over the processes of a spread solve (a prefix of the levels)
    spread: bool,
    x: Shared<'a>,
    b: Shared<'a>,
    r: Shared<'a>,
}

impl LevelView<'_> {
    fn n(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    fn plane(&self) -> usize {
        self.dims[0] * self.dims[1]
    }

    fn cells(&self, planes: &Range<usize>) -> Range<usize> {
        planes.start * self.plane()..planes.end * self.plane()
    }

    /// One colour of a red-black Gauss-Seidel sweep on the z-planes `planes`.
    /// # Safety
    /// Team discipline: between barriers, this call is the only writer of the `color`
    /// cells of these planes, nobody writes the other colour, and b is not written.
    unsafe fn smooth_color(&self, color: usize, planes: Range<usize>) {
        let d = self.dims;
        let nx = d[0];
        let [lx, ly, lz] = self.op.link;
        let (inv, b) = (self.inv_diag, self.b.read());
        let xp = self.x.ptr();
        for k in planes {
            for j in 0..d[1] {
                let r = stencil::row(d, j, k);
                // Raw pointers: the neighbour rows and the written row are parts of the same
                // vector (the same row when an extent is 1). The written cells are of
                // `color`, every cell read is of the other colour or the written one.
                let (x0, xym, xyp, xzm, xzp) = (xp.add(r.base), xp.add(r.ym), xp.add(r.yp), xp.add(r.zm), xp.add(r.zp));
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
    }
}

/// How a V-cycle level runs: by the whole team over its blocks of planes, or by one thread
/// over all of them (`solo`), the others waiting at the next barrier; on a level split over
/// processes (`spread`, never solo) each process's team over that process's planes.
#[derive(Clone, Copy)]
struct Ctx<'t, 'a> {
    team: &'t Team<'a>,
    solo: bool,
    spread: bool,
}

impl Ctx<'_, '_> {
    fn planes(&self, nz: usize) -> Range<usize> {
        if self.solo {
            0..nz
        } else if self.spread {
            self.team.own_block(nz)
        } else {
            self.team.block(nz)
        }
    }

    fn sync(&self) {
        if !self.solo {
            self.team.barrier();
        }
    }

    /// After a phase that wrote `v` of level `lv`: a barrier, and on a spread level the
    /// neighbours' planes of `v` brought as well (the next phase reads them).
    fn sync_halo(&self, lv: &LevelView, v: &Shared) {
        if self.spread {
            self.team.halo(v, lv.plane(), lv.dims[2]);
        } else {
            self.sync();
        }
    }
}

/// One V-cycle from level l down (x of level l holds the start, b the right-hand side).
/// Levels too small to share, or whose colours are not independent, run on thread 0.
fn vcycle(levels: &[LevelView], l: usize, sweeps: usize, coarse_sweeps: usize, ctx: Ctx) {
    let lv = &levels[l];
    let last = levels.len() - 1;
    debug_assert_eq!(ctx.spread, lv.spread);
    if !ctx.solo && !ctx.spread && (ctx.team.size == 1 || lv.n() < PARALLEL_CELLS || !lv.red_black || l == last) {
        if ctx.team.index == 0 {
            vcycle(levels, l, sweeps, coarse_sweeps, Ctx { solo: true, ..ctx });
        }
        ctx.team.barrier();
        return;
    }
    let nz = lv.dims[2];
    let planes = ctx.planes(nz);
    // SAFETY (every unsafe block below): each phase writes only this thread's planes of one
    // vector (or one colour of them), reads other planes only of vectors that no thread
    // writes in that phase, and phases are separated by `ctx.sync()`.
    if l == last {
        // solo here
        for _ in 0..coarse_sweeps {
            unsafe {
                lv.smooth_color(0, planes.clone());
                lv.smooth_color(1, planes.clone());
                lv.smooth_color(1, planes.clone());
                lv.smooth_color(0, planes.clone());
            }
        }
        let x = unsafe { lv.x.write(0..lv.n()) };
        remove_mean(x);
        return;
    }
    for _ in 0..sweeps {
        for color in [0, 1] {
            unsafe { lv.smooth_color(color, planes.clone()) };
            ctx.sync_halo(lv, &lv.x);
        }
    }
    {
        let cells = lv.cells(&planes);
        let r = unsafe { lv.r.write(cells.clone()) };
        let (x, b) = unsafe { (lv.x.read(), lv.b.read()) };
        lv.op.apply_range(x, cells.clone(), r);
        let b = &b[cells];
        for (r, b) in r.iter_mut().zip(b) {
            *r = b - *r;
        }
    }
    // a process's coarse planes can have a child one plane below its fine block
    ctx.sync_halo(lv, &lv.r);
    // restrict: mean of the children
    let cv = &levels[l + 1];
    let (fd, cd, fac) = (lv.dims, cv.dims, lv.factor);
    let coarse_planes = ctx.planes(cd[2]);
    {
        let w = 1.0 / (fac[0] * fac[1] * fac[2]) as f64;
        let fr = unsafe { lv.r.read() };
        let cells = cv.cells(&coarse_planes);
        // a coarse level that runs whole on every process starts from zero everywhere
        let start = if ctx.spread && !cv.spread { cv.cells(&ctx.team.block(cd[2])) } else { cells.clone() };
        let (cb, cx) = unsafe { (cv.b.write(cells.clone()), cv.x.write(start)) };
        for k in coarse_planes.clone() {
            for j in 0..cd[1] {
                for i in 0..cd[0] {
                    let mut s = 0.0;
                    for dk in 0..fac[2] {
                        for dj in 0..fac[1] {
                            for di in 0..fac[0] {
                                s += fr[idx(&fd, i * fac[0] + di, j * fac[1] + dj, k * fac[2] + dk)];
                            }
                        }
                    }
                    cb[idx(&cd, i, j, k) - cells.start] = s * w;
                }
            }
        }
        cx.iter_mut().for_each(|x| *x = 0.0);
    }
    if cv.spread {
        ctx.sync_halo(cv, &cv.x);
    } else if ctx.spread {
        ctx.team.gather_planes(&cv.b, cv.plane(), cd[2]);
    } else {
        ctx.sync();
    }
    vcycle(levels, l + 1, sweeps, coarse_sweeps, Ctx { spread: cv.spread, ..ctx });
    // prolong (piecewise constant), then post-smooth in reverse order
    {
        let cells = lv.cells(&planes);
        let fx = unsafe { lv.x.write(cells.clone()) };
        let cx = unsafe { cv.x.read() };
        for k in planes.clone() {
            for j in 0..fd[1] {
                let (base, cbase) = (idx(&fd, 0, j, k) - cells.start, idx(&cd, 0, j / fac[1], k / fac[2]));
                for i in 0..fd[0] {
                    fx[base + i] += cx[cbase + i / fac[0]];
                }
            }
        }
    }
    ctx.sync_halo(lv, &lv.x);
    for _ in 0..sweeps {
        for color in [1, 0] {
            unsafe { lv.smooth_color(color, planes.clone()) };
            ctx.sync_halo(lv, &lv.x);
        }
    }
}

/// Levels at least this large run their sweeps in parallel.
const PARALLEL_CELLS: usize = 1024;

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

    /// Whether `solve_spread` over `ranks` processes splits the solve (the fine level can
    /// be split) rather than running it whole on every process.
    pub fn splits_over(&self, ranks: usize) -> bool {
        self.level_splits(0, ranks)
    }

    /// Per level, whether a solve over `ranks` processes splits it: the levels that can be
    /// split, down to the first that cannot (its coarser ones run whole as well).
    fn split_levels(&self, ranks: usize) -> Vec<bool> {
        let mut spreading = true;
        (0..self.levels.len())
            .map(|l| {
                spreading &= self.level_splits(l, ranks);
                spreading
            })
            .collect()
    }

    /// Whether level `l` can be split over `ranks` processes (the coarser levels of a split
    /// level are split while they can be): red-black sweeps, at least two planes per
    /// process, enough cells to pay for the messages, and not the coarsest (solved whole).
    fn level_splits(&self, l: usize, ranks: usize) -> bool {
        let lv = &self.levels[l];
        team::spreads(lv.dims[2], ranks) && lv.red_black() && lv.n() >= PARALLEL_CELLS && l + 1 < self.levels.len()
    }

    /// Set the fine-level face coefficients; coarse levels average the fine faces that
    /// make up each coarse face.
    pub fn set_coefficients(&mut self, coef: [&[f64]; 3]) {
        self.set_coefficients_spread(coef, None);
    }

    /// As `set_coefficients`, for a solve split over the processes of `spread`
    /// (`solve_spread`): where the fine level is split, `coef` need only hold this
    /// process's slab and the planes next to it, and each split level is set up on its
    /// slab (the coarse averages, then the planes next to it brought for the links); the
    /// first level that runs whole gets its coefficients gathered. The same bits on every
    /// process as `set_coefficients` on the whole.
    pub fn set_coefficients_spread(&mut self, coef: [&[f64]; 3], spread: Option<&dyn crate::parallel::Communicator>) {
        let splits = self.split_levels(spread.map_or(1, |c| c.size()));
        let slab_of = |nz: usize| spread.map_or(0..nz, |c| team::slab(nz, c.rank(), c.size()));
        for a in 0..3 {
            self.levels[0].coef[a].copy_from_slice(coef[a]);
        }
        for l in 0..self.levels.len() - 1 {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let (f, c) = (&fine[l], &mut coarse[0]);
            let (fd, cd, fac) = (f.dims, c.dims, f.factor);
            // a split fine level holds its slab and the plane below, where a coarse slab's
            // children can start
            let planes = if splits[l] { slab_of(cd[2]) } else { 0..cd[2] };
            for a in 0..3 {
                for k in planes.clone() {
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
                if let (true, Some(comm)) = (splits[l], spread) {
                    let plane = cd[0] * cd[1];
                    if splits[l + 1] {
                        team::halo_planes(comm, &mut c.coef[a], plane, cd[2]);
                    } else {
                        team::gather_slabs(comm, &mut c.coef[a], plane, cd[2]);
                    }
                }
            }
        }
        for (l, lv) in self.levels.iter_mut().enumerate() {
            if splits[l] && spread.is_some() {
                let (mine, nz) = (slab_of(lv.dims[2]), lv.dims[2]);
                let below = (mine.start + nz - 1) % nz;
                lv.build_links_on(&|k| mine.contains(&k) || k == below, &|k| mine.contains(&k));
            } else {
                lv.build_links();
            }
        }
    }

    /// Solve A p = rhs (A = -div(c grad)); `p` holds the initial guess and the result.
    /// Stops at |r| <= max(relative_tolerance |b|, relative_to_initial |r0|).
    /// Returns (iterations, final residual / initial right-hand-side norm, removed rhs mean).
    pub fn solve(&mut self, rhs: &[f64], p: &mut [f64]) -> (usize, f64, f64) {
        self.solve_with(rhs, p, 0.0)
    }

    /// As `solve`, also stopping once the residual fell by `relative_to_initial` (OpenFOAM's
    /// relTol, used on non-final PIMPLE correctors). Runs as one team region (`team`).
    pub fn solve_with(&mut self, rhs: &[f64], p: &mut [f64], relative_to_initial: f64) -> (usize, f64, f64) {
        self.solve_spread(rhs, p, relative_to_initial, None)
    }

    /// As `solve_with`, split over the processes of `spread` as well (each holding the whole
    /// grid, `rhs` and the guess in `p`): the fine level and the coarse levels of at least
    /// two planes per process and `PARALLEL_CELLS` cells are split in z-slabs with one-plane
    /// halos; the coarser ones run whole on every process. Every process gets its slab
    /// of the solution and the planes next to it, with the bits of one process alone.
    pub fn solve_spread(
        &mut self,
        rhs: &[f64],
        p: &mut [f64],
        relative_to_initial: f64,
        spread: Option<&dyn crate::parallel::Communicator>,
    ) -> (usize, f64, f64) {
        let n = rhs.len();
        assert_eq!(p.len(), n);
        let mut cg = std::mem::take(&mut self.cg);
        for v in [&mut cg.b, &mut cg.r, &mut cg.z, &mut cg.d, &mut cg.ad] {
            v.resize(n, 0.0);
        }
        let (sweeps, coarse_sweeps, max_iterations) = (self.smoothing_sweeps, self.coarse_sweeps, self.max_iterations);
        let (relative_tolerance, absolute_tolerance) = (self.relative_tolerance, self.absolute_tolerance);
        let splits = self.split_levels(spread.map_or(1, |c| c.size()));
        let views: Vec<LevelView> = self
            .levels
            .iter_mut()
            .zip(splits)
            .map(|(lv, spreading)| {
                let red_black = lv.red_black();
                let Level { dims, link, diag, inv_diag, factor, x, b, r, .. } = lv;
                let dims = *dims;
                LevelView {
                    dims,
                    op: LowLinks { dims, diag, link: [&link[0], &link[1], &link[2]] },
                    inv_diag,
                    factor: *factor,
                    red_black,
                    spread: spreading,
                    x: Shared::new(x),
                    b: Shared::new(b),
                    r: Shared::new(r),
                }
            })
            .collect();
        let spread = spread.filter(|_| views[0].spread);
        let PressureCg { b, r, z, d, ad } = &mut cg;
        let (b, r, z, d, ad, ps) =
            (Shared::new(b), Shared::new(r), Shared::new(z), Shared::new(d), Shared::new(ad), Shared::new(p));
        let fine = &views[0];
        let (plane, nz) = (fine.plane(), fine.dims[2]);
        let result = std::sync::Mutex::new((0usize, 0.0f64, 0.0f64));
        team::run_spread(nz, spread, |team| {
            let ctx = Ctx { team, solo: false, spread: fine.spread };
            let planes = |k: usize| k * plane..(k + 1) * plane;
            let mine = fine.cells(&team.own_block(nz));
            // a spread solve leaves each process its slab of the solution and the planes
            // next to it, which the velocity correction reads
            let halo_p = || {
                if team.spread() {
                    team.halo(&ps, plane, nz);
                }
            };
            // SAFETY (every unsafe block below): inside a `sum_planes` closure a thread writes
            // only plane k of its own block; outside, only its own cells `mine`; reads of
            // other cells are of vectors last written before a barrier (each `sum_planes`
            // ends with one) and not written until the next.
            let p_mean_removed = || {
                let [s] = team.sum_planes(nz, |k| [unsafe { sum4(plane, |i| ps.read()[k * plane + i]) }]);
                let mean = s / n as f64;
                unsafe { ps.write(mine.clone()) }.iter_mut().for_each(|v| *v -= mean);
                team.barrier();
            };
            let [rhs_sum] = team.sum_planes(nz, |k| [sum4(plane, |i| rhs[k * plane + i])]);
            let mean = rhs_sum / n as f64;
            let [bb] = team.sum_planes(nz, |k| {
                let bk = unsafe { b.write(planes(k)) };
                let rk = &rhs[planes(k)];
                [sum4(plane, |i| {
                    bk[i] = rk[i] - mean;
                    bk[i] * bk[i]
                })]
            });
            let b_norm = bb.sqrt();
            if b_norm == 0.0 {
                p_mean_removed();
                halo_p();
                if team.index == 0 {
                    *result.lock().unwrap() = (0, 0.0, mean);
                }
                return;
            }
            let [r_sum] = team.sum_planes(nz, |k| {
                let rk = unsafe { r.write(planes(k)) };
                fine.op.apply_range(unsafe { ps.read() }, planes(k), rk);
                let bk = unsafe { &b.read()[planes(k)] };
                [sum4(plane, |i| {
                    rk[i] = bk[i] - rk[i];
                    rk[i]
                })]
            });
            let r_mean = r_sum / n as f64;
            let [rr] = team.sum_planes(nz, |k| {
                let rk = unsafe { r.write(planes(k)) };
                [sum4(plane, |i| {
                    rk[i] -= r_mean;
                    rk[i] * rk[i]
                })]
            });
            // z = M^-1 r (one V-cycle from zero, mean removed); returns (r, z)
            let precondition = || -> f64 {
                unsafe {
                    fine.b.write(mine.clone()).copy_from_slice(&r.read()[mine.clone()]);
                    fine.x.write(mine.clone()).iter_mut().for_each(|x| *x = 0.0);
                }
                ctx.sync_halo(fine, &fine.x);
                vcycle(&views, 0, sweeps, coarse_sweeps, ctx);
                let [xs, rx, rs] = team.sum_planes(nz, |k| {
                    let (xk, rk) = unsafe { (&fine.x.read()[planes(k)], &r.read()[planes(k)]) };
                    let (xs, rx) = sum4x2(plane, |i| (xk[i], rk[i] * xk[i]));
                    [xs, rx, sum4(plane, |i| rk[i])]
                });
                let x_mean = xs / n as f64;
                let (zm, xm) = unsafe { (z.write(mine.clone()), &fine.x.read()[mine.clone()]) };
                for (z, x) in zm.iter_mut().zip(xm) {
                    *z = x - x_mean;
                }
                rx - x_mean * rs
            };
            let mut rz = precondition();
            unsafe { d.write(mine.clone()).copy_from_slice(z.read_part(mine.clone())) };
            ctx.sync_halo(fine, &d);
            let mut iterations = 0;
            let mut res = rr.sqrt() / b_norm;
            let target = relative_tolerance.max(relative_to_initial * res);
            while iterations < max_iterations && res > target && res * b_norm > absolute_tolerance {
                let [dad] = team.sum_planes(nz, |k| {
                    let adk = unsafe { ad.write(planes(k)) };
                    let dv = unsafe { d.read() };
                    fine.op.apply_range(dv, planes(k), adk);
                    let dk = &dv[planes(k)];
                    [sum4(plane, |i| dk[i] * adk[i])]
                });
                let alpha = rz / dad;
                let [rr] = team.sum_planes(nz, |k| {
                    let (pk, rk) = unsafe { (ps.write(planes(k)), r.write(planes(k))) };
                    let (dk, adk) = unsafe { (&d.read()[planes(k)], &ad.read()[planes(k)]) };
                    [sum4(plane, |i| {
                        pk[i] += alpha * dk[i];
                        rk[i] -= alpha * adk[i];
                        rk[i] * rk[i]
                    })]
                });
                iterations += 1;
                res = rr.sqrt() / b_norm;
                if res <= target {
                    break;
                }
                let rz_new = precondition();
                let beta = rz_new / rz;
                rz = rz_new;
                {
                    let (dm, zm) = unsafe { (d.write(mine.clone()), z.read_part(mine.clone())) };
                    for (d, z) in dm.iter_mut().zip(zm) {
                        *d = z + beta * *d;
                    }
                }
                ctx.sync_halo(fine, &d);
            }
            p_mean_removed();
            halo_p();
            if team.index == 0 {
                *result.lock().unwrap() = (iterations, res, mean);
            }
        });
        self.cg = cg;
        result.into_inner().unwrap()
    }

    /// y = A x on the fine level (for residual checks).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        let n = self.levels[0].n();
        self.levels[0].operator().apply_range(x, 0..n, y);
    }
}
