//! Acting: `Q(s,a) = Σ_{s⁺} r(s⁺)(φ(s,a,s⁺)ᵀw + b(s,a,s⁺))` and the greedy action. A dense
//! reward is weighed less its mean `r̄`, which is added back: `Q = r̄ + Σ (r − r̄)·m`, the same
//! for measures of mass 1, and free of the rows' mass errors times `r̄`
//! ([`Reward::for_each_centred`]).

use crate::artifact::Artifact;
use crate::reward::Reward;

/// `Q(s, a)` for reward weights `w`, or `None` when `s` or `a` is out of range.
pub fn q_value(
    artifact: &Artifact<'_>,
    w: &[f32],
    reward: &Reward<'_>,
    s: usize,
    a: usize,
) -> Option<f32> {
    if s >= artifact.n_states() || a >= artifact.n_actions() {
        return None;
    }
    let mut q = 0.0;
    let centre = reward.for_each_centred(|cell, r| {
        if let Some(row) = artifact.row_index(s, a, cell).and_then(|i| artifact.row(i)) {
            q += r * row.value(w);
        }
    });
    Some(q + centre)
}

/// The action maximizing `Q(s, ·)` (ties go to the lowest index), or `None` for a bad state.
pub fn greedy_action(
    artifact: &Artifact<'_>,
    w: &[f32],
    reward: &Reward<'_>,
    s: usize,
) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for a in 0..artifact.n_actions() {
        let q = q_value(artifact, w, reward, s, a)?;
        if best.is_none_or(|(_, bq)| q > bq) {
            best = Some((a, q));
        }
    }
    best.map(|(a, _)| a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::tests::Owned;

    /// Two cells, two actions, `k = 1` with `φ = 0`: each row is its offset. From cell 0,
    /// action 0 reaches the cells with `(0.30, 0.70)` (mass 1) and action 1 with `(0.31, 0.70)`:
    /// more on the worse cell, and a mass 0.01 too large, as a rounded row can have.
    fn rows_with_a_mass_error() -> Owned {
        let b = [0.30, 0.70, 0.31, 0.70, 0.5, 0.5, 0.5, 0.5];
        Owned::new(2, 2, 1, &[0; 8], &b, &[0.0, 0.0])
    }

    #[test]
    fn a_dense_rewards_mean_does_not_reach_q_through_the_rows_mass_errors() {
        let owned = rows_with_a_mass_error();
        let bytes = owned.encode();
        let artifact = Artifact::decode(&bytes).unwrap();
        for shift in [0.0f32, 10.0, -40.0] {
            let dense = [shift, shift + 0.1];
            let reward = Reward::Dense(&dense);
            // Uncentred, action 1 would be worth 0.31·r₀ + 0.70·r₁, ahead of action 0 by 0.01·r₀
            // for any r₀ > 0.07.
            assert_eq!(
                greedy_action(&artifact, &[0.0], &reward, 0),
                Some(0),
                "{shift}"
            );
            let q0 = q_value(&artifact, &[0.0], &reward, 0, 0).unwrap();
            let q1 = q_value(&artifact, &[0.0], &reward, 0, 1).unwrap();
            // Centred: 0.30·(−0.05) + 0.70·0.05 against 0.31·(−0.05) + 0.70·0.05.
            assert!((q0 - q1 - 5.0e-4).abs() < 2.0e-5, "{shift}: {q0} {q1}");
            assert!((q0 - (shift + 0.07)).abs() < 1.0e-5, "{shift}: {q0}");
        }
        // A sparse reward is weighed as it is.
        let sparse = Reward::Sparse(&[(0, 10.0), (1, 10.1)]);
        assert_eq!(greedy_action(&artifact, &[0.0], &sparse, 0), Some(1));
    }
}
