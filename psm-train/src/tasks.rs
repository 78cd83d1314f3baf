//! Task suites generated from a seed: single goals, 2–3 weighted goals, goals with hazards.

use crate::env::grid::GridWorld;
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

    /// Cells with a positive reward.
    pub fn goals(&self) -> Vec<usize> {
        self.rewards
            .iter()
            .filter(|(_, r)| *r > 0.0)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::maps::GridMap;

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
}
