//! Acting: `Q(s,a) = max(Σ_{s⁺} r(s⁺)(φ(s,a,s⁺)ᵀw + b(s,a,s⁺)), Σ_{s⁺} r(s⁺) b(s,a,s⁺))`, the
//! better of the solved measure and the offset `b` (the uniform policy's measure) in every
//! `(s, a)`, and the greedy action on it: generalized policy improvement over the two measures
//! the artifact holds. A dense reward is weighed less its mean `r̄`, which is added back:
//! `Q = r̄ + Σ (r − r̄)·m`, the same for measures of mass 1, and free of the rows' mass errors
//! times `r̄` ([`Reward::for_each_centred`]).

use crate::artifact::Artifact;
use crate::reward::Reward;

/// `Q(s, a)` for reward weights `w` (the larger of the values of `φw + b` and of `b`), or
/// `None` when `s` or `a` is out of range.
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
    Some(q_in_range(artifact, w, reward, s, a))
}

/// [`q_value`] for an `(s, a)` already checked.
fn q_in_range(artifact: &Artifact<'_>, w: &[f32], reward: &Reward<'_>, s: usize, a: usize) -> f32 {
    let (mut q_phi, mut q_b) = (0.0, 0.0);
    let centre = reward.for_each_centred(|cell, r| {
        if let Some(row) = artifact.row_index(s, a, cell).and_then(|i| artifact.row(i)) {
            q_phi += r * row.dot(w);
            q_b += r * row.b;
        }
    });
    q_b + q_phi.max(0.0) + centre
}

/// The action maximizing `Q(s, ·)` (ties go to the lowest index), or `None` for a bad state.
pub fn greedy_action(
    artifact: &Artifact<'_>,
    w: &[f32],
    reward: &Reward<'_>,
    s: usize,
) -> Option<usize> {
    if s >= artifact.n_states() {
        return None;
    }
    let mut best: Option<(usize, f32)> = None;
    for a in 0..artifact.n_actions() {
        let q = q_in_range(artifact, w, reward, s, a);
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

    #[test]
    fn the_device_acts_on_the_better_of_the_solved_measure_and_the_offset() {
        // From cell 0, action 0 reaches cell 1 with 0.8 whatever `w`; action 1 with 0.9 under
        // `b`, and `φ = (64, −64)/127` moves mass off cell 1 for `w > 0`.
        let q = [0, 0, 64, -64, 0, 0, 0, 0];
        let b = [0.2, 0.8, 0.1, 0.9, 0.5, 0.5, 0.5, 0.5];
        let bytes = Owned::new(2, 2, 1, &q, &b, &[0.0, 0.0]).encode();
        let artifact = Artifact::decode(&bytes).unwrap();
        let reward = Reward::Sparse(&[(1, 1.0)]);
        let at = |w: f32, a| q_value(&artifact, &[w], &reward, 0, a).unwrap();
        let moved = 64.0 / 127.0;
        // At `w = 1` the measure values action 1 at 0.9 − 0.504, below action 0's 0.8, but the
        // offset's 0.9 is the larger: the device takes action 1.
        assert!((at(1.0, 1) - 0.9).abs() < 1e-6 && (at(1.0, 0) - 0.8).abs() < 1e-6);
        assert_eq!(greedy_action(&artifact, &[1.0], &reward, 0), Some(1));
        // At `w = −1` the measure's 0.9 + 0.504 is the larger.
        assert!((at(-1.0, 1) - (0.9 + moved)).abs() < 1e-6);
        // Rewarding cell 0 instead, the measure at `w = 2` is the larger: 0.1 + 2 · 0.504.
        let on_0 = Reward::Sparse(&[(0, 1.0)]);
        let q1 = q_value(&artifact, &[2.0], &on_0, 0, 1).unwrap();
        assert!((q1 - (0.1 + 2.0 * moved)).abs() < 1e-6, "{q1}");
        assert_eq!(q_value(&artifact, &[1.0], &reward, 2, 0), None);
        assert_eq!(greedy_action(&artifact, &[1.0], &reward, 2), None);
    }
}
