//! Reward-free transition datasets: exhaustive enumeration or seeded random walks, saved as JSON.

use std::fmt;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::world::{GridWorld, N_ACTIONS};

/// One observed transition `(s, a, s')` with a nonnegative weight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// State before the step.
    pub s: u32,
    /// Action taken.
    pub a: u8,
    /// State after the step.
    pub s_next: u32,
    /// Weight (a probability for enumerated data, 1.0 for sampled data).
    pub weight: f64,
}

/// How a dataset was produced.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum DatasetSource {
    /// Every `(s, a, s')` of the model, weighted by its probability.
    Enumerated,
    /// Random walks with uniformly random start states and actions.
    RandomWalk {
        /// Number of episodes.
        episodes: usize,
        /// Steps per episode (the last episode may be shorter).
        episode_len: usize,
        /// Seed of the `ChaCha8Rng`.
        seed: u64,
    },
    /// Exploration of a continuous plant, recorded as transitions between its cells (see
    /// [`crate::data::explore`]).
    Exploration {
        /// The exploration scheme and its parameters, e.g. `random, repeat 1..=8`.
        scheme: String,
        /// Number of episodes.
        episodes: usize,
        /// Ticks per episode.
        episode_len: usize,
        /// Seed of the `ChaCha8Rng`.
        seed: u64,
    },
    /// Logged transitions of a plant, cut into cells by a cell spec (see
    /// [`crate::data::transitions`]).
    Logged {
        /// The transitions file.
        file: String,
    },
}

/// A dataset of transitions of one environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// Environment name (the map name for grid worlds).
    pub env: String,
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// How the data was produced.
    pub source: DatasetSource,
    /// The transitions.
    pub transitions: Vec<Transition>,
}

/// Errors of dataset generation, validation and (de)serialization.
#[derive(Debug)]
pub enum DatasetError {
    /// Reading or writing a file failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not valid dataset JSON.
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A transition is out of range or has a bad weight.
    InvalidTransition {
        /// Index of the transition in `transitions`.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A generation parameter is invalid.
    InvalidArgument(String),
}

impl fmt::Display for DatasetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatasetError::Io { path, source } => {
                write!(f, "dataset file '{}': {source}", path.display())
            }
            DatasetError::Json { path, source } => {
                write!(
                    f,
                    "dataset file '{}': invalid JSON: {source}",
                    path.display()
                )
            }
            DatasetError::InvalidTransition { index, reason } => {
                write!(f, "dataset transition {index}: {reason}")
            }
            DatasetError::InvalidArgument(msg) => write!(f, "invalid dataset parameter: {msg}"),
        }
    }
}

impl std::error::Error for DatasetError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            DatasetError::Io { source, .. } => Some(source),
            DatasetError::Json { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl Dataset {
    /// Every `(s, a, s')` with positive probability in `world`, weighted by that probability.
    pub fn enumerate(world: &GridWorld) -> Dataset {
        let ns = world.n_states();
        let mut transitions = Vec::new();
        for s in 0..ns {
            for a in 0..N_ACTIONS {
                for (s2, p) in world.transition(s, a) {
                    transitions.push(Transition {
                        s: s as u32,
                        a: a as u8,
                        s_next: s2 as u32,
                        weight: p,
                    });
                }
            }
        }
        Dataset {
            env: world.map.name.clone(),
            n_states: ns,
            n_actions: N_ACTIONS,
            source: DatasetSource::Enumerated,
            transitions,
        }
    }

    /// `total_steps` transitions from `ceil(total_steps / episode_len)` random walks (the last one
    /// truncated), each from a uniformly random start state, with uniformly random actions and the
    /// world's slip sampled; weight 1. The same seed gives the same dataset.
    pub fn random_walks(
        world: &GridWorld,
        total_steps: usize,
        episode_len: usize,
        seed: u64,
    ) -> Result<Dataset, DatasetError> {
        if episode_len == 0 {
            return Err(DatasetError::InvalidArgument(
                "episode length must be at least 1".into(),
            ));
        }
        let ns = world.n_states();
        if ns == 0 {
            return Err(DatasetError::InvalidArgument(
                "the world has no states".into(),
            ));
        }
        let episodes = total_steps.div_ceil(episode_len);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut transitions = Vec::with_capacity(total_steps);
        for _ in 0..episodes {
            let mut s = rng.random_range(0..ns);
            let len = episode_len.min(total_steps - transitions.len());
            for _ in 0..len {
                let a = rng.random_range(0..N_ACTIONS);
                let executed = if rng.random::<f64>() < world.slip {
                    rng.random_range(0..N_ACTIONS)
                } else {
                    a
                };
                let s2 = world.next_state(s, executed);
                transitions.push(Transition {
                    s: s as u32,
                    a: a as u8,
                    s_next: s2 as u32,
                    weight: 1.0,
                });
                s = s2;
            }
        }
        Ok(Dataset {
            env: world.map.name.clone(),
            n_states: ns,
            n_actions: N_ACTIONS,
            source: DatasetSource::RandomWalk {
                episodes,
                episode_len,
                seed,
            },
            transitions,
        })
    }

    /// Checks that every transition is within the declared dimensions and has a finite weight `>= 0`.
    pub fn validate(&self) -> Result<(), DatasetError> {
        if self.n_states == 0 || self.n_actions == 0 {
            return Err(DatasetError::InvalidArgument(format!(
                "dataset dimensions must be positive, got {} states and {} actions",
                self.n_states, self.n_actions
            )));
        }
        for (index, t) in self.transitions.iter().enumerate() {
            let bad = |reason: String| Err(DatasetError::InvalidTransition { index, reason });
            if t.s as usize >= self.n_states {
                return bad(format!("state {} >= {} states", t.s, self.n_states));
            }
            if t.s_next as usize >= self.n_states {
                return bad(format!(
                    "next state {} >= {} states",
                    t.s_next, self.n_states
                ));
            }
            if t.a as usize >= self.n_actions {
                return bad(format!("action {} >= {} actions", t.a, self.n_actions));
            }
            if !t.weight.is_finite() || t.weight < 0.0 {
                return bad(format!("weight {} is not a finite number >= 0", t.weight));
            }
        }
        Ok(())
    }

    /// Writes the dataset as JSON.
    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        let json = serde_json::to_string(self).map_err(|source| DatasetError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, json).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a JSON dataset and [validates](Dataset::validate) it.
    pub fn load(path: &Path) -> Result<Dataset, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let dataset: Dataset =
            serde_json::from_str(&text).map_err(|source| DatasetError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        dataset.validate()?;
        Ok(dataset)
    }

    /// The transitions the learners use, as `(s, a, s', weight)`: within the declared dimensions
    /// and of finite positive weight (every other one is skipped).
    pub fn valid_transitions(&self) -> impl Iterator<Item = (usize, usize, usize, f64)> + '_ {
        let (ns, na) = (self.n_states, self.n_actions);
        self.transitions
            .iter()
            .map(|t| (t.s as usize, t.a as usize, t.s_next as usize, t.weight))
            .filter(move |&(s, a, s2, w)| s < ns && a < na && s2 < ns && w.is_finite() && w > 0.0)
    }

    /// Each pair `s * n_actions + a`'s share of the valid transitions' total weight.
    pub fn pair_shares(&self) -> Vec<f64> {
        let mut share = vec![0.0; self.n_states * self.n_actions];
        for (s, a, _, w) in self.valid_transitions() {
            share[s * self.n_actions + a] += w;
        }
        let total: f64 = share.iter().sum();
        share
            .iter_mut()
            .for_each(|x| *x /= total.max(f64::MIN_POSITIVE));
        share
    }

    /// For each row `s * n_actions + a`, the `(s', weight)` pairs merged, sorted by `s'` and normalized
    /// to sum 1 (empty if the row has no data of positive weight), from the valid transitions.
    pub fn grouped(&self) -> Vec<Vec<(usize, f64)>> {
        let na = self.n_actions;
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); self.n_states * na];
        for (s, a, s2, w) in self.valid_transitions() {
            rows[s * na + a].push((s2, w));
        }
        for row in &mut rows {
            row.sort_by_key(|&(s2, _)| s2);
            let mut merged: Vec<(usize, f64)> = Vec::with_capacity(row.len());
            for &(s2, w) in row.iter() {
                match merged.last_mut() {
                    Some(last) if last.0 == s2 => last.1 += w,
                    _ => merged.push((s2, w)),
                }
            }
            let total: f64 = merged.iter().map(|e| e.1).sum();
            for e in &mut merged {
                e.1 /= total;
            }
            *row = merged;
        }
        rows
    }

    /// Fraction of `(s, a)` rows with at least one transition of positive weight.
    pub fn coverage(&self) -> f64 {
        let rows = self.grouped();
        if rows.is_empty() {
            return 0.0;
        }
        rows.iter().filter(|r| !r.is_empty()).count() as f64 / rows.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::model::TabularModel;
    use crate::world::GridMap;

    fn world(name: &str, slip: f64) -> GridWorld {
        GridWorld::new(GridMap::builtin(name).unwrap(), slip).unwrap()
    }

    #[test]
    fn enumerated_dataset_reproduces_model() {
        let w = world("fourrooms", 0.2);
        let d = Dataset::enumerate(&w);
        assert_eq!(d.source, DatasetSource::Enumerated);
        assert!((d.coverage() - 1.0).abs() < 1e-15);
        let m = TabularModel::from_dataset(&d);
        let exact = w.model();
        let err =
            m.p.iter()
                .zip(&exact.p)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
        assert!(err < 1e-15, "max error {err}");
        let total: f64 = d.transitions.iter().map(|t| t.weight).sum();
        assert!((total - (68 * 5) as f64).abs() < 1e-9);
    }

    #[test]
    fn random_walks_are_deterministic_and_converge() {
        let w = world("open8", 0.2);
        let a = Dataset::random_walks(&w, 1000, 30, 42).unwrap();
        let b = Dataset::random_walks(&w, 1000, 30, 42).unwrap();
        let c = Dataset::random_walks(&w, 1000, 30, 43).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.transitions, c.transitions);
        assert_eq!(a.transitions.len(), 1000);
        assert_eq!(
            a.source,
            DatasetSource::RandomWalk {
                episodes: 34,
                episode_len: 30,
                seed: 42
            }
        );
        // Consecutive transitions within an episode chain up.
        for k in 0..29 {
            assert_eq!(a.transitions[k].s_next, a.transitions[k + 1].s);
        }
        let big = Dataset::random_walks(&w, 200_000, 50, 7).unwrap();
        assert!((big.coverage() - 1.0).abs() < 1e-15);
        let m = TabularModel::from_dataset(&big);
        let err =
            m.p.iter()
                .zip(&w.model().p)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
        assert!(err < 0.08, "max empirical error {err}");
        assert!(Dataset::random_walks(&w, 10, 0, 1).is_err());
    }

    #[test]
    fn grouped_merges_and_normalizes() {
        let t = |s, a, s_next, weight| Transition {
            s,
            a,
            s_next,
            weight,
        };
        let d = Dataset {
            env: "toy".into(),
            n_states: 2,
            n_actions: 2,
            source: DatasetSource::Enumerated,
            transitions: vec![
                t(1, 0, 1, 2.0),
                t(1, 0, 0, 1.0),
                t(1, 0, 1, 1.0),
                t(0, 1, 0, 0.0),
            ],
        };
        let g = d.grouped();
        assert_eq!(g[2], vec![(0, 0.25), (1, 0.75)]);
        assert!(g[0].is_empty() && g[1].is_empty() && g[3].is_empty());
        assert!((d.coverage() - 0.25).abs() < 1e-15);
    }

    #[test]
    fn save_load_roundtrip_and_errors() {
        let dir = std::env::temp_dir().join(format!("psm-dataset-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let w = world("maze", 0.1);
        let d = Dataset::enumerate(&w);
        let path = dir.join("d.json");
        d.save(&path).unwrap();
        let back = Dataset::load(&path).unwrap();
        assert_eq!(back.transitions.len(), d.transitions.len());
        for (x, y) in back.transitions.iter().zip(&d.transitions) {
            assert_eq!((x.s, x.a, x.s_next), (y.s, y.a, y.s_next));
            assert!((x.weight - y.weight).abs() <= 1e-15);
        }
        assert_eq!((back.env.as_str(), back.n_states), ("maze", 73));

        let mut bad = d.clone();
        bad.transitions[5].s_next = 73;
        bad.save(&path).unwrap();
        let e = Dataset::load(&path).unwrap_err();
        assert!(
            matches!(e, DatasetError::InvalidTransition { index: 5, .. }),
            "{e}"
        );

        std::fs::write(&path, "{not json").unwrap();
        assert!(matches!(
            Dataset::load(&path),
            Err(DatasetError::Json { .. })
        ));
        let missing = dir.join("missing.json");
        let e = Dataset::load(&missing).unwrap_err();
        assert!(matches!(e, DatasetError::Io { .. }));
        assert!(e.to_string().contains("missing.json"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
