//! The adversarial codebook: the paper's two-player form, in which the policy player adds the
//! policies that the current basis serves worst (`docs/DESIGN.md` §2).
//!
//! It starts from the goal-reaching codebook and grows it in rounds. Each round fits the
//! basis to the current codes with the run's learner (TD or the closed form), draws probe rewards (1–3 goal cells of +1, half of them
//! with 4 hazard cells of −1, on cells the data visits), solves the reward-weight LP for each
//! exactly, and scores the LP's greedy policy on the dataset's empirical model. The optimal
//! policies (on the same model) of the probes it loses most on join the codebook. Everything
//! is computed from the reward-free dataset: the probes are drawn by the learner itself, never
//! taken from the evaluation's tasks, so PSM stays zero-shot.

use crate::artifact::export::RADIUS_MARGIN;
use crate::data::codebook::{CodeOrigin, Codebook, CodebookKind, CodebookSpec};
use crate::data::dataset::Dataset;
use crate::eval::oracle::{normalized_return, value_iteration};
use crate::infer::exact::{WarmStart, WeightProblem};
use crate::learn::basis::Basis;
use crate::learn::td::TdConfig;
use crate::learn::training::{fit, Learner};
use crate::world::model::{Policy, TabularModel};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::error::Error;

/// Mixed into the seed of the probe rewards, apart from every other draw.
const PROBE_SEED: u64 = 0xAD7E_25A1;

/// Tolerance of the value iteration behind the probes' optimal policies.
const PROBE_VI_TOL: f64 = 1e-10;

/// Rounds, probes and additions of the adversarial codebook.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdversarialConfig {
    /// Rounds of (train, probe, add).
    pub rounds: usize,
    /// Probe rewards per round.
    pub probes: usize,
    /// Codes added per round: the optimal policies of the probes lost most.
    pub per_round: usize,
}

impl Default for AdversarialConfig {
    fn default() -> Self {
        AdversarialConfig {
            rounds: 2,
            probes: 24,
            per_round: 12,
        }
    }
}

/// The codebook `spec` names, learned from `dataset`: an adversarial one grows a goal codebook
/// of `spec.size` codes, fitting each round's basis with `learner` and `td` (its `k`, `γ`,
/// steps and seed); every other kind is built directly ([`CodebookSpec::build`]).
pub fn build_codebook(
    spec: &CodebookSpec,
    dataset: &Dataset,
    learner: Learner,
    td: &TdConfig,
) -> Result<Codebook, Box<dyn Error>> {
    if spec.kind != CodebookKind::Adversarial {
        return Ok(spec.build(dataset, td.gamma, td.seed));
    }
    grow(spec, dataset, learner, td, &AdversarialConfig::default())
}

/// The adversarial rounds of `config` on the goal codebook of `spec.size` codes.
pub fn grow(
    spec: &CodebookSpec,
    dataset: &Dataset,
    learner: Learner,
    td: &TdConfig,
    config: &AdversarialConfig,
) -> Result<Codebook, Box<dyn Error>> {
    let goals = CodebookSpec::new(CodebookKind::Goals, spec.size);
    let mut book = goals.build(dataset, td.gamma, td.seed);
    let model = TabularModel::from_dataset(dataset);
    let cells: Vec<usize> = book
        .origins
        .iter()
        .filter_map(|o| match *o {
            CodeOrigin::Goal { cell } => Some(cell),
            _ => None,
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(td.seed ^ PROBE_SEED);
    for round in 0..config.rounds {
        let (basis, _) = fit(dataset, &book, learner, td, |_, _| {})?;
        let start = WarmStart::default();
        let mut losses: Vec<(f64, Vec<f64>)> = (0..config.probes)
            .map(|i| {
                let reward = probe_reward(&mut rng, &cells, model.n_states, i % 2 == 1);
                (lp_loss(&basis, &model, &reward, &start), reward)
            })
            .collect();
        losses.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (_, reward) in losses.into_iter().take(config.per_round) {
            let (q, _) = value_iteration(&model, &reward, td.gamma, PROBE_VI_TOL);
            let optimal = Policy::greedy(&q, model.n_states, model.n_actions);
            let actions = (0..model.n_states).map(|s| optimal.action(s)).collect();
            book.tables.push(actions);
            book.origins.push(CodeOrigin::Adversarial { round });
        }
    }
    book.kind = CodebookKind::Adversarial;
    Ok(book)
}

/// A probe: 1–3 distinct goal cells of +1 and, with `hazards`, 4 other cells of −1.
fn probe_reward(rng: &mut ChaCha8Rng, cells: &[usize], ns: usize, hazards: bool) -> Vec<f64> {
    let mut reward = vec![0.0; ns];
    let n_goals = rng.random_range(1..=3usize).min(cells.len());
    let n_hazards = if hazards { 4 } else { 0 };
    let picked: Vec<usize> = cells
        .choose_multiple(rng, (n_goals + n_hazards).min(cells.len()))
        .copied()
        .collect();
    for (i, &s) in picked.iter().enumerate() {
        reward[s] = if i < n_goals { 1.0 } else { -1.0 };
    }
    reward
}

/// `1 −` the normalized return, on `model`, of the greedy policy of the LP's solution for
/// `reward` in `basis` (1 when the LP fails: the basis serves that reward not at all), solved
/// from `start`.
fn lp_loss(basis: &Basis, model: &TabularModel, reward: &[f64], start: &WarmStart) -> f64 {
    let radius = RADIUS_MARGIN * basis.max_code_norm();
    let Ok(solution) = start.solve(&WeightProblem::new(basis, reward, radius)) else {
        return 1.0;
    };
    let policy = basis.greedy_policy(&solution.w, reward);
    1.0 - normalized_return(model, &policy, reward, basis.gamma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn rounds_add_the_optimal_policies_of_the_worst_served_probes() {
        let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.0).unwrap();
        let data = Dataset::enumerate(&world);
        let td = TdConfig {
            k: 8,
            steps: 40,
            seed: 4,
            ..TdConfig::default()
        };
        let spec = CodebookSpec::new(CodebookKind::Adversarial, 20);
        let config = AdversarialConfig {
            rounds: 2,
            probes: 10,
            per_round: 3,
        };
        let book = grow(&spec, &data, Learner::Td, &td, &config).unwrap();
        assert_eq!(book.kind, CodebookKind::Adversarial);
        assert_eq!(book.len(), 20 + 2 * 3);
        let added: Vec<CodeOrigin> = book.origins[20..].to_vec();
        let rounds: Vec<CodeOrigin> = [0, 0, 0, 1, 1, 1]
            .map(|round| CodeOrigin::Adversarial { round })
            .to_vec();
        assert_eq!(added, rounds);
        // Each code added in round 0 is optimal, on the empirical model, for one of the
        // round's probes (drawn again here from the same seed).
        let model = TabularModel::from_dataset(&data);
        let mut rng = ChaCha8Rng::seed_from_u64(td.seed ^ PROBE_SEED);
        let cells = book.info(4).goal_cells;
        let probes: Vec<Vec<f64>> = (0..config.probes)
            .map(|i| probe_reward(&mut rng, &cells, model.n_states, i % 2 == 1))
            .collect();
        assert!(probes[1].iter().filter(|&&r| r < 0.0).count() == 4);
        for z in 20..23 {
            let best = probes
                .iter()
                .map(|r| normalized_return(&model, &book.policy(z), r, td.gamma))
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(best > 1.0 - 1e-9, "code {z}: {best}");
        }
        // The same seed gives the same codebook.
        assert_eq!(grow(&spec, &data, Learner::Td, &td, &config).unwrap(), book);
        // The closed form grows the same number of codes, from its own basis's losses.
        let closed = grow(&spec, &data, Learner::ClosedForm, &td, &config).unwrap();
        assert_eq!(closed.len(), 20 + 2 * 3);
        assert_eq!(closed.tables[..20], book.tables[..20]);
    }
}
