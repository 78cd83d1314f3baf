//! The reward-weight problem solved on the device by accelerated projected gradient.
//!
//! For a reward `r`, the core maximizes `cᵀw` with `c = Σ_{s⁺} r(s⁺) φ̄(s⁺)` subject to
//! `φᵢᵀw + bᵢ ≥ 0` for every row `i = (s,a,s⁺)` and `‖w‖₂ ≤ R`. It minimizes the
//! row-normalized quadratic penalty `−ĉᵀw + (μ/2) Σᵢ min(0, φᵢᵀw + bᵢ)² / ‖φᵢ‖²` over the ball
//! (`ĉ = c/‖c‖`; each term is the squared distance to the row's half-space, the diagonal row
//! preconditioning first-order LP solvers such as PDLP apply). Each of `stages` stages runs
//! `stage_passes` steps of adaptive projected gradient descent (Malitsky & Mishchenko, "Adaptive
//! gradient descent without descent", 2020), whose step follows the local curvature
//! `‖Δw‖ / 2‖Δ∇‖` of the rows violated *now* rather than a global bound over all rows; between
//! stages `μ` grows by `mu_growth` (continuation), warm-started. A repair pass then shrinks `w`
//! toward the shipped feasible anchor `w_f` until no row is violated by more than
//! `violation_tol`, and a last pass measures the result. The budget is fixed:
//! `stages · stage_passes + 2` passes.
//!
//! Every pass streams the rows from the artifact, so RAM is a handful of `[f32; K]` arrays,
//! independent of the number of rows: see [`Solver::WORKSPACE_BYTES`].

use crate::artifact::Artifact;
use crate::error::SolveError;
use crate::reward::Reward;

/// Tuning of the device solver; [`SolverConfig::DEFAULT`] is what the project ships.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverConfig {
    /// Number of penalty stages.
    pub stages: u32,
    /// Gradient passes over the basis per stage.
    pub stage_passes: u32,
    /// Penalty weight of the first stage.
    pub mu_start: f32,
    /// Factor by which `μ` grows between stages.
    pub mu_growth: f32,
    /// Largest violation `−(φᵢᵀw + bᵢ)` tolerated in the returned `w`.
    pub violation_tol: f32,
}

impl SolverConfig {
    /// The shipped configuration: 1002 passes. Tuned on 40 `fourrooms` tasks (`k = 32`), where
    /// the largest relative gap to the exact optimum fell as about `1/passes`.
    pub const DEFAULT: SolverConfig = SolverConfig {
        stages: 4,
        stage_passes: 250,
        mu_start: 1.0,
        mu_growth: 10.0,
        violation_tol: 1.0e-5,
    };

    /// Passes over the basis one solve takes: the stages, the repair and the check.
    pub const fn total_passes(&self) -> u32 {
        self.stages
            .saturating_mul(self.stage_passes)
            .saturating_add(2)
    }

    fn is_valid(&self) -> bool {
        let positive = |x: f32| x.is_finite() && x > 0.0;
        self.stages > 0
            && self.stage_passes > 0
            && positive(self.mu_start)
            && self.mu_growth.is_finite()
            && self.mu_growth >= 1.0
            && positive(self.violation_tol)
    }
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveStatus {
    /// All stages ran and the repair kept at least 99% of the step from the anchor.
    Converged,
    /// The repair had to shrink `w` by more than 1% toward the anchor: more passes would help.
    Repaired,
    /// The objective does not depend on `w` (e.g. a zero reward); `w` is the anchor.
    Trivial,
}

/// The result of a solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solution<const K: usize> {
    /// The reward weights.
    pub w: [f32; K],
    /// Passes over the basis used, including repair and check.
    pub passes: u32,
    /// How the solve ended.
    pub status: SolveStatus,
    /// `cᵀw`, the part of the objective that depends on `w`.
    pub objective: f32,
    /// Largest `−(φᵢᵀw + bᵢ)` over the rows (≤ 0 when every row is satisfied).
    pub max_violation: f32,
    /// Fraction `t` of the step from the anchor kept by the repair (`1` = no repair).
    pub repair_scale: f32,
    /// A certified upper bound on the exact optimum `cᵀw*` of the device's LP (up to `f32`
    /// rounding): the Lagrangian dual bound `R‖c + Φᵀλ‖ + λᵀb` at the penalty's multipliers
    /// `λᵢ = μ·max(0, −(φᵢᵀw + bᵢ))/‖φᵢ‖²`, the smallest over all descent passes.
    pub objective_bound: f32,
}

impl<const K: usize> Solution<K> {
    /// `(objective_bound − objective)/objective`: an upper bound on the relative gap to the
    /// exact optimum (infinite when the objective is not positive).
    pub fn relative_gap_bound(&self) -> f32 {
        if self.objective > 0.0 {
            ((self.objective_bound - self.objective) / self.objective).max(0.0)
        } else {
            f32::INFINITY
        }
    }
}

/// Where a solve stands after [`Solver::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress<const K: usize> {
    /// More passes are needed.
    Running {
        /// Passes used so far.
        passes: u32,
    },
    /// The solve is finished.
    Done(Solution<K>),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Idle,
    Descent,
    Repair,
    Check,
    Done,
}

/// Projected-gradient solver with `O(K)` state; `K` must equal the artifact's `k`.
#[derive(Clone, Debug)]
pub struct Solver<const K: usize> {
    w: [f32; K],
    w_prev: [f32; K],
    g: [f32; K],
    g_prev: [f32; K],
    c: [f32; K],
    anchor: [f32; K],
    c_norm: f32,
    step: f32,
    theta: f32,
    mu: f32,
    radius: f32,
    norm_bound: f32,
    repair_scale: f32,
    dual_bound: f32,
    passes: u32,
    stage: u32,
    stage_pass: u32,
    warm: bool,
    status: SolveStatus,
    phase: Phase,
    config: SolverConfig,
    last: Option<Solution<K>>,
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f32]) -> f32 {
    libm::sqrtf(dot(a, a))
}

fn project_ball(w: &mut [f32], radius: f32) {
    let n = norm(w);
    if n > radius {
        let s = radius / n;
        w.iter_mut().for_each(|x| *x *= s);
    }
}

impl<const K: usize> Default for Solver<K> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const K: usize> Solver<K> {
    /// Bytes of RAM the solver needs (its whole state), independent of the number of rows.
    pub const WORKSPACE_BYTES: usize = core::mem::size_of::<Self>();

    /// A solver with no warm start.
    pub const fn new() -> Self {
        Solver {
            w: [0.0; K],
            w_prev: [0.0; K],
            g: [0.0; K],
            g_prev: [0.0; K],
            c: [0.0; K],
            anchor: [0.0; K],
            c_norm: 0.0,
            step: 0.0,
            theta: 0.0,
            mu: 0.0,
            radius: 0.0,
            norm_bound: 1.0,
            repair_scale: 1.0,
            dual_bound: f32::INFINITY,
            passes: 0,
            stage: 0,
            stage_pass: 0,
            warm: false,
            status: SolveStatus::Converged,
            phase: Phase::Idle,
            config: SolverConfig::DEFAULT,
            last: None,
        }
    }

    /// The current iterate (the last solution once a solve is done).
    pub fn w(&self) -> &[f32; K] {
        &self.w
    }

    /// The last finished solution, if any.
    pub fn last_solution(&self) -> Option<&Solution<K>> {
        self.last.as_ref()
    }

    /// Forgets the warm start, so the next solve starts from the anchor.
    pub fn reset(&mut self) {
        self.warm = false;
        self.phase = Phase::Idle;
    }

    /// Starts a solve for `reward`, warm-starting from the previous `w` when there is one.
    pub fn start(
        &mut self,
        artifact: &Artifact<'_>,
        reward: &Reward<'_>,
        config: &SolverConfig,
    ) -> Result<(), SolveError> {
        if artifact.k() != K {
            return Err(SolveError::DimensionMismatch {
                artifact_k: artifact.k(),
                solver_k: K,
            });
        }
        if !config.is_valid() {
            return Err(SolveError::BadConfig);
        }
        reward.validate(artifact.n_states())?;
        self.config = *config;
        self.radius = artifact.radius();
        self.norm_bound = artifact.norm_bound();
        self.c = [0.0; K];
        let c = &mut self.c;
        reward.for_each_nonzero(|cell, r| {
            for (cj, p) in c.iter_mut().zip(artifact.phibar(cell)) {
                *cj += r * p;
            }
        });
        self.c_norm = norm(&self.c);
        self.anchor = [0.0; K];
        for (a, v) in self.anchor.iter_mut().zip(artifact.w_feasible()) {
            *a = v;
        }
        if !self.warm {
            self.w = self.anchor;
        }
        project_ball(&mut self.w, self.radius);
        self.mu = config.mu_start;
        self.stage = 0;
        self.stage_pass = 0;
        self.passes = 0;
        self.repair_scale = 1.0;
        self.dual_bound = f32::INFINITY;
        self.status = SolveStatus::Converged;
        self.phase = if self.c_norm > f32::MIN_POSITIVE {
            let inv = 1.0 / self.c_norm;
            self.c.iter_mut().for_each(|x| *x *= inv);
            Phase::Descent
        } else {
            self.w = self.anchor;
            self.status = SolveStatus::Trivial;
            self.dual_bound = 0.0;
            Phase::Check
        };
        Ok(())
    }

    /// Runs at most `max_passes` passes over the basis and reports where the solve stands.
    pub fn step(&mut self, artifact: &Artifact<'_>, max_passes: u32) -> Progress<K> {
        for _ in 0..max_passes {
            match self.phase {
                Phase::Idle => return Progress::Running { passes: 0 },
                Phase::Done => break,
                Phase::Descent => self.descent_pass(artifact),
                Phase::Repair => self.repair_pass(artifact),
                Phase::Check => self.check_pass(artifact),
            }
            self.passes += 1;
        }
        match (self.phase, self.last) {
            (Phase::Done, Some(solution)) => Progress::Done(solution),
            _ => Progress::Running {
                passes: self.passes,
            },
        }
    }

    /// Solves `reward` to completion within the configured pass budget.
    pub fn solve(
        &mut self,
        artifact: &Artifact<'_>,
        reward: &Reward<'_>,
        config: &SolverConfig,
    ) -> Result<Solution<K>, SolveError> {
        self.start(artifact, reward, config)?;
        loop {
            if let Progress::Done(solution) = self.step(artifact, u32::MAX) {
                return Ok(solution);
            }
        }
    }

    /// `g = −ĉ + μ Σᵢ min(0, φᵢᵀw + bᵢ) φᵢ / ‖φᵢ‖²`, one streaming pass.
    ///
    /// With `λᵢ = −μ min(0, φᵢᵀw + bᵢ)/‖φᵢ‖² ≥ 0` this is `g = −(ĉ + Φᵀλ)`, so the same pass
    /// yields the dual bound `max_{‖w‖≤R} ĉᵀw + λᵀ(Φw + b) = R‖g‖ + λᵀb ≥ ĉᵀw*`.
    fn gradient(&mut self, artifact: &Artifact<'_>) {
        let mu = self.mu;
        for (g, c) in self.g.iter_mut().zip(&self.c) {
            *g = -c;
        }
        let mut lambda_b = 0.0f32;
        for row in artifact.rows() {
            let v = row.value(&self.w);
            if v < 0.0 {
                let norm2 = row.norm_squared();
                if norm2 > 0.0 {
                    let lambda = -mu * v / norm2;
                    row.add_scaled_to(-lambda, &mut self.g);
                    lambda_b += lambda * row.b;
                }
            }
        }
        let bound = self.radius * norm(&self.g) + lambda_b;
        if bound < self.dual_bound {
            self.dual_bound = bound;
        }
    }

    fn descent_pass(&mut self, artifact: &Artifact<'_>) {
        self.gradient(artifact);
        if self.stage_pass == 0 {
            // First step of a stage: a small step sets up the curvature estimate.
            self.step = 1.0e-3 / (self.mu * self.norm_bound);
            self.theta = f32::INFINITY;
        } else {
            let mut dx2 = 0.0;
            let mut dg2 = 0.0;
            for (((w, wp), g), gp) in self
                .w
                .iter()
                .zip(&self.w_prev)
                .zip(&self.g)
                .zip(&self.g_prev)
            {
                dx2 += (w - wp) * (w - wp);
                dg2 += (g - gp) * (g - gp);
            }
            let grow = libm::sqrtf(1.0 + self.theta) * self.step;
            let local = if dg2 > 0.0 {
                0.5 * libm::sqrtf(dx2) / libm::sqrtf(dg2)
            } else {
                2.0 * self.step
            };
            let step = grow.min(local);
            self.theta = step / self.step;
            self.step = step;
        }
        self.w_prev = self.w;
        self.g_prev = self.g;
        for (w, g) in self.w.iter_mut().zip(&self.g) {
            *w -= self.step * g;
        }
        project_ball(&mut self.w, self.radius);
        self.stage_pass += 1;
        if self.stage_pass >= self.config.stage_passes {
            self.stage_pass = 0;
            self.stage += 1;
            self.mu *= self.config.mu_growth;
            if self.stage >= self.config.stages {
                self.phase = Phase::Repair;
            }
        }
    }

    fn repair_pass(&mut self, artifact: &Artifact<'_>) {
        // Aim at half the tolerance so that f32 rounding cannot push a row past it.
        let tol = 0.5 * self.config.violation_tol;
        let mut t = 1.0f32;
        for row in artifact.rows() {
            let v = row.value(&self.w);
            if v < -tol {
                let va = row.value(&self.anchor);
                let denominator = va - v;
                if denominator > 0.0 {
                    t = t.min(((va + tol) / denominator).max(0.0));
                }
            }
        }
        if t < 1.0 {
            for (w, a) in self.w.iter_mut().zip(&self.anchor) {
                *w = a + t * (*w - a);
            }
        }
        self.repair_scale = t;
        if t < 0.99 && self.status == SolveStatus::Converged {
            self.status = SolveStatus::Repaired;
        }
        self.phase = Phase::Check;
    }

    fn check_pass(&mut self, artifact: &Artifact<'_>) {
        let max_violation = artifact
            .rows()
            .map(|row| -row.value(&self.w))
            .fold(f32::NEG_INFINITY, f32::max);
        let solution = Solution {
            w: self.w,
            passes: self.passes + 1,
            status: self.status,
            objective: dot(&self.c, &self.w) * self.c_norm,
            max_violation,
            repair_scale: self.repair_scale,
            objective_bound: self.dual_bound * self.c_norm,
        };
        self.last = Some(solution);
        self.warm = true;
        self.phase = Phase::Done;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::tests::box_artifact;
    use crate::policy::{greedy_action, q_value};

    const WORKSPACE_32: usize = 988;

    #[test]
    fn workspace_is_a_few_vectors_of_k() {
        // Six [f32; K] vectors, the last solution (one more) and a few scalars.
        assert_eq!(Solver::<32>::WORKSPACE_BYTES, WORKSPACE_32);
        const { assert!(Solver::<32>::WORKSPACE_BYTES <= 2048) };
        const { assert!(Solver::<64>::WORKSPACE_BYTES < 2 * Solver::<32>::WORKSPACE_BYTES) };
        assert_eq!(SolverConfig::DEFAULT.total_passes(), 1002);
    }

    #[test]
    fn finds_the_vertex_of_a_box() {
        let owned = box_artifact();
        let bytes = owned.encode();
        let art = Artifact::decode(&bytes).unwrap();
        let mut solver = Solver::<2>::new();
        // c = φ̄(0) + 0.5 φ̄(1) = (1, 0.5): the optimum is the corner (1, 1), objective 1.5.
        let reward = [(0u16, 1.0f32), (1, 0.5)];
        let solution = solver
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        assert!((solution.objective - 1.5).abs() < 1.5e-3, "{solution:?}");
        // The dual bound certifies the optimum from above, and closely.
        assert!(
            solution.objective_bound >= 1.5 * (1.0 - 1e-6),
            "{solution:?}"
        );
        assert!(solution.relative_gap_bound() < 2e-3, "{solution:?}");
        assert!(
            solution.max_violation <= SolverConfig::DEFAULT.violation_tol,
            "{solution:?}"
        );
        assert_eq!(solution.passes, SolverConfig::DEFAULT.total_passes());
        assert_eq!(solution.status, SolveStatus::Converged);
        let q = q_value(&art, &solution.w, &Reward::Sparse(&reward), 0, 0).unwrap();
        assert!(q > 0.0);
        assert_eq!(
            greedy_action(&art, &solution.w, &Reward::Sparse(&reward), 1),
            Some(0)
        );
    }

    #[test]
    fn stepping_in_slices_gives_the_same_answer_as_solving() {
        let owned = box_artifact();
        let bytes = owned.encode();
        let art = Artifact::decode(&bytes).unwrap();
        let reward = [(0u16, 1.0f32), (1, -0.3)];
        let whole = Solver::<2>::new()
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        let mut solver = Solver::<2>::new();
        solver
            .start(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        let mut ticks = 0;
        let sliced = loop {
            ticks += 1;
            if let Progress::Done(s) = solver.step(&art, 7) {
                break s;
            }
        };
        assert_eq!(whole, sliced);
        assert_eq!(ticks, SolverConfig::DEFAULT.total_passes().div_ceil(7));
    }

    #[test]
    fn rejects_bad_input_with_typed_errors() {
        let owned = box_artifact();
        let bytes = owned.encode();
        let art = Artifact::decode(&bytes).unwrap();
        let mut wrong_k = Solver::<3>::new();
        assert_eq!(
            wrong_k.start(&art, &Reward::Sparse(&[(0, 1.0)]), &SolverConfig::DEFAULT),
            Err(SolveError::DimensionMismatch {
                artifact_k: 2,
                solver_k: 3
            })
        );
        let mut solver = Solver::<2>::new();
        assert_eq!(
            solver.start(&art, &Reward::Sparse(&[(5, 1.0)]), &SolverConfig::DEFAULT),
            Err(SolveError::Reward(crate::RewardError::CellOutOfRange {
                cell: 5
            }))
        );
        let bad = SolverConfig {
            mu_start: f32::NAN,
            ..SolverConfig::DEFAULT
        };
        assert_eq!(
            solver.start(&art, &Reward::Sparse(&[(0, 1.0)]), &bad),
            Err(SolveError::BadConfig)
        );
        let zero = solver
            .solve(&art, &Reward::Dense(&[0.0, 0.0]), &SolverConfig::DEFAULT)
            .unwrap();
        assert_eq!(zero.status, SolveStatus::Trivial);
        assert_eq!(zero.w, [0.0, 0.0]);
    }
}
