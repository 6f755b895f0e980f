//! Fields of the box cut into y-planes over the processes of a split gas
//! ([`crate::fluid::FluidSolver::held_planes`]): each process owns the planes of
//! `team::slab` (the DEM's slabs, to within a plane) and holds, besides, the planes it
//! reads near them. Fields are in the box's cell order (x fastest, then y, then z) with
//! `width` values per cell, so a y-plane is `nz` runs of `nx` cells.
//!
//! Two exchanges, both with point-to-point messages between the processes whose planes
//! meet, never with whole grids:
//! - [`sum_into_owners`]: each process has deposited its own particles near its slab;
//!   each plane's owner adds every process's part of it, in rank order (so the sum does
//!   not depend on who owns the plane);
//! - [`fill_from_owners`]: each process takes the planes it reads next to its slab from
//!   their owners.
//!
//! Which planes a process sends and receives follows from the windows every process
//! states (an all-gather of two numbers each), so nothing is assumed about how far a
//! kernel or a ghost reaches.

use super::{Communicator, Tag};
use std::ops::Range;

/// The box's grid and the processes its y-planes are split over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlaneLayout {
    pub dims: [usize; 3],
    pub ranks: usize,
}

/// Planes `start .. start + len` around the periodic y axis (`start` may be negative;
/// `len` at most ny): a process's window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub start: i64,
    pub len: usize,
}

impl Window {
    /// The window from plane `lo` to plane `hi` (inclusive, unwrapped), whole if it spans
    /// the axis.
    pub fn spanning(lo: i64, hi: i64, ny: usize) -> Self {
        let len = (hi - lo + 1).max(0) as usize;
        if len >= ny {
            Self { start: 0, len: ny }
        } else {
            Self { start: lo, len }
        }
    }

    /// `own` widened by `halo` planes each side.
    pub fn around(own: Range<usize>, halo: usize, ny: usize) -> Self {
        Self::spanning(own.start as i64 - halo as i64, own.end as i64 - 1 + halo as i64, ny)
    }

    /// Its planes, each once, in window order.
    pub fn planes(&self, ny: usize) -> impl Iterator<Item = usize> + '_ {
        let ny_i = ny as i64;
        (0..self.len as i64).map(move |o| (self.start + o).rem_euclid(ny_i) as usize)
    }
}

impl PlaneLayout {
    pub fn ny(&self) -> usize {
        self.dims[1]
    }

    /// The planes `rank` owns (none beyond the layout's ranks: a layout may cover only
    /// the first processes of a communicator).
    pub fn own(&self, rank: usize) -> Range<usize> {
        if rank >= self.ranks {
            return self.ny()..self.ny();
        }
        crate::team::slab(self.ny(), rank, self.ranks)
    }

    /// The cells of plane j, in order.
    fn cells(&self, j: usize) -> impl Iterator<Item = usize> {
        let [nx, ny, nz] = self.dims;
        (0..nz).flat_map(move |k| {
            let base = nx * (j + ny * k);
            base..base + nx
        })
    }

    /// The values of `planes` of `field`, plane after plane.
    pub fn pack(&self, field: &[f64], width: usize, planes: &[usize]) -> Vec<f64> {
        let mut out = Vec::with_capacity(planes.len() * self.dims[0] * self.dims[2] * width);
        for &j in planes {
            for c in self.cells(j) {
                out.extend_from_slice(&field[c * width..(c + 1) * width]);
            }
        }
        out
    }

    /// `f(slot, value)` for the values of `planes` of `field` in the order of [`Self::pack`].
    fn unpack(&self, field: &mut [f64], width: usize, planes: &[usize], values: &[f64], f: impl Fn(&mut f64, f64)) {
        let mut v = values.iter();
        for &j in planes {
            for c in self.cells(j) {
                for slot in &mut field[c * width..(c + 1) * width] {
                    f(slot, *v.next().expect("as many values as the planes hold"));
                }
            }
        }
        debug_assert!(v.next().is_none(), "more values than the planes hold");
    }

    /// Every process's window, in rank order (each process states its own).
    fn windows(&self, comm: &dyn Communicator, mine: Window) -> Vec<Window> {
        let mut bytes = mine.start.to_le_bytes().to_vec();
        bytes.extend_from_slice(&(mine.len as u64).to_le_bytes());
        comm.all_gather(bytes)
            .iter()
            .map(|b| Window {
                start: i64::from_le_bytes(b[..8].try_into().expect("16 bytes")),
                len: u64::from_le_bytes(b[8..16].try_into().expect("16 bytes")) as usize,
            })
            .collect()
    }

    /// The planes of `window` that `rank` owns, in window order.
    fn owned_by(&self, window: &Window, rank: usize) -> Vec<usize> {
        let own = self.own(rank);
        window.planes(self.ny()).filter(|j| own.contains(j)).collect()
    }
}

/// One exchange of planes of `field`: to every other process q the planes `sent(q)`, from
/// it the planes `taken(q)` (both sides know both lists); what arrived, per sender in
/// rank order, with its planes.
fn swap_planes(
    comm: &dyn Communicator,
    layout: &PlaneLayout,
    field: &[f64],
    width: usize,
    tag: Tag,
    sent: impl Fn(usize) -> Vec<usize>,
    taken: impl Fn(usize) -> Vec<usize>,
) -> Vec<(usize, Vec<usize>, Vec<f64>)> {
    let me = comm.rank();
    let others = || (0..comm.size()).filter(move |&q| q != me);
    let outgoing = others()
        .map(|q| (q, sent(q)))
        .filter(|(_, planes)| !planes.is_empty())
        .map(|(q, planes)| (q, tag, super::bytes_of(&layout.pack(field, width, &planes))))
        .collect();
    let from: Vec<(usize, Vec<usize>)> = others().map(|q| (q, taken(q))).filter(|(_, p)| !p.is_empty()).collect();
    let incoming: Vec<(usize, Tag)> = from.iter().map(|&(q, _)| (q, tag)).collect();
    let received = comm.exchange(outgoing, &incoming);
    from.into_iter().zip(received).map(|((q, planes), bytes)| (q, planes, super::f64s_of(&bytes).collect())).collect()
}

/// Each process's `field` is its own deposit, zero outside `touched`; afterwards each
/// process's own planes hold the sum over the processes, added in rank order. Planes it
/// does not own are left as they were. Every process calls it.
pub fn sum_into_owners(
    comm: &dyn Communicator,
    layout: &PlaneLayout,
    field: &mut [f64],
    width: usize,
    touched: Window,
) {
    let me = comm.rank();
    let windows = layout.windows(comm, touched);
    let parts = swap_planes(
        comm,
        layout,
        field,
        width,
        Tag::GasOwners,
        |q| layout.owned_by(&touched, q),
        |q| layout.owned_by(&windows[q], me),
    );
    // the sum in rank order, the own deposit in its place
    let own = layout.own(me);
    let planes: Vec<usize> = own.clone().collect();
    let mine = layout.pack(field, width, &planes);
    let plane_len = layout.dims[0] * layout.dims[2] * width;
    let mut sum = vec![0.0; mine.len()];
    let mut next = parts.iter().peekable();
    for q in 0..comm.size() {
        if q == me {
            sum.iter_mut().zip(&mine).for_each(|(s, v)| *s += v);
            continue;
        }
        let Some((_, planes, values)) = next.next_if(|(from, _, _)| *from == q) else { continue };
        for (p, &j) in planes.iter().enumerate() {
            let at = (j - own.start) * plane_len;
            let part = &values[p * plane_len..(p + 1) * plane_len];
            sum[at..at + plane_len].iter_mut().zip(part).for_each(|(s, v)| *s += v);
        }
    }
    layout.unpack(field, width, &planes, &sum, |slot, v| *slot = v);
}

/// The planes of `needed` this process does not own, from their owners (each process
/// states its own window). Every process calls it.
pub fn fill_from_owners(
    comm: &dyn Communicator,
    layout: &PlaneLayout,
    field: &mut [f64],
    width: usize,
    needed: Window,
) {
    let me = comm.rank();
    let windows = layout.windows(comm, needed);
    let parts = swap_planes(
        comm,
        layout,
        field,
        width,
        Tag::GasFill,
        |q| layout.owned_by(&windows[q], me),
        |q| layout.owned_by(&needed, q),
    );
    for (_, planes, values) in parts {
        layout.unpack(field, width, &planes, &values, |slot, v| *slot = v);
    }
}

/// Every process's own planes of `field` on every process (the whole field, for the
/// outputs). Every process calls it.
pub fn gather_planes(comm: &dyn Communicator, layout: &PlaneLayout, field: &mut [f64], width: usize) {
    let own: Vec<usize> = layout.own(comm.rank()).collect();
    let parts = comm.all_gather(super::bytes_of(&layout.pack(field, width, &own)));
    for (q, bytes) in parts.iter().enumerate().filter(|&(q, _)| q != comm.rank()) {
        let planes: Vec<usize> = layout.own(q).collect();
        let values: Vec<f64> = super::f64s_of(bytes).collect();
        layout.unpack(field, width, &planes, &values, |slot, v| *slot = v);
    }
}

/// The sum over `planes` planes split over the processes (`team::slab`) of
/// `per_plane(j)` (K sums at once), each process giving its own planes' and the planes
/// added in plane order: the same bits on every process and for any number of
/// processes. Every process calls it.
pub fn sum_over_planes<const K: usize>(
    comm: &dyn Communicator,
    planes: usize,
    per_plane: impl Fn(usize) -> [f64; K],
) -> [f64; K] {
    let mine: Vec<f64> = crate::team::slab(planes, comm.rank(), comm.size()).flat_map(per_plane).collect();
    // slabs are in rank order along y: rank order is plane order
    let all = comm.all_gather(super::bytes_of(&mine));
    let mut total = [0.0; K];
    for bytes in &all {
        let values: Vec<f64> = super::f64s_of(bytes).collect();
        for plane in values.chunks_exact(K) {
            for k in 0..K {
                total[k] += plane[k];
            }
        }
    }
    total
}

/// The cells of plane j of a box-ordered grid, in order (for per-plane sums).
pub fn plane_cells(dims: [usize; 3], j: usize) -> impl Iterator<Item = usize> {
    PlaneLayout { dims, ranks: 1 }.cells(j)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_wrap_and_cover_the_axis_once() {
        let w = Window::around(0..3, 2, 10);
        assert_eq!(w.planes(10).collect::<Vec<_>>(), vec![8, 9, 0, 1, 2, 3, 4]);
        // wider than the axis: every plane once
        assert_eq!(Window::around(2..8, 3, 10).planes(10).collect::<Vec<_>>(), (0..10).collect::<Vec<_>>());
        let layout = PlaneLayout { dims: [2, 10, 3], ranks: 3 };
        assert_eq!((layout.own(0), layout.own(1), layout.own(2)), (0..3, 3..6, 6..10));
        assert_eq!(layout.owned_by(&w, 2), vec![8, 9]);
        assert_eq!(layout.owned_by(&w, 1), vec![3, 4]);
        // plane j's cells: x fastest, then the z runs
        assert_eq!(plane_cells([2, 10, 3], 4).collect::<Vec<_>>(), vec![8, 9, 28, 29, 48, 49]);
    }
}
