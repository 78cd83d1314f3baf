//! The closed-form basis: exact successor measures of the codebook policies on a model, and
//! their best rank-`k` affine fit around the uniform policy's measure (truncated SVD).
//!
//! The fit can weigh each measure's action deviations more than its action mean: at a state
//! `s` and target `s⁺`, the `nA` rows `m(s, a, s⁺)` split into their mean over `a` and the
//! deviations from it, and only the deviations decide the greedy action. With weight `β` the
//! fit minimizes `Σ (mean error)² + β² Σ (deviation error)²` (summed over rows and codes): the
//! SVD of the measures with their deviations scaled by `β`, scaled back by `1/β` afterwards.
//! `β = 1` is the plain Frobenius fit, the yardstick the TD learner is tested against;
//! [`ADVANTAGE_WEIGHT`] is the default of `--learner closed-form` (`--advantage-weight`), and the
//! study tunes `β` over 30, 1, 10 and 100 (README, "Goal codes fitted in closed form").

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

/// The weight `β` of the action deviations in the fit of the closed-form learner. Measured in a
/// scratch experiment on goal codes at `k = 32` (exact LP, exact models): `β = 30` and `100` tie,
/// `10` is worse on `maze`, and against `β = 1` it lifts goal-with-hazard tasks from 0.78–0.81 to
/// 0.92–0.98 without slip.
pub const ADVANTAGE_WEIGHT: f64 = 30.0;

/// Replaces every entry `x` of `m` by `μ + factor·(x − μ)`, where `μ` is the mean over the
/// actions of its state and target in the same column (rows `(s·nA + a)·nS + s⁺`).
fn scale_action_deviations(m: &mut Mat<f64>, n_states: usize, n_actions: usize, factor: f64) {
    for z in 0..m.ncols() {
        for s in 0..n_states {
            for s_plus in 0..n_states {
                let row = |a: usize| (s * n_actions + a) * n_states + s_plus;
                let mean = (0..n_actions).map(|a| m[(row(a), z)]).sum::<f64>() / n_actions as f64;
                for a in 0..n_actions {
                    let x = &mut m[(row(a), z)];
                    *x = mean + factor * (*x - mean);
                }
            }
        }
    }
}

/// The best rank-`k` affine fit `m_z ≈ Φ w_z + b`, with `b` the uniform policy's measure, in the
/// metric that weighs action deviations by `advantage_weight` (`β` of the module doc; 1 for
/// the Frobenius fit). `advantage_weight` must be positive and finite.
pub fn closed_form_basis(
    model: &TabularModel,
    codebook: &Codebook,
    k: usize,
    gamma: f64,
    advantage_weight: f64,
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
    if advantage_weight != 1.0 {
        scale_action_deviations(&mut centered, ns, na, advantage_weight);
    }
    let svd = centered.thin_svd().map_err(|_| FitError::Svd)?;
    let (u, s, v) = (svd.U(), svd.S().column_vector(), svd.V());
    let mut phi = Mat::from_fn(rows, k, |i, j| u[(i, j)]);
    if advantage_weight != 1.0 {
        scale_action_deviations(&mut phi, ns, na, advantage_weight.recip());
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::world::grid::GridWorld;
    use crate::world::maps::GridMap;

    /// Two rooms joined by a door, with slip, and its goal codes.
    fn rooms() -> (TabularModel, Codebook) {
        let map = GridMap::parse("rooms", "...#...\n.......\n...#...").unwrap();
        let dataset = Dataset::enumerate(&GridWorld::new(map, 0.1).unwrap());
        let codebook = Codebook::goals(&dataset, 64, 0.95, 0);
        (TabularModel::from_dataset(&dataset), codebook)
    }

    /// Squared errors of the fitted code measures: in total, and of their action deviations.
    fn errors(basis: &Basis, exact: &Mat<f64>) -> (f64, f64) {
        let (ns, na) = (basis.n_states, basis.n_actions);
        let fitted: Vec<Vec<f64>> = (0..exact.ncols())
            .map(|z| {
                let w: Vec<f64> = (0..basis.k).map(|j| basis.w_codes[(z, j)]).collect();
                basis.measure(&w)
            })
            .collect();
        let residual = Mat::from_fn(exact.nrows(), exact.ncols(), |i, z| {
            exact[(i, z)] - fitted[z][i]
        });
        let mut means = residual.clone();
        scale_action_deviations(&mut means, ns, na, 0.0);
        (
            residual.squared_norm_l2(),
            (&residual - &means).squared_norm_l2(),
        )
    }

    #[test]
    fn the_weighted_fit_trades_total_error_for_action_deviation_error() {
        let (model, codebook) = rooms();
        assert_eq!(codebook.len(), 19);
        let exact = code_measures(&model, &codebook, 0.95);
        let fit = |beta| closed_form_basis(&model, &codebook, 8, 0.95, beta).unwrap();
        let (plain_total, plain_deviation) = errors(&fit(1.0), &exact);
        let (weighted_total, weighted_deviation) = errors(&fit(ADVANTAGE_WEIGHT), &exact);
        // The Frobenius fit is the best in total; the weighted one, in the deviations.
        assert!(
            plain_total < weighted_total,
            "{plain_total} {weighted_total}"
        );
        assert!(
            weighted_deviation < 0.8 * plain_deviation,
            "{weighted_deviation} {plain_deviation}"
        );
    }

    #[test]
    fn at_full_rank_every_weight_fits_the_codes_exactly() {
        let (model, codebook) = rooms();
        let exact = code_measures(&model, &codebook, 0.95);
        let scale = exact.squared_norm_l2();
        for beta in [1.0, ADVANTAGE_WEIGHT, 1e3] {
            let basis = closed_form_basis(&model, &codebook, codebook.len(), 0.95, beta).unwrap();
            let (total, _) = errors(&basis, &exact);
            assert!(total < 1e-20 * scale, "beta {beta}: {total}");
        }
    }

    #[test]
    fn scaling_the_deviations_keeps_the_action_means_and_inverts() {
        let mut m = Mat::from_fn(2 * 3 * 2, 2, |i, z| ((i * 7 + z * 3) % 5) as f64 - 1.5);
        let original = m.clone();
        scale_action_deviations(&mut m, 2, 3, 4.0);
        // Row (s, a, s+) = (0, 1, 1) against the mean of (0, ·, 1): rows 1, 3, 5.
        let mean = (original[(1, 0)] + original[(3, 0)] + original[(5, 0)]) / 3.0;
        assert!((m[(3, 0)] - (mean + 4.0 * (original[(3, 0)] - mean))).abs() < 1e-12);
        scale_action_deviations(&mut m, 2, 3, 0.25);
        assert!((&m - &original).norm_max() < 1e-12);
    }
}
