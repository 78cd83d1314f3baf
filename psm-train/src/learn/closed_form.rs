//! The closed-form reference basis: exact successor measures of the codebook policies on a
//! model, and their best rank-`k` affine fit around the uniform policy's measure (truncated SVD).
//!
//! It is the yardstick the TD learner is tested against, not a replacement for it.

use crate::data::codebook::Codebook;
use crate::eval::oracle::successor_measure;
use crate::learn::basis::Basis;
use crate::world::model::{Policy, TabularModel};
use faer::Mat;
use std::fmt;

/// Why a closed-form fit failed.
#[derive(Debug, Clone, PartialEq)]
pub enum FitError {
    /// `k` exceeds the number of codes or rows.
    RankTooLarge {
        /// The requested rank.
        k: usize,
        /// The largest possible rank.
        max: usize,
    },
    /// The SVD did not converge.
    Svd,
}

impl fmt::Display for FitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FitError::RankTooLarge { k, max } => {
                write!(f, "rank k={k} exceeds the largest possible rank {max}")
            }
            FitError::Svd => write!(f, "the SVD did not converge"),
        }
    }
}

impl std::error::Error for FitError {}

/// Exact successor measures of every code's policy, one column per code.
pub fn code_measures(model: &TabularModel, codebook: &Codebook, gamma: f64) -> Mat<f64> {
    let rows = model.n_states * model.n_actions * model.n_states;
    let mut out = Mat::zeros(rows, codebook.len());
    for z in 0..codebook.len() {
        let m = successor_measure(model, &codebook.policy(z), gamma);
        for (i, v) in m.into_iter().enumerate() {
            out[(i, z)] = v;
        }
    }
    out
}

/// The best rank-`k` affine fit `m_z ≈ Φ w_z + b` with `b` the uniform policy's measure.
pub fn closed_form_basis(
    model: &TabularModel,
    codebook: &Codebook,
    k: usize,
    gamma: f64,
) -> Result<Basis, FitError> {
    let (ns, na) = (model.n_states, model.n_actions);
    let rows = ns * na * ns;
    let max = codebook.len().min(rows);
    if k == 0 || k > max {
        return Err(FitError::RankTooLarge { k, max });
    }
    let b = successor_measure(model, &Policy::uniform(ns, na), gamma);
    let mut centered = code_measures(model, codebook, gamma);
    for z in 0..codebook.len() {
        for (i, bi) in b.iter().enumerate() {
            centered[(i, z)] -= bi;
        }
    }
    let svd = centered.thin_svd().map_err(|_| FitError::Svd)?;
    let (u, s, v) = (svd.U(), svd.S().column_vector(), svd.V());
    let phi = Mat::from_fn(rows, k, |i, j| u[(i, j)]);
    let w_codes = Mat::from_fn(codebook.len(), k, |z, j| v[(z, j)] * s[j]);
    Ok(Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma,
        phi,
        b,
        w_codes,
    })
}
