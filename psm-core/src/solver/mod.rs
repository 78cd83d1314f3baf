//! The reward-weight problem solved on the device by cutting planes over a small working set.
//!
//! For a reward `r`, the core maximizes `cᵀw` with `c = Σ_{s⁺} r(s⁺) φ̄(s⁺)` subject to
//! `φᵢᵀw + bᵢ ≥ 0` for every row `i = (s,a,s⁺)` and `‖w‖₂ ≤ R`. Few rows bind at the optimum
//! (on `fourrooms` with `k = 32`: 32 of 23 120), so the solver keeps a working set of at most
//! `2K` ([`Solver::WORKING_SET`]) row indices with their multipliers and a copy of each row in
//! `f32` (8.5 KiB at `k = 32`, so that its sweeps neither decode the artifact nor convert bytes),
//! and alternates two kinds of work:
//!
//! * **Restricted solve** (`inner.rs`). The problem restricted to the working set, the ball and
//!   a box trust region `|wⱼ − oⱼ| ≤ δ` around the best feasible point `o` is solved by a few
//!   steps of the proximal method of multipliers on the row-normalized constraints
//!   (`ĉ = c/‖c‖`): each step minimizes the augmented Lagrangian plus `‖y − z‖²/2τ` by
//!   semismooth Newton steps, each solving its `K × K` system directly (the generalized Hessian
//!   formed from the working set's active rows, factored by Cholesky, `linalg.rs`), and then
//!   updates the multipliers. A Newton step costs about `K/2` row operations per active row and
//!   `K²/6` for the factorization, not a pass over the basis.
//! * **Separation** (`pass.rs`). One streaming pass over every row at the restricted solution
//!   `y` finds the rows it violates, in fixed point ([`crate::fixed`]: `i8` rows against `y` in
//!   `i16`, the DSP extension's dual multiply-accumulate on Cortex-M4): a row whose fixed-point
//!   value is satisfied by more than its error bound is passed over, and any other row is read
//!   again in `f32`, which decides exactly as an all-`f32` pass would. The segment from `o` to
//!   `y` is cut back at the first row it crosses, which gives the next `o` (feasible and
//!   better); the violated rows crossed first join the working set (`working_set.rs`) in place
//!   of rows whose multiplier is zero. Once the set is full, a row crossing beyond both the
//!   first crossing so far and the set's worst key changes nothing, so the pass moves its point
//!   back to `o + t(y − o)` at the larger of the two: the rows still satisfied there (most of
//!   the violated ones on degenerate bases) are passed over in fixed point too.
//!
//! Any multipliers `λ ≥ 0` of working-set rows give the Lagrangian dual bound
//! `R‖ĉ + Φ̂ᵀλ‖ + λᵀb̂ ≥ ĉᵀw*`, so each restricted solve certifies an upper bound. The solve stops
//! once `o` is within the relative gap `gap_tol` of the best bound, or when the pass budget
//! runs out; a last pass measures the returned `o` (and shrinks it toward the shipped anchor
//! `w_f` should rounding have left a row violated beyond the tolerance).
//!
//! The tolerance is per row ([`SolverConfig::allowed_violation`]): a fraction of the row's
//! offset `bᵢ` plus an `f32` rounding floor scaled to the row's range. An absolute tolerance
//! would be exploited where offsets are tiny: on `maze` the optimum is held by rows with
//! `bᵢ ≈ 1e-7`, and violating them by 5e-6 triples `cᵀw`.
//!
//! # Phases
//!
//! The solve is a state machine, so that [`Solver::step`] can stop after any unit of work
//! (one pass row, or one sweep over the working set) and resume in the next control tick:
//!
//! ```text
//!  start ─┬─ c = 0 ───────────────────────────────────────────────────────────────┐
//!         ▼                                                                         │
//!  ┌─► Separate ── pass ends: certified, or nothing left to cut and solved ────────►│
//!  │      │ else: clamp y to the (maybe grown) trust region                          │
//!  │      ▼                                                                         │
//!  │   Gradient ◄──────── step accepted ─────┐                                      │
//!  │      │ not minimized, Newton steps left │                                      │
//!  │      ├────────────► Newton ──► LineSearch (halves the step; gives up) ─┐        │
//!  │      │ minimized, or no steps left                                     │        │
//!  │      ▼                                                                 │        │
//!  │   Update ◄─────────────────────────────────────────────────────────────┘        │
//!  │      │ updates left ──► Gradient                                                │
//!  │      ▼ solved, or no updates left                                               │
//!  └── Bound ── certified, or out of passes ────────────────────────────────────────►│
//!                                                                                    ▼
//!                                                  Done ◄── Check ◄── (repair: once) ─┘
//! ```
//!
//! # Method
//!
//! Constraint generation over a working set is Kelley's cutting-plane method (J. E. Kelley,
//! "The cutting-plane method for solving convex programs", J. SIAM 8, 1960), stabilized by a
//! box trust region around the best point as in the boxstep method (R. E. Marsten, W. W.
//! Hogan, J. W. Blankenship, "The Boxstep method for large-scale optimization", Oper. Res. 23,
//! 1975). The restricted problems are solved by the proximal method of multipliers
//! (R. T. Rockafellar, "Augmented Lagrangians and applications of the proximal point algorithm
//! in convex programming", Math. Oper. Res. 1, 1976), whose subproblems are minimized by
//! semismooth Newton steps with an Armijo line search, as in X. Li, D. Sun, K.-C. Toh, "An
//! asymptotically superlinearly convergent semismooth Newton augmented Lagrangian method for
//! linear programming", SIAM J. Optim. 30, 2020.
//!
//! Work is counted in row operations: a dot product or an update of one basis row (or of one
//! `k`-vector) with a `k`-vector, `k` multiply-adds; a pass over the basis is `rows` of them.
//! [`Solver::step`] does at most `max_passes · rows` row operations. RAM is a few `[f32; K]`
//! vectors, the `K × K` Newton matrix and the working set, independent of the number of rows: see
//! [`Solver::WORKSPACE_BYTES`].

mod config;
mod inner;
mod linalg;
mod pass;
mod working_set;

pub use config::SolverConfig;

/// Factors the symmetric positive definite matrix in the lower triangle of `h` in place as the
/// solver factors its Newton matrix, `H = LLᵀ` (the FPU kernel on the Cortex-M4F); `false` at
/// the first pivot that is not positive and finite, which leaves the factor partial.
pub fn cholesky<const K: usize>(h: &mut [[f32; K]; K]) -> bool {
    linalg::cholesky(h)
}

/// [`cholesky`]'s portable loop on every target, which the device tests compare the kernel
/// with bit for bit.
pub fn cholesky_portable<const K: usize>(h: &mut [[f32; K]; K]) -> bool {
    linalg::cholesky_portable(h)
}

use crate::artifact::Artifact;
use crate::error::SolveError;
use crate::fixed::rows_nonnegative;
use crate::reward::Reward;
use inner::Inner;
use linalg::{axpy, dot, norm, project_ball};
use pass::Pass;
use working_set::WorkingSet;

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveStatus {
    /// The certified relative gap reached `gap_tol`.
    Converged,
    /// The pass budget ran out, or no round could tighten the gap further, or the last pass
    /// had to shrink `w` toward the anchor: `w` is feasible, but its gap is not certified.
    Repaired,
    /// The objective does not depend on `w` (e.g. a zero reward); `w` is the anchor.
    Trivial,
}

/// The result of a solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solution<const K: usize> {
    /// The reward weights.
    pub w: [f32; K],
    /// Passes over the basis used, `⌈row_ops / rows⌉`.
    pub passes: u32,
    /// Row operations used (`k` multiply-adds each).
    pub row_ops: u64,
    /// How the solve ended.
    pub status: SolveStatus,
    /// `cᵀw`, the part of the objective that depends on `w`.
    pub objective: f32,
    /// Largest `−(φᵢᵀw + bᵢ)` over the rows (≤ 0 when every row is satisfied).
    pub max_violation: f32,
    /// Largest `−(φᵢᵀw + bᵢ)` less the row's [`SolverConfig::allowed_violation`] (≤ 0 when
    /// every row is within its tolerance).
    pub max_excess: f32,
    /// Fraction `t` of the step from the anchor kept by the last pass (`1` = no repair).
    pub repair_scale: f32,
    /// A certified upper bound on the exact optimum `cᵀw*` of the device's LP, up to `f32`
    /// rounding (about `1e-6` relative): the smallest Lagrangian dual bound `R‖c + Φᵀλ‖ + λᵀb`
    /// over the rounds. Rounding and the tolerated violation can put `objective` a little above
    /// it.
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
        /// Passes used so far, `⌈row_ops / rows⌉`.
        passes: u32,
    },
    /// The solve is finished.
    Done(Solution<K>),
}

/// Where the solve's state machine stands (see the module's diagram).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// No solve started.
    Idle,
    /// Streaming pass at `y`: violated rows, the cut-back step toward `o`, new rows.
    Separate,
    /// Sweep over the working set: `F(y)` and `−∇F(y)`.
    Gradient,
    /// The Newton direction, by a Cholesky factorization of the Newton system.
    Newton,
    /// One backtracking trial of the Newton step.
    LineSearch,
    /// Multiplier update of the augmented Lagrangian.
    Update,
    /// Dual bound of the working set's multipliers.
    Bound,
    /// Streaming pass at the final `o`: its violation and the repair toward the anchor.
    Check,
    /// The solution is ready ([`Solver::last_solution`]).
    Done,
}

/// Passes kept for the final check (and a repair and its check).
const CHECK_RESERVE: u32 = 3;

/// The outer iterate: the restricted solution, the best feasible point and the trust region
/// around it.
#[derive(Clone, Debug)]
struct Iterate<const K: usize> {
    /// The restricted iterate.
    y: [f32; K],
    /// The best feasible point, centre of the trust region.
    o: [f32; K],
    /// `ĉ`, the objective normalized to unit length.
    c: [f32; K],
    /// `‖c‖`.
    c_norm: f32,
    /// `R`, the ball's radius.
    radius: f32,
    /// Half-width `δ` of the trust region.
    delta: f32,
    /// Whether the restricted solution lies on the trust region's boundary.
    bounded: bool,
}

/// The certificate: the objective of `o`, the best dual bound, and how the solve ended.
#[derive(Clone, Debug)]
struct Certificate {
    /// `ĉᵀo`, in units of `‖c‖`.
    lower: f32,
    /// The smallest dual bound so far, in units of `‖c‖`.
    upper: f32,
    status: SolveStatus,
    /// Fraction of the step from the anchor kept by the repair (`1` = none).
    repair_scale: f32,
    /// Whether the check pass has repaired `o` once.
    repaired: bool,
}

/// Cutting-plane solver with `O(K²)` state and a fixed working set; `K` must equal the
/// artifact's `k`.
#[derive(Clone, Debug)]
pub struct Solver<const K: usize> {
    it: Iterate<K>,
    inner: Inner<K>,
    set: WorkingSet<K>,
    pass: Pass<K>,
    cert: Certificate,
    /// Row operations used by this solve.
    row_ops: u64,
    /// Rows of the basis.
    rows: u64,
    /// Whether `o` holds the previous solution, the next solve's start.
    warm: bool,
    phase: Phase,
    config: SolverConfig,
    /// Whether the streaming pass filters rows in fixed point (the tests turn it off to compare
    /// with an all-`f32` pass).
    #[cfg(test)]
    fixed_point: bool,
}

/// `⌈row_ops / rows⌉` in 32-bit arithmetic, the device's (saturating beyond it).
#[inline(never)]
fn passes(row_ops: u64, rows: u64) -> u32 {
    match (u32::try_from(row_ops), u32::try_from(rows)) {
        (Ok(ops), Ok(rows)) if rows > 0 => ops.div_ceil(rows),
        _ => u32::MAX,
    }
}

/// The artifact's anchor `w_f`, a strictly feasible point.
#[inline(never)]
fn anchor<const K: usize>(artifact: &Artifact<'_>) -> [f32; K] {
    let mut w = [0.0; K];
    for (x, v) in w.iter_mut().zip(artifact.w_feasible()) {
        *x = v;
    }
    w
}

impl<const K: usize> Default for Solver<K> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const K: usize> Solver<K> {
    /// Bytes of RAM the solver needs (its whole state), independent of the number of rows.
    pub const WORKSPACE_BYTES: usize = core::mem::size_of::<Self>();

    /// Rows the working set holds at most: twice the rows of a vertex.
    pub const WORKING_SET: usize = 2 * K;

    /// A solver with no warm start.
    pub const fn new() -> Self {
        Solver {
            it: Iterate {
                y: [0.0; K],
                o: [0.0; K],
                c: [0.0; K],
                c_norm: 0.0,
                radius: 0.0,
                delta: 0.0,
                bounded: false,
            },
            inner: Inner::NEW,
            set: WorkingSet::EMPTY,
            pass: Pass::NEW,
            cert: Certificate {
                lower: 0.0,
                upper: f32::INFINITY,
                status: SolveStatus::Converged,
                repair_scale: 1.0,
                repaired: false,
            },
            row_ops: 0,
            rows: 1,
            warm: false,
            phase: Phase::Idle,
            config: SolverConfig::DEFAULT,
            #[cfg(test)]
            fixed_point: true,
        }
    }

    /// The best feasible point so far (the solution once a solve is done).
    pub fn w(&self) -> &[f32; K] {
        &self.it.o
    }

    /// The last finished solution, if the solver holds one.
    pub fn last_solution(&self) -> Option<Solution<K>> {
        (self.phase == Phase::Done).then(|| self.solution())
    }

    /// Forgets the warm start, so the next solve starts from the anchor.
    pub fn reset(&mut self) {
        self.warm = false;
        self.phase = Phase::Idle;
    }

    /// Starts a solve for `reward`, from the previous solution when there is one (it stays
    /// feasible for the same basis), else from the anchor.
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
        self.rows = artifact.n_rows().max(1) as u64;
        self.it.radius = artifact.radius();
        self.pass.floor = config.floor(K, self.it.radius);
        self.pass.nonnegative = rows_nonnegative(artifact.parts());
        self.it.c = [0.0; K];
        let c = &mut self.it.c;
        reward.for_each_nonzero(|cell, r| {
            for (cj, p) in c.iter_mut().zip(artifact.phibar(cell)) {
                *cj += r * p;
            }
        });
        self.it.c_norm = norm(&self.it.c);
        if !self.warm {
            self.it.o = anchor(artifact);
        }
        project_ball(&mut self.it.o, self.it.radius);
        self.set.clear();
        self.it.delta = config.trust_radius * self.it.radius;
        self.inner.nu_ball = 0.0;
        self.inner.settle = false;
        self.inner.solved = false;
        self.cert.upper = f32::INFINITY;
        self.row_ops = 0;
        self.cert.repair_scale = 1.0;
        self.cert.repaired = false;
        self.cert.status = SolveStatus::Converged;
        let c_max = self.it.c.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        if self.it.c_norm > f32::MIN_POSITIVE && c_max > 0.0 {
            let inv = 1.0 / self.it.c_norm;
            self.it.c.iter_mut().for_each(|x| *x *= inv);
            self.cert.lower = dot(&self.it.c, &self.it.o);
            // The restricted problem without rows: where the ray along ĉ leaves the box.
            self.it.y = self.it.o;
            axpy(self.it.delta / (c_max * inv), &self.it.c, &mut self.it.y);
            project_ball(&mut self.it.y, self.it.radius);
            self.it.bounded = true;
            self.begin_separation();
        } else {
            self.it.o = anchor(artifact);
            self.cert.status = SolveStatus::Trivial;
            self.cert.lower = 0.0;
            self.cert.upper = 0.0;
            self.begin_check();
        }
        Ok(())
    }

    /// Runs at most `max_passes · rows` row operations and reports where the solve stands.
    ///
    /// The work is cut into units of at most two working-set sweeps (or one row of a pass);
    /// a unit that does not fit what is left of the budget waits for the next call, except
    /// the first unit of a call, so that bases of fewer rows than two working sets progress.
    pub fn step(&mut self, artifact: &Artifact<'_>, max_passes: u32) -> Progress<K> {
        let budget = u64::from(max_passes).saturating_mul(self.rows);
        let start = self.row_ops;
        while budget > 0 && !matches!(self.phase, Phase::Idle | Phase::Done) {
            let used = self.row_ops - start;
            let left = budget.saturating_sub(used);
            let cost = self.unit_cost();
            if cost > left && used > 0 {
                break;
            }
            self.unit(artifact, left.max(cost));
        }
        match self.phase {
            Phase::Done => Progress::Done(self.solution()),
            Phase::Idle => Progress::Running { passes: 0 },
            _ => Progress::Running {
                passes: passes(self.row_ops, self.rows),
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

    fn solution(&self) -> Solution<K> {
        Solution {
            w: self.it.o,
            passes: passes(self.row_ops, self.rows),
            row_ops: self.row_ops,
            status: self.cert.status,
            objective: dot(&self.it.c, &self.it.o) * self.it.c_norm,
            max_violation: self.pass.max_violation,
            max_excess: self.pass.max_excess,
            repair_scale: self.cert.repair_scale,
            objective_bound: self.cert.upper * self.it.c_norm,
        }
    }

    /// Upper bound on the row operations of the next unit of work.
    fn unit_cost(&self) -> u64 {
        match self.phase {
            Phase::Separate | Phase::Check => pass::ROW_COST,
            Phase::Newton => inner::newton_cost(K, self.set.len as u64),
            _ => 2 * (self.set.len as u64 + 8),
        }
    }

    fn unit(&mut self, artifact: &Artifact<'_>, left: u64) {
        match self.phase {
            Phase::Idle | Phase::Done => {}
            Phase::Separate | Phase::Check => self.scan(artifact, left),
            Phase::Gradient => self.gradient(),
            Phase::Newton => self.newton_direction(),
            Phase::LineSearch => self.line_search(),
            Phase::Update => self.update(),
            Phase::Bound => self.bound(),
        }
    }

    /// Whether the gap is within the tolerance (never inlined, for the device's flash).
    #[inline(never)]
    fn certified(&self) -> bool {
        self.cert.upper - self.cert.lower <= self.config.gap_tol * self.cert.lower.max(0.0)
    }

    /// Whether the budget left is only the final check's. Never inlined: its 64-bit product
    /// would be repeated at each of its callers in the device's flash.
    #[inline(never)]
    fn out_of_budget(&self) -> bool {
        let limit = self.config.max_passes.saturating_sub(CHECK_RESERVE);
        self.row_ops >= u64::from(limit).saturating_mul(self.rows)
    }
}

#[cfg(test)]
mod tests;
