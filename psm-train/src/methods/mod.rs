//! The methods, PSM and every baseline of the evaluation, by name and behind one interface:
//! learn from a reward-free dataset ([`Setting`]), then answer any reward with a Q table
//! ([`ZeroShot`]); the harness acts greedily on it and scores it against the oracle. Each
//! baseline learns from the same dataset and with the same representation size `k` as PSM.
//!
//! Every method has a `Config` of hyperparameters (serializable, so the chosen one is written in
//! the report) and a `tuning_grid()` of candidate configurations; the study gives every
//! method with hyperparameters the same number of candidates ([`TUNING_BUDGET`]) and picks one
//! on validation tasks.
//!
//! Methods: [`psm`] (PSM as the device runs it) and [`gpi`] (generalized policy improvement
//! over PSM's codebook); [`fb`] (forward–backward representations) and [`hilp`] (Hilbert
//! representations with successor features), both with a code-conditioned network trained by
//! manual gradients and Adam on the tabular statistics of the dataset; [`laplacian_sf`]
//! (Laplacian features with the uniform policy's successor features); [`uniform_sr`] (greedy on
//! the uniform policy's successor measure); [`model_based`] (value iteration on the empirical
//! model).
//!
//! In flow a dataset (from `data`) and, for PSM, the learners of `learn` and `infer`; out flow
//! Q tables for any reward, to `eval`.

pub mod fb;
pub mod gpi;
pub mod hilp;
pub mod laplacian_sf;
pub mod model_based;
pub mod psm;
pub mod uniform_sr;
mod zcond;

use crate::data::codebook::CodebookKind;
use crate::data::dataset::Dataset;
use crate::learn::training::Learner;
use crate::world::maps::GridMap;
use crate::world::model::Policy;
use serde::Serialize;
use std::error::Error;

/// Candidate configurations every method with hyperparameters gets (its tuning grid's length);
/// a method with nothing to tune has one.
pub const TUNING_BUDGET: usize = 4;

/// What every method learns from.
#[derive(Clone, Copy, Debug)]
pub struct Setting<'a> {
    /// The reward-free transitions (the same for every method).
    pub dataset: &'a Dataset,
    /// Representation size (PSM's basis dimension).
    pub k: usize,
    /// Discount factor; Q follows the oracle's convention (`(1-γ)`-normalized, reward on arrival).
    pub gamma: f64,
    /// Seed of the method's initialization and sampling.
    pub seed: u64,
}

/// A method after its reward-free phase: it turns any reward into a Q table without more data.
pub trait ZeroShot {
    /// `Q(s, a)` laid out `[s * n_actions + a]` for `reward[s]` (collected on arriving in `s`).
    fn q_values(&self, reward: &[f64]) -> Vec<f64>;

    /// Number of actions of the Q tables.
    fn n_actions(&self) -> usize;

    /// The greedy policy of [`ZeroShot::q_values`].
    fn policy(&self, reward: &[f64]) -> Policy {
        let q = self.q_values(reward);
        let na = self.n_actions();
        Policy::greedy(&q, q.len() / na, na)
    }
}

/// The methods compared, by their report names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// PSM: the int8 artifact and the psm-core solver, as the device runs them.
    Psm,
    /// Generalized policy improvement over PSM's learned codebook measures.
    Gpi,
    /// Forward–backward representations.
    Fb,
    /// Laplacian eigenvector features with the uniform policy's successor features.
    LaplacianSf,
    /// Hilbert (temporal-distance) representations with successor features.
    Hilp,
    /// Greedy on the uniform policy's successor measure.
    UniformSrGreedy,
    /// Value iteration on the empirical model.
    ModelBased,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 7] = [
        Method::Psm,
        Method::Gpi,
        Method::Fb,
        Method::LaplacianSf,
        Method::Hilp,
        Method::UniformSrGreedy,
        Method::ModelBased,
    ];

    /// The report name (`psm`, `gpi`, `fb`, `laplacian_sf`, `hilp`, `uniform_sr_greedy`, `model_based`).
    pub fn name(self) -> &'static str {
        match self {
            Method::Psm => "psm",
            Method::Gpi => "gpi",
            Method::Fb => "fb",
            Method::LaplacianSf => "laplacian_sf",
            Method::Hilp => "hilp",
            Method::UniformSrGreedy => "uniform_sr_greedy",
            Method::ModelBased => "model_based",
        }
    }

    /// One line on what the method is.
    pub fn description(self) -> &'static str {
        match self {
            Method::Psm => "PSM: int8 artifact, psm-core solver, greedy (as on the device)",
            Method::Gpi => "GPI: the best of PSM's learned code measures per (s, a), no LP",
            Method::Fb => "forward-backward representation (tabular B, code-conditioned F)",
            Method::Hilp => "Hilbert temporal-distance features + successor features of <dphi, z>",
            Method::LaplacianSf => {
                "Laplacian eigenvector features + uniform-policy successor features"
            }
            Method::UniformSrGreedy => "greedy on the uniform policy's successor measure",
            Method::ModelBased => "value iteration on the empirical model of the same data",
        }
    }

    /// The method of a report name.
    pub fn parse(name: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The tuning grid with `codebook` and `learner` in every candidate of the methods that
    /// have them (PSM and GPI, whose candidates are then those of `learner`); the other
    /// methods' grids are unchanged.
    pub fn tuning_grid_with(self, codebook: CodebookKind, learner: Learner) -> Vec<MethodConfig> {
        let grid = || {
            psm::tuning_grid_for(learner)
                .into_iter()
                .map(move |c| psm::Config { codebook, ..c })
        };
        match self {
            Method::Psm => grid().map(MethodConfig::Psm).collect(),
            Method::Gpi => grid().map(MethodConfig::Gpi).collect(),
            _ => self.tuning_grid(),
        }
    }

    /// The candidate configurations of the tuning protocol, the default first.
    pub fn tuning_grid(self) -> Vec<MethodConfig> {
        match self {
            Method::Psm => psm::tuning_grid()
                .into_iter()
                .map(MethodConfig::Psm)
                .collect(),
            Method::Gpi => gpi::tuning_grid()
                .into_iter()
                .map(MethodConfig::Gpi)
                .collect(),
            Method::Fb => fb::tuning_grid()
                .into_iter()
                .map(MethodConfig::Fb)
                .collect(),
            Method::Hilp => hilp::tuning_grid()
                .into_iter()
                .map(MethodConfig::Hilp)
                .collect(),
            Method::LaplacianSf => laplacian_sf::tuning_grid()
                .into_iter()
                .map(MethodConfig::LaplacianSf)
                .collect(),
            Method::UniformSrGreedy => uniform_sr::tuning_grid()
                .into_iter()
                .map(MethodConfig::UniformSrGreedy)
                .collect(),
            Method::ModelBased => model_based::tuning_grid()
                .into_iter()
                .map(MethodConfig::ModelBased)
                .collect(),
        }
    }
}

/// One method with one setting of its hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MethodConfig {
    /// PSM.
    Psm(psm::Config),
    /// GPI over PSM's codebook (PSM's configuration; the quantization is not used).
    Gpi(psm::Config),
    /// FB.
    Fb(fb::Config),
    /// HILP.
    Hilp(hilp::Config),
    /// Laplacian + SF.
    LaplacianSf(laplacian_sf::Config),
    /// Uniform-SR greedy.
    UniformSrGreedy(uniform_sr::Config),
    /// Model-based planning.
    ModelBased(model_based::Config),
}

impl MethodConfig {
    /// The method configured.
    pub fn method(&self) -> Method {
        match self {
            MethodConfig::Psm(_) => Method::Psm,
            MethodConfig::Gpi(_) => Method::Gpi,
            MethodConfig::Fb(_) => Method::Fb,
            MethodConfig::Hilp(_) => Method::Hilp,
            MethodConfig::LaplacianSf(_) => Method::LaplacianSf,
            MethodConfig::UniformSrGreedy(_) => Method::UniformSrGreedy,
            MethodConfig::ModelBased(_) => Method::ModelBased,
        }
    }

    /// Runs the method's reward-free phase on `setting`'s dataset, collected on `map`.
    pub fn train(
        &self,
        setting: &Setting<'_>,
        map: &GridMap,
    ) -> Result<Box<dyn ZeroShot>, Box<dyn Error>> {
        Ok(match self {
            MethodConfig::Psm(c) => Box::new(psm::train(setting, map, c)?),
            MethodConfig::Gpi(c) => Box::new(gpi::train(setting, c)?),
            MethodConfig::Fb(c) => Box::new(fb::train(setting, c)),
            MethodConfig::Hilp(c) => Box::new(hilp::train(setting, c)),
            MethodConfig::LaplacianSf(c) => Box::new(laplacian_sf::train(setting, c)),
            MethodConfig::UniformSrGreedy(c) => Box::new(uniform_sr::train(setting, c)),
            MethodConfig::ModelBased(c) => Box::new(model_based::train(setting, c)),
        })
    }
}

/// Helpers of the methods' unit tests.
#[cfg(test)]
pub(crate) mod testing {
    use super::ZeroShot;
    use crate::eval::scoring::{horizons, optimal_policy, score, ScoreSum, Scores};
    use crate::eval::tasks::{generate, SuiteSize};
    use crate::world::{GridMap, GridWorld};

    /// A builtin map without slip.
    pub fn world(name: &str) -> GridWorld {
        GridWorld::new(GridMap::builtin(name).unwrap(), 0.0).unwrap()
    }

    /// Mean scores of the greedy policies of `method` on a seeded suite of 10 goal, 5 weighted
    /// and 5 hazard tasks of `world`, against the optimum of the true model.
    pub fn suite_scores(world: &GridWorld, method: &dyn ZeroShot, gamma: f64) -> Scores {
        let size = SuiteSize {
            goals: 10,
            weighted: 5,
            hazards: 5,
        };
        suite_scores_of(world, method, gamma, size, 0)
    }

    /// Mean scores of the greedy policies of `method` on the suite `size` drawn with `seed`.
    pub fn suite_scores_of(
        world: &GridWorld,
        method: &dyn ZeroShot,
        gamma: f64,
        size: SuiteSize,
        seed: u64,
    ) -> Scores {
        let model = world.model();
        let mut sum = ScoreSum::default();
        for task in generate(world, size, seed) {
            let optimal = optimal_policy(&model, &task, gamma);
            let h = horizons(world, &optimal, &task);
            let policy = method.policy(&task.dense(model.n_states));
            sum.add(score(world, &model, &policy, &task, gamma, &h));
        }
        sum.mean()
    }

    /// Pearson correlation of `x` and `y`.
    pub fn correlation(x: &[f64], y: &[f64]) -> f64 {
        let n = x.len() as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let cov: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
        let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
        let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
        cov / (vx * vy).sqrt()
    }

    /// `‖x − y‖ / ‖y‖`.
    pub fn relative_error(x: &[f64], y: &[f64]) -> f64 {
        let d: f64 = x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum();
        let n: f64 = y.iter().map(|b| b * b).sum();
        (d / n).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_grids_respect_the_budget() {
        for m in Method::ALL {
            assert_eq!(Method::parse(m.name()), Some(m));
            let grid = m.tuning_grid();
            assert!(!grid.is_empty() && grid.len() <= TUNING_BUDGET, "{m:?}");
            assert!(grid.iter().all(|c| c.method() == m));
        }
        assert_eq!(Method::parse("nope"), None);
        // The default comes first and no candidate is tried twice.
        let defaults = [
            MethodConfig::Psm(psm::Config::default()),
            MethodConfig::Gpi(psm::Config::default()),
            MethodConfig::Fb(fb::Config::default()),
            MethodConfig::LaplacianSf(laplacian_sf::Config::default()),
            MethodConfig::Hilp(hilp::Config::default()),
            MethodConfig::UniformSrGreedy(uniform_sr::Config::default()),
            MethodConfig::ModelBased(model_based::Config::default()),
        ];
        for (m, default) in Method::ALL.into_iter().zip(defaults) {
            let grid = m.tuning_grid();
            assert_eq!(grid[0], default, "{m:?}");
            for (i, x) in grid.iter().enumerate() {
                assert!(grid[i + 1..].iter().all(|y| y != x), "duplicate {x:?}");
            }
        }
        // Every method that has something to tune gets the whole budget.
        for m in [
            Method::Psm,
            Method::Gpi,
            Method::Fb,
            Method::LaplacianSf,
            Method::Hilp,
        ] {
            assert_eq!(m.tuning_grid().len(), TUNING_BUDGET, "{m:?}");
        }
    }
}
