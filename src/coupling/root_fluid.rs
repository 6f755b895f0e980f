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
