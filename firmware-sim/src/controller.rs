//! The control logic: a task, a solver that runs a bounded number of passes per tick, and one
//! greedy action per tick.
//!
//! The controller owns no artifact: every call takes the basis it runs on, because on a device
//! the basis lives in a flash slot that an upload may replace while the controller keeps its
//! state. After a basis change, call [`Controller::basis_changed`].

use heapless::Vec as HVec;
use psm_core::{
    greedy_action, Artifact, Progress, Reward, RewardError, SolveError, SolveStatus, Solver,
    SolverConfig, MAX_SPARSE_REWARDS,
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

/// Where the controller's solve stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolvePhase {
    /// No task has been set.
    Idle,
    /// The current task is being solved; `passes` so far.
    Solving {
        /// Passes run so far on the current task.
        passes: u32,
    },
    /// The current task's weights are in use.
    Solved {
        /// Passes the solve took.
        passes: u32,
        /// How it ended.
        status: SolveStatus,
    },
}

/// The device's control state: it owns no heap memory; its RAM is the solver state and the task.
pub struct Controller<const K: usize> {
    solver: Solver<K>,
    config: SolverConfig,
    passes_per_tick: u32,
    task: HVec<(u16, f32), MAX_SPARSE_REWARDS>,
    active: Option<[f32; K]>,
    active_task: HVec<(u16, f32), MAX_SPARSE_REWARDS>,
    phase: SolvePhase,
}

impl<const K: usize> Controller<K> {
    /// A controller running at most `passes_per_tick` solver passes per tick.
    pub fn new(config: SolverConfig, passes_per_tick: u32) -> Self {
        Controller {
            solver: Solver::new(),
            config,
            passes_per_tick: passes_per_tick.max(1),
            task: HVec::new(),
            active: None,
            active_task: HVec::new(),
            phase: SolvePhase::Idle,
        }
    }

    /// Most solver passes one tick runs.
    pub fn passes_per_tick(&self) -> u32 {
        self.passes_per_tick
    }

    /// Accepts a new task for `artifact` (validated; a bad task is rejected and changes nothing).
    ///
    /// A task set mid-solve replaces the one being solved; the solver warm-starts from its
    /// current iterate, and the previous task's policy stays in use until the new one is solved.
    pub fn set_task(
        &mut self,
        artifact: &Artifact<'_>,
        rewards: &[(u16, f32)],
    ) -> Result<(), SolveError> {
        let mut task = HVec::new();
        for &entry in rewards {
            task.push(entry)
                .map_err(|_| SolveError::Reward(RewardError::BadLength))?;
        }
        self.solver
            .start(artifact, &Reward::Sparse(&task), &self.config)?;
        self.task = task;
        self.phase = SolvePhase::Solving { passes: 0 };
        Ok(())
    }

    /// Drops the weights of the previous basis and, if a task is set, solves it again on
    /// `artifact` from a cold start; until then the controller emits [`SAFE_ACTION`].
    pub fn basis_changed(&mut self, artifact: &Artifact<'_>) {
        self.active = None;
        self.active_task.clear();
        self.solver.reset();
        if matches!(self.phase, SolvePhase::Idle) {
            return;
        }
        let task = self.task.clone();
        if self.set_task(artifact, &task).is_err() {
            self.task.clear();
            self.phase = SolvePhase::Idle;
        }
    }

    /// Whether the current task's solution is in use.
    pub fn is_solved(&self) -> bool {
        matches!(self.phase, SolvePhase::Solved { .. })
    }

    /// Where the solve of the current task stands.
    pub fn phase(&self) -> SolvePhase {
        self.phase
    }

    /// The reward list of the task being solved or in use (empty before the first task).
    pub fn task(&self) -> &[(u16, f32)] {
        &self.task
    }

    /// The weights in use, if any.
    pub fn weights(&self) -> Option<&[f32; K]> {
        self.active.as_ref()
    }

    /// One control tick on `artifact`: a bounded amount of solving, then an action for the
    /// sensed `(row, col)`.
    pub fn tick(&mut self, artifact: &Artifact<'_>, sensor: (u16, u16)) -> Tick {
        let mut passes = 0;
        if let SolvePhase::Solving { passes: before } = self.phase {
            match self.solver.step(artifact, self.passes_per_tick) {
                Progress::Done(solution) => {
                    passes = solution.passes.saturating_sub(before);
                    self.active = Some(solution.w);
                    self.active_task = self.task.clone();
                    self.phase = SolvePhase::Solved {
                        passes: solution.passes,
                        status: solution.status,
                    };
                }
                Progress::Running { passes: now } => {
                    passes = now.saturating_sub(before);
                    self.phase = SolvePhase::Solving { passes: now };
                }
            }
        }
        let cell = artifact.state_at(sensor.0, sensor.1);
        let action = match (cell, &self.active) {
            (Some(s), Some(w)) => greedy_action(artifact, w, &Reward::Sparse(&self.active_task), s)
                .unwrap_or(SAFE_ACTION),
            _ => SAFE_ACTION,
        };
        Tick {
            action,
            passes,
            solved: self.is_solved(),
        }
    }
}
