//! Scoring a policy on a task against the exact optimum: normalized return and goal success.

use crate::eval::oracle::{normalized_return, success_probability, value_iteration};
use crate::eval::tasks::Task;
use crate::world::grid::GridWorld;
use crate::world::model::{Policy, TabularModel};
use serde::Serialize;

/// Tolerance of the value iteration that defines the optimal policy.
const VI_TOL: f64 = 1e-12;

/// One method's scores on a task, or their means over a task set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Scores {
    /// `(V^π − V^rand)/(V* − V^rand)` averaged over start states, then over tasks.
    pub normalized_return: f64,
    /// Probability of reaching a goal within the horizon, averaged over starts and tasks.
    pub success_rate: f64,
}

/// Accumulates per-task scores into a mean.
#[derive(Clone, Debug, Default)]
pub struct ScoreSum {
    sum: Scores,
    n: usize,
}

impl ScoreSum {
    /// Adds one task's scores.
    pub fn add(&mut self, s: Scores) {
        self.sum.normalized_return += s.normalized_return;
        self.sum.success_rate += s.success_rate;
        self.n += 1;
    }

    /// The mean over the tasks added.
    pub fn mean(&self) -> Scores {
        let n = self.n.max(1) as f64;
        Scores {
            normalized_return: self.sum.normalized_return / n,
            success_rate: self.sum.success_rate / n,
        }
    }
}

/// The optimal policy of a task on the true model.
pub fn optimal_policy(model: &TabularModel, task: &Task, gamma: f64) -> Policy {
    let reward = task.dense(model.n_states);
    let (q, _) = value_iteration(model, &reward, gamma, VI_TOL);
    Policy::greedy(&q, model.n_states, model.n_actions)
}

/// Per start state: twice the length of the optimal policy's nominal (slip-free) path to a goal.
///
/// Following the optimal policy with the intended moves gives the path the task is judged by;
/// a start from which that path never reaches a goal gets twice the BFS distance instead.
pub fn horizons(world: &GridWorld, optimal: &Policy, task: &Task) -> Vec<usize> {
    let goals = task.goals();
    let ns = world.n_states();
    let bfs = world.distances_to(&goals);
    (0..ns)
        .map(|start| {
            let mut s = start;
            for steps in 0..=ns {
                if goals.contains(&s) {
                    return 2 * steps;
                }
                s = world.next_state(s, optimal.action(s));
            }
            2 * bfs[start].unwrap_or(ns)
        })
        .collect()
}

/// Scores `policy` on `task` in the true world.
pub fn score(
    world: &GridWorld,
    model: &TabularModel,
    policy: &Policy,
    task: &Task,
    gamma: f64,
    horizons: &[usize],
) -> Scores {
    let reward = task.dense(model.n_states);
    let success = success_probability(model, policy, &task.goals(), horizons);
    Scores {
        normalized_return: normalized_return(model, policy, &reward, gamma),
        success_rate: success.iter().sum::<f64>() / world.n_states() as f64,
    }
}
