//! The data, the second stage: reward-free transitions of a world ([`dataset`]: enumerated or
//! random walks on a grid; [`explore`]: exploration of a continuous plant, recorded between
//! its cells), the codebook of policies the basis is fitted to ([`codebook`], grown by
//! [`adversarial`] for the adversarial kind), the `.npy` files they can be saved as ([`npy`])
//! and logged transitions of a continuous plant cut into cells by a spec ([`transitions`]).
//!
//! In flow a world and seeds; out flow a [`dataset::Dataset`] and a codebook, to the learners
//! and to every method.

pub mod adversarial;
pub mod codebook;
pub mod dataset;
pub mod explore;
pub mod npy;
pub mod transitions;
