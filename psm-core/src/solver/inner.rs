//! The restricted solve: the proximal method of multipliers on the working set's rows, the
//! ball and the trust region, each subproblem minimized by semismooth Newton steps, and the
//! dual bound of its multipliers.

use super::linalg::{
    add_outer, axpy, cholesky, distance2, dot, norm, restore_lower, save_upper, solve_cholesky,
    sqrtf,
};
use super::{Phase, SolveStatus, Solver};

/// Gradient norm, relative to the sum of the magnitudes of its terms, at which a subproblem
/// counts as solved (`f32` rounding leaves about `1e-7` of that sum).
const GRAD_TOL: f32 = 1.0e-5;
/// Largest normalized violation of a working-set row, and largest proximal step, at which a
/// restricted solve counts as solved.
const SOLVED_TOL: f32 = 1.0e-5;
/// Multiplier updates of a restricted solve after a pass that added no row (and whose trust
/// region did not bind), as a multiple of [`crate::SolverConfig::updates`].
const SETTLE: u32 = 8;
/// Share of the gap tolerance that the residual of a settling subproblem may cost the bound.
const SETTLE_GAP_SHARE: f32 = 0.25;
/// A Newton step that leaves the gradient above this fraction of the last one has stalled.
const STALL_RATIO: f32 = 0.5;
/// Armijo constant of the line search.
const ARMIJO: f32 = 1.0e-4;
/// Shortest step the line search tries, as a fraction of the Newton step.
const MIN_STEP: f32 = 1.0 / 1024.0;
/// The line search's allowance for the rounding of `F` in `f32`, in units of `ε·(1 + |F|)`.
const ROUNDING_SLACK: f32 = 8.0;
/// Longest Newton step, in units of the trust region's half-width `δ`.
const STEP_CAP: f32 = 2.0;
/// A coordinate within this fraction of `δ` from the trust region's edge counts as on it.
const BOUNDARY_SHARE: f32 = 1.0e-3;

/// State of the restricted solve: the proximal centre, the Newton system and the line search.
#[derive(Clone, Debug)]
pub(super) struct Inner<const K: usize> {
    /// Centre `z` of the proximal term.
    pub(super) z: [f32; K],
    /// The Newton direction.
    d: [f32; K],
    /// `−∇F(y)`.
    r: [f32; K],
    /// The Newton system's matrix (lower triangle), then its Cholesky factor; above the
    /// diagonal, the active rows' part of the matrix, transposed.
    h: [[f32; K]; K],
    /// The diagonal of the active rows' part.
    gram_diag: [f32; K],
    /// Multiplier of the ball.
    pub(super) nu_ball: f32,
    /// The ball's penalty term at `y`.
    pen_ball: f32,
    /// `F(y)`.
    f_y: f32,
    /// The last `‖∇F‖`.
    g_prev: f32,
    /// `∇Fᵀd`.
    slope: f32,
    /// The step length on trial.
    alpha: f32,
    /// Newton steps of the current subproblem.
    pub(super) newton: u32,
    /// Multiplier updates of the current restricted solve.
    pub(super) updates: u32,
    /// Whether the last pass added no row and the trust region did not bind: the next
    /// restricted solve runs longer.
    pub(super) settle: bool,
    /// Whether the last restricted solve met its tolerances.
    pub(super) solved: bool,
    /// Whether the last subproblem met its gradient tolerance.
    minimized: bool,
}

impl<const K: usize> Inner<K> {
    /// The state before any solve.
    pub(super) const NEW: Self = Inner {
        z: [0.0; K],
        d: [0.0; K],
        r: [0.0; K],
        h: [[0.0; K]; K],
        gram_diag: [0.0; K],
        nu_ball: 0.0,
        pen_ball: 0.0,
        f_y: 0.0,
        g_prev: 0.0,
        slope: 0.0,
        alpha: 0.0,
        newton: 0,
        updates: 0,
        settle: false,
        solved: false,
        minimized: false,
    };
}

/// Row operations (`k` multiply-adds each) of a Newton direction that forms the active part of
/// its matrix from `active` rows (each dequantized and added as an outer product, `(k + 1)/2`
/// row operations), plus what every direction costs: copying the kept part, the Cholesky
/// factorization (`k³/6` multiply-adds) and two triangular solves.
pub(super) fn newton_cost(k: usize, active: u64) -> u64 {
    let k = k as u32;
    let fixed = (k * k).div_ceil(6) + k + k.div_ceil(2) + 4;
    active * u64::from(1 + k.div_ceil(2)) + u64::from(fixed)
}

impl<const K: usize> Solver<K> {
    /// `(R² − ‖x‖²)/2R`, the slack of the ball at `x`.
    fn ball_slack(&self, x: &[f32; K]) -> f32 {
        (self.it.radius * self.it.radius - dot(x, x)) / (2.0 * self.it.radius)
    }

    /// The subproblem's objective at `x` (without constant terms), the number of rows with a
    /// positive penalty term and the sum of the magnitudes of the gradient's terms; with `grad`,
    /// also the gradient, and the rows with a positive penalty term are marked active. The
    /// objective is the augmented Lagrangian `−ĉᵀx + Σ max(0, λᵢ − ρŝᵢ)²/2ρ` with
    /// `ŝᵢ = φ̂ᵢᵀx + b̂ᵢ`, the ball's term, the trust region's penalty
    /// `ρ Σ max(0, |xⱼ − oⱼ| − δ)²/2` and `‖x − z‖²/2τ`.
    fn merit(&mut self, x: &[f32; K], mut grad: Option<&mut [f32; K]>) -> (f32, u64, f32) {
        let rho = self.config.penalty;
        let prox = self.config.prox;
        let mut f = -dot(&self.it.c, x);
        let mut active = 0;
        let mut scale = 1.0f32;
        if let Some(g) = grad.as_deref_mut() {
            for (g, c) in g.iter_mut().zip(&self.it.c) {
                *g = -c;
            }
        }
        for (e, row) in self.set.rows_mut() {
            let p = e.lambda - rho * row.value(x) * e.inv_norm;
            if let Some(g) = grad.as_deref_mut() {
                e.set_active(p > 0.0);
                if p > 0.0 {
                    row.add_scaled_to(-p * e.inv_norm, g);
                }
            }
            if p > 0.0 {
                f += p * p / (2.0 * rho);
                scale += p;
                active += 1;
            }
        }
        let pb = (self.inner.nu_ball - rho * self.ball_slack(x)).max(0.0);
        f += pb * pb / (2.0 * rho);
        scale += pb;
        let delta = self.it.delta;
        for (j, ((x, o), z)) in x.iter().zip(&self.it.o).zip(&self.inner.z).enumerate() {
            let v = x - o;
            let e = v.abs() - delta;
            let mut gj = pb / self.it.radius * x + prox * (x - z);
            if e > 0.0 {
                f += rho * e * e / 2.0;
                gj += rho * e.copysign(v);
                scale += rho * e;
            }
            f += prox * (x - z) * (x - z) / 2.0;
            if let Some(g) = grad.as_deref_mut().and_then(|g| g.get_mut(j)) {
                *g += gj;
            }
        }
        (f, active, scale)
    }

    /// `F(y)` and `∇F(y)`; a Newton step on it unless the subproblem is solved.
    pub(super) fn gradient(&mut self) {
        let mut g = [0.0; K];
        let y = self.it.y;
        let (f, active, scale) = self.merit(&y, Some(&mut g));
        self.row_ops += self.set.len as u64 + active + 4;
        self.inner.pen_ball =
            (self.inner.nu_ball - self.config.penalty * self.ball_slack(&self.it.y)).max(0.0);
        self.inner.f_y = f;
        for (r, g) in self.inner.r.iter_mut().zip(&g) {
            *r = -g;
        }
        // Usually a subproblem is solved at `GRAD_TOL`. A settling one goes on until it is
        // accurate enough for the certificate (a residual `‖ĉ + Φ̂ᵀλ‖` costs `R` times as much in
        // the bound) or until Newton stalls at the floor of f32 rounding.
        let g = norm(&self.inner.r);
        let near = g <= GRAD_TOL * scale;
        let wanted =
            SETTLE_GAP_SHARE * self.config.gap_tol * self.cert.lower.max(0.0) / self.it.radius;
        let stalled = self.inner.newton > 0 && g > STALL_RATIO * self.inner.g_prev;
        self.inner.minimized = if self.inner.settle {
            g <= wanted || (near && stalled)
        } else {
            near
        };
        self.inner.g_prev = g;
        if self.inner.minimized || self.inner.newton >= self.config.newton || self.out_of_budget() {
            self.phase = Phase::Update;
        } else {
            self.phase = Phase::Newton;
        }
    }

    /// The Newton direction `d = H⁻¹r` (`r = −∇F`) with the generalized Hessian
    /// `H = κI + ρ Σ_active φ̂ᵢφ̂ᵢᵀ + ρ·yyᵀ/R² (ball active) + ρ·Σ eⱼeⱼᵀ (box active at j)`,
    /// `κ = 1/τ (+ ball multiplier/R)`, formed in the lower triangle of `h` and solved by
    /// Cholesky (`H ⪰ κI` is positive definite). The step is capped at `2δ`.
    pub(super) fn newton_direction(&mut self) {
        let rho = self.config.penalty;
        let mut curvature = self.config.prox;
        let mut ball = 0.0;
        if self.inner.pen_ball > 0.0 {
            curvature += self.inner.pen_ball / self.it.radius;
            ball = rho / (self.it.radius * self.it.radius);
        }
        // The active rows' part `ρ Σ φ̂ᵢφ̂ᵢᵀ` is kept (transposed, in the upper triangle) while
        // the working set stays the same; a Newton step adds or takes off the rows whose
        // penalty term turned on or off, and factors.
        let mask = self.set.active_mask();
        let (kept, changed) = match (self.set.gram, mask) {
            (Some(kept), Some(now)) => (kept, kept ^ now),
            _ => {
                self.inner.h.iter_mut().for_each(|hi| *hi = [0.0; K]);
                (0, mask.unwrap_or(u64::MAX))
            }
        };
        if mask.is_some() && self.set.gram.is_some() {
            restore_lower(&mut self.inner.h, &self.inner.gram_diag);
        }
        let root_rho = sqrtf(rho);
        let mut x = [0.0f32; K];
        let mut added = 0u64;
        for (j, (e, row)) in self.set.rows().enumerate() {
            let bit = 1u64.checked_shl(j as u32).unwrap_or(0);
            let wanted = if mask.is_some() {
                changed & bit != 0
            } else {
                e.active()
            };
            if !wanted {
                continue;
            }
            // A row kept in the matrix and no longer active is taken off.
            let sign = if kept & bit != 0 { -1.0 } else { 1.0 };
            let a = root_rho * row.scale * e.inv_norm;
            for (x, &q) in x.iter_mut().zip(&row.q) {
                *x = a * q;
            }
            add_outer(&mut self.inner.h, &x, sign);
            added += 1;
        }
        if mask.is_some() {
            save_upper(&mut self.inner.h, &mut self.inner.gram_diag);
        }
        self.set.gram = mask;
        self.row_ops += added * (1 + K.div_ceil(2) as u64);
        if ball != 0.0 {
            add_outer(&mut self.inner.h, &self.it.y, ball);
        }
        let delta = self.it.delta;
        for (i, (hi, (&yi, &oi))) in self
            .inner
            .h
            .iter_mut()
            .zip(self.it.y.iter().zip(&self.it.o))
            .enumerate()
        {
            if let Some(hii) = hi.get_mut(i) {
                *hii += curvature;
                if (yi - oi).abs() > delta {
                    *hii += rho;
                }
            }
        }
        self.inner.d = if cholesky(&mut self.inner.h) {
            solve_cholesky(&self.inner.h, &self.inner.r)
        } else {
            [0.0; K]
        };
        self.inner.slope = -dot(&self.inner.r, &self.inner.d);
        let cap = STEP_CAP * self.it.delta;
        let n = norm(&self.inner.d);
        if n > cap {
            let s = cap / n;
            self.inner.d.iter_mut().for_each(|x| *x *= s);
            self.inner.slope *= s;
        }
        self.row_ops += newton_cost(K, 0);
        self.inner.alpha = 1.0;
        self.phase = Phase::LineSearch;
    }

    /// Backtracking (Armijo) along the Newton direction.
    pub(super) fn line_search(&mut self) {
        let mut x = self.it.y;
        axpy(self.inner.alpha, &self.inner.d, &mut x);
        let (f, _, _) = self.merit(&x, None);
        self.row_ops += self.set.len as u64 + 4;
        let slope = self.inner.alpha * self.inner.slope;
        // Allow for the rounding of F in f32, far above the decrease near the end.
        let slack = ROUNDING_SLACK * f32::EPSILON * (1.0 + self.inner.f_y.abs());
        if slope < 0.0 && f <= self.inner.f_y + ARMIJO * slope + slack {
            self.it.y = x;
            self.inner.newton += 1;
            self.phase = Phase::Gradient;
        } else if slope < 0.0 && self.inner.alpha > MIN_STEP {
            self.inner.alpha *= 0.5;
        } else {
            self.inner.minimized = false;
            self.phase = Phase::Update;
        }
    }

    /// `λᵢ ← max(0, λᵢ − ρŝᵢ(y))`, the ball's too, and the proximal centre moves to `y`.
    pub(super) fn update(&mut self) {
        let rho = self.config.penalty;
        let mut violation = 0.0f32;
        let (len, y) = (self.set.len, self.it.y);
        for (e, row) in self.set.rows_mut() {
            let s = row.value(&y) * e.inv_norm;
            e.lambda = (e.lambda - rho * s).max(0.0);
            violation = violation.max(-s);
        }
        let gb = self.ball_slack(&self.it.y);
        self.inner.nu_ball = (self.inner.nu_ball - rho * gb).max(0.0);
        violation = violation.max(-gb);
        let step = sqrtf(distance2(&self.it.y, &self.inner.z));
        self.inner.z = self.it.y;
        self.row_ops += len as u64 + 3;
        self.inner.updates += 1;
        self.inner.newton = 0;
        self.inner.solved = self.inner.minimized && violation <= SOLVED_TOL && step <= SOLVED_TOL;
        let limit = if self.inner.settle { SETTLE } else { 1 } * self.config.updates;
        self.phase = if self.inner.solved || self.inner.updates >= limit || self.out_of_budget() {
            Phase::Bound
        } else {
            Phase::Gradient
        };
    }

    /// The dual bound `R‖ĉ + Σλᵢφ̂ᵢ‖ + Σλᵢb̂ᵢ` of the working set's multipliers.
    pub(super) fn bound(&mut self) {
        let mut q = self.it.c;
        let mut lb = 0.0f32;
        for (e, row) in self.set.rows() {
            if e.lambda > 0.0 {
                row.add_scaled_to(e.lambda * e.inv_norm, &mut q);
                lb += e.lambda * row.b * e.inv_norm;
            }
        }
        self.row_ops += self.set.len as u64 + 2;
        self.cert.upper = self.cert.upper.min(self.it.radius * norm(&q) + lb);
        let delta = self.it.delta * (1.0 - BOUNDARY_SHARE);
        self.it.bounded = self
            .it
            .y
            .iter()
            .zip(&self.it.o)
            .any(|(y, o)| (y - o).abs() >= delta);
        if self.certified() {
            self.finish(SolveStatus::Converged);
        } else if self.out_of_budget() {
            self.finish(SolveStatus::Repaired);
        } else {
            self.begin_separation();
        }
    }
}
