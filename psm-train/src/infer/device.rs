//! The device side as the host drives it: the `psm-core` solver on an artifact, the greedy
//! policy it yields, and closed-loop episodes of the `firmware-sim` controller on the plant.

use crate::world::grid::GridWorld;
use crate::world::model::Policy;
use firmware_sim::controller::{Controller, Tick};
use firmware_sim::sim::episode;
use firmware_sim::sim::plant::GridPlant;
use psm_core::{greedy_action, Artifact, Reward, SolveError, SolveStatus, Solver, SolverConfig};

/// Basis dimensions the host can run the (const-generic) device solver for.
pub const SUPPORTED_K: &[usize] = &[8, 16, 32, 64, 128, 256];

/// Passes over the basis the controller runs per tick in the closed loop.
pub const PASSES_PER_TICK: u32 = 50;

/// A device solve and the policy it acts by.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceSolve {
    /// Reward weights found by the core.
    pub w: Vec<f32>,
    /// Passes over the basis used.
    pub passes: u32,
    /// How the solve ended.
    pub status: SolveStatus,
    /// Largest constraint violation of the returned `w`.
    pub max_violation: f32,
    /// Largest violation beyond the row's tolerance, as the core measured it (≤ 0 when every
    /// row is within its tolerance).
    pub max_excess: f32,
    /// `cᵀw` of the returned `w`, as the device computes it.
    pub objective: f32,
    /// The device's certified upper bound on the exact optimum `cᵀw*`.
    pub objective_bound: f32,
    /// The core's greedy action in every cell.
    pub actions: Vec<usize>,
}

impl DeviceSolve {
    /// The greedy actions as a policy.
    pub fn policy(&self, n_actions: usize) -> Policy {
        Policy::deterministic(&self.actions, n_actions)
    }
}

/// Summary of closed-loop episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LoopStats {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that reached a goal within the horizon.
    pub reached: usize,
    /// Sum of steps of the successful episodes.
    pub steps: usize,
    /// Sum of the slip-free optimal path lengths of the successful episodes.
    pub optimal_steps: usize,
    /// Largest number of solver passes in one tick.
    pub max_passes_per_tick: u32,
    /// Ticks spent solving before the first action of each task, summed.
    pub solve_ticks: usize,
}

fn solve_k<const K: usize>(
    artifact: &Artifact<'_>,
    reward: &Reward<'_>,
    config: &SolverConfig,
) -> Result<DeviceSolve, SolveError> {
    let mut solver = Solver::<K>::new();
    let solution = solver.solve(artifact, reward, config)?;
    let actions = (0..artifact.n_states())
        .map(|s| greedy_action(artifact, &solution.w, reward, s).unwrap_or(0))
        .collect();
    Ok(DeviceSolve {
        w: solution.w.to_vec(),
        passes: solution.passes,
        status: solution.status,
        max_violation: solution.max_violation,
        max_excess: solution.max_excess,
        objective: solution.objective,
        objective_bound: solution.objective_bound,
        actions,
    })
}

fn loop_k<const K: usize>(
    artifact: &Artifact<'_>,
    world: &GridWorld,
    task: &[(u16, f32)],
    goals: &[usize],
    horizons: &[usize],
    episodes_per_start: usize,
    seed: u64,
) -> Result<LoopStats, SolveError> {
    let map = &world.map;
    let goal_cells: Vec<(u16, u16)> = goals
        .iter()
        .map(|&g| (map.cells[g].0 as u16, map.cells[g].1 as u16))
        .collect();
    let mut stats = LoopStats::default();
    let mut plant = GridPlant::new(
        map.width,
        map.height,
        &map.walls,
        world.slip,
        map.cells[0],
        seed,
    );
    let mut controller = Controller::<K>::new(SolverConfig::DEFAULT, PASSES_PER_TICK);
    controller.set_task(artifact, task)?;
    // The solve runs in bounded slices of ticks while the robot holds still.
    while !controller.is_solved() {
        let tick = controller.tick(artifact, plant.sense());
        stats.max_passes_per_tick = stats.max_passes_per_tick.max(tick.passes);
        stats.solve_ticks += 1;
    }
    for (start, &cell) in map.cells.iter().enumerate() {
        for _ in 0..episodes_per_start {
            plant.reset(cell);
            let e = episode::run(
                artifact,
                &mut controller,
                &mut plant,
                &goal_cells,
                horizons[start],
                true,
            );
            stats.episodes += 1;
            stats.max_passes_per_tick = stats.max_passes_per_tick.max(e.max_passes_per_tick);
            if e.reached {
                stats.reached += 1;
                stats.steps += e.steps;
                stats.optimal_steps += horizons[start] / 2;
            }
        }
    }
    Ok(stats)
}

macro_rules! dispatch_k {
    ($k:expr, $f:ident :: <K> ($($arg:expr),*)) => {
        match $k {
            8 => $f::<8>($($arg),*),
            16 => $f::<16>($($arg),*),
            32 => $f::<32>($($arg),*),
            64 => $f::<64>($($arg),*),
            128 => $f::<128>($($arg),*),
            256 => $f::<256>($($arg),*),
            other => Err(SolveError::DimensionMismatch { artifact_k: other, solver_k: 0 }),
        }
    };
}

/// The firmware controller of any supported `k` behind one interface, for host loops that learn
/// `k` only from the artifact.
pub trait AnyController {
    /// [`Controller::set_task`].
    fn set_task(&mut self, artifact: &Artifact<'_>, task: &[(u16, f32)]) -> Result<(), SolveError>;
    /// [`Controller::tick`].
    fn tick(&mut self, artifact: &Artifact<'_>, sensor: (u16, u16)) -> Tick;
    /// [`Controller::is_solved`].
    fn is_solved(&self) -> bool;
}

impl<const K: usize> AnyController for Controller<K> {
    fn set_task(&mut self, artifact: &Artifact<'_>, task: &[(u16, f32)]) -> Result<(), SolveError> {
        Controller::set_task(self, artifact, task)
    }

    fn tick(&mut self, artifact: &Artifact<'_>, sensor: (u16, u16)) -> Tick {
        Controller::tick(self, artifact, sensor)
    }

    fn is_solved(&self) -> bool {
        Controller::is_solved(self)
    }
}

fn boxed_k<const K: usize>() -> Result<Box<dyn AnyController>, SolveError> {
    Ok(Box::new(Controller::<K>::new(
        SolverConfig::DEFAULT,
        PASSES_PER_TICK,
    )))
}

/// A controller for basis dimension `k` running [`PASSES_PER_TICK`] passes per tick.
pub fn controller(k: usize) -> Result<Box<dyn AnyController>, SolveError> {
    dispatch_k!(k, boxed_k::<K>())
}

/// The violation the core's solver tolerates in each row of `artifact` under `config`.
pub fn allowed_violations(artifact: &Artifact<'_>, config: &SolverConfig) -> Vec<f64> {
    artifact
        .rows()
        .map(|row| f64::from(config.allowed_violation(artifact, &row)))
        .collect()
}

/// Solves a task with the core's solver for the artifact's `k` (one of [`SUPPORTED_K`]).
pub fn solve(
    artifact: &Artifact<'_>,
    task: &[(u16, f32)],
    config: &SolverConfig,
) -> Result<DeviceSolve, SolveError> {
    solve_reward(artifact, &Reward::Sparse(task), config)
}

/// Solves any reward (sparse or dense) with the core's solver for the artifact's `k`.
pub fn solve_reward(
    artifact: &Artifact<'_>,
    reward: &Reward<'_>,
    config: &SolverConfig,
) -> Result<DeviceSolve, SolveError> {
    dispatch_k!(artifact.k(), solve_k::<K>(artifact, reward, config))
}

/// Runs the controller on the plant from every start cell, `episodes_per_start` times each.
pub fn closed_loop(
    artifact: &Artifact<'_>,
    world: &GridWorld,
    task: &[(u16, f32)],
    goals: &[usize],
    horizons: &[usize],
    episodes_per_start: usize,
    seed: u64,
) -> Result<LoopStats, SolveError> {
    dispatch_k!(
        artifact.k(),
        loop_k::<K>(
            artifact,
            world,
            task,
            goals,
            horizons,
            episodes_per_start,
            seed
        )
    )
}

/// One closed-loop episode from a start cell, with the cells the robot visited.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Trace {
    /// The states visited, the start first, one per tick.
    pub path: Vec<usize>,
    /// Whether a goal cell was reached within the step limit.
    pub reached: bool,
    /// Ticks (actions applied) until the goal or the limit.
    pub steps: usize,
}

/// Where and how long [`trace`] runs episodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodePlan {
    /// The start state of every episode.
    pub start: usize,
    /// Most ticks per episode.
    pub max_steps: usize,
    /// Episodes to run.
    pub episodes: usize,
    /// Seed of the plant's slip noise.
    pub seed: u64,
}

/// Closed-loop episodes from one start cell, after the controller solved the task.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Traces {
    /// Ticks the controller spent solving before the first episode, the robot holding still.
    pub solve_ticks: usize,
    /// Passes the solve took.
    pub solve_passes: u32,
    /// Largest number of solver passes in one tick.
    pub max_passes_per_tick: u32,
    /// The episodes in order; the plant's noise runs on from one to the next.
    pub episodes: Vec<Trace>,
}

fn trace_k<const K: usize>(
    artifact: &Artifact<'_>,
    world: &GridWorld,
    task: &[(u16, f32)],
    goals: &[usize],
    plan: &EpisodePlan,
) -> Result<Traces, SolveError> {
    let EpisodePlan {
        start,
        max_steps,
        episodes,
        seed,
    } = *plan;
    let map = &world.map;
    let at = |(row, col): (u16, u16)| map.state_at(usize::from(row), usize::from(col));
    let mut plant = GridPlant::new(
        map.width,
        map.height,
        &map.walls,
        world.slip,
        map.cells[start],
        seed,
    );
    let mut controller = Controller::<K>::new(SolverConfig::DEFAULT, PASSES_PER_TICK);
    controller.set_task(artifact, task)?;
    let mut out = Traces {
        solve_ticks: 0,
        solve_passes: 0,
        max_passes_per_tick: 0,
        episodes: Vec::with_capacity(episodes),
    };
    while !controller.is_solved() {
        let tick = controller.tick(artifact, plant.sense());
        out.max_passes_per_tick = out.max_passes_per_tick.max(tick.passes);
        out.solve_passes += tick.passes;
        out.solve_ticks += 1;
    }
    for _ in 0..episodes {
        plant.reset(map.cells[start]);
        let mut trace = Trace {
            path: vec![start],
            reached: false,
            steps: 0,
        };
        let mut s = start;
        loop {
            if goals.contains(&s) {
                trace.reached = true;
                break;
            }
            if trace.steps >= max_steps {
                break;
            }
            let tick = controller.tick(artifact, plant.sense());
            out.max_passes_per_tick = out.max_passes_per_tick.max(tick.passes);
            plant.apply(tick.action);
            trace.steps += 1;
            s = at(plant.sense()).unwrap_or(s);
            trace.path.push(s);
        }
        out.episodes.push(trace);
    }
    Ok(out)
}

/// Solves `task` with the controller in slices of [`PASSES_PER_TICK`] passes while the robot
/// holds still, then runs the episodes of `plan` until a state of `goals`, recording paths.
///
/// # Panics
/// If `plan.start` is not a state of `world`.
pub fn trace(
    artifact: &Artifact<'_>,
    world: &GridWorld,
    task: &[(u16, f32)],
    goals: &[usize],
    plan: &EpisodePlan,
) -> Result<Traces, SolveError> {
    dispatch_k!(
        artifact.k(),
        trace_k::<K>(artifact, world, task, goals, plan)
    )
}
