//! Acting: `Q(s,a) = Σ_{s⁺} r(s⁺)(φ(s,a,s⁺)ᵀw + b(s,a,s⁺))` and the greedy action.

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
    reward.for_each_nonzero(|cell, r| {
        if let Some(row) = artifact.row_index(s, a, cell).and_then(|i| artifact.row(i)) {
            q += r * row.value(w);
        }
    });
    Some(q)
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
