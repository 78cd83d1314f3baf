//! Model-based planning: value iteration on the empirical model of the dataset, what an engineer
//! would pick when the model can be stored and planned on.

use super::{Setting, ZeroShot};
use crate::eval::oracle::value_iteration;
use crate::world::model::TabularModel;
use serde::{Deserialize, Serialize};

/// Hyperparameters of model-based planning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Sup-norm tolerance of value iteration.
    pub tolerance: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config { tolerance: 1e-10 }
    }
}

/// The candidates tuned over: planning has nothing to tune, so one.
pub fn tuning_grid() -> Vec<Config> {
    vec![Config::default()]
}

/// The empirical model (unvisited pairs loop on themselves) and the planning tolerance.
#[derive(Clone, Debug)]
pub struct ModelBased {
    model: TabularModel,
    gamma: f64,
    tolerance: f64,
}

/// Estimates the empirical model of the setting's dataset.
pub fn train(setting: &Setting<'_>, config: &Config) -> ModelBased {
    ModelBased {
        model: TabularModel::from_dataset(setting.dataset),
        gamma: setting.gamma,
        tolerance: config.tolerance,
    }
}

impl ZeroShot for ModelBased {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        value_iteration(&self.model, reward, self.gamma, self.tolerance).0
    }

    fn n_actions(&self) -> usize {
        self.model.n_actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::eval::scoring::{horizons, optimal_policy, score};
    use crate::eval::tasks::{generate, SuiteSize};
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn on_the_enumerated_dataset_it_is_the_oracle() {
        for slip in [0.0, 0.2] {
            let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), slip).unwrap();
            let data = Dataset::enumerate(&world);
            let setting = Setting {
                dataset: &data,
                k: 32,
                gamma: 0.95,
                seed: 0,
            };
            let planner = train(&setting, &Config::default());
            let model = world.model();
            let size = SuiteSize {
                goals: 4,
                weighted: 2,
                hazards: 2,
            };
            for task in generate(&world, size, 1) {
                let optimal = optimal_policy(&model, &task, 0.95);
                let h = horizons(&world, &optimal, &task);
                let policy = planner.policy(&task.dense(world.n_states()));
                let s = score(&world, &model, &policy, &task, 0.95, &h);
                assert!(
                    (s.normalized_return - 1.0).abs() < 1e-9,
                    "{slip} {task:?}: {s:?}"
                );
                let q = planner.q_values(&task.dense(world.n_states()));
                let (q_star, _) = value_iteration(&model, &task.dense(68), 0.95, 1e-12);
                let err = q.iter().zip(&q_star).map(|(a, b)| (a - b).abs());
                assert!(err.fold(0.0, f64::max) < 1e-8);
            }
        }
    }

    #[test]
    fn unvisited_pairs_make_it_plan_around_holes_in_the_data() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap();
        let data = Dataset::random_walks(&world, 300, 30, 4).unwrap();
        let setting = Setting {
            dataset: &data,
            k: 32,
            gamma: 0.95,
            seed: 0,
        };
        let planner = train(&setting, &Config::default());
        let q = planner.q_values(&vec![1.0; 64]);
        // A constant reward: every action of the empirical model is worth exactly 1.
        assert!(q.iter().all(|v| (v - 1.0).abs() < 1e-8));
        assert!(data.coverage() < 0.9, "coverage {}", data.coverage());
    }
}
