//! The reward-weight problem solved on the device by cutting planes over a small working set.
//!
//! For a reward `r`, the core maximizes `cᵀw` with `c = Σ_{s⁺} r(s⁺) φ̄(s⁺)` subject to
//! `φᵢᵀw + bᵢ ≥ 0` for every row `i = (s,a,s⁺)` and `‖w‖₂ ≤ R`. Few rows bind at the optimum
//! (on `fourrooms` with `k = 32`: 32 of 23 120), so the solver keeps a working set of at most
//! `2K` ([`Solver::WORKING_SET`]) row indices with their multipliers, re-reads those rows from
//! the artifact by index, and alternates two kinds of work:
//!
//! * **Restricted solve.** The problem restricted to the working set, the ball and a box trust
//!   region `|wⱼ − oⱼ| ≤ δ` around the best feasible point `o` is solved by a few steps of the
//!   proximal method of multipliers on the row-normalized constraints (`ĉ = c/‖c‖`): each step
//!   minimizes the augmented Lagrangian plus `‖y − z‖²/2τ` by semismooth Newton steps, each
//!   solving its `K × K` system directly (the generalized Hessian formed from the working set's
//!   active rows, factored by Cholesky), and then updates the multipliers. A Newton step costs
//!   about `K/2` row operations per active row and `K²/6` for the factorization, not a pass
//!   over the basis.
//! * **Separation.** One streaming pass over every row at the restricted solution `y` finds the
//!   rows it violates, in fixed point ([`crate::fixed`]: `i8` rows against `y` in `i16`, the
//!   DSP extension's dual multiply-accumulate on Cortex-M4): a row whose fixed-point value is
//!   satisfied by more than its error bound is passed over, and any other row is read again in
//!   `f32`, which decides exactly as an all-`f32` pass would. The segment from `o` to `y` is cut
//!   back at the first row it crosses,
//!   which gives the next `o` (feasible and better); the violated rows crossed first join the
//!   working set in place of rows whose multiplier is zero.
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
//! Work is counted in row operations: a dot product or an update of one basis row (or of one
//! `k`-vector) with a `k`-vector, `k` multiply-adds; a pass over the basis is `rows` of them.
//! [`Solver::step`] does at most `max_passes · rows` row operations. RAM is a few `[f32; K]`
//! vectors, the `K × K` Newton matrix and the working set, independent of the number of rows: see
//! [`Solver::WORKSPACE_BYTES`].

use crate::artifact::{Artifact, Row};
use crate::error::SolveError;
use crate::fixed::{rows_nonnegative, PassWeights};
use crate::reward::Reward;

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
    /// `fourrooms` (`maze`) it takes 15.6 (29.7) passes per solve on average, 19.9 (52.7) at
    /// most, and reaches a relative gap to the optimum of at most 7.9e-5 (2.0e-4), measured by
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

    fn is_valid(&self) -> bool {
        // Positive and finite (NaN fails both comparisons).
        [
            self.gap_tol,
            self.violation_tol,
            self.relative_violation_tol,
            self.trust_radius,
            self.penalty,
            self.prox,
        ]
        .iter()
        .all(|&x| x > 0.0 && x < f32::INFINITY)
            && self.max_passes >= 4
            && self.updates > 0
            && self.newton > 0
    }

    /// The violation tolerated in `row` of `artifact`: `ε·max(bᵢ, 0) + τ·127·scaleᵢ·√k·R`.
    pub fn allowed_violation(&self, artifact: &Artifact<'_>, row: &Row<'_>) -> f32 {
        self.allowed(row, self.floor(artifact.k(), artifact.radius()))
    }

    /// `τ·127·√k·R`, the rounding floor of a row per unit of its scale.
    fn floor(&self, k: usize, radius: f32) -> f32 {
        self.violation_tol * 127.0 * sqrtf(k as f32) * radius
    }

    fn allowed(&self, row: &Row<'_>, floor: f32) -> f32 {
        self.relative_violation_tol * row.b.max(0.0) + floor * row.scale.abs()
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

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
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
    Done,
}

/// One row of the working set: its index, its multiplier and `1/‖φᵢ‖` (in this order: the
/// key search of [`find_key`] reads the first word of each entry).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
struct Entry {
    /// The row's index; its top bit ([`ACTIVE`]) marks a positive penalty term at `y`.
    key: u32,
    /// The multiplier; during a separation pass, the replacement key of a row after `kept`.
    lambda: f32,
    inv_norm: f32,
}

/// The bit of [`Entry::key`] that marks a row whose penalty term is positive at `y`.
const ACTIVE: u32 = 1 << 31;

impl Entry {
    const EMPTY: Entry = Entry {
        key: 0,
        lambda: 0.0,
        inv_norm: 0.0,
    };

    fn row(&self) -> usize {
        (self.key & !ACTIVE) as usize
    }

    fn active(&self) -> bool {
        self.key & ACTIVE != 0
    }
}

/// The slot of the entry in `held` for row `key`: the same key but for the [`ACTIVE`] bit. On
/// Armv7E-M a loop of six instructions per entry (the portable search counts in three
/// registers).
fn find_key(held: &[Entry], key: u32) -> Option<usize> {
    #[cfg(psm_dsp)]
    {
        let n = held.len();
        if n == 0 {
            return None;
        }
        let mut left = n;
        // SAFETY: reads the first word (`key`, `repr(C)`) of each of the `n ≥ 1` entries of
        // `held`, stepping by the size of an entry, and stops after the last; it writes no
        // memory and declares the flags clobbered (no `preserves_flags`).
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {t}, [{p}], #{stride}",
                "eors {t}, {t}, {key}",
                "lsls {t}, {t}, #1",
                "beq 3f",
                "subs {left}, {left}, #1",
                "bne 2b",
                "3:",
                p = inout(reg) held.as_ptr() => _,
                left = inout(reg) left,
                key = in(reg) key,
                t = out(reg) _,
                stride = const core::mem::size_of::<Entry>(),
                options(nostack, readonly, pure),
            );
        }
        (left > 0).then(|| n - left)
    }
    #[cfg(not(psm_dsp))]
    held.iter().position(|e| (e.key ^ key) << 1 == 0)
}

/// Gradient norm, relative to the sum of the magnitudes of its terms, at which a subproblem
/// counts as solved (`f32` rounding leaves about `1e-7` of that sum).
const GRAD_TOL: f32 = 1.0e-5;
/// Largest normalized violation of a working-set row, and largest proximal step, at which a
/// restricted solve counts as solved.
const SOLVED_TOL: f32 = 1.0e-5;
/// Multiplier updates of a restricted solve after a pass that found nothing to cut, as a
/// multiple of [`SolverConfig::updates`].
const SETTLE: u32 = 8;
/// Armijo constant of the line search.
const ARMIJO: f32 = 1.0e-4;
/// Passes kept for the final check (and a repair and its check).
const CHECK_RESERVE: u32 = 3;

/// Cutting-plane solver with `O(K²)` state and a fixed working set; `K` must equal the
/// artifact's `k`.
#[derive(Clone, Debug)]
pub struct Solver<const K: usize> {
    /// The restricted iterate.
    y: [f32; K],
    /// The best feasible point, centre of the trust region.
    o: [f32; K],
    /// `ĉ`.
    c: [f32; K],
    /// Centre of the proximal term.
    z: [f32; K],
    /// Newton direction (the anchor during the check pass).
    d: [f32; K],
    /// `−∇F(y)`.
    r: [f32; K],
    /// The Newton system's matrix (lower triangle), then its Cholesky factor; above the
    /// diagonal, the active rows' part of the matrix, transposed.
    h: [[f32; K]; K],
    /// The diagonal of the active rows' part.
    gram_diag: [f32; K],
    /// The active slots whose part the upper triangle holds (`None`: nothing kept).
    gram: Option<u64>,
    /// The working set, `2K` entries of which the first `len` are in use.
    set: [[Entry; K]; 2],
    len: usize,
    /// Rows of the working set with a positive penalty term at `y`.
    active: u64,
    c_norm: f32,
    radius: f32,
    /// The rounding floor of the tolerance per unit of a row's scale, `τ·127·√k·R`.
    floor: f32,
    delta: f32,
    /// Multiplier of the ball and its penalty term at `y`.
    nu_ball: f32,
    pen_ball: f32,
    /// `F(y)`, the last `‖∇F‖`, `∇Fᵀd`, the step length and `‖∇F‖²`.
    f_y: f32,
    g_prev: f32,
    slope: f32,
    alpha: f32,
    rr: f32,
    newton: u32,
    updates: u32,
    /// Whether the restricted solution lies on the trust region's boundary.
    bounded: bool,
    /// Whether the last pass cut nothing: the next restricted solve runs longer.
    settle: bool,
    /// Whether the last restricted solve met its tolerances.
    solved: bool,
    /// Whether the last subproblem met its gradient tolerance.
    minimized: bool,
    /// Whether the current pass added a row to the working set.
    added: bool,
    /// `ĉᵀo` and the certified upper bound, in units of `‖c‖`.
    lower: f32,
    upper: f32,
    /// Pass state: smallest cut position, largest violation, replaceable rows from `kept`,
    /// the one to replace first, the next row.
    t_min: f32,
    max_violation: f32,
    max_excess: f32,
    kept: usize,
    worst: usize,
    cursor: usize,
    /// The pass's point in fixed point.
    pass: PassWeights<K>,
    /// Whether no row of the basis has a negative scale or offset.
    nonnegative: bool,
    repair_scale: f32,
    repaired: bool,
    row_ops: u64,
    /// Rows of the basis.
    rows: u64,
    warm: bool,
    status: SolveStatus,
    phase: Phase,
    config: SolverConfig,
    /// Whether the streaming pass filters rows in fixed point (the tests turn it off to compare
    /// with an all-`f32` pass).
    #[cfg(test)]
    fixed_point: bool,
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f32]) -> f32 {
    sqrtf(dot(a, a))
}

/// `y += alpha · x`.
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * x;
    }
}

/// `‖a − b‖²`.
fn distance2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The correctly rounded square root: the FPU's `VSQRT` on the Cortex-M4F, libm's (also
/// correctly rounded, so the same value) elsewhere.
#[inline(always)]
fn sqrtf(x: f32) -> f32 {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: the kernel reads its argument register and nothing else.
        unsafe { crate::vfp::sqrt(x) }
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// `b` if it is larger than `a`, else `a` (libm's `fmaxf` for an `a` that is not NaN, inline,
/// and the same on every target).
#[inline(always)]
fn larger(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

/// `⌈row_ops / rows⌉` in 32-bit arithmetic, the device's (saturating beyond it).
fn passes(row_ops: u64, rows: u64) -> u32 {
    match (u32::try_from(row_ops), u32::try_from(rows)) {
        (Ok(ops), Ok(rows)) if rows > 0 => ops.div_ceil(rows),
        _ => u32::MAX,
    }
}

/// Row operations (`k` multiply-adds each) of a Newton direction that forms the active part of
/// its matrix from `active` rows (each dequantized and added as an outer product, `(k + 1)/2`
/// row operations), plus what every direction costs: copying the kept part, the Cholesky
/// factorization (`k³/6` multiply-adds) and two triangular solves.
fn newton_cost(k: usize, active: u64) -> u64 {
    let k = k as u32;
    let fixed = (k * k).div_ceil(6) + k + k.div_ceil(2) + 4;
    active * u64::from(1 + k.div_ceil(2)) + u64::from(fixed)
}

/// Copies the lower triangle of `h` above the diagonal (transposed) and its diagonal to `diag`.
fn save_upper<const K: usize>(h: &mut [[f32; K]; K], diag: &mut [f32; K]) {
    for i in 0..K {
        let (above, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first() else { break };
        for (hj, &x) in above.iter_mut().zip(hi) {
            if let Some(slot) = hj.get_mut(i) {
                *slot = x;
            }
        }
        if let (Some(d), Some(&x)) = (diag.get_mut(i), hi.get(i)) {
            *d = x;
        }
    }
}

/// The inverse of [`save_upper`]: the lower triangle of `h` from above the diagonal and `diag`.
fn restore_lower<const K: usize>(h: &mut [[f32; K]; K], diag: &[f32; K]) {
    for i in 0..K {
        let (above, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first_mut() else { break };
        for (x, hj) in hi.iter_mut().zip(above.iter()) {
            *x = hj.get(i).copied().unwrap_or(0.0);
        }
        if let (Some(x), Some(&d)) = (hi.get_mut(i), diag.get(i)) {
            *x = d;
        }
    }
}

/// Adds `sign·xxᵀ` to the lower triangle of `h`.
fn add_outer<const K: usize>(h: &mut [[f32; K]; K], x: &[f32; K], sign: f32) {
    for (i, (hi, &xi)) in h.iter_mut().zip(x).enumerate() {
        let (Some(hi), Some(x)) = (hi.get_mut(..=i), x.get(..=i)) else {
            break;
        };
        add_scaled(hi, x, sign * xi);
    }
}

/// `y += alpha · x` over the common length (each entry one product and one sum, as in the
/// plain loop): four entries per step on the Cortex-M4F's FPU (`vfp.rs`).
#[inline(always)]
fn add_scaled(y: &mut [f32], x: &[f32], alpha: f32) {
    let n = y.len().min(x.len());
    let (Some(y), Some(x)) = (y.get_mut(..n), x.get(..n)) else {
        return;
    };
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: `y` and `x` hold `n` entries each and are distinct borrows.
        unsafe { crate::vfp::add_scaled(alpha, y.as_mut_ptr(), x.as_ptr(), n) };
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        let (y4, y_rest) = y.as_chunks_mut::<4>();
        let (x4, x_rest) = x.as_chunks::<4>();
        for ([y0, y1, y2, y3], &[x0, x1, x2, x3]) in y4.iter_mut().zip(x4) {
            *y0 += alpha * x0;
            *y1 += alpha * x1;
            *y2 += alpha * x2;
            *y3 += alpha * x3;
        }
        for (y, &x) in y_rest.iter_mut().zip(x_rest) {
            *y += alpha * x;
        }
    }
}

/// `s − Σ aⱼbⱼ` over the common length, subtracted one product at a time in order `j = 0, 1, …`
/// (the rounding of the plain loop): four products per step on the Cortex-M4F's FPU.
#[inline(always)]
fn sub_products(mut s: f32, a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (Some(a), Some(b)) = (a.get(..n), b.get(..n)) else {
        return s;
    };
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: `a` and `b` hold `n` entries each.
        s = unsafe { crate::vfp::sub_products(s, a.as_ptr(), b.as_ptr(), n) };
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        let (a4, a_rest) = a.as_chunks::<4>();
        let (b4, b_rest) = b.as_chunks::<4>();
        for (&[a0, a1, a2, a3], &[b0, b1, b2, b3]) in a4.iter().zip(b4) {
            s -= a0 * b0;
            s -= a1 * b1;
            s -= a2 * b2;
            s -= a3 * b3;
        }
        for (&a, &b) in a_rest.iter().zip(b_rest) {
            s -= a * b;
        }
    }
    s
}

/// Factors the symmetric positive definite matrix in the lower triangle of `h` in place,
/// `H = LLᵀ` (the upper triangle is left alone); `false` on a pivot that is not positive.
fn cholesky<const K: usize>(h: &mut [[f32; K]; K]) -> bool {
    for i in 0..K {
        let (done, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first_mut() else {
            return false;
        };
        for j in 0..=i {
            let lj = done.get(j).unwrap_or(hi);
            let s = hi.get(j).copied().unwrap_or(0.0);
            let s = sub_products(s, hi.get(..j).unwrap_or(&[]), lj);
            let pivot = if j == i {
                if !(s > 0.0 && s.is_finite()) {
                    return false;
                }
                sqrtf(s)
            } else {
                s / lj.get(j).copied().unwrap_or(f32::NAN)
            };
            if let Some(x) = hi.get_mut(j) {
                *x = pivot;
            }
        }
    }
    true
}

/// `x = (LLᵀ)⁻¹r` for the factor `L` in the lower triangle of `l`.
fn solve_cholesky<const K: usize>(l: &[[f32; K]; K], r: &[f32; K]) -> [f32; K] {
    let mut x = *r;
    for i in 0..K {
        let Some(li) = l.get(i) else { break };
        let s: f32 = li.iter().zip(&x).take(i).map(|(a, b)| a * b).sum();
        if let (Some(xi), Some(&d)) = (x.get_mut(i), li.get(i)) {
            *xi = (*xi - s) / d;
        }
    }
    for i in (0..K).rev() {
        let (Some(li), Some(&xi)) = (l.get(i), x.get(i)) else {
            break;
        };
        let xi = xi / li.get(i).copied().unwrap_or(f32::NAN);
        if let Some(slot) = x.get_mut(i) {
            *slot = xi;
        }
        for (xk, a) in x.iter_mut().zip(li).take(i) {
            *xk -= a * xi;
        }
    }
    x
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

    /// Rows the working set holds at most: twice the rows of a vertex.
    pub const WORKING_SET: usize = 2 * K;

    /// A solver with no warm start.
    pub const fn new() -> Self {
        Solver {
            y: [0.0; K],
            o: [0.0; K],
            c: [0.0; K],
            z: [0.0; K],
            d: [0.0; K],
            r: [0.0; K],
            h: [[0.0; K]; K],
            gram_diag: [0.0; K],
            gram: None,
            set: [[Entry::EMPTY; K]; 2],
            len: 0,
            active: 0,
            c_norm: 0.0,
            radius: 0.0,
            floor: 0.0,
            delta: 0.0,
            nu_ball: 0.0,
            pen_ball: 0.0,
            f_y: 0.0,
            g_prev: 0.0,
            slope: 0.0,
            alpha: 0.0,
            rr: 0.0,
            newton: 0,
            updates: 0,
            bounded: false,
            settle: false,
            solved: false,
            minimized: false,
            added: false,
            lower: 0.0,
            upper: f32::INFINITY,
            t_min: 1.0,
            max_violation: 0.0,
            max_excess: 0.0,
            kept: 0,
            worst: 0,
            cursor: 0,
            pass: PassWeights::ZERO,
            nonnegative: false,
            repair_scale: 1.0,
            repaired: false,
            row_ops: 0,
            rows: 1,
            warm: false,
            status: SolveStatus::Converged,
            phase: Phase::Idle,
            config: SolverConfig::DEFAULT,
            #[cfg(test)]
            fixed_point: true,
        }
    }

    /// The best feasible point so far (the solution once a solve is done).
    pub fn w(&self) -> &[f32; K] {
        &self.o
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
        self.radius = artifact.radius();
        self.floor = config.floor(K, self.radius);
        self.nonnegative = rows_nonnegative(artifact.parts());
        self.c = [0.0; K];
        let c = &mut self.c;
        reward.for_each_nonzero(|cell, r| {
            for (cj, p) in c.iter_mut().zip(artifact.phibar(cell)) {
                *cj += r * p;
            }
        });
        self.c_norm = norm(&self.c);
        if !self.warm {
            self.load_anchor(artifact);
        }
        project_ball(&mut self.o, self.radius);
        self.len = 0;
        self.gram = None;
        self.delta = config.trust_radius * self.radius;
        self.nu_ball = 0.0;
        self.settle = false;
        self.solved = false;
        self.upper = f32::INFINITY;
        self.row_ops = 0;
        self.repair_scale = 1.0;
        self.repaired = false;
        self.status = SolveStatus::Converged;
        let c_max = self.c.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        if self.c_norm > f32::MIN_POSITIVE && c_max > 0.0 {
            let inv = 1.0 / self.c_norm;
            self.c.iter_mut().for_each(|x| *x *= inv);
            self.lower = dot(&self.c, &self.o);
            // The restricted problem without rows: where the ray along ĉ leaves the box.
            self.y = self.o;
            axpy(self.delta / (c_max * inv), &self.c, &mut self.y);
            project_ball(&mut self.y, self.radius);
            self.bounded = true;
            self.begin_separation(artifact);
        } else {
            self.load_anchor(artifact);
            self.status = SolveStatus::Trivial;
            self.lower = 0.0;
            self.upper = 0.0;
            self.begin_check(artifact);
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
            w: self.o,
            passes: passes(self.row_ops, self.rows),
            row_ops: self.row_ops,
            status: self.status,
            objective: dot(&self.c, &self.o) * self.c_norm,
            max_violation: self.max_violation,
            max_excess: self.max_excess,
            repair_scale: self.repair_scale,
            objective_bound: self.upper * self.c_norm,
        }
    }

    fn load_anchor(&mut self, artifact: &Artifact<'_>) {
        self.o = [0.0; K];
        for (o, v) in self.o.iter_mut().zip(artifact.w_feasible()) {
            *o = v;
        }
    }

    /// Upper bound on the row operations of the next unit of work.
    fn unit_cost(&self) -> u64 {
        match self.phase {
            Phase::Separate | Phase::Check => 3,
            Phase::Newton => newton_cost(K, self.len as u64),
            _ => 2 * (self.len as u64 + 8),
        }
    }

    fn unit(&mut self, artifact: &Artifact<'_>, left: u64) {
        match self.phase {
            Phase::Idle | Phase::Done => {}
            Phase::Separate | Phase::Check => self.scan(artifact, left),
            Phase::Gradient => self.gradient(artifact),
            Phase::Newton => self.newton_direction(artifact),
            Phase::LineSearch => self.line_search(artifact),
            Phase::Update => self.update(artifact),
            Phase::Bound => self.bound(artifact),
        }
    }

    /// The working set's entries with their rows.
    fn rows_of<'s, 'a>(
        &'s self,
        artifact: &'s Artifact<'a>,
    ) -> impl Iterator<Item = (Entry, Row<'a>)> + 's {
        self.set
            .as_flattened()
            .iter()
            .take(self.len)
            .filter_map(|e| artifact.row(e.row()).map(|row| (*e, row)))
    }

    /// `(R² − ‖x‖²)/2R`, the slack of the ball at `x`.
    fn ball_slack(&self, x: &[f32; K]) -> f32 {
        (self.radius * self.radius - dot(x, x)) / (2.0 * self.radius)
    }

    /// The subproblem's objective at `x` (without constant terms), the number of rows with a
    /// positive penalty term and the sum of the magnitudes of the gradient's terms; with `grad`,
    /// also the gradient, and the rows with a positive penalty term are marked [`ACTIVE`]. The
    /// objective is the augmented Lagrangian `−ĉᵀx + Σ max(0, λᵢ − ρŝᵢ)²/2ρ` with
    /// `ŝᵢ = φ̂ᵢᵀx + b̂ᵢ`, the ball's term, the trust region's penalty
    /// `ρ Σ max(0, |xⱼ − oⱼ| − δ)²/2` and `‖x − z‖²/2τ`.
    fn merit(
        &mut self,
        artifact: &Artifact<'_>,
        x: &[f32; K],
        mut grad: Option<&mut [f32; K]>,
    ) -> (f32, u64, f32) {
        let rho = self.config.penalty;
        let prox = self.config.prox;
        let mut f = -dot(&self.c, x);
        let mut active = 0;
        let mut scale = 1.0f32;
        if let Some(g) = grad.as_deref_mut() {
            for (g, c) in g.iter_mut().zip(&self.c) {
                *g = -c;
            }
        }
        let len = self.len;
        for e in self.set.as_flattened_mut().iter_mut().take(len) {
            let Some(row) = artifact.row(e.row()) else {
                continue;
            };
            let p = e.lambda - rho * row.value(x) * e.inv_norm;
            if let Some(g) = grad.as_deref_mut() {
                e.key = if p > 0.0 {
                    e.key | ACTIVE
                } else {
                    e.key & !ACTIVE
                };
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
        let pb = (self.nu_ball - rho * self.ball_slack(x)).max(0.0);
        f += pb * pb / (2.0 * rho);
        scale += pb;
        let delta = self.delta;
        for (j, ((x, o), z)) in x.iter().zip(&self.o).zip(&self.z).enumerate() {
            let v = x - o;
            let e = v.abs() - delta;
            let mut gj = pb / self.radius * x + prox * (x - z);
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
    fn gradient(&mut self, artifact: &Artifact<'_>) {
        let mut g = [0.0; K];
        let y = self.y;
        let (f, active, scale) = self.merit(artifact, &y, Some(&mut g));
        self.active = active;
        self.row_ops += self.len as u64 + active + 4;
        self.pen_ball = (self.nu_ball - self.config.penalty * self.ball_slack(&self.y)).max(0.0);
        self.f_y = f;
        for (r, g) in self.r.iter_mut().zip(&g) {
            *r = -g;
        }
        self.rr = dot(&self.r, &self.r);
        // Usually a subproblem is solved at `GRAD_TOL`. A settling one goes on until it is
        // accurate enough for the certificate (a residual `‖ĉ + Φ̂ᵀλ‖` costs `R` times as much in
        // the bound) or until Newton stalls at the floor of f32 rounding.
        let g = sqrtf(self.rr);
        let near = g <= GRAD_TOL * scale;
        let wanted = 0.25 * self.config.gap_tol * self.lower.max(0.0) / self.radius;
        let stalled = self.newton > 0 && g > 0.5 * self.g_prev;
        self.minimized = if self.settle {
            g <= wanted || (near && stalled)
        } else {
            near
        };
        self.g_prev = g;
        if self.minimized || self.newton >= self.config.newton || self.out_of_budget() {
            self.phase = Phase::Update;
        } else {
            self.phase = Phase::Newton;
        }
    }

    /// The working-set slots whose rows are active at `y`, as a bit mask (`None` beyond 64
    /// slots, where the active part of the Newton matrix is not kept).
    fn active_mask(&self) -> Option<u64> {
        let entries = self.set.as_flattened().iter().take(self.len);
        (self.len <= 64).then(|| {
            entries
                .enumerate()
                .filter(|(_, e)| e.active())
                .fold(0u64, |m, (j, _)| m | 1 << j)
        })
    }

    /// The Newton direction `d = H⁻¹r` (`r = −∇F`) with the generalized Hessian
    /// `H = κI + ρ Σ_active φ̂ᵢφ̂ᵢᵀ + ρ·yyᵀ/R² (ball active) + ρ·Σ eⱼeⱼᵀ (box active at j)`,
    /// `κ = 1/τ (+ ball multiplier/R)`, formed in the lower triangle of `h` and solved by
    /// Cholesky (`H ⪰ κI` is positive definite). The step is capped at `2δ`.
    fn newton_direction(&mut self, artifact: &Artifact<'_>) {
        let rho = self.config.penalty;
        let mut curvature = self.config.prox;
        let mut ball = 0.0;
        if self.pen_ball > 0.0 {
            curvature += self.pen_ball / self.radius;
            ball = rho / (self.radius * self.radius);
        }
        // The active rows' part `ρ Σ φ̂ᵢφ̂ᵢᵀ` is kept (transposed, in the upper triangle) while
        // the working set stays the same; a Newton step adds or takes off the rows whose
        // penalty term turned on or off, and factors.
        let mask = self.active_mask();
        let (kept, changed) = match (self.gram, mask) {
            (Some(kept), Some(now)) => (kept, kept ^ now),
            _ => {
                self.h.iter_mut().for_each(|hi| *hi = [0.0; K]);
                (0, mask.unwrap_or(u64::MAX))
            }
        };
        if mask.is_some() && self.gram.is_some() {
            restore_lower(&mut self.h, &self.gram_diag);
        }
        let root_rho = sqrtf(rho);
        let mut x = [0.0f32; K];
        let mut added = 0u64;
        let len = self.len;
        for (j, e) in self.set.as_flattened().iter().take(len).enumerate() {
            let bit = 1u64.checked_shl(j as u32).unwrap_or(0);
            let wanted = if mask.is_some() {
                changed & bit != 0
            } else {
                e.active()
            };
            let Some(row) = artifact.row(e.row()).filter(|_| wanted) else {
                continue;
            };
            // A row kept in the matrix and no longer active is taken off.
            let sign = if kept & bit != 0 { -1.0 } else { 1.0 };
            let a = root_rho * row.scale * e.inv_norm;
            for (x, &q) in x.iter_mut().zip(row.q) {
                *x = a * f32::from(q as i8);
            }
            add_outer(&mut self.h, &x, sign);
            added += 1;
        }
        if mask.is_some() {
            save_upper(&mut self.h, &mut self.gram_diag);
        }
        self.gram = mask;
        self.row_ops += added * (1 + K.div_ceil(2) as u64);
        let delta = self.delta;
        for (i, (hi, (&yi, &oi))) in self
            .h
            .iter_mut()
            .zip(self.y.iter().zip(&self.o))
            .enumerate()
        {
            add_scaled(hi.get_mut(..=i).unwrap_or(&mut []), &self.y, ball * yi);
            if let Some(hii) = hi.get_mut(i) {
                *hii += curvature;
                if (yi - oi).abs() > delta {
                    *hii += rho;
                }
            }
        }
        self.d = if cholesky(&mut self.h) {
            solve_cholesky(&self.h, &self.r)
        } else {
            [0.0; K]
        };
        self.slope = -dot(&self.r, &self.d);
        let cap = 2.0 * self.delta;
        let n = norm(&self.d);
        if n > cap {
            let s = cap / n;
            self.d.iter_mut().for_each(|x| *x *= s);
            self.slope *= s;
        }
        self.row_ops += newton_cost(K, 0);
        self.alpha = 1.0;
        self.phase = Phase::LineSearch;
    }

    /// Backtracking (Armijo) along the Newton direction.
    fn line_search(&mut self, artifact: &Artifact<'_>) {
        let mut x = self.y;
        axpy(self.alpha, &self.d, &mut x);
        let (f, _, _) = self.merit(artifact, &x, None);
        self.row_ops += self.len as u64 + 4;
        let slope = self.alpha * self.slope;
        // Allow for the rounding of F in f32, far above the decrease near the end.
        let slack = 8.0 * f32::EPSILON * (1.0 + self.f_y.abs());
        if slope < 0.0 && f <= self.f_y + ARMIJO * slope + slack {
            self.y = x;
            self.newton += 1;
            self.phase = Phase::Gradient;
        } else if slope < 0.0 && self.alpha > 1.0 / 1024.0 {
            self.alpha *= 0.5;
        } else {
            self.minimized = false;
            self.phase = Phase::Update;
        }
    }

    /// `λᵢ ← max(0, λᵢ − ρŝᵢ(y))`, the ball's too, and the proximal centre moves to `y`.
    fn update(&mut self, artifact: &Artifact<'_>) {
        let rho = self.config.penalty;
        let mut violation = 0.0f32;
        let len = self.len;
        for e in self.set.as_flattened_mut().iter_mut().take(len) {
            if let Some(row) = artifact.row(e.row()) {
                let s = row.value(&self.y) * e.inv_norm;
                e.lambda = (e.lambda - rho * s).max(0.0);
                violation = violation.max(-s);
            }
        }
        let gb = self.ball_slack(&self.y);
        self.nu_ball = (self.nu_ball - rho * gb).max(0.0);
        violation = violation.max(-gb);
        let step = sqrtf(distance2(&self.y, &self.z));
        self.z = self.y;
        self.row_ops += len as u64 + 3;
        self.updates += 1;
        self.newton = 0;
        self.solved = self.minimized && violation <= SOLVED_TOL && step <= SOLVED_TOL;
        let limit = if self.settle { SETTLE } else { 1 } * self.config.updates;
        self.phase = if self.solved || self.updates >= limit || self.out_of_budget() {
            Phase::Bound
        } else {
            Phase::Gradient
        };
    }

    /// The dual bound `R‖ĉ + Σλᵢφ̂ᵢ‖ + Σλᵢb̂ᵢ` of the working set's multipliers.
    fn bound(&mut self, artifact: &Artifact<'_>) {
        let mut q = self.c;
        let mut lb = 0.0f32;
        for (e, row) in self.rows_of(artifact) {
            if e.lambda > 0.0 {
                row.add_scaled_to(e.lambda * e.inv_norm, &mut q);
                lb += e.lambda * row.b * e.inv_norm;
            }
        }
        self.row_ops += self.len as u64 + 2;
        self.upper = self.upper.min(self.radius * norm(&q) + lb);
        let delta = self.delta * (1.0 - 1.0e-3);
        self.bounded = self
            .y
            .iter()
            .zip(&self.o)
            .any(|(y, o)| (y - o).abs() >= delta);
        if self.certified() {
            self.finish(artifact, SolveStatus::Converged);
        } else if self.out_of_budget() {
            self.finish(artifact, SolveStatus::Repaired);
        } else {
            self.begin_separation(artifact);
        }
    }

    fn certified(&self) -> bool {
        self.upper - self.lower <= self.config.gap_tol * self.lower.max(0.0)
    }

    /// Whether the budget left is only the final check's.
    fn out_of_budget(&self) -> bool {
        let limit = self.config.max_passes.saturating_sub(CHECK_RESERVE);
        self.row_ops >= u64::from(limit).saturating_mul(self.rows)
    }

    /// Prepares the working set for a pass: rows with a positive multiplier first, then those
    /// whose multiplier is zero, replaceable by violated rows (the slackest first).
    fn begin_separation(&mut self, artifact: &Artifact<'_>) {
        let capacity = Self::WORKING_SET;
        let mut kept = 0;
        for j in 0..self.len {
            if self
                .set
                .as_flattened()
                .get(j)
                .is_some_and(|e| e.lambda > 0.0)
            {
                self.swap(j, kept);
                kept += 1;
            }
        }
        // A quarter of the slots stays open for new rows: the smallest multipliers step back.
        while kept > capacity - capacity / 4 {
            let smallest = self
                .set
                .as_flattened()
                .iter()
                .take(kept)
                .enumerate()
                .fold((0, f32::INFINITY), |m, (j, e)| {
                    if e.lambda < m.1 {
                        (j, e.lambda)
                    } else {
                        m
                    }
                })
                .0;
            kept -= 1;
            self.swap(smallest, kept);
        }
        let len = self.len;
        for e in self.set.as_flattened_mut().iter_mut().take(len).skip(kept) {
            let s = artifact
                .row(e.row())
                .map_or(0.0, |row| row.value(&self.y) * e.inv_norm);
            e.lambda = 1.0 + s.max(0.0);
        }
        self.row_ops += (len - kept.min(len)) as u64;
        self.kept = kept;
        self.added = false;
        self.find_worst();
        self.restart_pass();
        self.phase = Phase::Separate;
    }

    /// Swaps working-set entries `a` and `b` (through disjoint borrows: a copy through
    /// indices would be compiled to `memmove`, a kilobyte and a half of flash).
    fn swap(&mut self, a: usize, b: usize) {
        self.gram = None;
        let (a, b) = (a.min(b), a.max(b));
        if let Some((low, high)) = self.set.as_flattened_mut().split_at_mut_checked(b) {
            if let (Some(x), Some(y)) = (low.get_mut(a), high.first_mut()) {
                core::mem::swap(x, y);
            }
        }
    }

    /// The replaceable row with the largest key.
    fn find_worst(&mut self) {
        let from = self.kept;
        let held = self.set.as_flattened().get(..self.len).unwrap_or(&[]);
        let mut worst = (from, f32::NEG_INFINITY);
        for (j, e) in held.get(from..).unwrap_or(&[]).iter().enumerate() {
            if e.lambda > worst.1 {
                worst = (from + j, e.lambda);
            }
        }
        self.worst = worst.0;
    }

    /// Offers violated row `index`, which the segment from `o` to `y` crosses at `t`, to the
    /// working set: it replaces the row with the largest key if its key `t` is smaller.
    fn offer(&mut self, artifact: &Artifact<'_>, index: usize, t: f32, row: &Row<'_>) {
        let Some(key) = u32::try_from(index).ok().filter(|k| k & ACTIVE == 0) else {
            return;
        };
        let (kept, len) = (self.kept, self.len);
        // A full set whose worst key `t` does not beat changes in no way: a held copy of the row
        // past `kept` has a key at most the worst, so it would not be lowered either.
        let capacity = Self::WORKING_SET;
        let slot = if len < capacity {
            len
        } else if self
            .set
            .as_flattened()
            .get(self.worst)
            .is_some_and(|w| t < w.lambda)
        {
            self.worst
        } else {
            return;
        };
        let held = self.set.as_flattened().get(..len).unwrap_or(&[]);
        if let Some(j) = find_key(held, key) {
            if let Some(e) = self.set.as_flattened_mut().get_mut(j) {
                if j >= kept && t < e.lambda {
                    e.lambda = t;
                    self.find_worst();
                }
            }
            return;
        }
        let norm2 = row.norm_squared();
        if !(norm2 > 0.0 && norm2.is_finite()) {
            return;
        }
        let entry = Entry {
            key,
            lambda: t,
            inv_norm: 1.0 / sqrtf(norm2),
        };
        // A copy of a row already held adds no constraint. Only rows of the same norm are
        // compared byte for byte.
        let same = |e: &Entry| {
            e.inv_norm.to_bits() == entry.inv_norm.to_bits()
                && artifact
                    .row(e.row())
                    .is_some_and(|other| other.same_as(row))
        };
        if self.set.as_flattened().iter().take(len).any(same) {
            return;
        }
        if slot == len {
            self.len += 1;
        }
        if let Some(e) = self.set.as_flattened_mut().get_mut(slot) {
            *e = entry;
        }
        self.gram = None;
        self.added = true;
        if self.len == capacity {
            self.find_worst();
        }
    }

    /// Rows of a streaming pass, as many as `left` row operations allow. Separating, it finds
    /// the rows `y` violates by more than half their tolerance and where the segment from `o`
    /// to `y` crosses half of it; checking, the violation of `o` and the largest step from the
    /// anchor `d` toward `o` that keeps every row within half its tolerance.
    ///
    /// Each row is first valued in fixed point ([`crate::fixed`]); only a row whose value
    /// could, within the fixed-point error bound, be violated or raise the pass's largest
    /// violation is read again in `f32`, which then decides as if the whole pass were `f32`.
    fn scan(&mut self, artifact: &Artifact<'_>, left: u64) {
        let separating = self.phase == Phase::Separate;
        let (at, from, reach) = if separating {
            (self.y, self.o, 1.0)
        } else {
            (self.o, self.d, 2.0)
        };
        if self.cursor == 0 {
            self.pass.set(&at);
        }
        let pass = self.pass;
        let n_rows = artifact.n_rows();
        let mut spent = 0u64;
        let mut index = self.cursor;
        while index < n_rows && spent + 3 <= left {
            // Rows the fixed-point filter decides cost one row operation each. Separating, a
            // row is decided when it is not violated by half its tolerance; checking, when it
            // can change neither the largest violation nor the largest excess (nor the repair).
            let filter = if separating {
                let half = 0.5 * reach;
                pass.filter(
                    half * self.floor,
                    half * self.config.relative_violation_tol,
                    0.0,
                )
            } else {
                let least = larger(larger(0.0, -self.max_violation), -self.max_excess);
                pass.filter(0.0, 0.0, least)
            };
            #[cfg(test)]
            let filter = if self.fixed_point {
                filter
            } else {
                pass.filter(0.0, 0.0, f32::INFINITY)
            };
            let filter = filter.for_nonnegative_rows(self.nonnegative);
            let limit = (left - spent - 2).min((n_rows - index) as u64) as usize;
            let run = pass.decided_run(artifact.parts(), index, limit, &filter);
            spent += run as u64;
            index += run;
            if run == limit {
                continue;
            }
            let Some(row) = artifact.row(index) else {
                break;
            };
            spent += 1;
            let allowed = self.config.allowed(&row, self.floor);
            let tol = 0.5 * allowed;
            let v = row.value(&at);
            self.max_violation = larger(self.max_violation, -v);
            self.max_excess = larger(self.max_excess, -v - allowed);
            if v < -reach * tol {
                let vf = row.value(&from);
                spent += 1;
                let den = vf - v;
                let t = if den > 0.0 {
                    ((vf + tol) / den).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                if separating {
                    self.t_min = self.t_min.min(t);
                    self.offer(artifact, index, t, &row);
                    spent += 1;
                } else if den > 0.0 {
                    self.t_min = self.t_min.min(t);
                }
            }
            index += 1;
        }
        self.row_ops += spent;
        self.cursor = index;
        if index >= artifact.n_rows() {
            if separating {
                self.end_separation(artifact);
            } else {
                self.end_check();
            }
        }
    }

    /// The cut-back step, the trust region, and the next restricted solve or the check.
    fn end_separation(&mut self, artifact: &Artifact<'_>) {
        // The segment also stops at the sphere: ‖o + t(y − o)‖ = R at the positive root.
        let (oo, oy, yy) = (
            dot(&self.o, &self.o),
            dot(&self.o, &self.y),
            dot(&self.y, &self.y),
        );
        let (a, b, c) = (yy - 2.0 * oy + oo, oy - oo, oo - self.radius * self.radius);
        if a > 0.0 && a + 2.0 * b + c > 0.0 {
            let root = (-b + sqrtf((b * b - a * c).max(0.0))) / a;
            self.t_min = self.t_min.min(root.max(0.0));
        }
        let t = self.t_min;
        let mut x = self.o;
        for ((x, y), o) in x.iter_mut().zip(&self.y).zip(&self.o) {
            *x = o + t * (y - o);
        }
        let lower = dot(&self.c, &x);
        if lower >= self.lower {
            self.lower = lower;
            self.o = x;
        }
        let (kept, len) = (self.kept, self.len);
        for e in self.set.as_flattened_mut().iter_mut().take(len).skip(kept) {
            e.lambda = 0.0;
        }
        if t >= 1.0 && self.bounded {
            self.delta = (2.0 * self.delta).min(2.0 * self.radius);
        }
        self.row_ops += 4;
        let stuck = !self.added && t >= 1.0 && !self.bounded;
        if self.certified() {
            self.finish(artifact, SolveStatus::Converged);
        } else if stuck && self.settle && self.solved {
            // Nothing is cut, the trust region does not bind and the restricted problem is
            // solved: another round would change nothing.
            self.finish(artifact, SolveStatus::Repaired);
        } else {
            self.settle = stuck;
            let delta = self.delta;
            for (y, o) in self.y.iter_mut().zip(&self.o) {
                // Not `clamp`, which panics when a bound is NaN.
                *y = y.max(o - delta).min(o + delta);
            }
            self.z = self.y;
            self.updates = 0;
            self.newton = 0;
            self.phase = Phase::Gradient;
        }
    }

    fn finish(&mut self, artifact: &Artifact<'_>, status: SolveStatus) {
        self.status = status;
        self.begin_check(artifact);
    }

    /// Rewinds the streaming pass to the first row, with nothing found yet.
    fn restart_pass(&mut self) {
        self.cursor = 0;
        self.t_min = 1.0;
        self.max_violation = f32::NEG_INFINITY;
        self.max_excess = f32::NEG_INFINITY;
    }

    /// The anchor goes to `d` for the repair.
    fn begin_check(&mut self, artifact: &Artifact<'_>) {
        self.d = [0.0; K];
        for (a, v) in self.d.iter_mut().zip(artifact.w_feasible()) {
            *a = v;
        }
        self.restart_pass();
        self.phase = Phase::Check;
    }

    /// After the last pass: done, or the repair toward the anchor and another pass.
    fn end_check(&mut self) {
        let t = self.t_min;
        if t < 1.0 && !self.repaired {
            for (o, a) in self.o.iter_mut().zip(&self.d) {
                *o = a + t * (*o - a);
            }
            self.repair_scale = t;
            self.repaired = true;
            if self.status == SolveStatus::Converged {
                self.status = SolveStatus::Repaired;
            }
            self.restart_pass();
        } else {
            self.warm = true;
            self.phase = Phase::Done;
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::artifact::tests::{box_artifact, Owned};
    use crate::policy::{greedy_action, q_value};
    use std::vec::Vec;

    const WORKSPACE_32: usize = 6032;

    #[test]
    fn workspace_is_a_few_vectors_of_k_and_the_working_set() {
        // Seven [f32; K] vectors, the K × K Newton matrix, the pass's [i16; K], 2K working-set
        // entries of 12 bytes and a few scalars.
        assert_eq!(Solver::<32>::WORKSPACE_BYTES, WORKSPACE_32);
        const { assert!(Solver::<32>::WORKSPACE_BYTES <= 6 * 1024) };
        assert_eq!(Solver::<32>::WORKING_SET, 64);
        // It grows with K only; nothing grows with the number of rows.
        assert_eq!(
            Solver::<64>::WORKSPACE_BYTES - Solver::<32>::WORKSPACE_BYTES,
            32 * (7 * 4 + 2 + 2 * 12) + (64 * 64 - 32 * 32) * 4
        );
    }

    #[test]
    fn finds_the_vertex_of_a_box() {
        let bytes = box_artifact().encode();
        let art = Artifact::decode(&bytes).unwrap();
        let mut solver = Solver::<2>::new();
        // c = φ̄(0) + 0.5 φ̄(1) = (1, 0.5): the optimum is the corner (1, 1), objective 1.5.
        let reward = [(0u16, 1.0f32), (1, 0.5)];
        let solution = solver
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        assert_eq!(solution.status, SolveStatus::Converged, "{solution:?}");
        assert!((solution.objective - 1.5).abs() < 1.5e-3, "{solution:?}");
        // The dual bound certifies the optimum from above, within the gap tolerance.
        assert!(
            solution.objective_bound >= 1.5 * (1.0 - 1e-6),
            "{solution:?}"
        );
        assert!(
            solution.relative_gap_bound() <= SolverConfig::DEFAULT.gap_tol,
            "{solution:?}"
        );
        assert!(solution.max_excess <= 0.0, "{solution:?}");
        assert!(
            solution.passes <= SolverConfig::DEFAULT.max_passes,
            "{solution:?}"
        );
        // At the corner both rows of (0, 0) are active: Q(0, 0) = Σ r·(φᵀw + b) vanishes.
        let q = q_value(&art, &solution.w, &Reward::Sparse(&reward), 0, 0).unwrap();
        assert!(q.abs() < 2e-3, "{q}");
        assert_eq!(
            greedy_action(&art, &solution.w, &Reward::Sparse(&reward), 1),
            Some(0)
        );
    }

    #[test]
    fn the_ball_binds_when_it_is_inside_the_box() {
        let owned = box_artifact();
        let mut parts = owned.parts();
        parts.radius = 0.5;
        let mut bytes = std::vec![0u8; parts.max_encoded_len()];
        let n = parts.encode_into(&mut bytes).unwrap();
        let art = Artifact::decode(&bytes[..n]).unwrap();
        let reward = [(0u16, 1.0f32), (1, 0.5)];
        let solution = Solver::<2>::new()
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        // The optimum is R·c/‖c‖, objective R‖c‖ = 0.5·√1.25.
        let optimum = 0.5 * libm::sqrtf(1.25);
        assert_eq!(solution.status, SolveStatus::Converged, "{solution:?}");
        assert!(solution.objective <= optimum * (1.0 + 1e-5), "{solution:?}");
        assert!(solution.objective >= optimum * (1.0 - 1e-3), "{solution:?}");
        assert!(
            solution.objective_bound >= optimum * (1.0 - 1e-6),
            "{solution:?}"
        );
        assert!(norm(&solution.w) <= 0.5 * (1.0 + 1e-6), "{solution:?}");
    }

    #[test]
    fn tiny_offsets_buy_no_objective() {
        // Row 0 of the box becomes w₁·1e-4 ≤ 1e-5 (a cell whose measure is tiny in every
        // direction), so the optimum of c = (1, 0) is w₁ = 0.1. An absolute tolerance of 5e-6
        // would let w₁ reach 0.15; the tolerance relative to the row lets it pass 0.1 by at
        // most 2.4e-9 / 1e-4.
        let mut owned = box_artifact();
        owned.scales[..4].copy_from_slice(&(1.0e-4f32 / 127.0).to_le_bytes());
        owned.b[..4].copy_from_slice(&1.0e-5f32.to_le_bytes());
        let mut parts = owned.parts();
        parts.radius = 1.0;
        let mut bytes = std::vec![0u8; parts.max_encoded_len()];
        let n = parts.encode_into(&mut bytes).unwrap();
        let art = Artifact::decode(&bytes[..n]).unwrap();
        let config = SolverConfig::DEFAULT;
        let row = art.row(0).unwrap();
        let allowed = config.allowed_violation(&art, &row);
        // ε·b + τ·127·scale·√2·R = 1e-9 + 1.41e-9.
        assert!((allowed - 2.414e-9).abs() < 1e-11, "{allowed}");
        let s = Solver::<2>::new()
            .solve(&art, &Reward::Sparse(&[(0, 1.0)]), &config)
            .unwrap();
        assert_eq!(s.status, SolveStatus::Converged, "{s:?}");
        assert!(s.max_excess <= 0.0, "{s:?}");
        assert!(s.objective <= 0.1 + allowed / 1.0e-4, "{s:?}");
        assert!(s.objective >= 0.1 * (1.0 - 1e-3), "{s:?}");
        assert!(s.objective_bound >= 0.1 * (1.0 - 1e-6), "{s:?}");
    }

    /// A random basis of `n` states, 2 actions and `k = 4` with `b > 0`: `w = 0` is feasible.
    fn random_artifact(n: u16, seed: u64) -> Owned {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let rows = n as usize * 2 * n as usize;
        let q: Vec<i8> = (0..rows * 4).map(|_| (next() % 255) as i8).collect();
        let b: Vec<f32> = (0..rows)
            .map(|_| 0.05 + (next() % 1000) as f32 / 1000.0)
            .collect();
        let phibar: Vec<f32> = (0..n as usize * 4)
            .map(|_| (next() % 2001) as f32 / 1000.0 - 1.0)
            .collect();
        Owned::new(n, 2, 4, &q, &b, &phibar)
    }

    #[test]
    fn random_problems_are_certified_within_the_gap() {
        for seed in 0..8 {
            let bytes = random_artifact(12, seed).encode();
            let art = Artifact::decode(&bytes).unwrap();
            let reward = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
            let s = Solver::<4>::new()
                .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
                .unwrap();
            assert_eq!(s.status, SolveStatus::Converged, "seed {seed}: {s:?}");
            assert!(s.relative_gap_bound() <= 1e-3, "seed {seed}: {s:?}");
            assert!(s.max_excess <= 0.0, "seed {seed}: {s:?}");
            assert!(s.passes <= 60, "seed {seed}: {s:?}");
        }
    }

    /// The fixed-point filter changes no decision: the solves are those of an all-`f32` pass,
    /// bit for bit, also where rows have negative offsets (which the filter leaves to `f32`).
    #[test]
    fn the_fixed_point_pass_decides_as_the_f32_pass() {
        for seed in 0..8 {
            let mut owned = random_artifact(12, seed);
            if seed % 2 == 1 {
                // Every seventh row gets a slightly negative offset.
                for chunk in owned.b.chunks_exact_mut(4).step_by(7) {
                    chunk.copy_from_slice(&(-1.0e-3f32).to_le_bytes());
                }
            }
            let bytes = owned.encode();
            let art = Artifact::decode(&bytes).unwrap();
            let rewards = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
            let reward = Reward::Sparse(&rewards);
            let mut fixed = Solver::<4>::new();
            let mut float = Solver::<4>::new();
            float.fixed_point = false;
            let a = fixed.solve(&art, &reward, &SolverConfig::DEFAULT).unwrap();
            let b = float.solve(&art, &reward, &SolverConfig::DEFAULT).unwrap();
            assert_eq!(a, b, "seed {seed}");
            assert!(a.passes > 2, "seed {seed}: {a:?}");
        }
    }

    /// Successor measures repeat rows (every `(s, a)` leading to the same cell of a
    /// deterministic world has the same row). A basis whose blocks are six copies of four
    /// blocks solves as the basis with the copies made slack: the working set keeps one copy.
    #[test]
    fn repeated_rows_take_one_place_in_the_working_set() {
        let (n, na, k) = (12usize, 2usize, 4usize);
        let block = |s: usize, a: usize| (s * na + a) * n;
        for seed in 0..6 {
            let mut copies = random_artifact(n as u16, seed);
            let mut slack = copies.clone();
            for s in 0..n {
                for a in 0..na {
                    let (to, from) = (block(s, a), block(s % 4, 0));
                    if to == from {
                        continue;
                    }
                    for i in 0..n {
                        let (t, f) = (to + i, from + i);
                        copies.phi.copy_within(f * k..(f + 1) * k, t * k);
                        copies.b.copy_within(f * 4..(f + 1) * 4, t * 4);
                        slack.b[t * 4..(t + 1) * 4].copy_from_slice(&1.0e3f32.to_le_bytes());
                    }
                }
            }
            let rewards = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
            let reward = Reward::Sparse(&rewards);
            let solve = |owned: &Owned| {
                let bytes = owned.encode();
                let art = Artifact::decode(&bytes).unwrap();
                Solver::<4>::new()
                    .solve(&art, &reward, &SolverConfig::DEFAULT)
                    .unwrap()
            };
            let (a, b) = (solve(&copies), solve(&slack));
            assert_eq!(a.status, SolveStatus::Converged, "seed {seed}: {a:?}");
            assert!(a.max_excess <= 0.0, "seed {seed}: {a:?}");
            let scale = a.objective.abs().max(b.objective.abs()).max(1e-6);
            assert!(
                (a.objective - b.objective).abs() <= 2e-3 * scale,
                "seed {seed}: {a:?} {b:?}"
            );
            assert!(a.passes <= b.passes + 10, "seed {seed}: {a:?} {b:?}");
        }
    }

    #[test]
    fn a_small_budget_still_returns_a_feasible_point() {
        let bytes = random_artifact(12, 3).encode();
        let art = Artifact::decode(&bytes).unwrap();
        let reward = [(0u16, 1.0f32), (5, 0.5)];
        let config = SolverConfig {
            max_passes: 4,
            ..SolverConfig::DEFAULT
        };
        let s = Solver::<4>::new()
            .solve(&art, &Reward::Sparse(&reward), &config)
            .unwrap();
        assert!(s.passes <= 6, "{s:?}");
        assert!(s.max_excess <= 0.0, "{s:?}");
        assert!(s.objective >= 0.0, "{s:?}");
    }

    #[test]
    fn stepping_in_slices_gives_the_same_answer_as_solving() {
        let bytes = random_artifact(12, 5).encode();
        let art = Artifact::decode(&bytes).unwrap();
        let reward = [(0u16, 1.0f32), (1, -0.3)];
        let whole = Solver::<4>::new()
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        let mut solver = Solver::<4>::new();
        solver
            .start(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        let mut ticks = 0;
        let mut last = 0;
        let sliced = loop {
            ticks += 1;
            let before = solver.row_ops;
            let progress = solver.step(&art, 1);
            // One pass of row operations per call, at most.
            assert!(solver.row_ops - before <= art.n_rows() as u64);
            match progress {
                Progress::Done(s) => break s,
                Progress::Running { passes } => {
                    assert!(passes - last <= 1, "{last} → {passes}");
                    last = passes;
                }
            }
        };
        assert_eq!(whole, sliced);
        assert!(
            ticks >= whole.passes,
            "{ticks} ticks, {} passes",
            whole.passes
        );
    }

    #[test]
    fn rejects_bad_input_with_typed_errors() {
        let bytes = box_artifact().encode();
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
            penalty: f32::NAN,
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
