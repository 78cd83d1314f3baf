//! The reward-weight problem (DESIGN.md §3) on the host, solved exactly with `clarabel`:
//! maximize `cᵀw` subject to `Φw + b ≥ 0` (nonnegative cone) and `‖w‖₂ ≤ R` (second-order cone).
//!
//! It is the reference the device's projected-gradient solver is measured against.

use crate::basis::Basis;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus,
};
use faer::Mat;
use std::fmt;

/// One instance of the reward-weight problem.
#[derive(Clone, Debug)]
pub struct WeightProblem<'a> {
    /// Constraint rows `Φ` (`rows × k`).
    pub phi: &'a Mat<f64>,
    /// Offsets `b`.
    pub b: &'a [f64],
    /// Objective `c = Σ r(s⁺) φ̄(s⁺)`.
    pub c: Vec<f64>,
    /// Constant part of the objective, `Σ r(s⁺) b̄(s⁺)`.
    pub c0: f64,
    /// Ball radius `R`.
    pub radius: f64,
}

/// An exact solution of the reward-weight problem.
#[derive(Clone, Debug, PartialEq)]
pub struct ExactSolution {
    /// Optimal weights.
    pub w: Vec<f64>,
    /// Optimal objective `cᵀw + c0`.
    pub objective: f64,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// Why the exact solver failed.
#[derive(Clone, Debug, PartialEq)]
pub enum InferenceError {
    /// Clarabel rejected the problem data.
    Setup(String),
    /// Clarabel ended without a solution.
    NotSolved(String),
}

impl fmt::Display for InferenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InferenceError::Setup(e) => write!(f, "clarabel setup failed: {e}"),
            InferenceError::NotSolved(s) => write!(f, "clarabel did not solve the problem: {s}"),
        }
    }
}

impl std::error::Error for InferenceError {}

impl<'a> WeightProblem<'a> {
    /// The problem of `reward` (one value per state) on `basis` with ball radius `radius`.
    pub fn new(basis: &'a Basis, reward: &[f64], radius: f64) -> WeightProblem<'a> {
        let phibar = basis.phibar();
        let c = (0..basis.k)
            .map(|j| {
                (0..basis.n_states)
                    .map(|s| reward[s] * phibar[(s, j)])
                    .sum()
            })
            .collect();
        let c0 = basis.bbar().iter().zip(reward).map(|(b, r)| b * r).sum();
        WeightProblem {
            phi: &basis.phi,
            b: &basis.b,
            c,
            c0,
            radius,
        }
    }

    /// The objective `cᵀw + c0`.
    pub fn objective(&self, w: &[f64]) -> f64 {
        self.c.iter().zip(w).map(|(c, w)| c * w).sum::<f64>() + self.c0
    }

    /// The largest constraint violation `max_i −(Φ_i w + b_i)` (negative when strictly feasible).
    pub fn max_violation(&self, w: &[f64]) -> f64 {
        let wv = Mat::from_fn(w.len(), 1, |j, _| w[j]);
        let m = self.phi * &wv;
        (0..self.b.len())
            .map(|i| -(m[(i, 0)] + self.b[i]))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The part of the objective the weights control, `cᵀw`.
    pub fn linear_objective(&self, w: &[f64]) -> f64 {
        self.c.iter().zip(w).map(|(c, w)| c * w).sum()
    }

    /// The relative objective gap `|cᵀw* − cᵀw| / |cᵀw*|` of `w` against the optimum.
    ///
    /// The constant `c0` is left out: it does not depend on `w`, and with it the ratio would depend
    /// on an arbitrary offset (a hazard task's `J*` can cross zero while `cᵀw*` stays positive,
    /// since `w = 0` is feasible and `cᵀ0 = 0`).
    pub fn relative_gap(&self, optimum: &ExactSolution, w: &[f64]) -> f64 {
        let best = self.linear_objective(&optimum.w);
        (best - self.linear_objective(w)).abs() / best.abs().max(1e-300)
    }

    /// Solves the problem exactly with clarabel.
    pub fn solve_exact(&self) -> Result<ExactSolution, InferenceError> {
        let (rows, k) = (self.phi.nrows(), self.phi.ncols());
        // Constraints A x + s = h: s = Φw + b ≥ 0 and s = (R, w) in the second-order cone.
        let mut colptr = Vec::with_capacity(k + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for j in 0..k {
            for i in 0..rows {
                let v = self.phi[(i, j)];
                if v != 0.0 {
                    rowval.push(i);
                    nzval.push(-v);
                }
            }
            rowval.push(rows + 1 + j);
            nzval.push(-1.0);
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(rows + 1 + k, k, colptr, rowval, nzval);
        let mut h = self.b.to_vec();
        h.push(self.radius);
        h.extend(std::iter::repeat_n(0.0, k));
        let p = CscMatrix::zeros((k, k));
        let q: Vec<f64> = self.c.iter().map(|c| -c).collect();
        let cones = [NonnegativeConeT(rows), SecondOrderConeT(k + 1)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(std::env::var_os("PSM_CLARABEL_VERBOSE").is_some())
            .tol_gap_abs(1e-9)
            .tol_gap_rel(1e-9)
            .tol_feas(1e-9)
            // Refinement costs a quarter of the solve time and changed no objective by more
            // than 1e-12 (relative) on the fourrooms tasks.
            .iterative_refinement_enable(false)
            .build()
            .map_err(|e| InferenceError::Setup(e.to_string()))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &h, &cones, settings)
            .map_err(|e| InferenceError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(ExactSolution {
                objective: self.objective(&sol.x),
                w: sol.x.clone(),
                iterations: sol.iterations,
            }),
            other => Err(InferenceError::NotSolved(format!("{other:?}"))),
        }
    }
}
