//! A gas solver that lives on rank 0 only, seen by every process of a run over processes
//! as if each held it: rank 0 steps it and broadcasts the state it answers with, so the
//! decomposed coupled loop ([`super::decomposed`]) runs unchanged. This is how a run over
//! processes drives foamdemFoam: one co-simulation peer (itself serial or decomposed over
//! its own OpenFOAM processors), not one per process.
//!
//! Every method that the coupled loop calls on every process (advance, initialisation,
//! checkpoint, restore) is a collective here: the processes call them in the same order,
//! and each ends with rank 0's answer broadcast, failures included, so that a peer that
//! fails on rank 0 stops every process at the same step.

use crate::fluid::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::Grid;
use crate::parallel::Communicator;
use nalgebra::Vector3;

/// What rank 0 tells the others after each collective call.
#[derive(serde::Serialize, serde::Deserialize)]
struct Answer {
    /// the step's report (advance), or a failure of any call
    report: StepReport,
    /// the solver's state after the call (None: unchanged)
    state: Option<FluidState>,
    time: f64,
    previous_step: Option<f64>,
    momentum: [f64; 3],
    exchange_seconds: f64,
}

pub struct RootFluid<'c, C: Communicator> {
    comm: &'c C,
    /// the solver, on rank 0 only
    inner: Option<Box<dyn FluidSolver>>,
    grid: Grid,
    state: FluidState,
    time: f64,
    previous_step: Option<f64>,
    momentum: Vector3<f64>,
    exchange_seconds: f64,
}

impl<'c, C: Communicator> RootFluid<'c, C> {
    /// `build` runs on rank 0 only; its failure (an OpenFOAM that is not installed, a case
    /// that does not mesh) is every process's, with rank 0's message.
    pub fn new(
        comm: &'c C,
        grid: Grid,
        build: impl FnOnce() -> Result<Box<dyn FluidSolver>, String>,
    ) -> Result<Self, String> {
        let built = if comm.rank() == 0 { Some(build()) } else { None };
        let status = match &built {
            Some(Err(e)) => e.clone().into_bytes(),
            _ => Vec::new(),
        };
        let root_status = comm.all_gather(status).swap_remove(0);
        if !root_status.is_empty() {
            return Err(format!("rank 0: {}", String::from_utf8_lossy(&root_status)));
        }
        let inner = built.map(|b| b.expect("checked above"));
        let n = grid.n_cells();
        Ok(Self {
            comm,
            inner,
            grid,
            state: FluidState {
                velocity: vec![Vector3::zeros(); n],
                pressure_gradient: vec![Vector3::zeros(); n],
                pressure: vec![0.0; n],
            },
            time: 0.0,
            previous_step: None,
            momentum: Vector3::zeros(),
            exchange_seconds: 0.0,
        })
    }

    /// Rank 0 sends `answer` (built from its solver after a call), every process takes it.
    fn share(&mut self, answer: Option<Answer>) -> StepReport {
        let bytes = answer.map(|a| bincode::serialize(&a).expect("an answer serialises")).unwrap_or_default();
        let root = self.comm.all_gather(bytes).swap_remove(0);
        let a: Answer = bincode::deserialize(&root).expect("rank 0's answer, from this build");
        if let Some(s) = a.state {
            self.state = s;
        }
        self.time = a.time;
        self.previous_step = a.previous_step;
        self.momentum = Vector3::from(a.momentum);
        self.exchange_seconds = a.exchange_seconds;
        a.report
    }

    /// Rank 0's answer after a call that changed (`with_state`) or kept the state.
    fn answer(inner: &dyn FluidSolver, report: StepReport, with_state: bool) -> Answer {
        Answer {
            state: with_state.then(|| inner.state()),
            time: inner.time(),
            previous_step: inner.previous_step(),
            momentum: inner.momentum().into(),
            exchange_seconds: inner.exchange_seconds(),
            report,
        }
    }
}

impl<C: Communicator> FluidSolver for RootFluid<'_, C> {
    fn grid(&self) -> &Grid {
        &self.grid
    }

    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport {
        let answer = self.inner.as_mut().map(|s| {
            let report = s.advance(input, dt);
            let ok = report.failure.is_none();
            Self::answer(s.as_ref(), report, ok)
        });
        self.share(answer)
    }

    fn state(&self) -> FluidState {
        self.state.clone()
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn previous_step(&self) -> Option<f64> {
        self.previous_step
    }

    fn momentum(&self) -> Vector3<f64> {
        self.momentum
    }

    fn initialize_void_fraction(&mut self, eps: &[f64]) {
        let answer = self.inner.as_mut().map(|s| {
            s.initialize_void_fraction(eps);
            Self::answer(s.as_ref(), StepReport::default(), true)
        });
        self.share(answer);
    }

    /// The solver's bytes on rank 0 (empty elsewhere: only rank 0 writes checkpoints);
    /// a failure on rank 0 is every process's.
    fn checkpoint(&mut self) -> Result<Vec<u8>, String> {
        let mut saved = Ok(Vec::new());
        let answer = self.inner.as_mut().map(|s| {
            saved = s.checkpoint();
            let failure = saved.as_ref().err().cloned();
            Self::answer(s.as_ref(), StepReport { failure, ..Default::default() }, false)
        });
        match self.share(answer).failure {
            Some(f) => Err(f),
            None => saved,
        }
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let answer = self.inner.as_mut().map(|s| {
            let failure = s.restore(bytes).err();
            Self::answer(s.as_ref(), StepReport { failure, ..Default::default() }, true)
        });
        match self.share(answer).failure {
            Some(f) => Err(f),
            None => Ok(()),
        }
    }

    fn exchange_seconds(&self) -> f64 {
        self.exchange_seconds
    }

    /// Rank 0's peer only (the coupled loop asks between exchanges; a failure reaches
    /// the others with the next step's answer).
    fn peer_failure(&self) -> Option<String> {
        self.inner.as_ref().and_then(|s| s.peer_failure())
    }
}

#[cfg(test)]
mod tests {
    use super::RootFluid;
    use crate::fluid::native::{NativeSettings, NativeSolver};
    use crate::fluid::{FluidInput, FluidSolver};
    use crate::mapping::Grid;
    use crate::parallel::threads::run_ranks;
    use crate::parallel::Communicator;
    use nalgebra::Vector3;

    fn grid() -> Grid {
        Grid::new(Vector3::new(1e-3, 2e-3, 1e-3), [4, 8, 4], [true; 3])
    }

    /// A varying eps, K and S: the gas moves, so a state that did not reach a process
    /// would show.
    fn input(n: usize) -> (Vec<f64>, Vec<f64>, Vec<Vector3<f64>>) {
        let eps: Vec<f64> = (0..n).map(|c| 0.6 + 0.3 * ((c * 7 % 13) as f64 / 13.0)).collect();
        let k = eps.iter().map(|e| 2000.0 * (1.0 - e)).collect();
        let s = (0..n).map(|c| Vector3::new(0.0, 50.0 + (c % 5) as f64, 0.0)).collect();
        (eps, k, s)
    }

    /// Three processes, the native solver on rank 0 only: every process sees bitwise the
    /// state, time, momentum and report of the same solver stepping alone, and a restore
    /// from its checkpoint; a solver that cannot be built is every process's error.
    #[test]
    fn every_process_sees_the_solver_of_rank_0() {
        let n = grid().n_cells();
        let (eps, k, s) = input(n);
        let mut alone = NativeSolver::new(grid(), NativeSettings::default());
        alone.initialize_void_fraction(&eps);
        let mut reports = vec![];
        for _ in 0..3 {
            reports.push(alone.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 1e-4));
        }
        let seen = run_ranks(3, |comm| {
            let mut f = RootFluid::new(comm, grid(), || {
                Ok(Box::new(NativeSolver::new(grid(), NativeSettings::default())) as Box<dyn FluidSolver>)
            })
            .unwrap();
            f.initialize_void_fraction(&eps);
            let mut last = None;
            for _ in 0..3 {
                last = Some(f.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 1e-4));
            }
            let saved = f.checkpoint().unwrap();
            assert_eq!(saved.is_empty(), comm.rank() != 0, "the bytes are rank 0's");
            let at_save = (f.state(), f.time());
            // a step further, then back: every process takes rank 0's restored state
            f.advance(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 1e-4);
            assert!(f.time() > at_save.1);
            f.restore(&saved).unwrap();
            assert!(f.state().velocity == at_save.0.velocity && f.time() == at_save.1, "rank {}", comm.rank());
            (f.state(), f.time(), f.momentum(), f.previous_step(), last.unwrap().pressure_iterations)
        });
        let last = reports.last().unwrap();
        for (rank, (state, time, momentum, previous, iterations)) in seen.into_iter().enumerate() {
            assert!(state.velocity == alone.state().velocity, "rank {rank}: velocity");
            assert!(state.pressure_gradient == alone.state().pressure_gradient, "rank {rank}: grad p");
            assert_eq!(time, alone.time(), "rank {rank}");
            assert_eq!(momentum, alone.momentum(), "rank {rank}");
            assert_eq!(previous, Some(1e-4));
            assert_eq!(iterations, last.pressure_iterations, "rank {rank}: the step's report");
        }
        let errors = run_ranks(3, |comm| RootFluid::new(comm, grid(), || Err("no solver here".into())).err());
        for (rank, e) in errors.into_iter().enumerate() {
            assert_eq!(e.as_deref(), Some("rank 0: no solver here"), "rank {rank}");
        }
    }
}
