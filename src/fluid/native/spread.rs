//! The native solver over the processes of a run (`mpirun -np N foamdem run`): every
//! process holds the whole gas and is given the same coupling fields (the deposits summed
//! over the processes). Each process computes the outer correctors of a step on its z-slab
//! of the grid (convection, the momentum matrices, HbyA, the pressure right-hand side, the
//! velocity correction), bringing the planes next to its slab from its neighbours where a
//! stencil reads them, and the two linear solvers, the momentum CG and the pressure
//! MG-PCG, are split the same way (`team::run_spread`). Every process ends each step with
//! the whole gas, bitwise what one process alone computes: every value has the same
//! formula whatever the split, the plane sums of every inner product are added in plane
//! order, and red-black sweeps do not depend on the order within a colour.
//!
//! What is not split (docs/parallel.md): the parts fixed over a step (face eps, old time
//! levels, viscous links) and the coarse multigrid levels below two planes per process,
//! which every process computes whole, and the storage: every process holds the whole
//! grid, and gathers u and HbyA whole at the end of each step.

use super::NativeSolver;
use crate::fluid::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::Grid;
use crate::parallel::Communicator;
use nalgebra::Vector3;

pub struct SpreadNative<'c> {
    pub solver: NativeSolver,
    comm: &'c dyn Communicator,
}

impl<'c> SpreadNative<'c> {
    pub fn new(solver: NativeSolver, comm: &'c dyn Communicator) -> Self {
        Self { solver, comm }
    }
}

impl FluidSolver for SpreadNative<'_> {
    fn grid(&self) -> &Grid {
        self.solver.grid()
    }
    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport {
        self.solver.step(input, dt, Some(self.comm))
    }
    fn state(&self) -> FluidState {
        self.solver.state()
    }
    fn time(&self) -> f64 {
        self.solver.time()
    }
    fn previous_step(&self) -> Option<f64> {
        self.solver.previous_step()
    }
    fn momentum(&self) -> Vector3<f64> {
        self.solver.momentum()
    }
    fn initialize_void_fraction(&mut self, eps: &[f64]) {
        self.solver.initialize_void_fraction(eps)
    }
    fn checkpoint(&mut self) -> Result<Vec<u8>, String> {
        self.solver.checkpoint()
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.solver.restore(bytes)
    }
}
