//! The data, the second stage: reward-free transitions of a world ([`dataset`]: enumerated or
//! random walks on a grid; [`explore`]: exploration of a continuous plant, recorded between
//! its cells), the codebook of policies the basis is fitted to ([`codebook`], grown by
//! [`adversarial`] for the adversarial kind) and the `.npy` files they can be saved as
//! ([`npy`]).
//!
//! In flow a world and seeds; out flow a [`dataset::Dataset`] and a codebook, to the learners
//! and to every method.

pub mod adversarial;
pub mod codebook;
pub mod dataset;
pub mod explore;
pub mod npy;
