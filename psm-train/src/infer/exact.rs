//! The reward-weight problem (`docs/DESIGN.md` §3) on the host, solved exactly: maximize `cᵀw`
//! subject to `Φw + b ≥ 0` and `‖w‖₂ ≤ R`, with `microlp`'s simplex on the box `|w_j| ≤ R` where
//! its optimum lies in the ball, and with `clarabel` (nonnegative and second-order cones) where not.
//!
//! It is the reference the device's cutting-plane solver is measured against. Only a small share
//! of the `nS·nA·nS` rows is active at the optimum (hundreds to a few thousand), so
//! [`WeightProblem::solve_exact`] generates constraints: it solves on a small set of rows (those
//! active so far and the most violated) until `w` satisfies all of them, which is the optimum of
//! the whole problem; [`WarmStart`] starts
//! each solve on one basis from the rows active at the last one.
//! [`WeightProblem::solve_exact_all_rows`] hands every row to clarabel at once, as a check;
//! [`WeightProblem::solve_all_rows_to`] does so to given
//! tolerances, as the benchmark's reference.

use crate::learn::basis::Basis;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus,
};
use faer::Mat;
use std::fmt;
use std::sync::Mutex;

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
    /// Simplex pivots or interior-point iterations, summed over the constraint-generation rounds.
    pub iterations: u32,
    /// Solves: the constraint-generation rounds, or 1 on every row at once.
    pub rounds: u32,
    /// Constraint rows in the last solve.
    pub rows_used: usize,
    /// The rows of that solve that are active at `w` (slack at most [`ACTIVE_SLACK`]), in
    /// increasing order: a good start for another reward on the same basis.
    pub active: Vec<usize>,
}

/// Where constraint generation starts, besides the rows first hit along the objective.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Start<'s> {
    /// A guess of the optimum, such as the device's solution: the [`FIRST_ROWS`] rows closest
    /// to tight there join the first round.
    pub near: Option<&'s [f64]>,
    /// Rows that join the first round, such as those active at the optimum of another reward on
    /// the same basis ([`ExactSolution::active`]).
    pub rows: &'s [usize],
}

/// The active rows of the last exact solve on one basis, kept as the start of the next: rewards
/// on the same basis share most of their active rows, so the next solve needs fewer rounds.
/// The optimum does not depend on the start, only the time to reach it.
#[derive(Debug, Default)]
pub struct WarmStart(Mutex<Vec<usize>>);

impl WarmStart {
    /// Solves `problem` exactly from the rows active at the last solution, then keeps its own.
    pub fn solve(&self, problem: &WeightProblem<'_>) -> Result<ExactSolution, InferenceError> {
        let rows = self.0.lock().map(|r| r.clone()).unwrap_or_default();
        let solution = problem.solve_exact_from(Start {
            near: None,
            rows: &rows,
        })?;
        if let Ok(mut kept) = self.0.lock() {
            kept.clone_from(&solution.active);
        }
        Ok(solution)
    }
}

impl Clone for WarmStart {
    fn clone(&self) -> WarmStart {
        WarmStart(Mutex::new(
            self.0.lock().map(|r| r.clone()).unwrap_or_default(),
        ))
    }
}

/// Clarabel's stopping tolerances: it stops once the duality gap is below `gap_abs` or below
/// `gap_rel` relative to the objective, and the primal and dual residuals below `feasibility`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerances {
    /// Absolute duality gap.
    pub gap_abs: f64,
    /// Relative duality gap.
    pub gap_rel: f64,
    /// Primal and dual feasibility.
    pub feasibility: f64,
}

/// The tolerances of the exact solves.
pub const EXACT: Tolerances = Tolerances {
    gap_abs: 1e-9,
    gap_rel: 1e-9,
    feasibility: 1e-9,
};

/// Violation above which a row joins the constraint set; the final `w` violates no row by more.
pub const ROW_TOLERANCE: f64 = 1e-9;

/// Rows in the first constraint-generation round: those first hit along the objective direction.
pub const FIRST_ROWS: usize = 256;

/// Slack at or below which a row of the last solve counts as active at its solution.
pub const ACTIVE_SLACK: f64 = 1e-7;

/// Most violated rows added per round (256 was the fastest of 128, 256 and 512 on the
/// codebook ablation's `fourrooms`, slip 0.2, k = 32 job).
const ROWS_PER_ROUND: usize = 256;

/// Rounds before constraint generation with the simplex hands the problem to clarabel (a cold
/// start on the codebook ablation's `fourrooms`, slip 0.2, k = 64 job took 44).
const MAX_SIMPLEX_ROUNDS: usize = 100;

/// The simplex's absolute feasibility tolerance on rows scaled to a largest coefficient of 1.
const SIMPLEX_FEASIBILITY: f64 = 1e-10;

/// Rounds before constraint generation falls back to solving on every row.
const MAX_ROUNDS: usize = 40;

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
        self.slacks(w)
            .into_iter()
            .map(|s| -s)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The largest violation beyond each row's tolerance, `max_i −(Φ_i w + b_i) − allowed_i`
    /// (≤ 0 when every row is within its tolerance; see
    /// [`crate::infer::device::allowed_violations`]).
    pub fn max_excess(&self, w: &[f64], allowed: &[f64]) -> f64 {
        self.slacks(w)
            .into_iter()
            .zip(allowed)
            .map(|(s, a)| -s - a)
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

    /// The slacks `Φw + b` of every row.
    fn slacks(&self, w: &[f64]) -> Vec<f64> {
        let wv = Mat::from_fn(w.len(), 1, |j, _| w[j]);
        let m = self.phi * &wv;
        (0..self.b.len()).map(|i| m[(i, 0)] + self.b[i]).collect()
    }

    /// Solves the problem exactly by constraint generation, with the simplex on the box
    /// `|w_j| ≤ R`, or with clarabel on the ball where the box optimum lies outside the ball (the
    /// box holds the ball, so a box optimum inside it is the ball's optimum).
    ///
    /// The first round takes the rows hit first when moving from `w = 0` along `c`; each next
    /// round keeps the rows active at some earlier round's solution, drops the others, and adds
    /// the most violated rows, until no row is violated by more than [`ROW_TOLERANCE`]. Dropping
    /// a row that is slack at a round's optimum leaves that optimum optimal, so each round's
    /// objective is no better than the last. A solution feasible for every row and optimal for a
    /// subset of them is optimal for all of them. Should a simplex round fail, or 100 rounds
    /// pass, clarabel takes over; should a clarabel round fail, or 40 rounds pass, it solves on
    /// every row instead.
    pub fn solve_exact(&self) -> Result<ExactSolution, InferenceError> {
        self.solve_exact_from(Start::default())
    }

    /// [`WeightProblem::solve_exact`], with the first round also holding the [`FIRST_ROWS`] rows
    /// closest to tight at `hint` (a good guess of the optimum, such as the device's solution):
    /// the same optimum, in fewer rounds when the guess is good.
    pub fn solve_exact_near(&self, hint: Option<&[f64]>) -> Result<ExactSolution, InferenceError> {
        self.solve_exact_from(Start {
            near: hint,
            rows: &[],
        })
    }

    /// [`WeightProblem::solve_exact`], with the first round also holding the rows `start`
    /// names: the same optimum, in fewer rounds when they are the ones that end up active.
    pub fn solve_exact_from(&self, start: Start<'_>) -> Result<ExactSolution, InferenceError> {
        let rows = self.phi.nrows();
        let norm = self.c.iter().map(|c| c * c).sum::<f64>().sqrt();
        if rows <= FIRST_ROWS + ROWS_PER_ROUND || norm == 0.0 {
            return self.solve_exact_all_rows();
        }
        // Copies of a row are the same constraint: only the first of each is a candidate.
        let first = self.first_copies();
        let set = self.first_round(start, &first, norm);
        // The simplex on the box first; clarabel on the ball where the box optimum leaves it.
        let in_ball =
            |s: &ExactSolution| s.w.iter().map(|w| w * w).sum::<f64>() <= self.radius.powi(2);
        let by_simplex = self.generate(set.clone(), &first, MAX_SIMPLEX_ROUNDS, |set| {
            self.solve_rows_simplex(set)
        });
        if let Some(solution) = by_simplex.filter(in_ball) {
            return Ok(solution);
        }
        match self.generate(set, &first, MAX_ROUNDS, |set| {
            self.solve_rows(set, &EXACT).ok()
        }) {
            Some(solution) => Ok(solution),
            None => self.solve_exact_all_rows(),
        }
    }

    /// Constraint generation from the rows `set` with `solve` (the problem on a set of rows, or
    /// `None` when it fails), over the first copies `first`: `None` when a round fails or
    /// `max_rounds` pass.
    fn generate(
        &self,
        mut set: Vec<usize>,
        first: &[bool],
        max_rounds: usize,
        solve: impl Fn(&[usize]) -> Option<ExactSolution>,
    ) -> Option<ExactSolution> {
        let rows = self.phi.nrows();
        let mut in_set = vec![false; rows];
        for &i in &set {
            in_set[i] = true;
        }
        // Rows active at some round's solution stay for good; the rest of a round's rows leave
        // once they are slack, so that each solve stays near the size of the active set.
        let mut kept = vec![false; rows];
        let mut iterations = 0;
        for round in 1..=max_rounds {
            let solution = solve(&set)?;
            iterations += solution.iterations;
            let slack = self.slacks(&solution.w);
            let mut violated: Vec<(f64, usize)> = (0..rows)
                .filter(|&i| first[i] && !in_set[i] && slack[i] < -ROW_TOLERANCE)
                .map(|i| (slack[i], i))
                .collect();
            if violated.is_empty() {
                return Some(ExactSolution {
                    iterations,
                    rounds: round as u32,
                    ..solution
                });
            }
            for &i in &solution.active {
                kept[i] = true;
            }
            set.retain(|&i| {
                in_set[i] = kept[i];
                kept[i]
            });
            violated.sort_by(|x, y| x.0.total_cmp(&y.0));
            for &(_, i) in violated.iter().take(ROWS_PER_ROUND) {
                in_set[i] = true;
                set.push(i);
            }
        }
        None
    }

    /// The first round's rows: the [`FIRST_ROWS`] rows hit first when moving from `w = 0` along
    /// `c` (of norm `norm`), those closest to tight at `start.near`, and `start.rows`; only first
    /// copies (`first`), sorted and distinct.
    fn first_round(&self, start: Start<'_>, first: &[bool], norm: f64) -> Vec<usize> {
        let hint = start.near;
        let rows = self.phi.nrows();
        let cv = Mat::from_fn(self.c.len(), 1, |j, _| self.c[j] / norm);
        let along = self.phi * &cv;
        // Step to the boundary of row i along ĉ from w = 0 (b ≥ 0): b_i / −(φ_i·ĉ).
        let mut hit: Vec<(f64, usize)> = (0..rows)
            .filter(|&i| first[i] && along[(i, 0)] < 0.0)
            .map(|i| (self.b[i] / -along[(i, 0)], i))
            .collect();
        hit.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut set: Vec<usize> = hit.iter().take(FIRST_ROWS).map(|&(_, i)| i).collect();
        if let Some(hint) = hint {
            // Slack relative to the row's norm: the distance from `hint` to the row's plane.
            let slack = self.slacks(hint);
            let mut near: Vec<(f64, usize)> = (0..rows)
                .filter(|&i| first[i])
                .map(|i| {
                    let norm = (0..self.phi.ncols())
                        .map(|j| self.phi[(i, j)] * self.phi[(i, j)])
                        .sum::<f64>()
                        .sqrt();
                    (slack[i] / norm.max(f64::MIN_POSITIVE), i)
                })
                .collect();
            near.sort_by(|x, y| x.0.total_cmp(&y.0));
            set.extend(near.iter().take(FIRST_ROWS).map(|&(_, i)| i));
        }
        set.extend(start.rows.iter().filter(|&&i| i < rows && first[i]));
        set.sort_unstable();
        set.dedup();
        set
    }

    /// The problem on the rows `set` with `microlp`'s simplex, on the box `|w_j| ≤ R` in place
    /// of the ball: `None` when the simplex fails or leaves a row of `set` violated by more than
    /// [`ROW_TOLERANCE`].
    fn solve_rows_simplex(&self, set: &[usize]) -> Option<ExactSolution> {
        use microlp::{ComparisonOp, OptimizationDirection, Problem, SolveOptions, Variable};
        let k = self.phi.ncols();
        let mut problem = Problem::new(OptimizationDirection::Maximize);
        let vars: Vec<Variable> = self
            .c
            .iter()
            .map(|&c| problem.add_var(c, (-self.radius, self.radius)))
            .collect();
        for &i in set {
            // Each row divided by its largest coefficient, for the simplex's absolute tolerances.
            let scale = (0..k).map(|j| self.phi[(i, j)].abs()).fold(0.0, f64::max);
            if scale > 0.0 {
                let terms: Vec<(Variable, f64)> = (0..k)
                    .filter(|&j| self.phi[(i, j)] != 0.0)
                    .map(|j| (vars[j], self.phi[(i, j)] / scale))
                    .collect();
                problem.add_constraint(terms, ComparisonOp::Ge, -self.b[i] / scale);
            }
        }
        let mut options = SolveOptions::default();
        options.tolerances.feasibility = SIMPLEX_FEASIBILITY;
        let solution = problem.solve_with(options).ok()?.into_solution().ok()?;
        let w: Vec<f64> = vars.iter().map(|&v| solution.var_value(v)).collect();
        let slack: Vec<f64> = set
            .iter()
            .map(|&i| (0..k).map(|j| self.phi[(i, j)] * w[j]).sum::<f64>() + self.b[i])
            .collect();
        if slack.iter().any(|&s| s < -ROW_TOLERANCE) {
            return None;
        }
        let active = active_rows(set, &slack);
        Some(ExactSolution {
            objective: self.objective(&w),
            w,
            iterations: solution.stats().lp_iterations as u32,
            rounds: 1,
            rows_used: set.len(),
            active,
        })
    }

    /// For every row, whether no earlier row is identical to it (the same `φᵢ` and `bᵢ`, bit
    /// for bit). Successor measures repeat rows: in a deterministic world every `(s, a)` that
    /// leads to the same cell has the same row, and a copy of a constraint adds nothing. Rows
    /// are told apart by a hash and compared exactly; a row whose hash collides with a
    /// different row counts as a first copy.
    fn first_copies(&self) -> Vec<bool> {
        use std::collections::hash_map::{DefaultHasher, Entry};
        use std::collections::HashMap;
        use std::hash::Hasher;
        let (rows, k) = (self.phi.nrows(), self.phi.ncols());
        let same = |a: usize, b: usize| {
            self.b[a].to_bits() == self.b[b].to_bits()
                && (0..k).all(|j| self.phi[(a, j)].to_bits() == self.phi[(b, j)].to_bits())
        };
        let mut seen: HashMap<u64, usize> = HashMap::with_capacity(rows);
        (0..rows)
            .map(|i| {
                let mut hasher = DefaultHasher::new();
                hasher.write_u64(self.b[i].to_bits());
                (0..k).for_each(|j| hasher.write_u64(self.phi[(i, j)].to_bits()));
                match seen.entry(hasher.finish()) {
                    Entry::Vacant(slot) => {
                        slot.insert(i);
                        true
                    }
                    Entry::Occupied(slot) => !same(*slot.get(), i),
                }
            })
            .collect()
    }

    /// Solves the problem exactly with clarabel on every row at once.
    pub fn solve_exact_all_rows(&self) -> Result<ExactSolution, InferenceError> {
        self.solve_all_rows_to(&EXACT)
    }

    /// Solves the problem with clarabel on every row at once, to the given tolerances.
    pub fn solve_all_rows_to(
        &self,
        tolerances: &Tolerances,
    ) -> Result<ExactSolution, InferenceError> {
        let all: Vec<usize> = (0..self.phi.nrows()).collect();
        self.solve_rows(&all, tolerances)
    }

    /// Solves the problem restricted to the constraint rows `set` with clarabel.
    fn solve_rows(
        &self,
        set: &[usize],
        tolerances: &Tolerances,
    ) -> Result<ExactSolution, InferenceError> {
        let (rows, k) = (set.len(), self.phi.ncols());
        // Constraints A x + s = h: s = Φw + b ≥ 0 and s = (R, w) in the second-order cone.
        let (colptr, rowval, nzval) = w_columns(self.phi, set, rows + 1);
        let a = CscMatrix::new(rows + 1 + k, k, colptr, rowval, nzval);
        let mut h: Vec<f64> = set.iter().map(|&i| self.b[i]).collect();
        h.push(self.radius);
        h.extend(std::iter::repeat_n(0.0, k));
        let p = CscMatrix::zeros((k, k));
        let q: Vec<f64> = self.c.iter().map(|c| -c).collect();
        let cones = [NonnegativeConeT(rows), SecondOrderConeT(k + 1)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(std::env::var_os("PSM_CLARABEL_VERBOSE").is_some())
            .tol_gap_abs(tolerances.gap_abs)
            .tol_gap_rel(tolerances.gap_rel)
            .tol_feas(tolerances.feasibility)
            // On every row, refinement costs a quarter of the solve time and changed no
            // objective by more than 1e-12 (relative) on the fourrooms tasks; the small
            // constraint-generation solves need it to reach 1e-9 on some hazard tasks.
            .iterative_refinement_enable(rows < self.phi.nrows())
            .build()
            .map_err(|e| InferenceError::Setup(e.to_string()))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &h, &cones, settings)
            .map_err(|e| InferenceError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let active = active_rows(set, &sol.s);
                Ok(ExactSolution {
                    objective: self.objective(&sol.x),
                    w: sol.x.clone(),
                    iterations: sol.iterations,
                    rounds: 1,
                    rows_used: rows,
                    active,
                })
            }
            other => Err(InferenceError::NotSolved(format!("{other:?}"))),
        }
    }
}

/// The rows of `set` whose slack (`slack[r]` for the `r`-th row of `set`) is at most
/// [`ACTIVE_SLACK`], in increasing order.
fn active_rows(set: &[usize], slack: &[f64]) -> Vec<usize> {
    let mut active: Vec<usize> = set
        .iter()
        .zip(slack)
        .filter(|&(_, &s)| s <= ACTIVE_SLACK)
        .map(|(&i, _)| i)
        .collect();
    active.sort_unstable();
    active
}

/// The columns of `w` in clarabel's `A x + s = h` for the rows `set` of `phi` in a ball: `−φᵢ`
/// in constraint `r` for the `r`-th row of `set`, and `−1` in constraint `cone + j` (the `w`
/// part of the second-order cone). Returns compressed-column `(colptr, rowval, nzval)`, to
/// which a caller may append further columns.
pub(crate) fn w_columns(
    phi: &Mat<f64>,
    set: &[usize],
    cone: usize,
) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let k = phi.ncols();
    let mut colptr = Vec::with_capacity(k + 2);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..k {
        for (r, &i) in set.iter().enumerate() {
            let v = phi[(i, j)];
            if v != 0.0 {
                rowval.push(r);
                nzval.push(-v);
            }
        }
        rowval.push(cone + j);
        nzval.push(-1.0);
        colptr.push(rowval.len());
    }
    (colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random instance with `rows` constraints in `k` dimensions; `w = 0` is strictly feasible.
    fn instance(rows: usize, k: usize, seed: u64) -> (Mat<f64>, Vec<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let phi = Mat::from_fn(rows, k, |_, _| rng.random_range(-1.0..1.0));
        let b = (0..rows).map(|_| rng.random_range(0.05..1.0)).collect();
        let c = (0..k).map(|_| rng.random_range(-1.0..1.0)).collect();
        (phi, b, c)
    }

    /// [`instance`]'s rows (k = 8, seed 11) with offsets that put every row within 0.01 of one
    /// point `w₀` drawn from `rng` (or through 0 where `w₀` is on its wrong side), like a
    /// successor-measure basis with many rows nearly tight at the optimum.
    fn degenerate(rows: usize, rng: &mut ChaCha8Rng) -> (Mat<f64>, Vec<f64>, Vec<f64>) {
        let (phi, _, c) = instance(rows, 8, 11);
        let w0: Vec<f64> = (0..8).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b = (0..rows)
            .map(|i| {
                let at = (0..8).map(|j| phi[(i, j)] * w0[j]).sum::<f64>();
                (-at).max(0.0) + 0.01 * rng.random_range(0.0..1.0)
            })
            .collect();
        (phi, b, c)
    }

    /// Constraint generation with the simplex alone (no clarabel fallback), from the first round
    /// [`WeightProblem::solve_exact`] would take.
    fn by_simplex_alone(problem: &WeightProblem<'_>) -> ExactSolution {
        let first = problem.first_copies();
        let start = problem.first_round(Start::default(), &first, 1.0);
        problem
            .generate(start, &first, MAX_SIMPLEX_ROUNDS, |set| {
                problem.solve_rows_simplex(set)
            })
            .unwrap()
    }

    /// The simplex on a set of rows reaches clarabel's optimum on them, and constraint
    /// generation with the simplex alone (no clarabel) reaches the optimum of all rows.
    #[test]
    fn the_simplex_reaches_clarabels_optimum() {
        let mut rounds = 0;
        for seed in 0..4 {
            let (phi, b, c) = instance(3000, 16, 20 + seed);
            let problem = WeightProblem {
                phi: &phi,
                b: &b,
                c,
                c0: 0.0,
                radius: 10.0,
            };
            let set: Vec<usize> = (0..3000).step_by(5).collect();
            let clarabel = problem.solve_rows(&set, &EXACT).unwrap();
            let simplex = problem.solve_rows_simplex(&set).unwrap();
            let gap = problem.relative_gap(&clarabel, &simplex.w);
            assert!(gap < 1e-7, "seed {seed}: gap {gap}");
            let generated = by_simplex_alone(&problem);
            let full = problem.solve_exact_all_rows().unwrap();
            let gap = problem.relative_gap(&full, &generated.w);
            assert!(gap < 1e-7, "seed {seed}: gap {gap}");
            assert!(problem.max_violation(&generated.w) <= ROW_TOLERANCE);
            rounds += generated.rounds;
        }
        assert!(rounds > 4, "{rounds} rounds");
    }

    /// Where the ball binds, the box optimum lies outside it and clarabel solves on the ball.
    #[test]
    fn a_binding_ball_is_solved_on_the_ball() {
        let (phi, b, c) = instance(3000, 8, 3);
        let problem = WeightProblem {
            phi: &phi,
            b: &b,
            c,
            c0: 0.0,
            radius: 0.05,
        };
        let all: Vec<usize> = (0..3000).collect();
        let boxed = problem.solve_rows_simplex(&all).unwrap();
        let norm = |w: &[f64]| w.iter().map(|w| w * w).sum::<f64>().sqrt();
        assert!(norm(&boxed.w) > 0.05, "the box optimum is in the ball");
        let generated = problem.solve_exact().unwrap();
        let full = problem.solve_exact_all_rows().unwrap();
        assert!(norm(&generated.w) <= 0.05 * (1.0 + 1e-7));
        // On the cone's boundary clarabel's solves on some rows and on all rows agree to 3e-6.
        let gap = problem.relative_gap(&full, &generated.w);
        assert!(gap < 1e-5, "gap {gap}");
    }

    /// Rows whose scales and offsets span eight orders of magnitude, as successor-measure rows
    /// do: the simplex's scaled rows still meet [`ROW_TOLERANCE`] on the rows as given.
    #[test]
    fn rows_of_many_magnitudes_meet_the_row_tolerance() {
        let (phi, _, c) = instance(5000, 32, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let scale: Vec<f64> = (0..5000)
            .map(|_| 10f64.powf(rng.random_range(-4.0..1.0)))
            .collect();
        let phi = Mat::from_fn(5000, 32, |i, j| phi[(i, j)] * scale[i]);
        let b: Vec<f64> = (0..5000)
            .map(|i| scale[i] * 10f64.powf(rng.random_range(-3.0..0.0)))
            .collect();
        let problem = WeightProblem {
            phi: &phi,
            b: &b,
            c,
            c0: 0.0,
            radius: 1e3,
        };
        let generated = by_simplex_alone(&problem);
        assert!(problem.max_violation(&generated.w) <= ROW_TOLERANCE);
        let full = problem.solve_exact_all_rows().unwrap();
        let gap = problem.relative_gap(&full, &generated.w);
        assert!(gap < 1e-7, "gap {gap}");
    }

    /// Every row four times (as successor measures repeat rows): constraint generation holds one
    /// copy of each and reaches the optimum of all rows.
    #[test]
    fn copies_of_a_row_enter_the_constraint_set_once() {
        let (phi, b, c) = instance(1000, 8, 7);
        let copies = Mat::from_fn(4000, 8, |i, j| phi[(i / 4, j)]);
        let b4: Vec<f64> = (0..4000).map(|i| b[i / 4]).collect();
        let problem = WeightProblem {
            phi: &copies,
            b: &b4,
            c,
            c0: 0.0,
            radius: 10.0,
        };
        let first = problem.first_copies();
        assert_eq!(first.iter().filter(|&&f| f).count(), 1000);
        assert!((0..4000).all(|i| first[i] == (i % 4 == 0)));
        let full = problem.solve_exact_all_rows().unwrap();
        let generated = problem.solve_exact().unwrap();
        assert!(generated.rows_used < 1000, "{}", generated.rows_used);
        assert!(problem.max_violation(&generated.w) <= ROW_TOLERANCE);
        let gap = problem.relative_gap(&full, &generated.w);
        assert!(gap < 1e-7, "gap {gap}");
    }

    #[test]
    fn constraint_generation_reaches_the_optimum_of_all_rows() {
        for seed in 0..4 {
            let (phi, b, c) = instance(3000, 8, seed);
            let problem = WeightProblem {
                phi: &phi,
                b: &b,
                c,
                c0: 0.5,
                radius: 10.0,
            };
            let full = problem.solve_exact_all_rows().unwrap();
            let generated = problem.solve_exact().unwrap();
            // Started from a hint (here the optimum itself), it reaches the same optimum.
            let near = problem.solve_exact_near(Some(&full.w)).unwrap();
            assert!(problem.relative_gap(&full, &near.w) < 1e-7, "seed {seed}");
            assert!(problem.max_violation(&near.w) <= ROW_TOLERANCE);
            assert_eq!(full.rows_used, 3000);
            assert!(generated.rows_used < 3000, "{}", generated.rows_used);
            assert!(problem.max_violation(&generated.w) <= ROW_TOLERANCE);
            let gap = problem.relative_gap(&full, &generated.w);
            assert!(gap < 1e-7, "seed {seed}: gap {gap}");
            // Clarabel to a relative gap of 1e-3 stops earlier, within that gap.
            let loose = Tolerances {
                gap_abs: 1e-9,
                gap_rel: 1e-3,
                feasibility: 1e-3,
            };
            let quick = problem.solve_all_rows_to(&loose).unwrap();
            assert!(quick.iterations < full.iterations, "seed {seed}");
            let quick_gap = problem.relative_gap(&full, &quick.w);
            assert!(quick_gap < 1e-3, "seed {seed}: gap {quick_gap}");
            // The ball is not the binding constraint: rows are.
            let norm = generated.w.iter().map(|w| w * w).sum::<f64>().sqrt();
            assert!(norm < 9.9, "seed {seed}: ‖w‖ = {norm}");
        }
    }

    /// Rows slack at a round's solution leave the next round, so the last solve holds the rows
    /// ever active (at most `k + 1` per round at a random instance's vertices) and one round's
    /// new rows, not every row added so far.
    #[test]
    fn each_round_solves_on_the_active_rows_and_the_new_ones() {
        // Degenerate: the first round's rows miss some of the many nearly tight rows, so
        // further rounds are needed.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (phi, b, c) = degenerate(20_000, &mut rng);
        let problem = WeightProblem {
            phi: &phi,
            b: &b,
            c,
            c0: 0.0,
            radius: 10.0,
        };
        let generated = problem.solve_exact().unwrap();
        let full = problem.solve_exact_all_rows().unwrap();
        let gap = problem.relative_gap(&full, &generated.w);
        assert!(gap < 1e-7, "gap {gap}");
        assert!(problem.max_violation(&generated.w) <= ROW_TOLERANCE);
        let rounds = generated.rounds as usize;
        assert!((3..40).contains(&rounds), "{rounds} rounds");
        let bound = ROWS_PER_ROUND + rounds * 9;
        assert!(
            generated.rows_used <= bound,
            "{} > {bound}",
            generated.rows_used
        );
    }

    /// Related rewards on one basis, solved in turn from the rows active at the last optimum:
    /// each reaches the optimum of all rows, in fewer interior-point iterations than cold.
    #[test]
    fn a_warm_start_reaches_each_optimum_in_fewer_iterations() {
        // Degenerate like a successor-measure basis: half the rows pass within 0.01 of one
        // point `w₀`, so the optimum has many rows nearly tight and cold starts take rounds.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (phi, b, base) = degenerate(3000, &mut rng);
        let start = WarmStart::default();
        let (mut cold_iterations, mut warm_iterations) = (0, 0);
        for task in 0..6 {
            let c = base
                .iter()
                .map(|c| c + 0.2 * rng.random_range(-1.0..1.0))
                .collect();
            let problem = WeightProblem {
                phi: &phi,
                b: &b,
                c,
                c0: 0.0,
                radius: 10.0,
            };
            let cold = problem.solve_exact().unwrap();
            let warm = start.solve(&problem).unwrap();
            let gap = problem.relative_gap(&cold, &warm.w);
            assert!(gap.abs() < 1e-7, "task {task}: gap {gap}");
            assert!(problem.max_violation(&warm.w) <= ROW_TOLERANCE);
            // The active rows are sorted, distinct and tight at the solution.
            assert!(warm.active.windows(2).all(|p| p[0] < p[1]));
            assert!(!warm.active.is_empty() && warm.active.len() <= warm.rows_used);
            let slack = problem.slacks(&warm.w);
            assert!(warm.active.iter().all(|&i| slack[i] <= 2.0 * ACTIVE_SLACK));
            cold_iterations += cold.iterations;
            warm_iterations += warm.iterations;
        }
        assert!(
            warm_iterations < cold_iterations,
            "warm {warm_iterations}, cold {cold_iterations}"
        );
    }
}
