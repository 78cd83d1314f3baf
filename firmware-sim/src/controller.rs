//! The device application: artifact in flash, a task, a solver that runs a bounded number of
//! passes per tick, and one action per tick.

use heapless::Vec as HVec;
use psm_core::{
    greedy_action, Artifact, Progress, Reward, SolveError, Solver, SolverConfig, MAX_SPARSE_REWARDS,
};

/// The action emitted while no solution for any task exists yet (stay in place).
pub const SAFE_ACTION: usize = 0;

/// What the controller did in one tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// The action sent to the actuator.
    pub action: usize,
    /// Solver passes run during this tick.
    pub passes: u32,
    /// Whether the action came from the current task's solution.
    pub solved: bool,
}

/// The device: it owns no heap memory; its RAM is the solver state and the task.
pub struct Controller<'a, const K: usize> {
    artifact: Artifact<'a>,
    solver: Solver<K>,
    config: SolverConfig,
    passes_per_tick: u32,
    task: HVec<(u16, f32), MAX_SPARSE_REWARDS>,
    active: Option<[f32; K]>,
    active_task: HVec<(u16, f32), MAX_SPARSE_REWARDS>,
    solving: bool,
}

impl<'a, const K: usize> Controller<'a, K> {
    /// A controller for a decoded artifact, running at most `passes_per_tick` passes per tick.
    pub fn new(artifact: Artifact<'a>, config: SolverConfig, passes_per_tick: u32) -> Self {
        Controller {
            artifact,
            solver: Solver::new(),
            config,
            passes_per_tick: passes_per_tick.max(1),
            task: HVec::new(),
            active: None,
            active_task: HVec::new(),
            solving: false,
        }
    }

    /// The artifact the controller runs.
    pub fn artifact(&self) -> &Artifact<'a> {
        &self.artifact
    }

    /// Accepts a new task (validated; a bad task is rejected and changes nothing).
    pub fn set_task(&mut self, rewards: &[(u16, f32)]) -> Result<(), SolveError> {
        let mut task = HVec::new();
        for &entry in rewards {
            task.push(entry)
                .map_err(|_| SolveError::Reward(psm_core::RewardError::BadLength))?;
        }
        self.solver
            .start(&self.artifact, &Reward::Sparse(&task), &self.config)?;
        self.task = task;
        self.solving = true;
        Ok(())
    }

    /// Whether the current task's solution is in use.
    pub fn is_solved(&self) -> bool {
        !self.solving && self.active.is_some()
    }

    /// The weights in use, if any.
    pub fn weights(&self) -> Option<&[f32; K]> {
        self.active.as_ref()
    }

    /// One control tick: a bounded amount of solving, then an action for the sensed cell.
    pub fn tick(&mut self, sensor: (u16, u16)) -> Tick {
        let mut passes = 0;
        if self.solving {
            match self.solver.step(&self.artifact, self.passes_per_tick) {
                Progress::Done(solution) => {
                    passes = solution.passes.min(self.passes_per_tick);
                    self.active = Some(solution.w);
                    self.active_task = self.task.clone();
                    self.solving = false;
                }
                Progress::Running { .. } => passes = self.passes_per_tick,
            }
        }
        let cell = self.artifact.state_at(sensor.0, sensor.1);
        let action = match (cell, &self.active) {
            (Some(s), Some(w)) => {
                greedy_action(&self.artifact, w, &Reward::Sparse(&self.active_task), s)
                    .unwrap_or(SAFE_ACTION)
            }
            _ => SAFE_ACTION,
        };
        Tick {
            action,
            passes,
            solved: !self.solving && self.active.is_some(),
        }
    }
}
