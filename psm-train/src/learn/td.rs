//! The PSM learner (`docs/DESIGN.md` §2): `φ`, `b` and one `w(z)` per code, learned by temporal
//! differences on the successor measure from dataset transitions only.
//!
//! `b` is the successor measure of the uniform random policy, learned by its own expected TD
//! iteration on the same transitions (it is the particular solution of the affine set, strictly
//! positive wherever the data reaches). `φ` and `w(z)` minimize the measure TD loss
//! `(m_z(s,a,s⁺) − [(1-γ)1[s'=s⁺] + γ m̄_z(s', π_z(s'), s⁺)])²` over the transitions, a
//! minibatch of codes and every target `s⁺`, with Polyak-averaged targets `m̄`. Transitions
//! sharing `(s, a)` are averaged together, which gives the exact full-batch gradient over the
//! dataset.
//!
//! Three choices make the learner accurate and fast:
//! * **On-policy weighting.** Code `z`'s loss at `(s, a)` is weighted by `d_z(s,a)`, its
//!   discounted state-action visitation when it starts from the data distribution `ρ`:
//!   `d_z = (1-γ)ρ + γ (ν_z ∘ π_z)` with `ν_z(s') = Σ d_z(s,a) P̂(s'|s,a)`, computed once from
//!   the transitions. Then `γ P̂ Π_z` is a `√γ`-contraction in the `d_z`-norm (the on-policy
//!   condition of linear TD), so fitting the rank-`k` basis to the TD targets is stable. Under
//!   the data weighting alone it is not a contraction: the learned measures then drift away
//!   from the exact ones after a few hundred steps, and the span picks up directions that the
//!   reward-weight LP exploits.
//! * **Split loss.** Since `b` solves the uniform policy's TD equation, the residual of
//!   `m_z = Φw_z + b` is `Φw_z − γ P̂[(b − b̄) + Φ̄w̄_z](s', π_z(s'), ·)` with `b̄(s', ·)` the mean
//!   of `b(s', a, ·)` over actions: the large, exact part `b` cancels and only deviations are
//!   fitted, in `f32`.
//! * **Scaled gradient steps** (ScaledGD, Tong, Ma & Chi 2021). The loss is quadratic in each
//!   factor, so each gradient is preconditioned by the inverse of its exact Hessian, the
//!   weighted Gram matrix of the other factor: `w_z` by `ΦᵀD_zΦ`, each `(s, a)` block of `Φ` by
//!   `Σ_z d_z(s,a) w_z w_zᵀ`. The step is a damped Gauss-Newton step, independent of scale and
//!   conditioning, and it moves every entry in proportion to its own error: entries of far,
//!   tiny measure rows stay tiny, where a per-parameter optimizer such as Adam moves them by
//!   about its learning rate each step and the noise misleads the reward-weight LP.
//!
//! The returned basis holds the Polyak-averaged (target) parameters, which average out the
//! minibatch noise of the last steps.

use crate::data::codebook::Codebook;
use crate::data::dataset::Dataset;
use crate::learn::basis::Basis;
use crate::learn::closed_form::ADVANTAGE_WEIGHT;
use faer::linalg::matmul::matmul;
use faer::linalg::solvers::DenseSolveCore;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Hyperparameters of the TD learner.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TdConfig {
    /// Basis dimension.
    pub k: usize,
    /// Discount factor.
    pub gamma: f64,
    /// Gradient steps on `φ, w`.
    pub steps: usize,
    /// Codes per minibatch.
    pub batch_codes: usize,
    /// Step size of the scaled gradient steps, as a fraction of the Gauss-Newton step.
    pub lr: f64,
    /// Polyak rate of the target parameters.
    pub polyak: f64,
    /// Seed of the initialization and the minibatches.
    pub seed: u64,
    /// Iterations of the expected TD update that learns `b`.
    pub b_iterations: usize,
    /// Weight `β` of the action deviations in the closed-form fit (1 is the Frobenius fit);
    /// the TD learner does not use it.
    #[serde(default = "default_advantage_weight")]
    pub advantage_weight: f64,
}

/// [`ADVANTAGE_WEIGHT`], for configurations and results written before the field existed.
pub(crate) fn default_advantage_weight() -> f64 {
    ADVANTAGE_WEIGHT
}

impl Default for TdConfig {
    fn default() -> Self {
        TdConfig {
            k: 32,
            gamma: 0.95,
            steps: 200,
            batch_codes: 64,
            lr: 0.7,
            polyak: 0.3,
            seed: 0,
            b_iterations: 800,
            advantage_weight: ADVANTAGE_WEIGHT,
        }
    }
}

/// What training produced besides the basis.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TdReport {
    /// `(step, loss)` every few steps.
    pub loss_curve: Vec<(usize, f64)>,
    /// Largest change of `b` in its last TD iteration.
    pub b_residual: f64,
}

/// Ridge added to the Hessians before inversion, relative to their mean eigenvalue.
const RIDGE: f64 = 1e-4;

/// Scale of the initial `φ` entries (times `1/√k`); `w` starts uniform in `[-1, 1]`.
const INIT_PHI: f64 = 1e-3;

/// Largest change of a visitation weight at which its fixed-point iteration stops.
const VISITATION_TOL: f64 = 1e-9;

/// Per `(s, a)` row: the normalized next-state distribution and the row's share of the data.
struct Rows {
    next: Vec<Vec<(usize, f64)>>,
    share: Vec<f64>,
}

fn rows_of(dataset: &Dataset) -> Rows {
    Rows {
        next: dataset.grouped(),
        share: dataset.pair_shares(),
    }
}

/// Learns `b`, the uniform policy's successor measure, by expected TD on the transitions.
fn learn_uniform_measure(
    dataset: &Dataset,
    rows: &Rows,
    gamma: f64,
    iterations: usize,
) -> (Vec<f64>, f64) {
    let (ns, na) = (dataset.n_states, dataset.n_actions);
    let mut b = vec![0.0; ns * na * ns];
    let mut residual = f64::INFINITY;
    let mut mean_next = vec![0.0; ns * ns];
    for _ in 0..iterations {
        if residual < 1e-15 {
            break;
        }
        mean_next.iter_mut().for_each(|x| *x = 0.0);
        for s in 0..ns {
            for a in 0..na {
                let base = (s * na + a) * ns;
                for sp in 0..ns {
                    mean_next[s * ns + sp] += b[base + sp] / na as f64;
                }
            }
        }
        residual = 0.0;
        let mut target = vec![0.0; ns];
        for (sa, next) in rows.next.iter().enumerate() {
            target.iter_mut().for_each(|x| *x = 0.0);
            for &(s2, p) in next {
                let row = &mean_next[s2 * ns..(s2 + 1) * ns];
                for (t, m) in target.iter_mut().zip(row) {
                    *t += p * gamma * m;
                }
                target[s2] += p * (1.0 - gamma);
            }
            let old = &mut b[sa * ns..(sa + 1) * ns];
            for (o, t) in old.iter_mut().zip(&target) {
                residual = f64::max(residual, (t - *o).abs());
                *o = *t;
            }
        }
    }
    (b, residual)
}

/// `b(s,a,·) − mean_{a'} b(s,a',·)`: how taking `a` in `s` moves the uniform policy's measure.
fn action_deviation(b: &[f64], ns: usize, na: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; b.len()];
    for s in 0..ns {
        for sp in 0..ns {
            let mean = (0..na).map(|a| b[(s * na + a) * ns + sp]).sum::<f64>() / na as f64;
            for a in 0..na {
                let i = (s * na + a) * ns + sp;
                out[i] = (b[i] - mean) as f32;
            }
        }
    }
    out
}

/// The loss weights `d(s,a)` of the deterministic policy `actions`, scaled to mean 1 over the
/// `(s, a)` rows; rows without transitions get 0.
fn visitation_weights(rows: &Rows, actions: &[usize], gamma: f64) -> Vec<f32> {
    let (n_sa, ns) = (rows.next.len(), actions.len());
    let na = n_sa / ns.max(1);
    let (mut nu, mut next_nu) = (vec![0.0; ns], vec![0.0; ns]);
    let mut d = vec![0.0; n_sa];
    for _ in 0..10_000 {
        for (d, rho) in d.iter_mut().zip(&rows.share) {
            *d = (1.0 - gamma) * rho;
        }
        for (s, &a) in actions.iter().enumerate() {
            if !rows.next[s * na + a].is_empty() {
                d[s * na + a] += gamma * nu[s];
            }
        }
        let mut change = 0.0f64;
        next_nu.iter_mut().for_each(|x| *x = 0.0);
        for (sa, next) in rows.next.iter().enumerate() {
            for &(s2, p) in next {
                next_nu[s2] += d[sa] * p;
            }
        }
        for (old, new) in nu.iter_mut().zip(&next_nu) {
            change = change.max((new - *old).abs());
            *old = *new;
        }
        if change < VISITATION_TOL / ns as f64 {
            break;
        }
    }
    d.iter().map(|x| (x * n_sa as f64) as f32).collect()
}

/// Overwrites `h`, a symmetric positive semidefinite `k × k` matrix (column-major), with
/// `(H + λI)⁻¹`, `λ` = [`RIDGE`] times its mean eigenvalue, by faer's Cholesky factorization in
/// `f64`; `λ⁻¹I` should the factorization break down (only from rounding).
fn invert_hessian(h: &mut [f32], k: usize) {
    let trace: f64 = (0..k).map(|i| f64::from(h[i * k + i])).sum();
    let lambda = RIDGE * trace / k as f64 + 1e-30;
    // The f32 products are symmetric only up to rounding, so the mean of both triangles is
    // factored.
    let regularized = Mat::<f64>::from_fn(k, k, |i, j| {
        let x = 0.5 * f64::from(h[j * k + i] + h[i * k + j]);
        if i == j {
            x + lambda
        } else {
            x
        }
    });
    match regularized.llt(Side::Lower) {
        Ok(llt) => {
            let inverse = llt.inverse();
            for j in 0..k {
                for i in 0..k {
                    h[j * k + i] = inverse[(i.max(j), i.min(j))] as f32;
                }
            }
        }
        Err(_) => {
            h.iter_mut().for_each(|v| *v = 0.0);
            (0..k).for_each(|d| h[d * k + d] = (1.0 / lambda) as f32);
        }
    }
}

/// Trains a PSM basis on `dataset` for the policies of `codebook`; `progress(step, loss)` is
/// called every few steps.
pub fn train(
    dataset: &Dataset,
    codebook: &Codebook,
    config: &TdConfig,
    mut progress: impl FnMut(usize, f64),
) -> (Basis, TdReport) {
    let (ns, na, k) = (dataset.n_states, dataset.n_actions, config.k);
    let n_sa = ns * na;
    let n_rows = n_sa * ns;
    let n_codes = codebook.len();
    let gamma = config.gamma as f32;
    let rows = rows_of(dataset);
    let (b, b_residual) = learn_uniform_measure(dataset, &rows, config.gamma, config.b_iterations);
    let dev = action_deviation(&b, ns, na);
    let actions: &[Vec<usize>] = &codebook.tables;
    let weights: Vec<Vec<f32>> = actions
        .iter()
        .map(|a| visitation_weights(&rows, a, config.gamma))
        .collect();
    // Transitions as (row block s·nA + a, next state, γ·P̂).
    let transitions: Vec<(usize, usize, f32)> = rows
        .next
        .iter()
        .enumerate()
        .flat_map(|(sa, next)| next.iter().map(move |&(s2, p)| (sa, s2, gamma * p as f32)))
        .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    // Rows without data start (and stay) at 0; the others start small, with no mass in any
    // (s, a) block, like every TD target.
    let init = (INIT_PHI / (k as f64).sqrt()) as f32;
    let mut phi = Mat::<f32>::from_fn(n_rows, k, |i, _| {
        let v = rng.random_range(-init..init);
        if rows.next[i / ns].is_empty() {
            0.0
        } else {
            v
        }
    });
    for j in 0..k {
        for block in phi.col_as_slice_mut(j).chunks_mut(ns) {
            let mean = block.iter().sum::<f32>() / ns as f32;
            block.iter_mut().for_each(|x| *x -= mean);
        }
    }
    let mut w = Mat::<f32>::from_fn(n_codes, k, |_, _| rng.random_range(-1.0f32..1.0));
    let mut phi_target = phi.clone();
    let mut w_target = w.clone();
    let batch = config.batch_codes.clamp(1, n_codes.max(1));
    let mut report = TdReport {
        b_residual,
        ..TdReport::default()
    };
    let eta = config.lr as f32;
    let tau = config.polyak as f32;
    let kk = k * k;
    let mut next = vec![0.0f32; ns * ns];
    let mut delta = Mat::<f32>::zeros(n_rows, batch);
    let mut w_batch = Mat::<f32>::zeros(batch, k);
    let mut weight_batch = Mat::<f32>::zeros(batch, n_sa);
    let mut grad_phi = Mat::<f32>::zeros(n_rows, k);
    let mut grad_w = Mat::<f32>::zeros(batch, k);
    let mut block_grams = Mat::<f32>::zeros(kk, n_sa);
    let mut outer_w = Mat::<f32>::zeros(kk, batch);
    let mut hessians_w = Mat::<f32>::zeros(kk, batch);
    let mut hessians_phi = Mat::<f32>::zeros(kk, n_sa);
    let mut step_w = Mat::<f32>::zeros(1, k);
    // Without codes there is nothing to fit: φ stays at its initialization.
    let steps = if n_codes == 0 { 0 } else { config.steps };
    for step in 0..steps {
        let codes: Vec<usize> = sample(&mut rng, n_codes, batch).into_vec();
        // δ_z = Φw_z − γ P̂ [(b − b̄) + Φ̄w̄_z](s', π_z(s'), ·), the bootstrapped part first.
        for (bi, &z) in codes.iter().enumerate() {
            for s2 in 0..ns {
                let base = (s2 * na + actions[z][s2]) * ns;
                let out = &mut next[s2 * ns..(s2 + 1) * ns];
                out.copy_from_slice(&dev[base..base + ns]);
                for j in 0..k {
                    let wj = w_target[(z, j)];
                    let col = &phi_target.col_as_slice(j)[base..base + ns];
                    for (o, p) in out.iter_mut().zip(col) {
                        *o += p * wj;
                    }
                }
            }
            let col = delta.col_as_slice_mut(bi);
            col.iter_mut().for_each(|x| *x = 0.0);
            for &(sa, s2, gp) in &transitions {
                let out = &mut col[sa * ns..(sa + 1) * ns];
                for (o, &m) in out.iter_mut().zip(&next[s2 * ns..(s2 + 1) * ns]) {
                    *o -= gp * m;
                }
            }
            for j in 0..k {
                w_batch[(bi, j)] = w[(z, j)];
            }
            for sa in 0..n_sa {
                weight_batch[(bi, sa)] = weights[z][sa];
            }
        }
        matmul(
            delta.as_mut(),
            Accum::Add,
            phi.as_ref(),
            w_batch.transpose(),
            1.0,
            Par::Seq,
        );
        // Weighted loss, then δ ← D δ: the gradients of both factors use the weighted residual.
        let mut loss = 0.0f64;
        for (bi, &z) in codes.iter().enumerate() {
            let col = delta.col_as_slice_mut(bi);
            for (block, &d) in col.chunks_mut(ns).zip(&weights[z]) {
                loss += f64::from(d * block.iter().map(|x| x * x).sum::<f32>());
                block.iter_mut().for_each(|x| *x *= d);
            }
        }
        loss /= (batch * n_rows) as f64;
        matmul(
            grad_w.as_mut(),
            Accum::Replace,
            delta.transpose(),
            phi.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(
            grad_phi.as_mut(),
            Accum::Replace,
            delta.as_ref(),
            w_batch.as_ref(),
            1.0,
            Par::Seq,
        );

        // Hessians: ΦᵀD_zΦ = Σ_sa d_z(sa) Φ_saᵀΦ_sa per code, Σ_z d_z(sa) w_z w_zᵀ per block.
        for sa in 0..n_sa {
            let block = phi.subrows(sa * ns, ns);
            let gram = MatMut::from_column_major_slice_mut(block_grams.col_as_slice_mut(sa), k, k);
            matmul(
                gram,
                Accum::Replace,
                block.transpose(),
                block,
                1.0,
                Par::Seq,
            );
        }
        for bi in 0..batch {
            let dst = outer_w.col_as_slice_mut(bi);
            for j in 0..k {
                for i in 0..k {
                    dst[j * k + i] = w_batch[(bi, i)] * w_batch[(bi, j)];
                }
            }
        }
        matmul(
            hessians_w.as_mut(),
            Accum::Replace,
            block_grams.as_ref(),
            weight_batch.transpose(),
            1.0,
            Par::Seq,
        );
        matmul(
            hessians_phi.as_mut(),
            Accum::Replace,
            outer_w.as_ref(),
            weight_batch.as_ref(),
            1.0,
            Par::Seq,
        );

        // w_z ← w_z − η (ΦᵀD_zΦ)⁻¹ ΦᵀD_z δ_z and Φ_sa ← Φ_sa − η (D δ W)_sa (Σ_z d_z(sa) w_z w_zᵀ)⁻¹.
        for (bi, &z) in codes.iter().enumerate() {
            let inv = hessians_w.col_as_slice_mut(bi);
            invert_hessian(inv, k);
            matmul(
                step_w.as_mut(),
                Accum::Replace,
                grad_w.subrows(bi, 1),
                MatRef::from_column_major_slice(inv, k, k),
                1.0,
                Par::Seq,
            );
            for j in 0..k {
                w[(z, j)] -= eta * step_w[(0, j)];
            }
        }
        for sa in 0..n_sa {
            if rows.next[sa].is_empty() {
                continue;
            }
            let inv = hessians_phi.col_as_slice_mut(sa);
            invert_hessian(inv, k);
            matmul(
                phi.as_mut().subrows_mut(sa * ns, ns),
                Accum::Add,
                grad_phi.subrows(sa * ns, ns),
                MatRef::from_column_major_slice(inv, k, k),
                -eta,
                Par::Seq,
            );
        }

        for j in 0..k {
            let (target, online) = (phi_target.col_as_slice_mut(j), phi.col_as_slice(j));
            for (t, p) in target.iter_mut().zip(online) {
                *t += tau * (p - *t);
            }
            let (target, online) = (w_target.col_as_slice_mut(j), w.col_as_slice(j));
            for (t, p) in target.iter_mut().zip(online) {
                *t += tau * (p - *t);
            }
        }
        if step % 10 == 0 || step + 1 == steps {
            report.loss_curve.push((step, loss));
            progress(step, loss);
        }
    }
    let basis = Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma: config.gamma,
        phi: Mat::from_fn(n_rows, k, |i, j| f64::from(phi_target[(i, j)])),
        b,
        w_codes: Mat::from_fn(n_codes, k, |z, j| f64::from(w_target[(z, j)])),
    };
    (basis, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::oracle::successor_measure;
    use crate::learn::closed_form::{closed_form_basis, code_measures};
    use crate::world::grid::GridWorld;
    use crate::world::maps::GridMap;
    use crate::world::model::{Policy, TabularModel};

    /// A ring of 8 cells around a wall, with slipping moves.
    fn ring() -> (TabularModel, Dataset) {
        let map = GridMap::parse("ring", "...\n.#.\n...").unwrap();
        let world = GridWorld::new(map, 0.1).unwrap();
        let dataset = Dataset::enumerate(&world);
        (TabularModel::from_dataset(&dataset), dataset)
    }

    fn relative_distance(x: &[f64], y: &[f64]) -> f64 {
        let d: f64 = x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum();
        let n: f64 = y.iter().map(|b| b * b).sum();
        (d / n).sqrt()
    }

    #[test]
    fn learns_the_exact_measures_when_the_rank_suffices() {
        let (model, dataset) = ring();
        let book = Codebook::sample(8, model.n_states, model.n_actions, 3);
        let config = TdConfig {
            k: 8,
            steps: 1000,
            batch_codes: 8,
            ..TdConfig::default()
        };
        let (basis, report) = train(&dataset, &book, &config, |_, _| {});
        let uniform = successor_measure(&model, &Policy::uniform(8, 5), config.gamma);
        assert!(report.b_residual < 1e-14, "{}", report.b_residual);
        assert!(relative_distance(&basis.b, &uniform) < 1e-12);
        let exact = code_measures(&model, &book, config.gamma);
        for z in 0..book.len() {
            let w: Vec<f64> = (0..config.k).map(|j| basis.w_codes[(z, j)]).collect();
            let m_exact: Vec<f64> = (0..exact.nrows()).map(|i| exact[(i, z)]).collect();
            let err = relative_distance(&basis.measure(&w), &m_exact);
            assert!(err < 1e-3, "code {z}: relative error {err}");
        }
    }

    #[test]
    fn low_rank_basis_generalizes_like_the_closed_form() {
        let (model, dataset) = ring();
        let (book, held) = Codebook::sample(64, model.n_states, model.n_actions, 5).split(16);
        let config = TdConfig {
            k: 6,
            steps: 300,
            batch_codes: 16,
            ..TdConfig::default()
        };
        let (learned, _) = train(&dataset, &book, &config, |_, _| {});
        let reference = closed_form_basis(&model, &book, config.k, config.gamma, 1.0).unwrap();
        let held_m = code_measures(&model, &held, config.gamma);
        let error = |basis: &Basis| {
            let (mut e, mut n) = (0.0, 0.0);
            for z in 0..held.len() {
                let m: Vec<f64> = (0..held_m.nrows()).map(|i| held_m[(i, z)]).collect();
                let norm: f64 = m.iter().map(|x| x * x).sum();
                e += basis.relative_error(&m).powi(2) * norm;
                n += norm;
            }
            (e / n).sqrt()
        };
        let (td, cf) = (error(&learned), error(&reference));
        assert!(td < 1.2 * cf, "held-out error {td} vs closed form {cf}");
    }

    #[test]
    fn an_indefinite_hessian_falls_back_to_the_scaled_identity() {
        // Eigenvalues 3 and −1: no ridge of RIDGE · (mean eigenvalue 1) makes it definite.
        let mut h = vec![1.0f32, 2.0, 2.0, 1.0];
        invert_hessian(&mut h, 2);
        let inv_lambda = (1.0 / (RIDGE + 1e-30)) as f32;
        assert_eq!(h, vec![inv_lambda, 0.0, 0.0, inv_lambda]);
    }

    #[test]
    fn inverts_a_regularized_hessian() {
        let k = 5;
        let a = Mat::<f32>::from_fn(k, 7, |i, j| ((i * 7 + j * 3) % 11) as f32 - 5.0);
        let h = &a * a.transpose();
        let mut inv: Vec<f32> = (0..k * k).map(|i| h[(i % k, i / k)]).collect();
        invert_hessian(&mut inv, k);
        let product = &h * MatRef::from_column_major_slice(&inv, k, k);
        for i in 0..k {
            for j in 0..k {
                let identity = if i == j { 1.0 } else { 0.0 };
                assert!((product[(i, j)] - identity).abs() < 1e-3, "{product:?}");
            }
        }
    }
}
