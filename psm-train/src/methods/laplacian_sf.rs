//! Laplacian features with successor features: the `k` smoothest eigenvectors of the graph
//! Laplacian of the dataset's transitions as state features `φ(s)`, the uniform policy's
//! successor features `ψ(s,a) = Σ_{s⁺} m(s,a,s⁺) φ(s⁺)` on the empirical model, reward weights
//! by least squares `r ≈ φw`, and `Q = ψw`.
//!
//! With `k` at least the number of states the features span every reward, the fit is exact and
//! `Q = ψw = M r` is uniform-SR greedy's Q: the point mass (30 cells) at the study's `k = 32` is
//! such a case, so there the two methods act alike in every cell and score the same.

use super::{Setting, ZeroShot};
use crate::data::dataset::Dataset;
use crate::eval::oracle::successor_measure;
use crate::world::model::{Policy, TabularModel};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

/// Ridge of the reward regression, relative to the mean diagonal of its Gram matrix.
const RIDGE: f64 = 1e-9;

/// Which graph Laplacian the features come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Laplacian {
    /// `L = D − W`.
    Combinatorial,
    /// `L = I − D^{-1/2} W D^{-1/2}`.
    Normalized,
}

/// How the states are weighted in the reward regression.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// Every state alike.
    Uniform,
    /// By the dataset's state distribution `ρ(s)` (the states it starts transitions from).
    Data,
}

/// Hyperparameters of Laplacian + SF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// The Laplacian.
    pub laplacian: Laplacian,
    /// The regression weighting.
    pub weighting: Weighting,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            laplacian: Laplacian::Normalized,
            weighting: Weighting::Uniform,
        }
    }
}

/// Both Laplacians with both weightings.
pub fn tuning_grid() -> Vec<Config> {
    let mut grid = vec![Config::default()];
    for laplacian in [Laplacian::Normalized, Laplacian::Combinatorial] {
        for weighting in [Weighting::Uniform, Weighting::Data] {
            let c = Config {
                laplacian,
                weighting,
            };
            if !grid.contains(&c) {
                grid.push(c);
            }
        }
    }
    grid
}

/// The learned features: `φ` (`nS × k`), `ψ` (`nS·nA × k`) and the regression weights.
#[derive(Clone, Debug)]
pub struct LaplacianSf {
    n_actions: usize,
    phi: Mat<f64>,
    psi: Mat<f64>,
    weights: Vec<f64>,
}

/// The symmetrized transition graph of a dataset, without self-loops.
fn adjacency(dataset: &Dataset) -> Mat<f64> {
    let ns = dataset.n_states;
    let mut w = Mat::<f64>::zeros(ns, ns);
    for (s, _, s2, weight) in dataset.valid_transitions() {
        if s != s2 {
            w[(s, s2)] += weight;
            w[(s2, s)] += weight;
        }
    }
    w
}

/// The `k` eigenvectors of the Laplacian with the smallest eigenvalues, as columns (`nS × k`;
/// `k` is capped at `nS`).
pub fn laplacian_features(dataset: &Dataset, k: usize, laplacian: Laplacian) -> Mat<f64> {
    let ns = dataset.n_states;
    let w = adjacency(dataset);
    let degree: Vec<f64> = (0..ns).map(|i| (0..ns).map(|j| w[(i, j)]).sum()).collect();
    let l = match laplacian {
        Laplacian::Combinatorial => Mat::from_fn(ns, ns, |i, j| {
            if i == j {
                degree[i] - w[(i, j)]
            } else {
                -w[(i, j)]
            }
        }),
        Laplacian::Normalized => {
            let inv_sqrt: Vec<f64> = degree
                .iter()
                .map(|&d| if d > 0.0 { 1.0 / d.sqrt() } else { 0.0 })
                .collect();
            Mat::from_fn(ns, ns, |i, j| {
                let id = if i == j { 1.0 } else { 0.0 };
                id - inv_sqrt[i] * w[(i, j)] * inv_sqrt[j]
            })
        }
    };
    let k = k.min(ns);
    match l.self_adjoint_eigen(Side::Lower) {
        Ok(evd) => evd.U().subcols(0, k).to_owned(),
        // The eigensolver did not converge: fall back to the identity's first columns.
        Err(_) => Mat::from_fn(ns, k, |i, j| if i == j { 1.0 } else { 0.0 }),
    }
}

/// Learns the features and successor features from the setting's dataset.
pub fn train(setting: &Setting<'_>, config: &Config) -> LaplacianSf {
    let data = setting.dataset;
    let (ns, na) = (data.n_states, data.n_actions);
    let phi = laplacian_features(data, setting.k, config.laplacian);
    let model = TabularModel::from_dataset(data);
    let m = successor_measure(&model, &Policy::uniform(ns, na), setting.gamma);
    let m = Mat::from_fn(ns * na, ns, |i, j| m[i * ns + j]);
    let psi = &m * &phi;
    let weights = match config.weighting {
        Weighting::Uniform => vec![1.0; ns],
        Weighting::Data => state_distribution(data),
    };
    LaplacianSf {
        n_actions: na,
        phi,
        psi,
        weights,
    }
}

/// `ρ(s)`: the share of the dataset's weight on transitions leaving `s`, floored at a small
/// positive value so the regression stays defined on unvisited states.
fn state_distribution(data: &Dataset) -> Vec<f64> {
    let ns = data.n_states;
    let mut rho = vec![0.0; ns];
    for (s, _, _, weight) in data.valid_transitions() {
        rho[s] += weight;
    }
    let total: f64 = rho.iter().sum();
    let floor = 1e-3 / ns as f64;
    rho.iter()
        .map(|&r| (if total > 0.0 { r / total } else { 0.0 }).max(floor))
        .collect()
}

impl LaplacianSf {
    /// The least-squares reward weights `argmin_w Σ_s ρ(s) (φ(s)ᵀw − r(s))²` (ridge-stabilized).
    pub fn reward_weights(&self, reward: &[f64]) -> Vec<f64> {
        let (ns, k) = (self.phi.nrows(), self.phi.ncols());
        let mut gram = Mat::from_fn(k, k, |i, j| {
            (0..ns)
                .map(|s| self.weights[s] * self.phi[(s, i)] * self.phi[(s, j)])
                .sum::<f64>()
        });
        let scale = (0..k).map(|i| gram[(i, i)]).sum::<f64>() / k.max(1) as f64;
        for i in 0..k {
            gram[(i, i)] += RIDGE * scale.max(f64::MIN_POSITIVE);
        }
        let rhs = Mat::from_fn(k, 1, |i, _| {
            (0..ns)
                .map(|s| self.weights[s] * self.phi[(s, i)] * reward[s])
                .sum::<f64>()
        });
        let x = gram
            .llt(Side::Lower)
            .map_or_else(|_| gram.partial_piv_lu().solve(&rhs), |llt| llt.solve(&rhs));
        (0..k).map(|i| x[(i, 0)]).collect()
    }
}

impl ZeroShot for LaplacianSf {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        let w = self.reward_weights(reward);
        (0..self.psi.nrows())
            .map(|i| (0..w.len()).map(|j| self.psi[(i, j)] * w[j]).sum())
            .collect()
    }

    fn n_actions(&self) -> usize {
        self.n_actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::explore::{explore, ExploreConfig};
    use crate::eval::continuous_tasks::pointmass_tasks;
    use crate::eval::study::continuous::{DATA_SEED, TASK_SEED};
    use crate::eval::tasks::SuiteSize;
    use crate::methods::testing::suite_scores_of;
    use crate::methods::uniform_sr;
    use crate::world::{ContinuousEnv, PointMassEnv};
    use crate::world::{GridMap, GridWorld};

    fn setting(data: &Dataset, k: usize) -> Setting<'_> {
        Setting {
            dataset: data,
            k,
            gamma: 0.95,
            seed: 0,
        }
    }

    #[test]
    fn the_smoothest_features_are_orthonormal_and_the_first_is_constant_on_a_connected_graph() {
        let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.0).unwrap();
        let data = Dataset::enumerate(&world);
        let phi = laplacian_features(&data, 8, Laplacian::Combinatorial);
        assert_eq!((phi.nrows(), phi.ncols()), (68, 8));
        let gram = phi.transpose() * &phi;
        for i in 0..8 {
            for j in 0..8 {
                let id = if i == j { 1.0 } else { 0.0 };
                assert!((gram[(i, j)] - id).abs() < 1e-10);
            }
        }
        let first: Vec<f64> = (0..68).map(|s| phi[(s, 0)]).collect();
        let spread = first
            .iter()
            .fold(0.0f64, |m, v| m.max((v - first[0]).abs()));
        assert!(spread < 1e-10, "first eigenvector not constant: {spread}");
        // Four rooms: the second eigenvector separates rooms, so it changes sign.
        assert!((0..68).any(|s| phi[(s, 1)] > 0.05) && (0..68).any(|s| phi[(s, 1)] < -0.05));
    }

    #[test]
    fn with_a_complete_basis_it_is_uniform_sr_greedy() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.2).unwrap();
        let data = Dataset::random_walks(&world, 4000, 40, 2).unwrap();
        let usr = uniform_sr::train(&setting(&data, 64), &uniform_sr::Config::default());
        for config in tuning_grid() {
            let lap = train(&setting(&data, 64), &config);
            let mut reward = vec![0.0; 64];
            reward[5] = 1.0;
            reward[40] = -0.5;
            let (a, b) = (lap.q_values(&reward), usr.q_values(&reward));
            let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs());
            assert!(err.fold(0.0, f64::max) < 1e-8, "{config:?}");
        }
    }

    #[test]
    fn on_the_point_mass_at_k_32_it_is_uniform_sr_greedy_because_k_exceeds_the_30_cells() {
        // The continuous study's point-mass data and tasks of seed 0: 30 cells, so `k = 32` is
        // capped at a complete basis of 30 eigenvectors, the reward fit is exact (residual
        // 1e-9, the ridge) and Q matches uniform-SR's to 5e-10 (max |Q| 0.53); the greedy
        // actions agree in all 270 cells of the 9 tasks. With 16 features the fit leaves
        // residuals of 0.7 and 82 of the 270 greedy actions differ.
        let env = PointMassEnv::standard();
        let data = explore(&env, &ExploreConfig::novelty(20_000, DATA_SEED));
        let tasks = pointmass_tasks(&env, 6, 3, TASK_SEED);
        let rewards: Vec<Vec<f64>> = tasks.iter().map(|t| t.cell_reward(&env)).collect();
        let usr = uniform_sr::train(&setting(&data, 32), &uniform_sr::Config::default());
        let disagreements = |k: usize| {
            let lap = train(&setting(&data, k), &Config::default());
            let (mut cells, mut err) = (0, 0.0f64);
            for reward in &rewards {
                let (a, b) = (lap.q_values(reward), usr.q_values(reward));
                err = a.iter().zip(&b).fold(err, |m, (x, y)| m.max((x - y).abs()));
                let (pa, pb) = (lap.policy(reward), usr.policy(reward));
                cells += (0..env.n_cells())
                    .filter(|&s| pa.action(s) != pb.action(s))
                    .count();
            }
            (lap.phi.ncols(), cells, err)
        };
        assert_eq!(env.n_cells(), 30);
        let (features, cells, err) = disagreements(32);
        assert_eq!((features, cells), (30, 0), "max Q difference {err}");
        assert!(err < 1e-8, "{err}");
        let (features, cells, err) = disagreements(16);
        assert_eq!(features, 16);
        assert!(
            cells > 40 && err > 0.05,
            "{cells} cells, max Q difference {err}"
        );
    }

    #[test]
    fn more_smooth_features_reach_more_goals_on_open8() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap();
        let data = Dataset::enumerate(&world);
        let size = SuiteSize {
            goals: 12,
            weighted: 0,
            hazards: 0,
        };
        let mut by_k = Vec::new();
        for k in [8, 32] {
            let lap = train(&setting(&data, k), &Config::default());
            let scores = suite_scores_of(&world, &lap, 0.95, size, 3);
            by_k.push(scores.normalized_return);
        }
        // A goal is a spike the smooth features blur: the fit, and with it the policy, gets
        // better with more features (measured 0.17 at k = 8, 0.72 at k = 32 on 30 tasks).
        assert!(by_k[1] > 0.6, "{by_k:?}");
        assert!(by_k[1] > by_k[0] + 0.3, "{by_k:?}");
    }
}
