//! The streaming passes over every row of the basis: separation at the restricted solution
//! `y` (violated rows, the cut-back step from `o` toward `y`, new working-set rows) and the
//! check of the returned `o` (its violation, and the repair toward the anchor).

use super::linalg::{dot, larger, sqrtf};
use super::working_set::Offered;
use super::{anchor, Phase, SolveStatus, Solver};
use crate::artifact::Artifact;
use crate::fixed::PassWeights;

/// Most row operations one row read in `f32` costs: its value at the pass's point, at the
/// segment's other end, the offer to the working set, and moving the pass's point (two).
pub(super) const ROW_COST: u64 = 5;
/// Separation looks for rows violated by more than this share of their tolerance, and cuts the
/// segment where it crosses the same share; the check's repair keeps every row within it.
pub(super) const HALF: f32 = 0.5;
/// Factor by which the trust region grows after a round whose step it bounded and no row cut.
const TRUST_GROWTH: f32 = 2.0;
/// Largest half-width of the trust region, in units of `R`.
const TRUST_MAX: f32 = 2.0;
/// A separation pass moves its point back once what a row's crossing must beat has fallen
/// this share below the point's position: each move re-quantizes the point, and a point a
/// little beyond the threshold passes over nearly as many rows.
const NARROW_STEP: f32 = 1.0 / 16.0;

/// Largest magnitude of an `i8` coefficient.
const Q_MAX: f32 = 128.0;

/// The share `c` of `128·σ·(‖y‖₁ + ‖o‖₁) + 4b` plus the half tolerance that a row must clear at
/// a point `p = o + t(y − o)` short of `y`, beyond half its tolerance, for its `f32` cut to lie
/// at or beyond `t`. The row's `f32` values at `y` and `o` are each within
/// `γ·(128·σ·‖x‖₁ + b)` of the exact ones, `γ = (K + 8)u/(1 − (K + 8)u)` (as in `fixed`), `p`
/// rounds within `3u·(|oⱼ| + |yⱼ|)` per entry, and the cut `(v_o + τ)/(v_o − v_y)` and the
/// tolerance `τ` round within `9u` and `4u` of their terms; twice their sum is
/// `2·(γ + 12u)`.
fn cut_rounding<const K: usize>() -> f32 {
    const UNIT_ROUNDOFF: f32 = f32::EPSILON / 2.0;
    let n = (K + 8) as f32 * UNIT_ROUNDOFF;
    2.0 * (n / (1.0 - n) + 12.0 * UNIT_ROUNDOFF)
}

/// The margin per unit of a row's scale and of its offset at a point short of `y`, for half
/// tolerances `(alpha, beta)` per unit of each and `spread = ‖y‖₁ + ‖o‖₁`.
pub(super) fn narrow_margin<const K: usize>(spread: f32, (alpha, beta): (f32, f32)) -> (f32, f32) {
    let c = cut_rounding::<K>();
    (c * (Q_MAX * spread + alpha), c * (4.0 + beta))
}

/// State of the streaming pass in progress.
#[derive(Clone, Debug)]
pub(super) struct Pass<const K: usize> {
    /// The pass's point in fixed point.
    weights: PassWeights<K>,
    /// The next row.
    cursor: usize,
    /// Smallest cut position on the segment found so far.
    t_min: f32,
    /// Where on the segment the pass's point lies (separating; `1` is `y`).
    at: f32,
    /// What a row must clear beyond half its tolerance at a point short of `y`, per unit of
    /// its scale and of its offset ([`cut_rounding`]; zero at `y`).
    margin: (f32, f32),
    /// Largest violation `−(φᵢᵀx + bᵢ)` found so far.
    pub(super) max_violation: f32,
    /// Largest violation less the row's tolerance found so far.
    pub(super) max_excess: f32,
    /// Whether the pass added a row to the working set.
    added: bool,
    /// Whether no row of the basis has a negative scale or offset.
    pub(super) nonnegative: bool,
    /// The rounding floor of the tolerance per unit of a row's scale, `τ·127·√k·R`.
    pub(super) floor: f32,
}

impl<const K: usize> Pass<K> {
    /// The state before any pass.
    pub(super) const NEW: Self = Pass {
        weights: PassWeights::ZERO,
        cursor: 0,
        t_min: 1.0,
        at: 1.0,
        margin: (0.0, 0.0),
        max_violation: 0.0,
        max_excess: 0.0,
        added: false,
        nonnegative: false,
        floor: 0.0,
    };
}

impl<const K: usize> Solver<K> {
    /// Starts a separation pass at `y`: the working set ordered for it
    /// (`WorkingSet::prepare`), nothing found yet.
    pub(super) fn begin_separation(&mut self) {
        let y = self.it.y;
        self.row_ops += self.set.prepare(&y);
        self.pass.added = false;
        self.restart_pass();
        self.phase = Phase::Separate;
    }

    /// Rows of a streaming pass, as many as `left` row operations allow. Separating, it finds
    /// the rows `y` violates by more than half their tolerance and where the segment from `o`
    /// to `y` crosses half of it; checking, the violation of `o` and the largest step from the
    /// anchor `w_f` toward `o` that keeps every row within half its tolerance.
    ///
    /// Each row is first valued in fixed point ([`crate::fixed`]); only a row whose value
    /// could, within the fixed-point error bound, be violated or raise the pass's largest
    /// violation is read again in `f32`, which then decides as if the whole pass were `f32`.
    pub(super) fn scan(&mut self, artifact: &Artifact<'_>, left: u64) {
        let separating = self.phase == Phase::Separate;
        let (at, from, reach) = if separating {
            (self.it.y, self.it.o, 1.0)
        } else {
            (self.it.o, anchor(artifact), 2.0)
        };
        if self.pass.cursor == 0 {
            self.pass.weights.set(&at);
            self.pass.at = 1.0;
            self.pass.margin = (0.0, 0.0);
        }
        let mut pass = self.pass.weights;
        let n_rows = artifact.n_rows();
        let mut spent = 0u64;
        let mut index = self.pass.cursor;
        while index < n_rows && spent + ROW_COST <= left {
            // Rows the fixed-point filter decides cost one row operation each. Separating, a
            // row is decided when it is not violated by half its tolerance; checking, when it
            // can change neither the largest violation nor the largest excess (nor the repair).
            let filter = if separating {
                let (alpha, beta) = self.half_tolerance();
                let (per_scale, per_offset) = self.pass.margin;
                pass.filter(alpha - per_scale, beta - per_offset, 0.0)
            } else {
                let least = larger(larger(0.0, -self.pass.max_violation), -self.pass.max_excess);
                pass.filter(0.0, 0.0, least)
            };
            #[cfg(test)]
            let filter = if self.fixed_point {
                filter
            } else {
                pass.filter(0.0, 0.0, f32::INFINITY)
            };
            let filter = filter.for_nonnegative_rows(self.pass.nonnegative);
            let limit = (left - spent - (ROW_COST - 1)).min((n_rows - index) as u64) as usize;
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
            let allowed = self.config.allowed(&row, self.pass.floor);
            let tol = HALF * allowed;
            // Nearly every row read here is violated (on `fourrooms`, 96 %), so it is valued at
            // both ends of the segment at once.
            let (v, vf) = row.values(&at, &from);
            self.pass.max_violation = larger(self.pass.max_violation, -v);
            self.pass.max_excess = larger(self.pass.max_excess, -v - allowed);
            if v < -reach * tol {
                spent += 1;
                let den = vf - v;
                let t = if den > 0.0 {
                    ((vf + tol) / den).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                if separating {
                    self.pass.t_min = self.pass.t_min.min(t);
                    if self.set.offer(index, t, &row) == Offered::Added {
                        self.pass.added = true;
                    }
                    spent += 1;
                } else if den > 0.0 {
                    self.pass.t_min = self.pass.t_min.min(t);
                }
            }
            if let Some(bar) = self.set.bar().filter(|_| separating) {
                let t = larger(self.pass.t_min, bar);
                if t < self.pass.at * (1.0 - NARROW_STEP) {
                    self.narrow(t);
                    pass = self.pass.weights;
                    spent += 2;
                }
            }
            index += 1;
        }
        self.row_ops += spent;
        self.pass.cursor = index;
        if index >= artifact.n_rows() {
            if separating {
                self.end_separation();
            } else {
                self.end_check(artifact);
            }
        }
    }

    /// Moves the separation pass's point from `y` back to `o + t(y − o)`. Once the working set
    /// is full, a row crossing the segment beyond both the smallest cut so far and the set's
    /// worst key changes nothing, and `t` is the larger of the two; between moves the point
    /// lies at or beyond it (it moves once `t` falls [`NARROW_STEP`] below it). A row satisfied
    /// at the point within half its tolerance (and the rounding margin of [`cut_rounding`])
    /// crosses at or beyond it, so the `f32` reading it is spared would have changed neither
    /// the cut nor the set.
    #[inline(never)]
    fn narrow(&mut self, t: f32) {
        let mut p = self.it.o;
        let mut spread = 0.0f32;
        for ((p, y), o) in p.iter_mut().zip(&self.it.y).zip(&self.it.o) {
            *p = o + t * (y - o);
            spread += y.abs() + o.abs();
        }
        self.pass.weights.set(&p);
        self.pass.at = t;
        self.pass.margin = narrow_margin::<K>(spread, self.half_tolerance());
    }

    /// Half a row's tolerance per unit of its scale and of its offset: the violation
    /// separation looks for.
    fn half_tolerance(&self) -> (f32, f32) {
        (
            HALF * self.pass.floor,
            HALF * self.config.relative_violation_tol,
        )
    }

    /// The cut-back step, the trust region, and the next restricted solve or the check.
    fn end_separation(&mut self) {
        // The segment also stops at the sphere: ‖o + t(y − o)‖ = R at the positive root.
        let (oo, oy, yy) = (
            dot(&self.it.o, &self.it.o),
            dot(&self.it.o, &self.it.y),
            dot(&self.it.y, &self.it.y),
        );
        let (a, b, c) = (
            yy - 2.0 * oy + oo,
            oy - oo,
            oo - self.it.radius * self.it.radius,
        );
        if a > 0.0 && a + 2.0 * b + c > 0.0 {
            let root = (-b + sqrtf((b * b - a * c).max(0.0))) / a;
            self.pass.t_min = self.pass.t_min.min(root.max(0.0));
        }
        let t = self.pass.t_min;
        let mut x = self.it.o;
        for ((x, y), o) in x.iter_mut().zip(&self.it.y).zip(&self.it.o) {
            *x = o + t * (y - o);
        }
        let lower = dot(&self.it.c, &x);
        if lower >= self.cert.lower {
            self.cert.lower = lower;
            self.it.o = x;
        }
        self.set.end_pass();
        if t >= 1.0 && self.it.bounded {
            self.it.delta = (TRUST_GROWTH * self.it.delta).min(TRUST_MAX * self.it.radius);
        }
        self.row_ops += 4;
        // No row the working set lacks and no binding trust region: what keeps `y` infeasible
        // (or the bound loose) is the restricted solve's accuracy, so the next one runs longer.
        let settle = !self.pass.added && !self.it.bounded;
        let stuck = settle && t >= 1.0;
        if self.certified() {
            self.finish(SolveStatus::Converged);
        } else if stuck && self.inner.settle && self.inner.solved {
            // Nothing is cut, the trust region does not bind and the restricted problem is
            // solved: another round would change nothing.
            self.finish(SolveStatus::Repaired);
        } else {
            self.inner.settle = settle;
            let delta = self.it.delta;
            for (y, o) in self.it.y.iter_mut().zip(&self.it.o) {
                // Not `clamp`, which panics when a bound is NaN.
                *y = y.max(o - delta).min(o + delta);
            }
            self.inner.z = self.it.y;
            self.inner.updates = 0;
            self.inner.newton = 0;
            self.phase = Phase::Gradient;
        }
    }

    /// Ends the solve with `status`: the check pass follows.
    pub(super) fn finish(&mut self, status: SolveStatus) {
        self.cert.status = status;
        self.begin_check();
    }

    /// Rewinds the streaming pass to the first row, with nothing found yet.
    fn restart_pass(&mut self) {
        self.pass.cursor = 0;
        self.pass.t_min = 1.0;
        self.pass.max_violation = f32::NEG_INFINITY;
        self.pass.max_excess = f32::NEG_INFINITY;
    }

    /// Starts the check pass at `o`.
    pub(super) fn begin_check(&mut self) {
        self.restart_pass();
        self.phase = Phase::Check;
    }

    /// After the last pass: done, or the repair toward the anchor and another pass.
    fn end_check(&mut self, artifact: &Artifact<'_>) {
        let t = self.pass.t_min;
        if t < 1.0 && !self.cert.repaired {
            for (o, a) in self.it.o.iter_mut().zip(&anchor::<K>(artifact)) {
                *o = a + t * (*o - a);
            }
            self.cert.repair_scale = t;
            self.cert.repaired = true;
            if self.cert.status == SolveStatus::Converged {
                self.cert.status = SolveStatus::Repaired;
            }
            self.restart_pass();
        } else {
            self.warm = true;
            self.phase = Phase::Done;
        }
    }
}
