//! The solver's tuning and its per-row violation tolerance.

use super::linalg::sqrtf;
use crate::artifact::{Artifact, Row};

/// Tuning of the device solver; [`SolverConfig::DEFAULT`] is what the project ships.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverConfig {
    /// Certified relative gap `(bound − cᵀw)/cᵀw` at which the solve stops.
    pub gap_tol: f32,
    /// Rounding part `τ` of the violation `−(φᵢᵀw + bᵢ)` tolerated in the returned `w`, as a
    /// fraction of the row's range `127·scaleᵢ·√k·R` (a bound on `|φᵢᵀw|` in the ball): row
    /// `i` may be violated by [`SolverConfig::allowed_violation`].
    pub violation_tol: f32,
    /// Relative part `ε` of the tolerated violation, as a fraction of the row's offset `bᵢ`.
    ///
    /// When `w = 0` is feasible (every `bᵢ ≥ 0`, as in the exported bases), a `w` violating
    /// no row by more than `ε·bᵢ` has `cᵀw ≤ (1 + ε)·cᵀw*`, since `w/(1 + ε)` is feasible: the
    /// tolerance buys no objective however small the offsets (the measure of far cells) are.
    pub relative_violation_tol: f32,
    /// Most passes one solve may use (then it returns its best feasible point).
    pub max_passes: u32,
    /// Half-width `δ` of the first trust region, as a fraction of `R`.
    pub trust_radius: f32,
    /// Penalty weight `ρ` of the augmented Lagrangian (rows are normalized to unit length).
    pub penalty: f32,
    /// Weight `1/τ` of the proximal term `‖y − z‖²/2τ` of each subproblem.
    pub prox: f32,
    /// Multiplier updates per restricted solve.
    pub updates: u32,
    /// Newton steps per multiplier update at most.
    pub newton: u32,
}

impl SolverConfig {
    /// The shipped configuration, tuned on 40 `fourrooms` tasks (`k = 32`). On 20 tasks of
    /// `fourrooms` (`maze`) it takes 14.0 (22.2) passes per solve on average, 19.0 (36.8) at
    /// most, and reaches a relative gap to the optimum of at most 4.0e-4 (1.0e-4), measured by
    /// the solver bench (`psm-train/benches/solver.rs`).
    pub const DEFAULT: SolverConfig = SolverConfig {
        gap_tol: 1.0e-3,
        violation_tol: 1.0e-5,
        relative_violation_tol: 1.0e-4,
        max_passes: 200,
        trust_radius: 0.25,
        penalty: 30.0,
        prox: 0.1,
        updates: 2,
        newton: 6,
    };

    pub(super) fn is_valid(&self) -> bool {
        // Positive and finite: the bits of the positive finite floats, less one, lie below
        // those of the largest one (zero, negatives, infinity and NaN wrap or exceed it).
        [
            self.gap_tol,
            self.violation_tol,
            self.relative_violation_tol,
            self.trust_radius,
            self.penalty,
            self.prox,
        ]
        .iter()
        .all(|&x| x.to_bits().wrapping_sub(1) < f32::MAX.to_bits())
            && self.max_passes >= 4
            && self.updates > 0
            && self.newton > 0
    }

    /// The violation tolerated in `row` of `artifact`: `ε·max(bᵢ, 0) + τ·127·scaleᵢ·√k·R`.
    pub fn allowed_violation(&self, artifact: &Artifact<'_>, row: &Row<'_>) -> f32 {
        self.allowed(row, self.floor(artifact.k(), artifact.radius()))
    }

    /// `τ·127·√k·R`, the rounding floor of a row per unit of its scale.
    pub(super) fn floor(&self, k: usize, radius: f32) -> f32 {
        self.violation_tol * 127.0 * sqrtf(k as f32) * radius
    }

    /// [`SolverConfig::allowed_violation`] with the floor per unit of scale already computed.
    pub(super) fn allowed(&self, row: &Row<'_>, floor: f32) -> f32 {
        self.relative_violation_tol * row.b.max(0.0) + floor * row.scale.abs()
    }
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::SolverConfig;

    #[test]
    fn a_setting_is_valid_exactly_when_positive_and_finite() {
        let values = [
            0.0,
            -0.0,
            -1.0,
            f32::MIN_POSITIVE / 2.0,
            f32::MIN_POSITIVE,
            1.0,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        let setters: [fn(&mut SolverConfig, f32); 6] = [
            |c, x| c.gap_tol = x,
            |c, x| c.violation_tol = x,
            |c, x| c.relative_violation_tol = x,
            |c, x| c.trust_radius = x,
            |c, x| c.penalty = x,
            |c, x| c.prox = x,
        ];
        for set in setters {
            for x in values {
                let mut config = SolverConfig::DEFAULT;
                set(&mut config, x);
                assert_eq!(config.is_valid(), x > 0.0 && x < f32::INFINITY, "{x}");
            }
        }
        assert!(SolverConfig::DEFAULT.is_valid());
    }
}
