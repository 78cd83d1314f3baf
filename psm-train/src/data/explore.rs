//! Reward-free exploration of a continuous plant, recorded as transitions between its cells.
//!
//! Two schemes: uniformly random actions held for a random number of ticks (action repeat),
//! and count-based novelty over cells, which takes the action whose `(cell, action)` pair and
//! observed successor cells have been visited least (`1/√(1+N)` bonuses), with a small chance of
//! a random action. The plant runs its continuous dynamics; only the cells before and after each
//! tick are kept, so the empirical cell model is stochastic even when the plant is not.

use crate::data::dataset::{Dataset, DatasetSource, Transition};
use crate::world::ContinuousEnv;
use firmware_sim::hal::Actuator;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// How actions are chosen during exploration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Scheme {
    /// A uniformly random action, held for a uniformly random `1..=max_repeat` ticks.
    Random {
        /// Longest action repeat.
        max_repeat: usize,
    },
    /// Count-based novelty over cells: the most novel action of the cell (a uniformly random
    /// one with probability `epsilon`), held until the plant leaves the cell or for
    /// `max_repeat` ticks.
    Novelty {
        /// Probability of a uniformly random action instead of the most novel one.
        epsilon: f64,
        /// Longest action repeat within one cell.
        max_repeat: usize,
    },
}

impl Scheme {
    /// A short label (`random, repeat 1..=8`, `novelty, epsilon 0.1`).
    pub fn label(&self) -> String {
        match self {
            Scheme::Random { max_repeat } => format!("random, repeat 1..={max_repeat}"),
            Scheme::Novelty {
                epsilon,
                max_repeat,
            } => format!("novelty, epsilon {epsilon}, repeat 1..={max_repeat}"),
        }
    }
}

/// Settings of an exploration run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExploreConfig {
    /// The action scheme.
    pub scheme: Scheme,
    /// Total ticks (transitions) recorded.
    pub transitions: usize,
    /// Ticks per episode (the last episode may be shorter).
    pub episode_len: usize,
    /// Whether each episode starts at a uniformly random state ([`ContinuousEnv::random_state`])
    /// rather than at [`ContinuousEnv::home`].
    pub uniform_starts: bool,
    /// Seed of the starts, the actions and the plant's noise.
    pub seed: u64,
}

impl ExploreConfig {
    /// The exploration of the demo, the study and the tests: `transitions` ticks of novelty
    /// (`epsilon` 0.1, repeat up to 8) in episodes of 200 ticks from uniformly random starts.
    pub fn novelty(transitions: usize, seed: u64) -> ExploreConfig {
        ExploreConfig {
            scheme: Scheme::Novelty {
                epsilon: 0.1,
                max_repeat: 8,
            },
            transitions,
            episode_len: 200,
            uniform_starts: true,
            seed,
        }
    }
}

/// Novelty counts: visits per cell and per `(cell, action)`, and the successor cells seen.
struct Counts {
    n_actions: usize,
    cell: Vec<u32>,
    pair: Vec<u32>,
    next: Vec<Vec<usize>>,
}

impl Counts {
    fn new(n_cells: usize, n_actions: usize) -> Counts {
        Counts {
            n_actions,
            cell: vec![0; n_cells],
            pair: vec![0; n_cells * n_actions],
            next: vec![Vec::new(); n_cells * n_actions],
        }
    }

    fn bonus(n: u32) -> f64 {
        1.0 / (1.0 + f64::from(n)).sqrt()
    }

    /// The most novel action in `s` (random among ties).
    fn most_novel(&self, s: usize, rng: &mut impl Rng) -> usize {
        let score = |a: usize| {
            let row = s * self.n_actions + a;
            let next = &self.next[row];
            let onward = if next.is_empty() {
                1.0
            } else {
                next.iter()
                    .map(|&s2| Counts::bonus(self.cell[s2]))
                    .sum::<f64>()
                    / next.len() as f64
            };
            Counts::bonus(self.pair[row]) + onward
        };
        let scores: Vec<f64> = (0..self.n_actions).map(score).collect();
        let best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let ties: Vec<usize> = (0..self.n_actions)
            .filter(|&a| scores[a] >= best - 1e-12)
            .collect();
        ties[rng.random_range(0..ties.len())]
    }

    fn record(&mut self, s: usize, a: usize, s2: usize) {
        let row = s * self.n_actions + a;
        self.pair[row] += 1;
        self.cell[s2] += 1;
        if !self.next[row].contains(&s2) {
            self.next[row].push(s2);
        }
    }
}

/// Explores `env` with `config` and returns the cell-level dataset (weight 1 per tick).
pub fn explore<E: ContinuousEnv>(env: &E, config: &ExploreConfig) -> Dataset {
    explore_with(env, config, |_, _, _| {})
}

/// [`explore`], calling `record(state, action, next_state)` with the plant's continuous states
/// of every tick the dataset keeps, in the dataset's order.
pub fn explore_with<E: ContinuousEnv>(
    env: &E,
    config: &ExploreConfig,
    mut record: impl FnMut(&E::State, usize, &E::State),
) -> Dataset {
    let (ns, na) = (env.n_cells(), env.n_actions());
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let episode_len = config.episode_len.max(1);
    let episodes = config.transitions.div_ceil(episode_len);
    let mut plant = env.plant(env.home(), config.seed ^ 0x9E37_79B9, 0.0);
    let mut counts = Counts::new(ns, na);
    let mut transitions = Vec::with_capacity(config.transitions);
    for _ in 0..episodes {
        let start = if config.uniform_starts {
            env.random_state(&mut rng)
        } else {
            env.home()
        };
        E::reset(&mut plant, start);
        let (mut action, mut hold, mut last) = (0, 0, usize::MAX);
        let len = episode_len.min(config.transitions - transitions.len());
        for _ in 0..len {
            let Some(s) = env.cell(&E::state_of(&plant)) else {
                break;
            };
            action = match config.scheme {
                Scheme::Random { max_repeat } => {
                    if hold == 0 {
                        action = rng.random_range(0..na);
                        hold = rng.random_range(1..=max_repeat.max(1));
                    }
                    hold -= 1;
                    action
                }
                Scheme::Novelty {
                    epsilon,
                    max_repeat,
                } => {
                    if hold == 0 || s != last {
                        action = if rng.random::<f64>() < epsilon {
                            rng.random_range(0..na)
                        } else {
                            counts.most_novel(s, &mut rng)
                        };
                        hold = max_repeat.max(1);
                    }
                    hold -= 1;
                    action
                }
            };
            last = s;
            let before = E::state_of(&plant);
            plant.apply(action);
            let after = E::state_of(&plant);
            let Some(s2) = env.cell(&after) else {
                break;
            };
            record(&before, action, &after);
            counts.record(s, action, s2);
            transitions.push(Transition {
                s: s as u32,
                a: action as u8,
                s_next: s2 as u32,
                weight: 1.0,
            });
        }
    }
    Dataset {
        env: env.name().to_string(),
        n_states: ns,
        n_actions: na,
        source: DatasetSource::Exploration {
            scheme: config.scheme.label(),
            episodes,
            episode_len,
            seed: config.seed,
        },
        transitions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::model::TabularModel;
    use crate::world::{PendulumEnv, PointMassEnv};

    fn config(scheme: Scheme, transitions: usize, seed: u64) -> ExploreConfig {
        ExploreConfig {
            scheme,
            transitions,
            episode_len: 200,
            uniform_starts: false,
            seed,
        }
    }

    #[test]
    fn exploration_is_seeded_and_chains_cells() {
        let env = PointMassEnv::standard();
        let c = config(Scheme::Random { max_repeat: 8 }, 1000, 4);
        let a = explore(&env, &c);
        assert_eq!(a, explore(&env, &c));
        assert_ne!(a, explore(&env, &ExploreConfig { seed: 5, ..c }));
        assert_eq!(a.transitions.len(), 1000);
        a.validate().unwrap();
        for w in a.transitions[..199].windows(2) {
            assert_eq!(w[0].s_next, w[1].s);
        }
    }

    #[test]
    fn novelty_covers_more_of_the_maze_than_random_actions() {
        // From the home cell of the point-mass maze, 3000 ticks: novelty reaches more
        // `(cell, action)` pairs on every seed. (On the pendulum the two are on a par: random
        // torques held for a few ticks already pump it through most cells.)
        let point = PointMassEnv::standard();
        let pendulum = PendulumEnv::standard();
        let random = Scheme::Random { max_repeat: 8 };
        let novelty = Scheme::Novelty {
            epsilon: 0.1,
            max_repeat: 8,
        };
        for seed in 0..3 {
            let pm = |s| explore(&point, &config(s, 3000, seed)).coverage();
            let (n, r) = (pm(novelty), pm(random));
            assert!(n > r + 0.05, "seed {seed}: novelty {n} vs random {r}");
            let pe = |s| explore(&pendulum, &config(s, 3000, seed)).coverage();
            assert!(pe(novelty) > 0.9 && pe(random) > 0.9);
        }
    }

    #[test]
    fn the_empirical_cell_model_of_a_deterministic_plant_is_stochastic() {
        let env = PointMassEnv::standard();
        let c = ExploreConfig {
            uniform_starts: true,
            ..config(Scheme::Random { max_repeat: 4 }, 20_000, 1)
        };
        let model = TabularModel::from_dataset(&explore(&env, &c));
        let stochastic = (0..env.n_cells() * env.n_actions())
            .filter(|&row| {
                let p = &model.p[row * env.n_cells()..(row + 1) * env.n_cells()];
                p.iter().all(|&x| x < 0.99)
            })
            .count();
        assert!(stochastic > env.n_cells(), "{stochastic}");
    }
}
