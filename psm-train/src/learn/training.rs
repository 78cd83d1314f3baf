//! Training from any dataset (`psm train`): the basis fitted by the chosen [`Learner`] (TD, or
//! the closed form on the empirical model), orthonormalization, int8 export, and a report with
//! the loss curve and the fit to held-out policies. [`fit`] is the one place a basis is fitted.
//!
//! [`train`] is the one training entry: `psm train`, `psm export`, the demo
//! ([`demo::train`](crate::eval::demo::train), on a world's enumerated dataset) and the tests
//! all go through it.

use crate::artifact::export::{export, RowEncoding};
use crate::data::adversarial::build_codebook;
use crate::data::codebook::{Codebook, CodebookInfo, CodebookKind, CodebookSpec};
use crate::data::dataset::{Dataset, DatasetSource};
use crate::learn::basis::Basis;
use crate::learn::closed_form::{closed_form_basis, code_measures};
use crate::learn::td::{self, TdConfig, TdReport};
use crate::world::maps::GridMap;
use crate::world::model::TabularModel;
use serde::{Deserialize, Serialize};
use std::error::Error;

/// Mixed into the seed of the held-out codes, so that they are drawn apart from the training codes.
const HELD_OUT_SEED: u64 = 0x4E1D_0C0D;

/// How the basis is fitted to the codebook's policies, from the reward-free transitions alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Learner {
    /// Temporal differences on the measures of the transitions (the paper's algorithm).
    Td,
    /// The best rank-`k` fit of the codes' exact measures on the dataset's empirical model, with
    /// their action deviations weighted by [`TdConfig::advantage_weight`] (tabular data only;
    /// at full rank the measures TD would reach with an exact fit).
    ClosedForm,
}

impl Learner {
    /// The learner `psm demo`, `psm train` and the study use unless told otherwise: the closed
    /// form, which on goal codes gives the basis the LP needs where TD does not (README).
    pub const DEFAULT: Learner = Learner::ClosedForm;

    /// One line for logs: the learner and, for TD, its final loss (the closed form has none).
    pub fn describe(self, final_loss: f64) -> String {
        match self {
            Learner::Td => format!("learner=td, final TD loss {final_loss:.3e}"),
            Learner::ClosedForm => {
                "learner=closed_form (best advantage-weighted rank-k fit of the codes' measures \
                 on the data's model)"
                    .to_string()
            }
        }
    }

    /// The name used in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Learner::Td => "td",
            Learner::ClosedForm => "closed_form",
        }
    }
}

/// Fits the basis of `codebook` to `dataset` with `learner`, orthonormalized and spread for int8
/// ([`Basis::spread_rows`]); TD reports its loss every few steps to `progress` (the closed form
/// has no loss curve).
pub fn fit(
    dataset: &Dataset,
    codebook: &Codebook,
    learner: Learner,
    td_config: &TdConfig,
    progress: impl FnMut(usize, f64),
) -> Result<(Basis, TdReport), Box<dyn Error>> {
    let (mut basis, report) = match learner {
        Learner::Td => td::train(dataset, codebook, td_config, progress),
        Learner::ClosedForm => {
            let model = TabularModel::from_dataset(dataset);
            let (k, gamma, beta) = (td_config.k, td_config.gamma, td_config.advantage_weight);
            let basis = closed_form_basis(&model, codebook, k, gamma, beta)?;
            (basis, TdReport::default())
        }
    };
    basis.orthonormalize();
    basis.spread_rows();
    Ok((basis, report))
}

/// Settings of a training run.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Seed of the codebook, the initialization and the minibatches.
    pub seed: u64,
    /// Codes (deterministic policies) the basis is fitted to, at most.
    pub n_codes: usize,
    /// Which policies the codes are.
    pub codebook: CodebookKind,
    /// How the basis is fitted.
    pub learner: Learner,
    /// TD learner settings (`k` and `γ` also for the closed form); its seed is replaced by
    /// [`TrainConfig::seed`].
    pub td: TdConfig,
    /// Held-out codes whose exact measures (on the dataset's empirical model) the report fits;
    /// 0 skips the check.
    pub held_out_codes: usize,
    /// How the artifact stores each row's scale and offset.
    pub encoding: RowEncoding,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            n_codes: 256,
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            td: TdConfig::default(),
            held_out_codes: 16,
            encoding: RowEncoding::default(),
        }
    }
}

/// One logged point of the TD loss.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LossPoint {
    /// Gradient step (0-based).
    pub step: usize,
    /// Weighted TD loss of that step's minibatch.
    pub loss: f64,
}

/// How well the basis reproduces the successor measures of policies it was not fitted to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HeldOutFit {
    /// Held-out codes.
    pub codes: usize,
    /// Pooled relative Frobenius error `‖Φw* + b − m‖ / ‖m‖` of the best weights.
    pub relative_error: f64,
    /// The same error of `b` alone (`w = 0`), the baseline the basis improves on.
    pub b_only_relative_error: f64,
}

/// What `psm train` writes to `train.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrainReport {
    /// Environment (map) name of the dataset.
    pub env: String,
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// How the dataset was produced.
    pub dataset_source: DatasetSource,
    /// Dataset transitions.
    pub dataset_transitions: usize,
    /// Fraction of `(s, a)` pairs the dataset covers.
    pub coverage: f64,
    /// Basis dimension.
    pub k: usize,
    /// How the basis was fitted.
    pub learner: Learner,
    /// TD steps (unused by the closed form).
    pub steps: usize,
    /// Weight of the action deviations in the closed-form fit (unused by TD).
    pub advantage_weight: f64,
    /// Seed.
    pub seed: u64,
    /// Training codes.
    pub n_codes: usize,
    /// The codebook: its kind, size, seed and goal cells.
    pub codebook: CodebookInfo,
    /// Codes per minibatch.
    pub batch_codes: usize,
    /// Discount factor.
    pub gamma: f64,
    /// The TD loss every few steps (and at the last step).
    pub loss: Vec<LossPoint>,
    /// The last logged loss (NaN without steps).
    pub final_loss: f64,
    /// Largest change of `b` in its last TD iteration.
    pub b_residual: f64,
    /// The fit to held-out policies, if requested.
    pub held_out: Option<HeldOutFit>,
    /// Bytes of the exported artifact.
    pub artifact_bytes: usize,
}

/// A trained, orthonormalized basis with the dataset it was learned from, its artifact and
/// the report.
#[derive(Clone, Debug)]
pub struct Trained {
    /// The transitions it was learned from.
    pub dataset: Dataset,
    /// The basis (orthonormal columns).
    pub basis: Basis,
    /// The exported artifact.
    pub artifact: Vec<u8>,
    /// The report.
    pub report: TrainReport,
}

/// Learns a basis from `dataset` (collected on `map`) and exports it; `progress(step, loss)`
/// is called every few TD steps.
pub fn train(
    dataset: &Dataset,
    map: &GridMap,
    config: &TrainConfig,
    progress: impl FnMut(usize, f64),
) -> Result<Trained, Box<dyn Error>> {
    dataset.validate()?;
    let (ns, na) = (dataset.n_states, dataset.n_actions);
    if map.n_states() != ns {
        return Err(format!(
            "the dataset has {ns} states but map '{}' has {} free cells",
            map.name,
            map.n_states()
        )
        .into());
    }
    let td_config = TdConfig {
        seed: config.seed,
        ..config.td.clone()
    };
    let spec = CodebookSpec::new(config.codebook, config.n_codes);
    let codebook = build_codebook(&spec, dataset, config.learner, &td_config)?;
    let (basis, td_report) = fit(dataset, &codebook, config.learner, &td_config, progress)?;
    let artifact = export(&basis, map, config.encoding)?;
    let held_out = (config.held_out_codes > 0)
        .then(|| held_out_fit(dataset, &basis, config.held_out_codes, config.seed));
    let loss: Vec<LossPoint> = td_report
        .loss_curve
        .iter()
        .map(|&(step, loss)| LossPoint { step, loss })
        .collect();
    let report = TrainReport {
        env: dataset.env.clone(),
        n_states: ns,
        n_actions: na,
        dataset_source: dataset.source.clone(),
        dataset_transitions: dataset.transitions.len(),
        coverage: dataset.coverage(),
        k: basis.k,
        learner: config.learner,
        steps: td_config.steps,
        seed: config.seed,
        n_codes: codebook.len(),
        codebook: codebook.info(config.seed),
        batch_codes: td_config.batch_codes,
        advantage_weight: td_config.advantage_weight,
        gamma: td_config.gamma,
        final_loss: loss.last().map_or(f64::NAN, |p| p.loss),
        loss,
        b_residual: td_report.b_residual,
        held_out,
        artifact_bytes: artifact.len(),
    };
    Ok(Trained {
        dataset: dataset.clone(),
        basis,
        artifact,
        report,
    })
}

/// The pooled fit of `codes` freshly drawn policies' exact measures on the dataset's model.
fn held_out_fit(dataset: &Dataset, basis: &Basis, codes: usize, seed: u64) -> HeldOutFit {
    let model = TabularModel::from_dataset(dataset);
    let held = Codebook::sample(
        codes,
        dataset.n_states,
        dataset.n_actions,
        seed ^ HELD_OUT_SEED,
    );
    let exact = code_measures(&model, &held, basis.gamma);
    let (mut fit, mut b_only, mut norm) = (0.0, 0.0, 0.0);
    for z in 0..held.len() {
        let m: Vec<f64> = (0..exact.nrows()).map(|i| exact[(i, z)]).collect();
        let m_norm: f64 = m.iter().map(|x| x * x).sum();
        fit += basis.relative_error(&m).powi(2) * m_norm;
        b_only += m
            .iter()
            .zip(&basis.b)
            .map(|(m, b)| (m - b) * (m - b))
            .sum::<f64>();
        norm += m_norm;
    }
    HeldOutFit {
        codes: held.len(),
        relative_error: (fit / norm).sqrt(),
        b_only_relative_error: (b_only / norm).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::grid::GridWorld;

    /// The pooled `‖Φw + b − m‖²` over the codes, each at its best weights.
    fn pooled_error(basis: &Basis, measures: &faer::Mat<f64>) -> f64 {
        (0..measures.ncols())
            .map(|z| {
                let m: Vec<f64> = (0..measures.nrows()).map(|i| measures[(i, z)]).collect();
                let fit = basis.measure(&basis.fit_weights(&m));
                fit.iter()
                    .zip(&m)
                    .map(|(f, m)| (f - m).powi(2))
                    .sum::<f64>()
            })
            .sum()
    }

    /// The closed form is the best rank-`k` fit of the codes' measures (Eckart–Young): exact at
    /// `k` = codes, and no worse than TD's basis at a smaller `k`; the report names the learner.
    #[test]
    fn the_closed_form_learner_is_the_best_fit_of_the_codes_measures() {
        let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap();
        let dataset = Dataset::enumerate(&world);
        let model = TabularModel::from_dataset(&dataset);
        let config = |learner, k| TrainConfig {
            codebook: CodebookKind::Goals,
            learner,
            td: TdConfig {
                k,
                ..TdConfig::default()
            },
            held_out_codes: 0,
            ..TrainConfig::default()
        };
        let run = |learner, k| train(&dataset, &world.map, &config(learner, k), |_, _| {}).unwrap();
        let spec = CodebookSpec::new(CodebookKind::Goals, 256);
        let codebook =
            build_codebook(&spec, &dataset, Learner::ClosedForm, &TdConfig::default()).unwrap();
        assert_eq!(codebook.len(), 64);
        let measures = code_measures(&model, &codebook, 0.95);
        let total: f64 = measures.squared_norm_l2();

        let full = run(Learner::ClosedForm, 64);
        assert_eq!(full.report.learner, Learner::ClosedForm);
        assert!(full.report.loss.is_empty());
        assert!(pooled_error(&full.basis, &measures) < 1e-18 * total);

        let closed = pooled_error(&run(Learner::ClosedForm, 32).basis, &measures);
        let td = run(Learner::Td, 32);
        assert_eq!(td.report.learner, Learner::Td);
        assert!(closed <= pooled_error(&td.basis, &measures), "{closed}");
        assert!(
            closed > 1e-3 * total,
            "rank 32 cannot hold 64 goal codes exactly: {closed}"
        );
    }
}
