//! Uniform-SR greedy: greedy on the successor measure of the uniform random policy on the
//! empirical model, one step of policy improvement with no learning beyond that one policy.

use super::{Setting, ZeroShot};
use crate::eval::oracle::successor_measure;
use crate::world::model::{Policy, TabularModel};
use serde::{Deserialize, Serialize};

/// Hyperparameters of uniform-SR greedy: none.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Config {}

/// The candidates tuned over: nothing to tune, so one.
pub fn tuning_grid() -> Vec<Config> {
    vec![Config::default()]
}

/// The uniform policy's state successor measure, `m[(s·nA + a)·nS + s⁺]`.
#[derive(Clone, Debug)]
pub struct UniformSr {
    n_states: usize,
    n_actions: usize,
    measure: Vec<f64>,
}

/// Computes the uniform policy's successor measure on the dataset's empirical model.
pub fn train(setting: &Setting<'_>, _config: &Config) -> UniformSr {
    let model = TabularModel::from_dataset(setting.dataset);
    let (ns, na) = (model.n_states, model.n_actions);
    UniformSr {
        n_states: ns,
        n_actions: na,
        measure: successor_measure(&model, &Policy::uniform(ns, na), setting.gamma),
    }
}

impl ZeroShot for UniformSr {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        self.measure
            .chunks_exact(self.n_states)
            .map(|row| row.iter().zip(reward).map(|(m, r)| m * r).sum())
            .collect()
    }

    fn n_actions(&self) -> usize {
        self.n_actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::eval::oracle::q_values;
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn its_q_is_the_uniform_policys_q_and_it_steps_toward_a_nearby_goal() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap();
        let data = Dataset::enumerate(&world);
        let setting = Setting {
            dataset: &data,
            k: 8,
            gamma: 0.95,
            seed: 0,
        };
        let usr = train(&setting, &Config::default());
        let mut reward = vec![0.0; 64];
        reward[27] = 1.0;
        let q = usr.q_values(&reward);
        let exact = q_values(&world.model(), &Policy::uniform(64, 5), &reward, 0.95);
        let err = q.iter().zip(&exact).map(|(a, b)| (a - b).abs());
        assert!(err.fold(0.0, f64::max) < 1e-10);
        // Every cell next to the goal (27 = row 3, col 3) moves into it.
        let policy = usr.policy(&reward);
        for s in [19, 26, 28, 35] {
            assert_eq!(world.next_state(s, policy.action(s)), 27, "from {s}");
        }
    }
}
