//! Who owns what: the box cut into a grid of equal sub-boxes, one per process. By default
//! the grid is 1 x N x 1, slabs along y (the long axis of the boxes the project runs);
//! `domain.process_grid` picks another (docs/parallel.md says when one pays).
//!
//! Ranks run x fastest and y slowest, so that the processes of one y-slab of the grid
//! are consecutive ranks: the split gas's planes (`planes::PlaneLayout`, cut over the
//! ranks in rank order along y) then lie inside each process's own y-slab.

use crate::dem::Domain;
use nalgebra::Vector3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcessGrid {
    /// processes along x, y, z
    pub dims: [usize; 3],
    /// box sides (m)
    pub length: Vector3<f64>,
    pub periodic: [bool; 3],
    /// how far a ghost copy reaches beyond a sub-box: the neighbour-list cutoff (m)
    pub reach: f64,
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// One leg of a ghost's way through the staged exchange ([`ProcessGrid::ghost_routes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GhostRoute {
    /// the process that takes the ghost
    pub holder: usize,
    /// the axis of the stage in which it arrives
    pub axis: usize,
    /// the process that sends it in that stage
    pub sender: usize,
    /// the sender's side it goes to: 0 below, 1 above
    pub side: usize,
}

impl ProcessGrid {
    /// The grid of `dims` (or slabs along y, `[1, ranks, 1]`) over `domain` for `ranks`
    /// processes, or why it cannot be cut: the grid must have `ranks` cells, and a
    /// sub-box must be at least two reaches across every cut axis, so that a particle is a
    /// ghost of one neighbour at most once and a particle moving half a skin between
    /// rebuilds moves to a neighbour at most.
    pub fn new(domain: &Domain, ranks: usize, dims: Option<[usize; 3]>, reach: f64) -> Result<Self, String> {
        let grid =
            Self { dims: dims.unwrap_or([1, ranks, 1]), length: domain.length, periodic: domain.periodic, reach };
        let cells: usize = grid.dims.iter().product();
        if let Some(d) = dims {
            if cells != ranks || d.contains(&0) {
                return Err(format!(
                    "domain.process_grid = {d:?} makes {cells} processes, but the run has {ranks}: the product of \
                     the three counts must be the number of processes (mpirun -np; a resumed run takes --set \
                     domain.process_grid=[...] for another count)"
                ));
            }
        }
        for k in 0..3 {
            let (n, t) = (grid.dims[k], grid.thickness()[k]);
            if n > 1 && t < 2.0 * reach {
                let most = ((grid.length[k] / (2.0 * reach)).floor() as usize).max(1);
                return Err(if dims.is_none() {
                    format!(
                        "{ranks} processes cut the box's y side ({:.4e} m) into slabs of {t:.4e} m, thinner than \
                         twice the neighbour reach ({:.4e} m, contact distance plus skin): at most {most} processes \
                         (or a 3-D grid, domain.process_grid)",
                        grid.length[k],
                        2.0 * reach
                    )
                } else {
                    format!(
                        "domain.process_grid = {:?} cuts the box's {} side ({:.4e} m) into {n} parts of {t:.4e} m, \
                         thinner than twice the neighbour reach ({:.4e} m, contact distance plus skin): at most \
                         {most} along {}",
                        grid.dims,
                        AXES[k],
                        grid.length[k],
                        2.0 * reach,
                        AXES[k]
                    )
                });
            }
        }
        Ok(grid)
    }

    /// Sub-box sides (m).
    pub fn thickness(&self) -> Vector3<f64> {
        Vector3::from_fn(|k, _| self.length[k] / self.dims[k] as f64)
    }

    /// The grid cell of `rank`: x fastest, y slowest.
    pub fn coords(&self, rank: usize) -> [usize; 3] {
        let [nx, _, nz] = self.dims;
        [rank % nx, rank / (nx * nz), (rank / nx) % nz]
    }

    pub fn rank_at(&self, [x, y, z]: [usize; 3]) -> usize {
        let [nx, _, nz] = self.dims;
        (y * nz + z) * nx + x
    }

    /// The owner of a particle at `x` (m, inside the box).
    pub fn owner(&self, x: &Vector3<f64>) -> usize {
        self.rank_at([self.coord(x, 0), self.coord(x, 1), self.coord(x, 2)])
    }

    /// The grid coordinate along axis `k` of the sub-box holding `x` (m, inside the box).
    pub fn coord(&self, x: &Vector3<f64>, k: usize) -> usize {
        ((x[k] / self.thickness()[k]).floor().max(0.0) as usize).min(self.dims[k] - 1)
    }

    /// The stages of the exchange between neighbours: one per cut axis, x first, each with
    /// the process below `rank` along it and the one above (`None` beyond a wall; on a
    /// periodic axis of two processes both are the other one). Particles cross an edge or a
    /// corner one stage after another, relayed by the processes across the faces: six
    /// messages at most where the direct exchange of a 3-D grid needs 26.
    pub fn stages(&self, rank: usize) -> Vec<(usize, [Option<usize>; 2])> {
        let c = self.coords(rank);
        let across = |k: usize, dir: i64| {
            self.step(c[k], k, dir).map(|to| {
                let mut d = c;
                d[k] = to;
                self.rank_at(d)
            })
        };
        (0..3).filter(|&k| self.dims[k] > 1).map(|k| (k, [across(k, -1), across(k, 1)])).collect()
    }

    /// Which way (0 below, 1 above) along cut axis `k` a particle of `rank`'s sub-box at
    /// `x` lies in the sub-box of the process there: the migration of the stage of `k`
    /// (`None`: it stays along `k`).
    pub fn leaving_side(&self, rank: usize, x: &Vector3<f64>, k: usize) -> Option<usize> {
        let (c, to) = (self.coords(rank)[k], self.coord(x, k));
        if to == c {
            None
        } else if self.step(c, k, -1) == Some(to) {
            Some(0)
        } else {
            assert_eq!(
                self.step(c, k, 1),
                Some(to),
                "a particle moved from the sub-box of process {rank} past the next one along {}",
                AXES[k]
            );
            Some(1)
        }
    }

    /// Whether a particle that `rank` holds at `x` goes as a ghost, at the stage of axis
    /// `k`, to the process below (0) and the one above (1): within the reach of that face
    /// of `rank`'s sub-box, with a process beyond it.
    pub fn ghost_sides(&self, rank: usize, x: &Vector3<f64>, k: usize) -> [bool; 2] {
        let c = self.coords(rank)[k];
        let (lo, hi) = self.bounds(rank, k);
        [
            self.step(c, k, -1).is_some() && x[k] < lo + self.reach,
            self.step(c, k, 1).is_some() && x[k] >= hi - self.reach,
        ]
    }

    /// How a particle of `owner` at `x` reaches each process that takes it as a ghost
    /// through the staged exchange ([`Self::stages`]), into `out`: the holder, the axis of
    /// the stage it arrives in, the process that sends it then (the owner across a face,
    /// a holder of an earlier stage across an edge or a corner) and the sender's side it
    /// goes to. The holders are [`Self::ghost_targets`]'s.
    pub fn ghost_routes(&self, owner: usize, x: &Vector3<f64>, out: &mut Vec<GhostRoute>) {
        out.clear();
        let c = self.coords(owner);
        // per axis: (displacement, coordinate) of the owner's own and of the sides that take it
        let options = |k: usize| -> Vec<(i64, usize)> {
            let sides = self.ghost_sides(owner, x, k);
            let mut o = vec![(0, c[k])];
            for (side, dir) in [(0, -1i64), (1, 1)] {
                if sides[side] {
                    o.push((dir, self.step(c[k], k, dir).expect("a side with a process")));
                }
            }
            o
        };
        let (ox, oy, oz) = (options(0), options(1), options(2));
        for &(dx, gx) in &ox {
            for &(dy, gy) in &oy {
                for &(dz, gz) in &oz {
                    let (d, g) = ([dx, dy, dz], [gx, gy, gz]);
                    let Some(axis) = (0..3).rev().find(|&k| d[k] != 0) else { continue };
                    let mut from = g;
                    from[axis] = c[axis];
                    out.push(GhostRoute {
                        holder: self.rank_at(g),
                        axis,
                        sender: self.rank_at(from),
                        side: (d[axis] > 0) as usize,
                    });
                }
            }
        }
    }

    /// [lo, hi) of `rank`'s sub-box along axis `k` (m).
    pub fn bounds(&self, rank: usize, k: usize) -> (f64, f64) {
        let (c, n, t) = (self.coords(rank)[k], self.dims[k], self.thickness()[k]);
        (c as f64 * t, if c + 1 == n { self.length[k] } else { (c + 1) as f64 * t })
    }

    /// The grid coordinate one step `dir` (-1 or +1) from `c` along `k`, across the
    /// periodic wrap; `None` beyond a wall or along an axis that is not cut.
    fn step(&self, c: usize, k: usize, dir: i64) -> Option<usize> {
        let n = self.dims[k] as i64;
        let to = c as i64 + dir;
        match () {
            _ if n == 1 => None,
            _ if (0..n).contains(&to) => Some(to as usize),
            _ if self.periodic[k] => Some(to.rem_euclid(n) as usize),
            _ => None,
        }
    }

    /// The distinct processes next to `rank` (faces, edges and corners; across the
    /// periodic wrap), in rank order, without `rank`.
    pub fn neighbours(&self, rank: usize) -> Vec<usize> {
        let c = self.coords(rank);
        let mut out = Vec::new();
        let sides = |k: usize| -> Vec<Option<usize>> {
            [Some(c[k]), self.step(c[k], k, -1), self.step(c[k], k, 1)].into_iter().filter(Option::is_some).collect()
        };
        for x in sides(0).into_iter().flatten() {
            for y in sides(1).into_iter().flatten() {
                for z in sides(2).into_iter().flatten() {
                    out.push(self.rank_at([x, y, z]));
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out.retain(|&r| r != rank);
        out
    }

    /// The processes that take a particle of `rank` at `x` as a ghost: those whose
    /// sub-box lies across a face of `rank`'s that `x` is within the reach of (along one
    /// axis or several: edges and corners), each once, in rank order, into `out`.
    pub fn ghost_targets(&self, rank: usize, x: &Vector3<f64>, out: &mut Vec<usize>) {
        out.clear();
        let c = self.coords(rank);
        let mut choices = [[Some(0usize); 3]; 3];
        for k in 0..3 {
            let (lo, hi) = self.bounds(rank, k);
            choices[k] = [
                Some(c[k]),
                self.step(c[k], k, -1).filter(|_| x[k] < lo + self.reach),
                self.step(c[k], k, 1).filter(|_| x[k] >= hi - self.reach),
            ];
        }
        for gx in choices[0].into_iter().flatten() {
            for gy in choices[1].into_iter().flatten() {
                for gz in choices[2].into_iter().flatten() {
                    let r = self.rank_at([gx, gy, gz]);
                    if r != rank {
                        out.push(r);
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
    }

    /// Where along axis `k` (m) the particles `rank` owns or takes as ghosts can lie when
    /// its list is built: its part of the axis with its neighbours' parts, as one interval
    /// that may reach below 0 or above the box side on a periodic axis.
    pub fn band(&self, rank: usize, k: usize) -> (f64, f64) {
        let (lo, hi) = self.bounds(rank, k);
        let t = self.thickness()[k];
        let c = self.coords(rank)[k];
        let down = self.step(c, k, -1).map_or(lo, |_| lo - t);
        let up = self.step(c, k, 1).map_or(hi, |_| hi + t);
        (down, up)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slabs_owners_neighbours_and_ghost_bands() {
        let d = Domain::new(Vector3::new(1.0, 12.0, 1.0), [true; 3]);
        let s = ProcessGrid::new(&d, 3, None, 1.0).unwrap();
        let at = |y: f64| Vector3::new(0.5, y, 0.5);
        assert_eq!((s.owner(&at(0.0)), s.owner(&at(3.99)), s.owner(&at(4.0)), s.owner(&at(11.999))), (0, 0, 1, 2));
        assert_eq!((s.neighbours(0), s.neighbours(1)), (vec![1, 2], vec![0, 2]));
        let targets = |r: usize, y: f64| {
            let mut out = vec![];
            s.ghost_targets(r, &at(y), &mut out);
            out
        };
        assert_eq!((targets(1, 4.5), targets(1, 7.5), targets(1, 6.0)), (vec![0], vec![2], vec![]));
        assert_eq!(targets(0, 0.5), vec![2], "across the periodic wrap");
        // 12 / (2 x 1) = 6 slabs at most
        assert!(ProcessGrid::new(&d, 7, None, 1.0).unwrap_err().contains("at most 6 processes"));
        let mut walled = d.clone();
        walled.periodic[1] = false;
        let w = ProcessGrid::new(&walled, 3, None, 1.0).unwrap();
        assert_eq!((w.neighbours(0), w.neighbours(2)), (vec![1], vec![1]));
        let mut out = vec![];
        w.ghost_targets(0, &at(0.5), &mut out);
        assert!(out.is_empty(), "no process beyond a wall");
    }

    /// A 2 x 3 x 2 grid of a periodic 4 x 6 x 4 box (reach 0.5): ranks run x fastest, y
    /// slowest; a particle near a corner goes to the seven processes around it; on an axis
    /// of two processes both sides are one neighbour, named once.
    #[test]
    fn a_grid_of_sub_boxes() {
        let d = Domain::new(Vector3::new(4.0, 6.0, 4.0), [true; 3]);
        let g = ProcessGrid::new(&d, 12, Some([2, 3, 2]), 0.5).unwrap();
        for r in 0..12 {
            assert_eq!(g.rank_at(g.coords(r)), r);
        }
        assert_eq!((g.coords(1), g.coords(2), g.coords(4)), ([1, 0, 0], [0, 0, 1], [0, 1, 0]));
        // consecutive ranks share a y-slab
        assert!((0..4).all(|r| g.bounds(r, 1) == (0.0, 2.0)) && g.bounds(4, 1) == (2.0, 4.0));
        assert_eq!(g.owner(&Vector3::new(2.1, 0.1, 3.9)), g.rank_at([1, 0, 1]));
        // every other process of a 2 x 3 x 2 periodic grid touches rank 0 (x and z: the
        // one other; y: both others)
        assert_eq!(g.neighbours(0), (1..12).collect::<Vec<_>>());
        let mut out = vec![];
        // rank 0's corner at the origin: x- (= x+ neighbour), y- (rank of y = 2), z-
        g.ghost_targets(0, &Vector3::new(0.2, 0.3, 0.1), &mut out);
        let mut want: Vec<usize> = [[1, 0, 0], [0, 2, 0], [0, 0, 1], [1, 2, 0], [1, 0, 1], [0, 2, 1], [1, 2, 1]]
            .iter()
            .map(|&c| g.rank_at(c))
            .collect();
        want.sort_unstable();
        assert_eq!(out, want);
        // the middle of a face along x only
        g.ghost_targets(0, &Vector3::new(1.8, 1.0, 1.0), &mut out);
        assert_eq!(out, vec![1]);
        assert_eq!((g.band(4, 1), g.band(0, 0)), ((0.0, 6.0), (-2.0, 4.0)));
        // the corner's seven holders through the stages: x from the owner, y from the owner
        // or its x neighbour, z from a holder of the x and y stages, each holder once
        let mut routes = vec![];
        g.ghost_routes(0, &Vector3::new(0.2, 0.3, 0.1), &mut routes);
        let mut holders: Vec<usize> = routes.iter().map(|r| r.holder).collect();
        holders.sort_unstable();
        assert_eq!(holders, want);
        let route = |c: [usize; 3]| *routes.iter().find(|r| r.holder == g.rank_at(c)).unwrap();
        let r = route([1, 2, 1]);
        assert_eq!((r.axis, r.sender, r.side), (2, g.rank_at([1, 2, 0]), 0));
        let r = route([1, 2, 0]);
        assert_eq!((r.axis, r.sender, r.side), (1, g.rank_at([1, 0, 0]), 0));
        let r = route([1, 0, 0]);
        assert_eq!((r.axis, r.sender, r.side), (0, 0, 0));
        // the stages: the other process is on both sides of an axis of two; y has two others
        assert_eq!(g.stages(0), vec![(0, [Some(1), Some(1)]), (1, [Some(8), Some(4)]), (2, [Some(2), Some(2)])]);
        assert_eq!(g.leaving_side(4, &Vector3::new(0.5, 1.9, 0.5), 1), Some(0));
        assert_eq!(g.leaving_side(4, &Vector3::new(0.5, 2.1, 0.5), 1), None);
        assert!(ProcessGrid::new(&d, 12, Some([2, 2, 2]), 0.5).unwrap_err().contains("makes 8 processes"));
        assert!(ProcessGrid::new(&d, 10, Some([5, 2, 1]), 0.5).unwrap_err().contains("at most 4 along x"));
    }
}
