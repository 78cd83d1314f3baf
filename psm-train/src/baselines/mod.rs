//! The zero-shot methods PSM is compared with. Each learns, from the same reward-free dataset
//! and with the same representation size `k` as PSM, something that answers any reward over
//! states with a Q table; the harness acts greedily on it and scores it against the oracle.
//!
//! Every method has a `Config` of hyperparameters (serializable, so the chosen one is written in
//! the report) and a `tuning_grid()` of candidate configurations; the study gives every
//! method with hyperparameters the same number of candidates ([`TUNING_BUDGET`]) and picks one
//! on validation tasks. The interface lives in [`crate::methods`], beside PSM's own entry.
//!
//! Methods: [`fb`] (forward–backward representations) and [`hilp`] (Hilbert representations
//! with successor features), both with a code-conditioned network trained by manual gradients
//! and Adam on the tabular statistics of the dataset; [`laplacian_sf`] (Laplacian features with
//! the uniform policy's successor features); [`uniform_sr`] (greedy on the uniform policy's
//! successor measure); [`model_based`] (value iteration on the empirical model).

pub mod fb;
pub mod hilp;
pub mod laplacian_sf;
pub mod model_based;
pub mod uniform_sr;
mod zcond;

pub use crate::methods::{Setting, ZeroShot, TUNING_BUDGET};
