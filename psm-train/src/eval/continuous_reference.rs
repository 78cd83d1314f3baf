//! The reference controller of the continuous plants: value iteration on a fine discretization
//! of the true dynamics.
//!
//! Each axis of the plant's cell grid is refined `factor` times; the transition model of every
//! `(fine cell, action)` is estimated by simulating one tick from `samples` states drawn
//! uniformly in the cell. The greedy policy of value iteration on that model acts on the fine
//! cell of the true state. It is the best controller available here, not an exact optimum: the
//! normalized return of a method can exceed 1 where the fine model's aggregation errs.

use crate::eval::continuous_tasks::ContinuousTask;
use crate::eval::oracle::sparse_value_iteration;
use crate::world::ContinuousEnv;
use firmware_sim::hal::Actuator;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Tolerance of the reference's value iteration.
const TOL: f64 = 1e-9;

/// Settings of the reference.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ReferenceConfig {
    /// Refinement of each axis of the cell grid.
    pub factor: u16,
    /// Simulated ticks per `(fine cell, action)`.
    pub samples: usize,
    /// Seed of the sampled states and the plant's noise.
    pub seed: u64,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig {
            factor: 3,
            samples: 24,
            seed: 0,
        }
    }
}

/// The fine model of a plant, ready to plan any task.
pub struct Reference<E> {
    /// The plant on the fine cells.
    pub fine: E,
    rows: Vec<Vec<(usize, f64)>>,
}

impl<E: ContinuousEnv> Reference<E> {
    /// Estimates the fine model of `env`.
    pub fn build(env: &E, config: &ReferenceConfig) -> Reference<E> {
        let fine = env.refined(config.factor.max(1));
        let (ns, na) = (fine.n_cells(), fine.n_actions());
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut rows = Vec::with_capacity(ns * na);
        let mut plant = fine.plant(fine.home(), config.seed ^ 0xF1E, 0.0);
        for cell in 0..ns {
            for a in 0..na {
                let mut next: Vec<usize> = (0..config.samples.max(1))
                    .map(|_| {
                        E::reset(&mut plant, fine.random_in_cell(cell, &mut rng));
                        plant.apply(a);
                        fine.cell(&E::state_of(&plant)).unwrap_or(cell)
                    })
                    .collect();
                next.sort_unstable();
                let each = 1.0 / next.len() as f64;
                let mut row: Vec<(usize, f64)> = Vec::new();
                for s2 in next {
                    match row.last_mut() {
                        Some(last) if last.0 == s2 => last.1 += each,
                        _ => row.push((s2, each)),
                    }
                }
                rows.push(row);
            }
        }
        drop(plant);
        Reference { fine, rows }
    }

    /// The greedy action of every fine cell for `task`.
    pub fn plan(&self, task: &ContinuousTask, gamma: f64) -> Vec<usize> {
        let reward = task.cell_reward(&self.fine);
        let na = self.fine.n_actions();
        let (q, _) = sparse_value_iteration(&self.rows, na, &reward, gamma, TOL);
        let policy = crate::world::model::Policy::greedy(&q, reward.len(), na);
        (0..reward.len()).map(|s| policy.action(s)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::continuous_rollout::{evaluate_cells, evaluate_random, starts, Runs};
    use crate::eval::continuous_tasks::pointmass_tasks;
    use crate::world::PointMassEnv;

    #[test]
    fn the_reference_reaches_point_mass_goals_from_anywhere() {
        let env = PointMassEnv::standard();
        let reference = Reference::build(&env, &ReferenceConfig::default());
        let from = starts(&env, 40, 1);
        let runs = Runs {
            starts: &from,
            seed: 0,
            sensor_noise: 0.0,
        };
        for task in pointmass_tasks(&env, 3, 0, 2) {
            let actions = reference.plan(&task, 0.95);
            let (best, _) = evaluate_cells(&env, &reference.fine, &task, 0.95, &runs, &actions);
            let random = evaluate_random(&env, &task, 0.95, &runs);
            assert!(best.success_rate >= 0.95, "{best:?}");
            assert!(
                best.mean_return > random.mean_return + 0.1,
                "{best:?} {random:?}"
            );
        }
    }
}
