//! The native solver over the processes of a run (`mpirun -np N foamdem run`): each
//! process owns a slab of y-planes of the grid, the slabs along which the DEM is cut, is
//! given the coupling fields there and on the plane either side (`fluid::INPUT_HALO`),
//! and computes the step on it (the parts fixed over the step, convection, the momentum
//! matrices, HbyA, the pressure right-hand side, the velocity correction), bringing the
//! planes next to its slab from its neighbours where a stencil reads them; the two linear
//! solvers, the momentum CG and the pressure MG-PCG, are split the same way
//! (`team::run_spread`). Each process ends a step with its planes and the ones next to
//! them (`local_state`), bitwise what one process alone computes there: every value has
//! the same formula whatever the split, the plane sums of every inner product are added
//! in plane order, and red-black sweeps do not depend on the order within a colour.
//! `state` and `checkpoint` gather the whole gas.
//!
//! The solver splits its slowest axis (its z-planes are contiguous in memory); here it
//! runs on the grid with y and z exchanged ([`SpreadNative`]), so that its planes are the
//! box's y-planes. Against a plain [`NativeSolver`] on the box's own grid, that changes the
//! order of some sums: the results agree to round-off, not bitwise.
//!
//! What is not split (docs/parallel.md): the coarse multigrid levels below two planes per
//! process, which every process computes whole, and the memory: every process allocates
//! whole-grid arrays, valid on its planes and the ones next to them.

use super::{NativeCheckpoint, NativeSettings, NativeSolver};
use crate::fluid::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::Grid;
use crate::parallel::Communicator;
use nalgebra::Vector3;

/// The native solver split over processes along the box's y, the axis along which the DEM
/// is cut: the solver runs on the grid with y and z exchanged, so that its slowest axis,
/// whose planes the team splits, is the box's y (up to ny/2 processes, 4x nz/2 in the
/// study's boxes, and slabs of gas that lie along the DEM's). Everything it is given or
/// gives back (fields, vectors, checkpoints) is in the box's own order and axes, so it
/// continues a plain [`NativeSolver`]'s checkpoint and the other way round.
pub struct SpreadNative<'c> {
    /// on the exchanged grid
    pub solver: NativeSolver,
    grid: Grid,
    swap: YzSwap,
    /// the processes that split this copy of the gas (all of them, or a group of them)
    comm: crate::parallel::Group<'c>,
    /// the coupling fields in the solver's order, kept between steps
    eps: Vec<f64>,
    implicit: Vec<f64>,
    explicit: Vec<Vector3<f64>>,
}

impl<'c> SpreadNative<'c> {
    /// The gas on `grid` (the box's) with `settings` (the box's axes), split over `comm`.
    pub fn new(grid: Grid, settings: NativeSettings, comm: &'c dyn Communicator) -> Self {
        Self::over(grid, settings, crate::parallel::Group::whole(comm))
    }

    /// The gas split over the processes of `group` alone (every group computes its own
    /// copy, the same bits).
    pub fn over(grid: Grid, settings: NativeSettings, comm: crate::parallel::Group<'c>) -> Self {
        let swap = YzSwap::new(grid.dims);
        let exchanged = Grid {
            dims: [grid.dims[0], grid.dims[2], grid.dims[1]],
            cell: yz(grid.cell),
            periodic: [grid.periodic[0], grid.periodic[2], grid.periodic[1]],
        };
        let settings = NativeSettings {
            gravity: yz(settings.gravity),
            mean_pressure_gradient: yz(settings.mean_pressure_gradient),
            ..settings
        };
        Self {
            solver: NativeSolver::new(exchanged, settings),
            grid,
            swap,
            comm,
            eps: vec![],
            implicit: vec![],
            explicit: vec![],
        }
    }

    /// Whether the step is split over the processes (at least 2 y-planes each).
    pub fn splits(&self) -> bool {
        crate::team::spreads(self.grid.dims[1], self.comm.size())
    }

    /// This process's cells of the exchanged grid (its box y-planes).
    fn own_cells(&self) -> std::ops::Range<usize> {
        let plane = self.grid.dims[0] * self.grid.dims[2];
        let own = crate::team::slab(self.grid.dims[1], self.comm.rank(), self.comm.size());
        own.start * plane..own.end * plane
    }
}

/// How many copies of the native gas `processes` processes compute, each split over a
/// group of consecutive ranks: one while the gas has two y-planes per process
/// (`team::spreads`); with more processes, as few as leave each group at most ny/2 of
/// them, so that every group splits its copy (the same bits as one process computes);
/// one, not split at all, for a grid under six planes.
pub fn gas_groups(ny: usize, processes: usize) -> usize {
    let most = ny / 2;
    if processes <= 1 || crate::team::spreads(ny, processes) || most < 3 {
        return 1;
    }
    processes.div_ceil(most)
}

/// A vector with its y and z components exchanged.
fn yz(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.z, v.y)
}

/// Cell (i, j, k) of the box is cell (i, k, j) of the exchanged grid.
struct YzSwap {
    /// per cell of the box, its index in the exchanged grid
    exchanged: Vec<u32>,
}

impl YzSwap {
    fn new([nx, ny, nz]: [usize; 3]) -> Self {
        let mut exchanged = Vec::with_capacity(nx * ny * nz);
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    exchanged.push((i + nx * (k + nz * j)) as u32);
                }
            }
        }
        Self { exchanged }
    }

    /// `out` = `box_order` in the exchanged grid's order, each value mapped by `f`.
    fn to_exchanged<T: Copy, U: Copy + Default>(&self, box_order: &[T], out: &mut Vec<U>, f: impl Fn(T) -> U) {
        out.clear();
        out.resize(box_order.len(), U::default());
        for (c, &v) in box_order.iter().enumerate() {
            out[self.exchanged[c] as usize] = f(v);
        }
    }

    /// `exchanged_order` in the box's order, each value mapped by `f`.
    fn to_box<T: Copy, U>(&self, exchanged_order: &[T], f: impl Fn(T) -> U) -> Vec<U> {
        self.exchanged.iter().map(|&e| f(exchanged_order[e as usize])).collect()
    }

    /// Face velocities u[d][c] (the low face of cell c along d) of the box, exchanged:
    /// the box's y faces are the exchanged grid's z faces.
    fn faces_to_exchanged(&self, u: &[Vec<f64>; 3]) -> [Vec<f64>; 3] {
        let mut out: [Vec<f64>; 3] = Default::default();
        for (d, from) in [(0, 0), (1, 2), (2, 1)] {
            self.to_exchanged(&u[from], &mut out[d], |v| v);
        }
        out
    }

    fn faces_to_box(&self, u: &[Vec<f64>; 3]) -> [Vec<f64>; 3] {
        [self.to_box(&u[0], |v| v), self.to_box(&u[2], |v| v), self.to_box(&u[1], |v| v)]
    }

    fn checkpoint(
        &self,
        c: NativeCheckpoint,
        faces: impl Fn(&Self, &[Vec<f64>; 3]) -> [Vec<f64>; 3],
        cells: impl Fn(&Self, &[f64]) -> Vec<f64>,
    ) -> NativeCheckpoint {
        NativeCheckpoint {
            u: faces(self, &c.u),
            u_old: faces(self, &c.u_old),
            u_old2: faces(self, &c.u_old2),
            eps: [cells(self, &c.eps[0]), cells(self, &c.eps[1]), cells(self, &c.eps[2])],
            p: cells(self, &c.p),
            ..c
        }
    }
}

impl SpreadNative<'_> {
    fn to_box_state(&self, s: FluidState) -> FluidState {
        FluidState {
            velocity: self.swap.to_box(&s.velocity, yz),
            pressure_gradient: self.swap.to_box(&s.pressure_gradient, yz),
            pressure: self.swap.to_box(&s.pressure, |v| v),
        }
    }
}

impl FluidSolver for SpreadNative<'_> {
    fn grid(&self) -> &Grid {
        &self.grid
    }
    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport {
        self.swap.to_exchanged(input.void_fraction, &mut self.eps, |v| v);
        self.swap.to_exchanged(input.implicit, &mut self.implicit, |v| v);
        self.swap.to_exchanged(input.explicit, &mut self.explicit, yz);
        let exchanged = FluidInput { void_fraction: &self.eps, implicit: &self.implicit, explicit: &self.explicit };
        self.solver.step(&exchanged, dt, Some(&self.comm))
    }
    /// The whole gas: a split step leaves each process its own planes, so they are
    /// gathered first (every process calls it).
    fn state(&self) -> FluidState {
        let s = if self.splits() {
            let (plane, nz) = (self.grid.dims[0] * self.grid.dims[2], self.grid.dims[1]);
            let (mut u, mut p) = (self.solver.u.clone(), self.solver.p.clone());
            for v in u.iter_mut().chain([&mut p]) {
                crate::team::gather_slabs(&self.comm, v, plane, nz);
            }
            self.solver.state_of(&u, &p, 0..p.len())
        } else {
            self.solver.state()
        };
        self.to_box_state(s)
    }
    fn held_planes(&self) -> Option<std::ops::Range<usize>> {
        self.splits().then(|| crate::team::slab(self.grid.dims[1], self.comm.rank(), self.comm.size()))
    }
    fn local_state(&self) -> FluidState {
        if !self.splits() {
            return self.state();
        }
        self.to_box_state(self.solver.state_of(&self.solver.u, &self.solver.p, self.own_cells()))
    }
    fn time(&self) -> f64 {
        self.solver.time()
    }
    fn previous_step(&self) -> Option<f64> {
        self.solver.previous_step()
    }
    /// The face sums of each plane added in plane order, over the processes of a split
    /// step as on one: the same bits on any number (every process calls it).
    fn momentum(&self) -> Vector3<f64> {
        let plane = self.grid.dims[0] * self.grid.dims[2];
        let per_plane = |k: usize| self.solver.face_flux_sum(k * plane..(k + 1) * plane);
        let comm: &dyn Communicator = if self.splits() { &self.comm } else { &crate::parallel::Single };
        let sums = crate::parallel::planes::sum_over_planes(comm, self.grid.dims[1], per_plane);
        let v = self.grid.cell_volume() * self.solver.settings.density;
        yz(Vector3::from_column_slice(&sums) * v)
    }
    fn initialize_void_fraction(&mut self, eps: &[f64]) {
        let mut exchanged = Vec::new();
        self.swap.to_exchanged(eps, &mut exchanged, |v| v);
        self.solver.initialize_void_fraction(&exchanged)
    }
    /// In the box's order: any native solver continues it.
    fn checkpoint(&mut self) -> Result<Vec<u8>, String> {
        self.solver.gather_state(&self.comm);
        let c = NativeCheckpoint::read(&self.solver.checkpoint()?)?;
        let c = self.swap.checkpoint(c, YzSwap::faces_to_box, |s, v| s.to_box(v, |x| x));
        bincode::serialize(&c).map_err(|e| e.to_string())
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let c = NativeCheckpoint::read(bytes)?;
        if c.p.len() != self.swap.exchanged.len() {
            return Err(format!("checkpoint has {} cells, the scene {}", c.p.len(), self.swap.exchanged.len()));
        }
        let c = self.swap.checkpoint(c, YzSwap::faces_to_exchanged, |s, v| {
            let mut out = Vec::new();
            s.to_exchanged(v, &mut out, |x| x);
            out
        });
        self.solver.restore(&bincode::serialize(&c).map_err(|e| e.to_string())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every group of the processes splits its copy of the gas: between 2 and ny/2 of
    /// them (`team::spreads`), for grids of 6 to 64 planes and up to 300 processes.
    #[test]
    fn every_group_splits_its_copy() {
        for ny in 6..=64 {
            for p in 2..=300 {
                let g = gas_groups(ny, p);
                let sizes: Vec<usize> = (0..g).map(|k| crate::team::slab(p, k, g).len()).collect();
                assert_eq!(sizes.iter().sum::<usize>(), p);
                assert!(sizes.iter().all(|&n| crate::team::spreads(ny, n)), "ny {ny}, {p} processes: {sizes:?}");
                assert_eq!(g == 1, crate::team::spreads(ny, p), "ny {ny}, {p}: one group exactly when all split");
            }
        }
        assert_eq!((gas_groups(128, 64), gas_groups(128, 65), gas_groups(128, 200)), (1, 2, 4));
        assert_eq!(gas_groups(4, 3), 1, "too few planes: not split");
    }
}
