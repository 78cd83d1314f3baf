//! PSM as an entry of the evaluation: a basis learned from the dataset (TD, or the closed-form
//! fit on the empirical model for the ablation), exported to the int8 artifact and solved by the
//! `psm-core` solver exactly as the device runs it; or, for the quantization ablation, kept at
//! f64 / int16 precision and solved exactly on the host.

use super::{Setting, ZeroShot};
use crate::artifact::export::{export, RowEncoding, RADIUS_MARGIN};
use crate::data::adversarial::build_codebook;
use crate::data::codebook::{CodebookKind, CodebookSpec};
use crate::infer::device;
use crate::infer::exact::{WarmStart, WeightProblem};
use crate::learn::basis::Basis;
use crate::learn::td::TdConfig;
use crate::learn::training::{fit, Learner};
use crate::world::maps::GridMap;
use faer::Mat;
use psm_core::{q_value, Artifact, Reward, SolverConfig, MAX_SPARSE_REWARDS};
use serde::{Deserialize, Serialize};
use std::error::Error;

/// The precision of `φ` the policy is computed from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantization {
    /// The int8 artifact and the device solver.
    Int8,
    /// `φ` rounded to int16 per row, solved exactly on the host.
    Int16,
    /// `φ` unrounded (the learner's f64), solved exactly on the host.
    F64,
}

impl Quantization {
    /// The name used in reports: `int8`, `int16` or `f64`.
    pub fn name(self) -> &'static str {
        match self {
            Quantization::Int8 => "int8",
            Quantization::Int16 => "int16",
            Quantization::F64 => "f64",
        }
    }
}

/// Hyperparameters of PSM.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Codes (deterministic policies) in the codebook, at most.
    pub codes: usize,
    /// Which policies the codes are.
    pub codebook: CodebookKind,
    /// TD steps.
    pub steps: usize,
    /// TD step size (fraction of the Gauss-Newton step).
    pub lr: f64,
    /// How the basis is fitted.
    pub learner: Learner,
    /// Weight `β` of the action deviations in the closed-form fit (TD does not use it).
    #[serde(default = "crate::learn::td::default_advantage_weight")]
    pub advantage_weight: f64,
    /// Precision of the basis at inference.
    pub quantization: Quantization,
    /// How the int8 artifact stores each row's scale and offset.
    #[serde(default)]
    pub encoding: RowEncoding,
}

impl Default for Config {
    fn default() -> Self {
        let td = TdConfig::default();
        Config {
            codes: 256,
            codebook: CodebookKind::DEFAULT,
            steps: td.steps,
            lr: td.lr,
            learner: Learner::DEFAULT,
            advantage_weight: td.advantage_weight,
            quantization: Quantization::Int8,
            encoding: RowEncoding::default(),
        }
    }
}

/// The candidates of the default learner: [`tuning_grid_for`] of [`Learner::DEFAULT`].
pub fn tuning_grid() -> Vec<Config> {
    tuning_grid_for(Learner::DEFAULT)
}

/// The default (with `learner`) first, then three variations of what `learner` has: for the
/// closed form the advantage weight `β` at 1 (the Frobenius fit), 10 and 100; for TD twice the
/// codes, twice the steps and a smaller step size.
pub fn tuning_grid_for(learner: Learner) -> Vec<Config> {
    let d = Config {
        learner,
        ..Config::default()
    };
    match learner {
        Learner::ClosedForm => std::iter::once(d.advantage_weight)
            .chain([1.0, 10.0, 100.0])
            .map(|advantage_weight| Config {
                advantage_weight,
                ..d.clone()
            })
            .collect(),
        Learner::Td => vec![
            d.clone(),
            Config {
                codes: 2 * d.codes,
                ..d.clone()
            },
            Config {
                steps: 2 * d.steps,
                ..d.clone()
            },
            Config {
                lr: 0.4,
                ..d.clone()
            },
        ],
    }
}

/// A trained PSM basis, ready to answer rewards.
#[derive(Clone, Debug)]
pub enum Psm {
    /// The int8 artifact, solved by the device solver.
    Device {
        /// The artifact bytes.
        artifact: Vec<u8>,
    },
    /// A basis at f64 or int16 precision with its ball radius, solved exactly.
    Host {
        /// The (rounded) basis.
        basis: Basis,
        /// Ball radius of the reward-weight problem.
        radius: f64,
        /// The rows active at the last reward's optimum, where the next solve starts.
        start: WarmStart,
    },
}

/// Learns the orthonormalized basis from the setting's dataset: the configured codebook, then
/// its learner; GPI uses the same basis and code weights.
pub fn learn(setting: &Setting<'_>, config: &Config) -> Result<Basis, Box<dyn Error>> {
    let data = setting.dataset;
    data.validate()?;
    let td_config = TdConfig {
        k: setting.k,
        gamma: setting.gamma,
        steps: config.steps,
        lr: config.lr,
        seed: setting.seed,
        advantage_weight: config.advantage_weight,
        ..TdConfig::default()
    };
    let spec = CodebookSpec::new(config.codebook, config.codes);
    let codebook = build_codebook(&spec, data, config.learner, &td_config)?;
    let (basis, _) = fit(data, &codebook, config.learner, &td_config, |_, _| {})?;
    Ok(basis)
}

/// Learns the basis from the setting's dataset (collected on `map`) and prepares it at the
/// configured precision.
pub fn train(setting: &Setting<'_>, map: &GridMap, config: &Config) -> Result<Psm, Box<dyn Error>> {
    prepare(
        learn(setting, config)?,
        map,
        config.quantization,
        config.encoding,
    )
}

/// A learned basis of `map` at `quantization`: exported to the artifact, or rounded (int16) or
/// kept (f64) for the host's exact solve.
pub fn prepare(
    mut basis: Basis,
    map: &GridMap,
    quantization: Quantization,
    encoding: RowEncoding,
) -> Result<Psm, Box<dyn Error>> {
    Ok(match quantization {
        Quantization::Int8 => Psm::Device {
            artifact: export(&basis, map, encoding)?,
        },
        Quantization::Int16 | Quantization::F64 => {
            let radius = RADIUS_MARGIN * basis.max_code_norm();
            if quantization == Quantization::Int16 {
                basis.phi = round_rows_int16(&basis.phi);
            }
            Psm::Host {
                basis,
                radius,
                start: WarmStart::default(),
            }
        }
    })
}

/// `φ` rounded to symmetric int16 with one scale per row, and back.
pub fn round_rows_int16(phi: &Mat<f64>) -> Mat<f64> {
    let scales: Vec<f64> = (0..phi.nrows())
        .map(|i| {
            (0..phi.ncols())
                .map(|j| phi[(i, j)].abs())
                .fold(0.0, f64::max)
                / 32767.0
        })
        .collect();
    Mat::from_fn(phi.nrows(), phi.ncols(), |i, j| {
        if scales[i] > 0.0 {
            (phi[(i, j)] / scales[i]).round().clamp(-32767.0, 32767.0) * scales[i]
        } else {
            0.0
        }
    })
}

impl ZeroShot for Psm {
    /// # Panics
    /// If the core rejects the reward or the artifact (the study only passes valid ones).
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        match self {
            Psm::Device { artifact } => {
                let artifact = Artifact::decode(artifact).expect("the exported artifact decodes");
                let (ns, na) = (artifact.n_states(), artifact.n_actions());
                let dense: Vec<f32> = reward.iter().map(|&r| r as f32).collect();
                let sparse: Vec<(u16, f32)> = dense
                    .iter()
                    .enumerate()
                    .filter(|e| *e.1 != 0.0)
                    .map(|(s, &r)| (s as u16, r))
                    .collect();
                let reward = if sparse.len() > MAX_SPARSE_REWARDS {
                    Reward::Dense(&dense)
                } else {
                    Reward::Sparse(&sparse)
                };
                let solve = device::solve_reward(&artifact, &reward, &SolverConfig::DEFAULT)
                    .expect("the core solves a valid reward");
                (0..ns * na)
                    .map(|i| {
                        f64::from(
                            q_value(&artifact, &solve.w, &reward, i / na, i % na).unwrap_or(0.0),
                        )
                    })
                    .collect()
            }
            Psm::Host {
                basis,
                radius,
                start,
            } => {
                let problem = WeightProblem::new(basis, reward, *radius);
                let w = start
                    .solve(&problem)
                    .map_or_else(|_| vec![0.0; basis.k], |s| s.w);
                basis.q_values(&w, reward)
            }
        }
    }

    fn n_actions(&self) -> usize {
        match self {
            Psm::Device { artifact } => Artifact::decode(artifact).map_or(0, |a| a.n_actions()),
            Psm::Host { basis, .. } => basis.n_actions,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::eval::tasks::SuiteSize;
    use crate::methods::testing::suite_scores_of;
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn int16_rounding_is_within_half_a_step_of_each_rows_scale() {
        let phi = Mat::from_fn(7, 5, |i, j| {
            ((i * 5 + j) as f64 * 0.37).sin() * (i + 1) as f64
        });
        let r = round_rows_int16(&phi);
        for i in 0..7 {
            let max = (0..5).map(|j| phi[(i, j)].abs()).fold(0.0, f64::max);
            for j in 0..5 {
                assert!((r[(i, j)] - phi[(i, j)]).abs() <= 0.5 * max / 32767.0 + 1e-15);
            }
        }
    }

    #[test]
    fn the_device_and_the_exact_f32_solve_reach_goals_on_open8_alike() {
        let map = GridMap::builtin("open8").unwrap();
        let world = GridWorld::new(map.clone(), 0.0).unwrap();
        let data = Dataset::enumerate(&world);
        let setting = Setting {
            dataset: &data,
            k: 16,
            gamma: 0.95,
            seed: 1,
        };
        let size = SuiteSize {
            goals: 6,
            weighted: 2,
            hazards: 2,
        };
        let mut means = Vec::new();
        for quantization in [Quantization::Int8, Quantization::F64] {
            let config = Config {
                codes: 64,
                learner: Learner::ClosedForm,
                quantization,
                ..Config::default()
            };
            let psm = train(&setting, &map, &config).unwrap();
            assert_eq!(psm.n_actions(), 5);
            means.push(suite_scores_of(&world, &psm, 0.95, size, 5).normalized_return);
        }
        assert!(means.iter().all(|&m| m > 0.8), "{means:?}");
        assert!((means[0] - means[1]).abs() < 0.05, "{means:?}");
    }
}
