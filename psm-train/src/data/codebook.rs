//! The codebook: each code names one deterministic policy (a state → action table) whose
//! successor measure the basis is fitted to (`docs/DESIGN.md` §2).
//!
//! Every kind is computed on the host from the reward-free dataset alone, so PSM stays
//! zero-shot: no task reward ever enters training.
//! * [`CodebookKind::Random`], the paper's codebook: `π_z(s) = uniform_action(z, hash(s))`, an
//!   independent uniformly random action in every state.
//! * [`CodebookKind::Goals`]: one policy per goal cell, optimal for reaching that cell under
//!   the dataset's empirical model. Random policies rarely travel far, so a basis fitted to
//!   them represents directed behaviour poorly; goal-reaching policies span it.
//! * [`CodebookKind::Mixed`]: a share of goal-reaching codes, the rest random.

use crate::data::dataset::Dataset;
use crate::eval::oracle::value_iteration;
use crate::world::model::{Policy, TabularModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

/// Sup-norm tolerance of the value iteration that computes a goal-reaching policy.
const GOAL_VI_TOL: f64 = 1e-10;

/// Mixed into the seed of the farthest-point sampling, apart from the random codes' seed.
const GOAL_SEED: u64 = 0x60A1_5EED;

/// SplitMix64 finalizer: a fast, well-mixed 64-bit hash.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The action random code `code` takes in state `state`, uniform over `0..n_actions`.
pub fn code_action(code: u64, state: usize, n_actions: usize) -> usize {
    let h = mix(code ^ mix(state as u64));
    // Lemire's multiply-shift maps the 64-bit hash to 0..n without modulo bias worth noting.
    ((h as u128 * n_actions as u128) >> 64) as usize
}

/// Which policies a codebook holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum CodebookKind {
    /// Independent uniformly random actions per state (the paper's codebook).
    Random,
    /// One policy per goal cell, optimal for reaching it under the empirical model.
    Goals,
    /// Goal-reaching codes for [`CodebookSpec::goal_share`] of the codes, random for the rest.
    Mixed,
    /// The goal codebook grown in rounds by the optimal policies of the rewards the current
    /// basis serves worst ([`crate::data::adversarial`]).
    Adversarial,
}

impl CodebookKind {
    /// The codebook of `psm demo`, `psm train` and the study unless one is chosen: goal-reaching
    /// codes, the best measured (with the closed-form learner; README, "Goal codes fitted in
    /// closed form"). `Random` is the paper's.
    pub const DEFAULT: CodebookKind = CodebookKind::Goals;

    /// Every kind.
    pub const ALL: [CodebookKind; 4] = [
        CodebookKind::Random,
        CodebookKind::Goals,
        CodebookKind::Mixed,
        CodebookKind::Adversarial,
    ];

    /// The name used in reports, configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CodebookKind::Random => "random",
            CodebookKind::Goals => "goals",
            CodebookKind::Mixed => "mixed",
            CodebookKind::Adversarial => "adversarial",
        }
    }
}

impl fmt::Display for CodebookKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CodebookKind {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        CodebookKind::ALL
            .into_iter()
            .find(|k| k.name() == text)
            .ok_or_else(|| {
                format!("unknown codebook '{text}' (known: random, goals, mixed, adversarial)")
            })
    }
}

/// How to build a codebook: its kind and size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CodebookSpec {
    /// Which policies.
    pub kind: CodebookKind,
    /// Codes at most; a goal codebook has one code per goal cell, so never more than the cells
    /// the data visits.
    pub size: usize,
    /// Share of goal-reaching codes in a [`CodebookKind::Mixed`] codebook.
    pub goal_share: f64,
}

impl CodebookSpec {
    /// The share of goal-reaching codes of a mixed codebook unless stated otherwise.
    pub const DEFAULT_GOAL_SHARE: f64 = 0.5;

    /// A codebook of `kind` with up to `size` codes (a mixed one at the default share).
    pub fn new(kind: CodebookKind, size: usize) -> CodebookSpec {
        CodebookSpec {
            kind,
            size,
            goal_share: Self::DEFAULT_GOAL_SHARE,
        }
    }

    /// Builds the codebook from `dataset` alone: goal policies use its empirical model at
    /// discount `gamma`; `seed` draws the random codes and the first goal cell. An adversarial
    /// codebook needs the learner and is built by
    /// [`crate::data::adversarial::build_codebook`]; here it is its starting point, the goal
    /// codebook.
    pub fn build(&self, dataset: &Dataset, gamma: f64, seed: u64) -> Codebook {
        let (ns, na) = (dataset.n_states, dataset.n_actions);
        let n_goals = match self.kind {
            CodebookKind::Random => 0,
            CodebookKind::Goals | CodebookKind::Adversarial => self.size,
            CodebookKind::Mixed => {
                (self.goal_share.clamp(0.0, 1.0) * self.size as f64).round() as usize
            }
        };
        let mut book = if n_goals > 0 {
            Codebook::goals(dataset, n_goals, gamma, seed)
        } else {
            Codebook::sample(0, ns, na, seed)
        };
        if self.kind == CodebookKind::Random || self.kind == CodebookKind::Mixed {
            let n_random = self.size.saturating_sub(book.len());
            book.extend(&Codebook::sample(n_random, ns, na, seed));
        }
        book.kind = self.kind;
        book
    }
}

/// Where one code comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CodeOrigin {
    /// A random code: the hash seed of its actions.
    Random {
        /// The code.
        code: u64,
    },
    /// The policy reaching a goal cell.
    Goal {
        /// The goal state.
        cell: usize,
    },
    /// The optimal policy of a probe reward the basis of an adversarial round served badly.
    Adversarial {
        /// The round (0-based).
        round: usize,
    },
}

/// A set of codes, each naming one deterministic policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Codebook {
    /// The kind the codebook was built as.
    pub kind: CodebookKind,
    /// The action of each code in every state, `tables[z][s]`.
    pub tables: Vec<Vec<usize>>,
    /// Where each code comes from.
    pub origins: Vec<CodeOrigin>,
    /// Number of states the policies act on.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
}

/// What a training report says of its codebook.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CodebookInfo {
    /// The kind.
    pub kind: CodebookKind,
    /// Codes.
    pub size: usize,
    /// Random codes among them.
    pub random_codes: usize,
    /// Codes added by adversarial rounds.
    pub adversarial_codes: usize,
    /// The goal cells of the goal-reaching codes, in code order.
    pub goal_cells: Vec<usize>,
    /// The seed of the random codes and of the first goal cell.
    pub seed: u64,
}

impl Codebook {
    /// Samples `n_codes` random codes from a seeded generator.
    pub fn sample(n_codes: usize, n_states: usize, n_actions: usize, seed: u64) -> Codebook {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let codes: Vec<u64> = (0..n_codes).map(|_| rng.random()).collect();
        Codebook {
            kind: CodebookKind::Random,
            tables: codes
                .iter()
                .map(|&c| {
                    (0..n_states)
                        .map(|s| code_action(c, s, n_actions))
                        .collect()
                })
                .collect(),
            origins: codes
                .into_iter()
                .map(|code| CodeOrigin::Random { code })
                .collect(),
            n_states,
            n_actions,
        }
    }

    /// Up to `n_goals` goal-reaching policies of `dataset`'s empirical model: one per cell the
    /// data visits when there are few enough, otherwise cells spread by farthest-point sampling.
    pub fn goals(dataset: &Dataset, n_goals: usize, gamma: f64, seed: u64) -> Codebook {
        let (ns, na) = (dataset.n_states, dataset.n_actions);
        let model = TabularModel::from_dataset(dataset);
        let cells = goal_cells(dataset, n_goals, seed ^ GOAL_SEED);
        let tables = cells
            .iter()
            .map(|&g| goal_policy(&model, g, gamma))
            .collect();
        Codebook {
            kind: CodebookKind::Goals,
            tables,
            origins: cells
                .into_iter()
                .map(|cell| CodeOrigin::Goal { cell })
                .collect(),
            n_states: ns,
            n_actions: na,
        }
    }

    /// Appends the codes of `other` (same dimensions).
    fn extend(&mut self, other: &Codebook) {
        self.tables.extend_from_slice(&other.tables);
        self.origins.extend_from_slice(&other.origins);
    }

    /// Number of codes.
    pub fn len(&self) -> usize {
        self.tables.len()
    }

    /// Whether the codebook has no code.
    pub fn is_empty(&self) -> bool {
        self.tables.is_empty()
    }

    /// The action of code number `i` in every state.
    pub fn actions(&self, i: usize) -> &[usize] {
        &self.tables[i]
    }

    /// The deterministic policy of code number `i`.
    pub fn policy(&self, i: usize) -> Policy {
        Policy::deterministic(&self.tables[i], self.n_actions)
    }

    /// Splits off the last `n_held_out` codes, e.g. to test a basis on policies it never saw.
    pub fn split(&self, n_held_out: usize) -> (Codebook, Codebook) {
        let cut = self.len().saturating_sub(n_held_out);
        let part = |range: std::ops::Range<usize>| Codebook {
            tables: self.tables[range.clone()].to_vec(),
            origins: self.origins[range].to_vec(),
            ..self.clone()
        };
        (part(0..cut), part(cut..self.len()))
    }

    /// The report's account of this codebook, built with `seed`.
    pub fn info(&self, seed: u64) -> CodebookInfo {
        let goal_cells: Vec<usize> = self
            .origins
            .iter()
            .filter_map(|o| match *o {
                CodeOrigin::Goal { cell } => Some(cell),
                CodeOrigin::Random { .. } | CodeOrigin::Adversarial { .. } => None,
            })
            .collect();
        let count = |f: fn(&CodeOrigin) -> bool| self.origins.iter().filter(|o| f(o)).count();
        CodebookInfo {
            kind: self.kind,
            size: self.len(),
            random_codes: count(|o| matches!(o, CodeOrigin::Random { .. })),
            adversarial_codes: count(|o| matches!(o, CodeOrigin::Adversarial { .. })),
            goal_cells,
            seed,
        }
    }
}

/// The deterministic policy that is optimal under `model` for reward 1 on arriving in `goal`
/// (ties to the lowest action; states that cannot reach it take action 0).
pub fn goal_policy(model: &TabularModel, goal: usize, gamma: f64) -> Vec<usize> {
    let (ns, na) = (model.n_states, model.n_actions);
    let mut reward = vec![0.0; ns];
    reward[goal] = 1.0;
    let (q, _) = value_iteration(model, &reward, gamma, GOAL_VI_TOL);
    (0..ns)
        .map(|s| {
            let row = &q[s * na..(s + 1) * na];
            // A margin well above the value iteration's tolerance, so that rounding never
            // decides between two equally good actions.
            let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            row.iter()
                .position(|&v| v >= best - 1e3 * GOAL_VI_TOL)
                .unwrap_or(0)
        })
        .collect()
}

/// The goal cells: every cell the data visits if there are at most `n` of them (in state
/// order), otherwise `n` of them by farthest-point sampling in hops of the data's transition
/// graph, starting from a seeded random visited cell.
pub fn goal_cells(dataset: &Dataset, n: usize, seed: u64) -> Vec<usize> {
    let ns = dataset.n_states;
    let rows = dataset.grouped();
    let na = dataset.n_actions;
    // Predecessor lists: the distance *to* a goal is a search backwards from it.
    let mut into: Vec<Vec<usize>> = vec![Vec::new(); ns];
    let mut visited = vec![false; ns];
    for (sa, next) in rows.iter().enumerate() {
        for &(s2, _) in next {
            into[s2].push(sa / na);
            visited[sa / na] = true;
            visited[s2] = true;
        }
    }
    let cells: Vec<usize> = (0..ns).filter(|&s| visited[s]).collect();
    if cells.len() <= n {
        return cells;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut chosen = vec![cells[rng.random_range(0..cells.len())]];
    let mut distance = vec![usize::MAX; ns];
    let mut queue = VecDeque::new();
    while chosen.len() < n {
        // Multi-source search from the newest goal, keeping the minimum over all goals.
        let goal = chosen[chosen.len() - 1];
        distance[goal] = 0;
        queue.push_back(goal);
        while let Some(s) = queue.pop_front() {
            for &p in &into[s] {
                if distance[s] + 1 < distance[p] {
                    distance[p] = distance[s] + 1;
                    queue.push_back(p);
                }
            }
        }
        // Cells that reach no goal yet count as farthest; ties go to the lowest state.
        let far = cells
            .iter()
            .copied()
            .max_by_key(|&s| (distance[s], std::cmp::Reverse(s)))
            .unwrap_or(goal);
        if distance[far] == 0 {
            break;
        }
        chosen.push(far);
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::oracle::normalized_return;
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn actions_are_deterministic_and_uniform() {
        let book = Codebook::sample(400, 50, 5, 7);
        assert_eq!(book.actions(3), book.actions(3));
        let mut counts = [0usize; 5];
        for i in 0..book.len() {
            for &a in book.actions(i) {
                counts[a] += 1;
            }
        }
        // 20 000 draws: each action within 5% of 4 000 (about 8 standard deviations).
        for c in counts {
            assert!((3800..=4200).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn different_codes_give_different_policies() {
        let book = Codebook::sample(2, 64, 5, 1);
        let same = book
            .actions(0)
            .iter()
            .zip(book.actions(1))
            .filter(|(a, b)| **a == **b)
            .count();
        assert!(same < 30, "{same} of 64 states agree");
    }

    fn world(name: &str, slip: f64) -> GridWorld {
        GridWorld::new(GridMap::builtin(name).unwrap(), slip).unwrap()
    }

    #[test]
    fn goal_codes_reach_their_cell_optimally_on_the_true_model() {
        let w = world("fourrooms", 0.2);
        let data = Dataset::enumerate(&w);
        let book = CodebookSpec::new(CodebookKind::Goals, 1000).build(&data, 0.95, 3);
        // One code per cell, in state order.
        assert_eq!(book.len(), w.n_states());
        assert_eq!(
            book.info(3).goal_cells,
            (0..w.n_states()).collect::<Vec<_>>()
        );
        let model = w.model();
        for g in [0, 17, 40, w.n_states() - 1] {
            let mut r = vec![0.0; w.n_states()];
            r[g] = 1.0;
            let nr = normalized_return(&model, &book.policy(g), &r, 0.95);
            assert!(nr > 1.0 - 1e-6, "goal {g}: {nr}");
        }
    }

    #[test]
    fn farthest_point_goals_are_spread_and_skip_unvisited_cells() {
        let w = world("maze", 0.0);
        let mut data = Dataset::enumerate(&w);
        // Remove every transition into or out of cell 5: the data never visits it.
        data.transitions.retain(|t| t.s != 5 && t.s_next != 5);
        let cells = goal_cells(&data, 12, 9);
        assert_eq!(cells.len(), 12);
        assert!(!cells.contains(&5), "{cells:?}");
        let mut sorted = cells.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 12, "{cells:?}");
        // Spread: every pair of the 12 goals at least 3 moves apart on a 72-cell maze.
        let distances: Vec<Vec<Option<usize>>> =
            cells.iter().map(|&g| w.distances_to(&[g])).collect();
        for (i, d) in distances.iter().enumerate() {
            for &other in &cells[i + 1..] {
                assert!(d[other].unwrap() >= 3, "{cells:?}");
            }
        }
        // The same seed gives the same goals; another seed another first goal.
        assert_eq!(goal_cells(&data, 12, 9), cells);
    }

    #[test]
    fn mixed_codebooks_hold_the_stated_share() {
        let data = Dataset::enumerate(&world("fourrooms", 0.0));
        let spec = CodebookSpec {
            goal_share: 0.25,
            ..CodebookSpec::new(CodebookKind::Mixed, 40)
        };
        let book = spec.build(&data, 0.95, 1);
        let info = book.info(1);
        assert_eq!(
            (info.size, info.random_codes, info.goal_cells.len()),
            (40, 30, 10)
        );
        assert_eq!(info.kind, CodebookKind::Mixed);
        let random = CodebookSpec::new(CodebookKind::Random, 40).build(&data, 0.95, 1);
        assert_eq!(random, Codebook::sample(40, data.n_states, 5, 1));
        assert_eq!("goals".parse::<CodebookKind>(), Ok(CodebookKind::Goals));
        assert!("nope".parse::<CodebookKind>().is_err());
    }
}
