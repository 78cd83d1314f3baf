//! Scoring a method's Q table on a task against the oracle: normalized return, goal success
//! within the horizon and the Q error on the greedy actions, with the oracle's part of the work
//! done once per task.

use super::per_task::ModelRegret;
use crate::eval::oracle::{occupancy, policy_evaluation, success_probability, value_iteration};
use crate::eval::scoring::horizons;
use crate::eval::tasks::Task;
use crate::world::grid::GridWorld;
use crate::world::model::{Policy, TabularModel};
use serde::Serialize;

/// Tolerance of the value iteration that defines `Q*`.
const VI_TOL: f64 = 1e-12;

/// One method's scores on one task (or their means over a seed's tasks).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TaskScore {
    /// `(mean V^π − mean V^rand) / (mean V* − mean V^rand)` over start cells.
    pub normalized_return: f64,
    /// Probability of reaching a goal within twice the optimal path length, mean over starts.
    pub success_rate: f64,
    /// `mean_s |Q̂(s, π(s)) − Q*(s, π(s))|` on the method's own greedy actions (absent on the
    /// continuous plants, which have no exact `Q*`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q_error: Option<f64>,
}

impl TaskScore {
    /// The mean of each metric over `scores` (NaN for none; no Q error if one score has none).
    pub fn mean(scores: impl IntoIterator<Item = TaskScore>) -> TaskScore {
        let mut n = 0.0;
        let (mut normalized_return, mut success_rate, mut q_error) = (0.0, 0.0, Some(0.0));
        for s in scores {
            normalized_return += s.normalized_return;
            success_rate += s.success_rate;
            q_error = q_error.zip(s.q_error).map(|(a, b)| a + b);
            n += 1.0;
        }
        let n: f64 = if n > 0.0 { n } else { f64::NAN };
        TaskScore {
            normalized_return: normalized_return / n,
            success_rate: success_rate / n,
            q_error: q_error.map(|q| q / n),
        }
    }
}

/// What the oracle knows about one task, computed once and shared by every method.
#[derive(Clone, Debug)]
pub struct TaskOracle {
    /// The task.
    pub task: Task,
    /// Its reward, one value per state.
    pub reward: Vec<f64>,
    /// `Q*` on the true model.
    pub q_star: Vec<f64>,
    /// The optimal policy.
    pub optimal: Policy,
    /// Mean over starts of `V*`.
    pub v_star: f64,
    /// Mean over starts of the uniform policy's values.
    pub v_random: f64,
    /// Success horizon per start state.
    pub horizons: Vec<usize>,
    /// Goal cells success is judged by.
    pub goals: Vec<usize>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

impl TaskOracle {
    /// Plans `task` exactly on the true model of `world`.
    pub fn new(world: &GridWorld, model: &TabularModel, task: &Task, gamma: f64) -> TaskOracle {
        let (ns, na) = (model.n_states, model.n_actions);
        let reward = task.dense(ns);
        let (q_star, _) = value_iteration(model, &reward, gamma, VI_TOL);
        let optimal = Policy::greedy(&q_star, ns, na);
        let v_star = mean(&policy_evaluation(model, &optimal, &reward, gamma));
        let v_random = mean(&policy_evaluation(
            model,
            &Policy::uniform(ns, na),
            &reward,
            gamma,
        ));
        TaskOracle {
            horizons: horizons(world, &optimal, task),
            goals: task.goals(),
            task: task.clone(),
            reward,
            q_star,
            optimal,
            v_star,
            v_random,
        }
    }

    /// Scores the greedy policy of the Q table `q` (laid out `[s * nA + a]`).
    pub fn score(&self, model: &TabularModel, q: &[f64], gamma: f64) -> (TaskScore, Policy) {
        let (ns, na) = (model.n_states, model.n_actions);
        let policy = Policy::greedy(q, ns, na);
        let v = policy_evaluation(model, &policy, &self.reward, gamma);
        let denom = self.v_star - self.v_random;
        let normalized_return = if denom.abs() < 1e-12 {
            1.0
        } else {
            (mean(&v) - self.v_random) / denom
        };
        let success = success_probability(model, &policy, &self.goals, &self.horizons);
        let q_error = (0..ns)
            .map(|s| {
                let i = s * na + policy.action(s);
                (q[i] - self.q_star[i]).abs()
            })
            .sum::<f64>()
            / ns as f64;
        let score = TaskScore {
            normalized_return,
            success_rate: mean(&success),
            q_error: Some(q_error),
        };
        (score, policy)
    }

    /// How far `policy`'s actions fall below the best under `Q*`, weighted by its discounted
    /// occupancy from uniform starts.
    pub fn regret(&self, model: &TabularModel, policy: &Policy, gamma: f64) -> ModelRegret {
        let actions: Vec<usize> = (0..model.n_states).map(|s| policy.action(s)).collect();
        let time = occupancy(model, policy, gamma);
        ModelRegret::of(&self.q_star, &actions, model.n_actions, &time)
    }

    /// The largest value of `Q*`: the scale of the regret's gaps.
    pub fn value_max(&self) -> f64 {
        self.q_star
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::scoring::score;
    use crate::eval::tasks::{generate, SuiteSize};
    use crate::world::GridMap;

    #[test]
    fn it_agrees_with_the_evaluate_module_and_the_oracle_scores_one_with_no_q_error() {
        let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.2).unwrap();
        let model = world.model();
        let size = SuiteSize {
            goals: 3,
            weighted: 2,
            hazards: 2,
        };
        for task in generate(&world, size, 4) {
            let oracle = TaskOracle::new(&world, &model, &task, 0.95);
            let (best, _) = oracle.score(&model, &oracle.q_star, 0.95);
            assert!((best.normalized_return - 1.0).abs() < 1e-9);
            assert!(best.q_error.unwrap() < 1e-9, "{best:?}");
            // A poor Q table: prefer "stay" everywhere.
            let stay: Vec<f64> = (0..model.n_states * 5)
                .map(|i| if i % 5 == 0 { 1.0 } else { 0.0 })
                .collect();
            let (s, policy) = oracle.score(&model, &stay, 0.95);
            let reference = score(&world, &model, &policy, &task, 0.95, &oracle.horizons);
            assert!((s.normalized_return - reference.normalized_return).abs() < 1e-9);
            assert!((s.success_rate - reference.success_rate).abs() < 1e-12);
            assert!(
                s.normalized_return < 0.5 && s.q_error.unwrap() > 0.0,
                "{s:?}"
            );
            assert_eq!(oracle.regret(&model, &oracle.optimal, 0.95).worse_cells, 0);
            let regret = oracle.regret(&model, &policy, 0.95);
            assert!(
                regret.worse_cells > 0 && regret.worse_share > 0.0,
                "{regret:?}"
            );
            assert!(regret.largest_gap <= oracle.value_max() + 1e-12);
        }
    }
}
