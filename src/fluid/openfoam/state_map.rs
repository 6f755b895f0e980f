//! foamdemFoam's "checkpoint" layout (openfoam-case/solver/checkpoint.H) between the whole
//! mesh and its processors: a decomposed solver's state as the serial one's, and back on
//! any number of processors, through decomposePar's cell and face addressing. The layout
//! of n cells and F faces: time, time index, deltaT, F; eps, eps^o, eps^oo (n each); U,
//! U^o, U^oo (3n each, x y z per cell); p_dyn (n); phi, phi^o, phi^oo (F each: internal
//! faces, then each patch's, processor patches included).

/// Where the blocks of a state of `n` cells and `f` faces start.
struct Offsets {
    n: usize,
    f: usize,
}

impl Offsets {
    fn eps(&self, level: usize, c: usize) -> usize {
        4 + level * self.n + c
    }
    fn u(&self, level: usize, c: usize, k: usize) -> usize {
        4 + 3 * self.n + level * 3 * self.n + 3 * c + k
    }
    fn p(&self, c: usize) -> usize {
        4 + 12 * self.n + c
    }
    fn phi(&self, level: usize, face: usize) -> usize {
        4 + 13 * self.n + level * self.f + face
    }
    fn len(&self) -> usize {
        4 + 13 * self.n + 3 * self.f
    }
}

/// The processors' states `pieces` as the whole mesh's (`n` cells, `faces` faces), with
/// `cells[p]` and `face_addressing[p]` their cell and face addressing; and the largest
/// disagreement, relative to the largest |phi|, between the two processors that hold a
/// face of their common patch (each computes its own side's flux).
pub fn whole(
    pieces: &[Vec<f64>],
    cells: &[Vec<usize>],
    face_addressing: &[Vec<i64>],
    n: usize,
    faces: usize,
) -> Result<(Vec<f64>, f64), String> {
    let to = Offsets { n, f: faces };
    let mut out = vec![f64::NAN; to.len()];
    let first = pieces.first().ok_or("no processor pieces")?;
    out[..3].copy_from_slice(&first[..3]);
    out[3] = faces as f64;
    for (p, piece) in pieces.iter().enumerate() {
        let from = Offsets { n: cells[p].len(), f: face_addressing[p].len() };
        if piece.len() != from.len() || piece[3] as usize != from.f {
            return Err(format!(
                "processor {p}: {} values for {} cells and {} faces (its addressing)",
                piece.len(),
                from.n,
                from.f
            ));
        }
        for (l, &c) in cells[p].iter().enumerate() {
            for level in 0..3 {
                out[to.eps(level, c)] = piece[from.eps(level, l)];
                for k in 0..3 {
                    out[to.u(level, c, k)] = piece[from.u(level, l, k)];
                }
            }
            out[to.p(c)] = piece[from.p(l)];
        }
    }
    // each face from the processor whose face points as the whole mesh's does; a face
    // that only flipped copies hold (none in a block mesh, kept for safety) from those
    let mut mismatch: f64 = 0.0;
    let mut largest: f64 = 0.0;
    for forward in [true, false] {
        for (p, piece) in pieces.iter().enumerate() {
            let from = Offsets { n: cells[p].len(), f: face_addressing[p].len() };
            for (local, &a) in face_addressing[p].iter().enumerate() {
                if (a > 0) != forward {
                    continue;
                }
                let (global, sign) = (a.unsigned_abs() as usize - 1, a.signum() as f64);
                for level in 0..3 {
                    let v = sign * piece[from.phi(level, local)];
                    let slot = &mut out[to.phi(level, global)];
                    largest = largest.max(v.abs());
                    if slot.is_nan() {
                        *slot = v;
                    } else {
                        mismatch = mismatch.max((*slot - v).abs());
                    }
                }
            }
        }
    }
    if let Some(i) = out.iter().position(|v| v.is_nan()) {
        return Err(format!("value {i} of the whole state is on no processor (incomplete addressing)"));
    }
    Ok((out, if largest > 0.0 { mismatch / largest } else { 0.0 }))
}

/// The whole mesh's state `whole` (`n` cells) for one processor with `cells` and
/// `face_addressing`.
pub fn split(whole: &[f64], cells: &[usize], face_addressing: &[i64], n: usize) -> Result<Vec<f64>, String> {
    let faces = whole.get(3).copied().unwrap_or(-1.0);
    let from = Offsets { n, f: faces.max(0.0) as usize };
    if faces < 0.0 || whole.len() != from.len() {
        return Err(format!("a whole state of {} values, not 4 + 13 x {n} cells + 3 x its faces", whole.len()));
    }
    let to = Offsets { n: cells.len(), f: face_addressing.len() };
    let mut out = vec![0.0; to.len()];
    out[..3].copy_from_slice(&whole[..3]);
    out[3] = to.f as f64;
    for (l, &c) in cells.iter().enumerate() {
        for level in 0..3 {
            out[to.eps(level, l)] = whole[from.eps(level, c)];
            for k in 0..3 {
                out[to.u(level, l, k)] = whole[from.u(level, c, k)];
            }
        }
        out[to.p(l)] = whole[from.p(c)];
    }
    for (local, &a) in face_addressing.iter().enumerate() {
        let global = a.unsigned_abs() as usize - 1;
        if global >= from.f {
            return Err(format!("face {a} beyond the whole mesh's {} faces", from.f));
        }
        for level in 0..3 {
            out[to.phi(level, local)] = a.signum() as f64 * whole[from.phi(level, global)];
        }
    }
    Ok(out)
}

/// Per stored face of the whole block mesh (internal faces, then each patch's), the native
/// solver's face velocity it carries: +-(d n + c + 1) when its flux is +- eps_f u[d][c] A_d
/// (u[d][c] on the low face of cell c along d), 0 for a face the native solver does not
/// store or holds at zero (the high side of a periodic pair, walls). From the mesh's
/// `owner` (every face) and `neighbour` (internal faces) lists; the patches are foamdem's
/// (xmin, xmax, ymin, ymax, zmin, zmax, [`super::case`]).
pub fn native_faces(grid: &crate::mapping::Grid, owner: &[usize], neighbour: &[usize]) -> Result<Vec<i64>, String> {
    let [nx, ny, nz] = grid.dims;
    let n = nx * ny * nz;
    let coords = |c: usize| [c % nx, (c / nx) % ny, c / (nx * ny)];
    let patch_sizes = [ny * nz, ny * nz, nx * nz, nx * nz, nx * ny, nx * ny];
    let boundary: usize = patch_sizes.iter().sum();
    if owner.len() != neighbour.len() + boundary || owner.iter().chain(neighbour).any(|&c| c >= n) {
        return Err(format!(
            "a mesh of {} faces ({} internal) and cells up to {} is not the block mesh of {:?} cells",
            owner.len(),
            neighbour.len(),
            owner.iter().chain(neighbour).max().copied().unwrap_or(0),
            grid.dims
        ));
    }
    let mut out = Vec::with_capacity(owner.len());
    for (&o, &nb) in owner.iter().zip(neighbour) {
        let (a, b) = (coords(o), coords(nb));
        let differ: Vec<usize> = (0..3).filter(|&d| a[d] != b[d]).collect();
        let [d] = differ[..] else { return Err(format!("internal face between cells {o} and {nb}: not neighbours")) };
        if a[d].abs_diff(b[d]) != 1 {
            return Err(format!("internal face between cells {o} and {nb}: not neighbours along axis {d}"));
        }
        // the face is the low face of the higher cell; the flux points from owner to neighbour
        let (high, sign) = if b[d] > a[d] { (nb, 1) } else { (o, -1) };
        out.push(sign * (d * n + high + 1) as i64);
    }
    let mut at = neighbour.len();
    for (p, &size) in patch_sizes.iter().enumerate() {
        let d = p / 2;
        for &o in &owner[at..at + size] {
            // a min patch's face is its cell's low face, the flux pointing out (-e_d)
            let low = p % 2 == 0 && grid.periodic[d];
            if (p % 2 == 0 && coords(o)[d] != 0) || (p % 2 == 1 && coords(o)[d] != grid.dims[d] - 1) {
                return Err(format!("face of patch {p} on cell {o}, not on that side of the box"));
            }
            out.push(if low { -((d * n + o + 1) as i64) } else { 0 });
        }
        at += size;
    }
    Ok(out)
}

/// The native solver's state of the whole mesh's "checkpoint" layout `whole` on `grid`:
/// each stored face velocity u[d][c] = flux / (eps_f A_d) of its level, with eps_f the
/// mean of the two cells' eps of that level (as the native solver and foamdemFoam's
/// staggered load have it); wall faces at zero; p_dyn in Pa from foamdemFoam's kinematic
/// p times the gas `density` (kg/m^3).
pub(crate) fn native(
    whole: &[f64],
    faces_map: &[i64],
    grid: &crate::mapping::Grid,
    (steps, dt_old, density): (u64, f64, f64),
) -> Result<crate::fluid::native::NativeCheckpoint, String> {
    let n = grid.n_cells();
    let from = Offsets { n, f: faces_map.len() };
    if whole.len() != from.len() {
        return Err(format!("a whole state of {} values for {} cells and {} faces", whole.len(), n, faces_map.len()));
    }
    let area = [grid.cell.y * grid.cell.z, grid.cell.x * grid.cell.z, grid.cell.x * grid.cell.y];
    let eps: [Vec<f64>; 3] = [0, 1, 2].map(|l| (0..n).map(|c| whole[from.eps(l, c)]).collect());
    let mut levels: [[Vec<f64>; 3]; 3] = Default::default();
    for (l, level) in levels.iter_mut().enumerate() {
        for u in level.iter_mut() {
            *u = vec![0.0; n];
        }
        for (f, &m) in faces_map.iter().enumerate() {
            if m == 0 {
                continue;
            }
            let k = m.unsigned_abs() as usize - 1;
            let (d, c) = (k / n, k % n);
            let mut ijk = [c % grid.dims[0], (c / grid.dims[0]) % grid.dims[1], c / (grid.dims[0] * grid.dims[1])];
            ijk[d] = grid.fold(d, ijk[d] as i64 - 1);
            let below = grid.index(ijk[0], ijk[1], ijk[2]);
            let eps_f = 0.5 * (eps[l][c] + eps[l][below]);
            level[d][c] = m.signum() as f64 * whole[from.phi(l, f)] / (eps_f * area[d]);
        }
    }
    let [u, u_old, u_old2] = levels;
    Ok(crate::fluid::native::NativeCheckpoint {
        u,
        u_old,
        u_old2,
        eps,
        p: (0..n).map(|c| density * whole[from.p(c)]).collect(),
        time: whole[0],
        dt_old,
        steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three cells in a row, 0 | 1 | 2, with the internal faces a (0-1) and b (1-2) and two
    /// boundary faces l and r: whole faces [a, b, l, r]. Processor 0 holds cells 0 and 1
    /// (faces a, l, and b as its processor face, pointing out of cell 1 as b does);
    /// processor 1 holds cell 2 (faces r, and b flipped: out of cell 2).
    #[test]
    fn a_state_goes_to_the_whole_mesh_and_back_to_its_processors() {
        let cells = vec![vec![0, 1], vec![2]];
        let addressing = vec![vec![1, 3, 2], vec![4, -2]];
        let (n, faces) = (3, 4);
        // a whole state with distinct values: cell c, level l -> 100 l + c; face g -> 10 + g
        let to = Offsets { n, f: faces };
        let mut whole_state = vec![0.0; to.len()];
        whole_state[..4].copy_from_slice(&[0.5, 7.0, 1e-3, 4.0]);
        for c in 0..n {
            for l in 0..3 {
                whole_state[to.eps(l, c)] = 100.0 * l as f64 + c as f64;
                for k in 0..3 {
                    whole_state[to.u(l, c, k)] = 1000.0 * l as f64 + 10.0 * c as f64 + k as f64;
                }
            }
            whole_state[to.p(c)] = -(c as f64);
        }
        for g in 0..faces {
            for l in 0..3 {
                whole_state[to.phi(l, g)] = 10.0 + g as f64 + 0.25 * l as f64;
            }
        }
        let pieces: Vec<Vec<f64>> =
            (0..2).map(|p| split(&whole_state, &cells[p], &addressing[p], n).unwrap()).collect();
        // processor 1 holds face b flipped: -phi_b; its first face is r
        let o1 = Offsets { n: 1, f: 2 };
        assert_eq!(pieces[1][o1.phi(0, 1)], -11.0);
        assert_eq!(pieces[1][o1.phi(2, 0)], 13.5);
        assert_eq!(pieces[1][o1.eps(1, 0)], 102.0);
        assert_eq!(pieces[1][3], 2.0);
        let (back, mismatch) = whole(&pieces, &cells, &addressing, n, faces).unwrap();
        assert_eq!(back, whole_state);
        assert_eq!(mismatch, 0.0);
        // two sides that disagree are measured, the forward side kept
        let mut off = pieces.clone();
        off[1][o1.phi(0, 1)] = -11.011;
        let (back, mismatch) = whole(&off, &cells, &addressing, n, faces).unwrap();
        assert_eq!(back[to.phi(0, 1)], 11.0);
        assert!((mismatch - 0.011 / 13.5).abs() < 1e-12, "{mismatch}");
        // a face on no processor is refused
        let e = whole(&pieces, &cells, &[vec![1, 3, 2], vec![-2, -2]], n, faces).unwrap_err();
        assert!(e.contains("on no processor"), "{e}");
    }
}
