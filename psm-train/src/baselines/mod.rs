//! The zero-shot methods PSM is compared with. Each learns, from the same reward-free dataset
//! and with the same representation size `k` as PSM, something that answers any reward over
//! states with a Q table; the harness acts greedily on it and scores it against the oracle.
//!
//! Every method has a `Config` of hyperparameters (serializable, so the chosen one is written in
//! the report) and a `tuning_grid()` of candidate configurations; the harness gives every
//! method the same number of candidates ([`TUNING_BUDGET`]) and picks one on validation tasks.

use crate::dataset::Dataset;
use crate::model::Policy;

/// Candidate configurations every method with hyperparameters gets (its `tuning_grid()` length).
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
