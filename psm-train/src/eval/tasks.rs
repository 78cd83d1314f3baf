//! Task suites generated from a seed: single goals, 2–3 weighted goals, goals with hazards and
//! dense shaped rewards, and a split of them into validation and held-out test tasks.

use crate::world::grid::GridWorld;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// What kind of reward a task has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Reward 1 in one goal cell.
    Goal,
    /// Two or three goal cells with different positive rewards.
    WeightedGoals,
    /// One goal (reward 1) and hazard cells (reward −1).
    GoalWithHazards,
    /// A shaped reward on every cell, `1 − d(s, g)/d_max` for the shortest-path distance to a
    /// goal `g` (unreachable cells count as `d_max`).
    Dense,
}

impl TaskKind {
    /// Every kind, in report order.
    pub const ALL: [TaskKind; 4] = [
        TaskKind::Goal,
        TaskKind::WeightedGoals,
        TaskKind::GoalWithHazards,
        TaskKind::Dense,
    ];

    /// The kind's name in reports (`goal`, `weighted_goals`, `goal_with_hazards`, `dense`).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Goal => "goal",
            TaskKind::WeightedGoals => "weighted_goals",
            TaskKind::GoalWithHazards => "goal_with_hazards",
            TaskKind::Dense => "dense",
        }
    }
}

/// A task: a sparse reward over cells.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Task {
    /// The task's kind.
    pub kind: TaskKind,
    /// `(cell, reward)` pairs; every other cell has reward 0.
    pub rewards: Vec<(usize, f64)>,
}

impl Task {
    /// The reward as one value per state.
    pub fn dense(&self, n_states: usize) -> Vec<f64> {
        let mut r = vec![0.0; n_states];
        for &(s, v) in &self.rewards {
            r[s] = v;
        }
        r
    }

    /// The cells success is judged by: those with a positive reward, or for a dense task the
    /// cells of the largest reward.
    pub fn goals(&self) -> Vec<usize> {
        let best = self
            .rewards
            .iter()
            .map(|r| r.1)
            .fold(f64::NEG_INFINITY, f64::max);
        self.rewards
            .iter()
            .filter(|(_, r)| match self.kind {
                TaskKind::Dense => *r == best,
                _ => *r > 0.0,
            })
            .map(|(s, _)| *s)
            .collect()
    }

    /// The reward as the device receives it.
    pub fn device_reward(&self) -> Vec<(u16, f32)> {
        self.rewards
            .iter()
            .map(|&(s, r)| (s as u16, r as f32))
            .collect()
    }
}

/// How many tasks of each kind a suite holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct SuiteSize {
    /// Single-goal tasks.
    pub goals: usize,
    /// Weighted multi-goal tasks.
    pub weighted: usize,
    /// Goal-with-hazards tasks.
    pub hazards: usize,
}

/// How many tasks of each kind the validation and the test split of [`generate_split`] hold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SplitSize {
    /// Single-goal tasks over both splits; 0 means every cell.
    pub goals: usize,
    /// Share of the single goals that go to validation (the rest are test goals).
    pub validation_share: f64,
    /// Weighted-goal tasks per split.
    pub weighted: usize,
    /// Goal-with-hazards tasks per split.
    pub hazards: usize,
    /// Dense shaped tasks per split.
    pub dense: usize,
}

/// Validation tasks (for choosing hyperparameters) and held-out test tasks (for the numbers).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Split {
    /// Tasks the tuning looks at.
    pub validation: Vec<Task>,
    /// Tasks only the final numbers look at.
    pub test: Vec<Task>,
}

/// Draws a task suite for `world`; the same seed gives the same tasks.
pub fn generate(world: &GridWorld, size: SuiteSize, seed: u64) -> Vec<Task> {
    let ns = world.n_states();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7A5C_5EED);
    let mut cells: Vec<usize> = (0..ns).collect();
    let mut tasks = Vec::new();
    cells.shuffle(&mut rng);
    for i in 0..size.goals {
        tasks.push(Task {
            kind: TaskKind::Goal,
            rewards: vec![(cells[i % ns], 1.0)],
        });
    }
    for _ in 0..size.weighted {
        let n = rng.random_range(2..=3usize).min(ns);
        cells.shuffle(&mut rng);
        let rewards = cells[..n]
            .iter()
            .map(|&s| (s, rng.random_range(0.3..1.0)))
            .collect();
        tasks.push(Task {
            kind: TaskKind::WeightedGoals,
            rewards,
        });
    }
    for _ in 0..size.hazards {
        let n_hazards = rng.random_range(2..=4usize).min(ns.saturating_sub(1));
        cells.shuffle(&mut rng);
        let mut rewards = vec![(cells[0], 1.0)];
        rewards.extend(cells[1..=n_hazards].iter().map(|&s| (s, -1.0)));
        tasks.push(Task {
            kind: TaskKind::GoalWithHazards,
            rewards,
        });
    }
    tasks
}

/// A dense shaped task toward `goal`: `1 − d(s, goal)/d_max` on every cell.
pub fn dense_task(world: &GridWorld, goal: usize) -> Task {
    let d = world.distances_to(&[goal]);
    let d_max = d.iter().flatten().copied().max().unwrap_or(0).max(1) as f64;
    let rewards = d
        .iter()
        .enumerate()
        .map(|(s, d)| (s, 1.0 - d.map_or(d_max, |d| d as f64) / d_max))
        .collect();
    Task {
        kind: TaskKind::Dense,
        rewards,
    }
}

/// Draws validation and test tasks for `world`: the single goals are disjoint sets of cells
/// (a share of them for validation), the other kinds are drawn independently per split.
/// The same seed gives the same split.
pub fn generate_split(world: &GridWorld, size: SplitSize, seed: u64) -> Split {
    let ns = world.n_states();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5B11_7A5C);
    let mut cells: Vec<usize> = (0..ns).collect();
    cells.shuffle(&mut rng);
    let n_goals = if size.goals == 0 {
        ns
    } else {
        size.goals.min(ns)
    };
    let n_val = ((n_goals as f64 * size.validation_share).round() as usize).min(n_goals);
    let goal = |s: usize| Task {
        kind: TaskKind::Goal,
        rewards: vec![(s, 1.0)],
    };
    let others = |split: u64| {
        let per_split = SuiteSize {
            goals: 0,
            weighted: size.weighted,
            hazards: size.hazards,
        };
        let split_seed = seed ^ split.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut tasks = generate(world, per_split, split_seed);
        let mut dense_rng = ChaCha8Rng::seed_from_u64(split_seed ^ 0xDE45_E000);
        tasks.extend((0..size.dense).map(|_| dense_task(world, dense_rng.random_range(0..ns))));
        tasks
    };
    let mut validation: Vec<Task> = cells[..n_val].iter().map(|&s| goal(s)).collect();
    validation.extend(others(1));
    let mut test: Vec<Task> = cells[n_val..n_goals].iter().map(|&s| goal(s)).collect();
    test.extend(others(2));
    Split { validation, test }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::maps::GridMap;

    #[test]
    fn suites_are_seeded_and_well_formed() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap();
        let size = SuiteSize {
            goals: 5,
            weighted: 4,
            hazards: 3,
        };
        let a = generate(&world, size, 3);
        assert_eq!(a, generate(&world, size, 3));
        assert_ne!(a, generate(&world, size, 4));
        assert_eq!(a.len(), 12);
        for t in &a {
            let cells: std::collections::HashSet<_> = t.rewards.iter().map(|r| r.0).collect();
            assert_eq!(cells.len(), t.rewards.len(), "duplicate cell in {t:?}");
            assert!(!t.goals().is_empty());
        }
        let hazards = a.iter().filter(|t| t.kind == TaskKind::GoalWithHazards);
        assert!(hazards
            .into_iter()
            .all(|t| t.rewards.iter().filter(|r| r.1 < 0.0).count() >= 2));
    }

    #[test]
    fn splits_hold_every_cell_once_as_a_goal_and_dense_tasks_peak_at_their_goal() {
        let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.0).unwrap();
        let size = SplitSize {
            goals: 0,
            validation_share: 0.25,
            weighted: 3,
            hazards: 2,
            dense: 2,
        };
        let split = generate_split(&world, size, 9);
        assert_eq!(split, generate_split(&world, size, 9));
        let goal_cells = |tasks: &[Task]| -> Vec<usize> {
            tasks
                .iter()
                .filter(|t| t.kind == TaskKind::Goal)
                .map(|t| t.rewards[0].0)
                .collect()
        };
        let (val, test) = (goal_cells(&split.validation), goal_cells(&split.test));
        assert_eq!((val.len(), test.len()), (17, 51));
        let mut all: Vec<usize> = val.iter().chain(&test).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..68).collect::<Vec<_>>());
        assert_eq!(split.test.len(), 51 + 3 + 2 + 2);
        assert_ne!(split.validation[17..], split.test[51..]);
        for t in split.test.iter().filter(|t| t.kind == TaskKind::Dense) {
            assert_eq!(t.rewards.len(), 68);
            let g = t.goals();
            assert_eq!(g.len(), 1);
            assert_eq!(t.dense(68)[g[0]], 1.0);
            assert!(t.rewards.iter().all(|r| (0.0..=1.0).contains(&r.1)));
            assert!(t.rewards.iter().any(|r| r.1 == 0.0));
        }
    }
}
