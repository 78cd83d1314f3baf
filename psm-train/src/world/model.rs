//! Dense tabular transition models and stochastic policies.

use crate::data::dataset::Dataset;

/// A dense transition model: `p[(s * n_actions + a) * n_states + s2] = P(s2 | s, a)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularModel {
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// Transition probabilities, row `(s, a)` major, each row summing to 1.
    pub p: Vec<f64>,
}

impl TabularModel {
    /// `P(s2 | s, a)`.
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn prob(&self, s: usize, a: usize, s2: usize) -> f64 {
        self.p[(s * self.n_actions + a) * self.n_states + s2]
    }

    /// The next-state distribution of `(s, a)` as a slice of length `n_states`.
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn row(&self, s: usize, a: usize) -> &[f64] {
        let start = (s * self.n_actions + a) * self.n_states;
        &self.p[start..start + self.n_states]
    }

    /// The empirical model of a dataset: weighted frequencies of `s'` for each `(s, a)`.
    ///
    /// An `(s, a)` pair without data (or with zero total weight) gets a self-loop `P(s | s, a) = 1`, so
    /// the model stays stochastic. Transitions outside the dataset's declared dimensions are ignored
    /// (see [`Dataset::grouped`]).
    pub fn from_dataset(dataset: &Dataset) -> TabularModel {
        let ns = dataset.n_states;
        let na = dataset.n_actions;
        let mut p = vec![0.0; ns * na * ns];
        for (row, entries) in dataset.grouped().into_iter().enumerate() {
            let base = row * ns;
            if entries.is_empty() {
                p[base + row / na] = 1.0;
            }
            for (s2, w) in entries {
                p[base + s2] += w;
            }
        }
        TabularModel {
            n_states: ns,
            n_actions: na,
            p,
        }
    }

    /// The state-to-state matrix `P^π[s][s2] = Σ_a π(a|s) P(s2|s,a)`, row-major `n_states × n_states`.
    ///
    /// # Panics
    /// If the policy's dimensions differ from the model's.
    pub fn state_transition(&self, policy: &Policy) -> Vec<f64> {
        assert_eq!(policy.n_states, self.n_states, "policy/model state count");
        assert_eq!(
            policy.n_actions, self.n_actions,
            "policy/model action count"
        );
        let ns = self.n_states;
        let mut out = vec![0.0; ns * ns];
        for s in 0..ns {
            let dst = &mut out[s * ns..(s + 1) * ns];
            for a in 0..self.n_actions {
                let pa = policy.prob(s, a);
                if pa == 0.0 {
                    continue;
                }
                for (d, &q) in dst.iter_mut().zip(self.row(s, a)) {
                    *d += pa * q;
                }
            }
        }
        out
    }
}

/// A stochastic policy: `probs[s * n_actions + a] = π(a | s)`, each row summing to 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// Action probabilities, row-stochastic `n_states × n_actions`.
    pub probs: Vec<f64>,
}

impl Policy {
    /// The deterministic policy taking `actions[s]` in state `s`.
    ///
    /// # Panics
    /// If some action is `>= n_actions`.
    pub fn deterministic(actions: &[usize], n_actions: usize) -> Policy {
        let mut probs = vec![0.0; actions.len() * n_actions];
        for (s, &a) in actions.iter().enumerate() {
            assert!(a < n_actions, "action {a} out of range in state {s}");
            probs[s * n_actions + a] = 1.0;
        }
        Policy {
            n_states: actions.len(),
            n_actions,
            probs,
        }
    }

    /// The uniformly random policy.
    pub fn uniform(n_states: usize, n_actions: usize) -> Policy {
        Policy {
            n_states,
            n_actions,
            probs: vec![1.0 / n_actions as f64; n_states * n_actions],
        }
    }

    /// The deterministic policy greedy in `q[s * n_actions + a]`; ties (and NaNs) go to the lowest action.
    ///
    /// # Panics
    /// If `q.len() != n_states * n_actions`.
    pub fn greedy(q: &[f64], n_states: usize, n_actions: usize) -> Policy {
        assert_eq!(q.len(), n_states * n_actions, "q length");
        let actions: Vec<usize> = (0..n_states)
            .map(|s| argmax(&q[s * n_actions..(s + 1) * n_actions]))
            .collect();
        Policy::deterministic(&actions, n_actions)
    }

    /// `π(a | s)`.
    pub fn prob(&self, s: usize, a: usize) -> f64 {
        self.probs[s * self.n_actions + a]
    }

    /// The most probable action in state `s` (lowest index on ties).
    pub fn action(&self, s: usize) -> usize {
        argmax(&self.probs[s * self.n_actions..(s + 1) * self.n_actions])
    }
}

/// Index of the first maximum; NaNs never win.
fn argmax(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate().skip(1) {
        if x > xs[best] || (xs[best].is_nan() && !x.is_nan()) {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::{DatasetSource, Transition};

    #[test]
    fn greedy_ties_and_action() {
        let q = [1.0, 3.0, 3.0, 0.0, 0.5, 0.5, f64::NAN, 2.0, 2.0];
        let p = Policy::greedy(&q, 3, 3);
        assert_eq!((p.action(0), p.action(1), p.action(2)), (1, 1, 1));
        assert_eq!(p.probs[..3], [0.0, 1.0, 0.0]);
        let u = Policy::uniform(2, 4);
        assert_eq!(u.action(1), 0);
        assert!((u.prob(1, 3) - 0.25).abs() < 1e-15);
    }

    #[test]
    fn state_transition_mixes_rows() {
        // 2 states, 2 actions: a0 stays, a1 swaps.
        let m = TabularModel {
            n_states: 2,
            n_actions: 2,
            p: vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0],
        };
        let pi = Policy {
            n_states: 2,
            n_actions: 2,
            probs: vec![0.25, 0.75, 1.0, 0.0],
        };
        assert_eq!(m.state_transition(&pi), vec![0.25, 0.75, 0.0, 1.0]);
        assert_eq!(m.row(1, 1), &[1.0, 0.0]);
        assert_eq!(m.prob(0, 1, 1), 1.0);
    }

    #[test]
    fn from_dataset_frequencies_and_self_loops() {
        let t = |s, a, s_next, weight| Transition {
            s,
            a,
            s_next,
            weight,
        };
        let d = Dataset {
            env: "toy".into(),
            n_states: 3,
            n_actions: 2,
            source: DatasetSource::Enumerated,
            transitions: vec![
                t(0, 0, 1, 1.0),
                t(0, 0, 2, 3.0),
                t(0, 0, 1, 1.0),
                t(2, 1, 0, 0.5),
            ],
        };
        let m = TabularModel::from_dataset(&d);
        assert_eq!(m.row(0, 0), &[0.0, 0.4, 0.6]);
        assert_eq!(m.row(2, 1), &[1.0, 0.0, 0.0]);
        // No data: self-loop.
        assert_eq!(m.row(1, 0), &[0.0, 1.0, 0.0]);
        assert_eq!(m.row(2, 0), &[0.0, 0.0, 1.0]);
    }
}
