//! The PSM learner (DESIGN.md §2): `φ`, `b` and one `w(z)` per code, learned by temporal
//! differences on the successor measure from dataset transitions only.
//!
//! `b` is the successor measure of the uniform random policy, learned by its own expected TD
//! iteration on the same transitions (it is the particular solution of the affine set, strictly
//! positive wherever the data reaches). `φ` and `w(z)` minimize the measure TD loss
//! `(m_z(s,a,s⁺) − [(1-γ)1[s'=s⁺] + γ m̄_z(s', π_z(s'), s⁺)])²` averaged over the transitions,
//! a minibatch of codes and every target `s⁺`, with Polyak-averaged targets `m̄`.
//! Transitions sharing `(s, a)` are averaged together, which gives the exact full-batch gradient
//! over the dataset.
//!
//! Three choices make the learner fast and accurate:
//! * **Split loss.** Since `b` solves the uniform policy's TD equation, the residual of
//!   `m_z = Φw_z + b` is `Φw_z − γ P̂[(b − b̄) + Φ̄w̄_z](s', π_z(s'), ·)` with `b̄(s', ·)` the mean
//!   of `b(s', a, ·)` over actions: the large, exact part `b` cancels and only deviations are
//!   fitted, in `f32`.
//! * **Scaled gradient steps** (ScaledGD, Tong, Ma & Chi 2021). The loss is quadratic in each
//!   factor, so each gradient is preconditioned by the inverse Gram matrix of the other factor:
//!   `Φ ← Φ − η ∇_Φ (WᵀW)⁻¹` and `w_z ← w_z − η (ΦᵀDΦ)⁻¹ ∇_{w_z}`. The step is a damped
//!   Gauss-Newton step, independent of the factors' scale and conditioning, and it moves every
//!   entry in proportion to its own error: entries of far, tiny measure rows stay tiny, where a
//!   per-parameter optimizer such as Adam moves them by about `lr` each step and the noise
//!   misleads the reward-weight LP.
//! * **Short horizon of optimization.** With a rank-`k` basis the TD iteration is not a
//!   contraction in the data's norm, and after the deviations have propagated (a few hundred
//!   steps) the code measures slowly overshoot; the defaults stop before that.

use crate::basis::Basis;
use crate::codebook::Codebook;
use crate::dataset::Dataset;
use faer::linalg::matmul::matmul;
use faer::linalg::solvers::DenseSolveCore;
use faer::{Accum, Mat, Par, Side};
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
    /// Step size `η` of the scaled gradient steps, as a fraction of the Gauss-Newton step.
    pub lr: f64,
    /// Polyak rate of the target parameters.
    pub polyak: f64,
    /// Seed of the initialization and the minibatches.
    pub seed: u64,
    /// Iterations of the expected TD update that learns `b`.
    pub b_iterations: usize,
}

impl Default for TdConfig {
    fn default() -> Self {
        TdConfig {
            k: 32,
            gamma: 0.95,
            steps: 400,
            batch_codes: 64,
            lr: 0.5,
            polyak: 0.2,
            seed: 0,
            b_iterations: 800,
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

/// Ridge added to the Gram matrices before inversion, relative to their mean eigenvalue.
const RIDGE: f64 = 1e-4;

/// Scale of the initial `φ` entries (times `1/√k`); `w` starts uniform in `[-1, 1]`.
const INIT_PHI: f64 = 1e-3;

/// Per `(s, a)` row: the normalized next-state distribution and the row's share of the data.
struct Rows {
    next: Vec<Vec<(usize, f64)>>,
    share: Vec<f64>,
}

fn rows_of(dataset: &Dataset) -> Rows {
    let next = dataset.grouped();
    let mut share = vec![0.0; next.len()];
    for t in &dataset.transitions {
        share[t.s as usize * dataset.n_actions + t.a as usize] += t.weight;
    }
    let total: f64 = share.iter().sum();
    share
        .iter_mut()
        .for_each(|x| *x /= total.max(f64::MIN_POSITIVE));
    Rows { next, share }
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

/// `(G + λI)⁻¹` of a Gram matrix, with `λ` = [`RIDGE`] times its mean eigenvalue.
fn inverse_gram(g: &Mat<f32>) -> Mat<f32> {
    let k = g.nrows();
    let trace: f64 = (0..k).map(|i| g[(i, i)] as f64).sum();
    let lambda = RIDGE * trace / k as f64 + f64::from(f32::MIN_POSITIVE);
    // Symmetrize: the f32 product is symmetric only up to rounding.
    let g64 = Mat::from_fn(k, k, |i, j| {
        0.5 * (g[(i, j)] as f64 + g[(j, i)] as f64) + if i == j { lambda } else { 0.0 }
    });
    let inv = match g64.llt(Side::Lower) {
        Ok(llt) => llt.inverse(),
        Err(_) => Mat::from_fn(k, k, |i, j| if i == j { 1.0 / lambda } else { 0.0 }),
    };
    Mat::from_fn(k, k, |i, j| inv[(i, j)] as f32)
}

/// Removes from every column of `phi` its mean over each `(s, a)` block of `ns` rows.
fn center_blocks(phi: &mut Mat<f32>, ns: usize) {
    for j in 0..phi.ncols() {
        for block in phi.col_as_slice_mut(j).chunks_mut(ns) {
            let mean = block.iter().sum::<f32>() / ns as f32;
            block.iter_mut().for_each(|x| *x -= mean);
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
    let n_rows = ns * na * ns;
    let n_codes = codebook.len();
    let gamma = config.gamma as f32;
    let rows = rows_of(dataset);
    let (b, b_residual) = learn_uniform_measure(dataset, &rows, config.gamma, config.b_iterations);
    let dev = action_deviation(&b, ns, na);
    let actions: Vec<Vec<usize>> = (0..n_codes).map(|z| codebook.actions(z)).collect();
    // Transitions as (row block s·nA + a, next state, γ·P̂).
    let transitions: Vec<(usize, usize, f32)> = rows
        .next
        .iter()
        .enumerate()
        .flat_map(|(sa, next)| next.iter().map(move |&(s2, p)| (sa, s2, gamma * p as f32)))
        .collect();
    // D: each row's share of the data, scaled to mean 1.
    let row_weight: Vec<f32> = (0..n_rows)
        .map(|i| (rows.share[i / ns] * (ns * na) as f64) as f32)
        .collect();
    let sqrt_weight: Vec<f32> = row_weight.iter().map(|w| w.sqrt()).collect();

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let init = (INIT_PHI / (k as f64).sqrt()) as f32;
    let mut phi = Mat::<f32>::from_fn(n_rows, k, |_, _| rng.random_range(-init..init));
    center_blocks(&mut phi, ns);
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
    let mut next = vec![0.0f32; ns * ns];
    let mut delta = Mat::<f32>::zeros(n_rows, batch);
    let mut w_batch = Mat::<f32>::zeros(batch, k);
    let mut weighted_phi = Mat::<f32>::zeros(n_rows, k);
    let mut grad_w = Mat::<f32>::zeros(batch, k);
    let mut gram = Mat::<f32>::zeros(k, k);
    let mut precond = Mat::<f32>::zeros(batch, k);
    let mut step_w = Mat::<f32>::zeros(batch, k);
    let alpha: Option<f64> = std::env::var("WEIGHTED").ok().map(|v| v.parse().unwrap());
    let n_sa = ns * na;
    let code_weight: Vec<Vec<f32>> = (0..n_codes)
        .map(|z| {
            let g = config.gamma;
            let mut nu = vec![1.0 / ns as f64; ns];
            let mut d = vec![0.0; n_sa];
            for _ in 0..400 {
                d.iter_mut().for_each(|x| *x = (1.0 - g) / n_sa as f64);
                for s in 0..ns {
                    d[s * na + actions[z][s]] += g * nu[s];
                }
                nu.iter_mut().for_each(|x| *x = 0.0);
                for (sa, next) in rows.next.iter().enumerate() {
                    for &(s2, p) in next {
                        nu[s2] += d[sa] * p;
                    }
                }
            }
            let a = alpha.unwrap_or(1.0);
            d.iter().map(|x| ((a / n_sa as f64 + (1.0 - a) * x) * n_sa as f64) as f32).collect()
        })
        .collect();
    for step in 0..config.steps {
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
        }
        matmul(
            delta.as_mut(),
            Accum::Add,
            phi.as_ref(),
            w_batch.transpose(),
            1.0,
            Par::Seq,
        );
        let mut loss = 0.0f64;
        for bi in 0..batch {
            let col = delta.col_as_slice(bi);
            loss += col
                .iter()
                .zip(&row_weight)
                .map(|(d, rw)| f64::from(rw * d * d))
                .sum::<f64>();
        }
        loss /= (batch * n_rows) as f64;

        if alpha.is_some() {
            matmul(gram.as_mut(), Accum::Replace, phi.transpose(), phi.as_ref(), 1.0, Par::Seq);
            let inv_phi = inverse_gram(&gram);
            for (bi, &z) in codes.iter().enumerate() {
                let cw = &code_weight[z];
                for (i, d) in delta.col_as_slice_mut(bi).iter_mut().enumerate() {
                    *d *= cw[i / ns];
                }
            }
            matmul(grad_w.as_mut(), Accum::Replace, delta.transpose(), phi.as_ref(), 1.0, Par::Seq);
            matmul(step_w.as_mut(), Accum::Replace, grad_w.as_ref(), inv_phi.as_ref(), 1.0, Par::Seq);
            matmul(weighted_phi.as_mut(), Accum::Replace, delta.as_ref(), w_batch.as_ref(), 1.0, Par::Seq);
            let mut h = Mat::<f32>::zeros(k, k);
            let mut wd = Mat::<f32>::zeros(batch, k);
            for sa in 0..n_sa {
                for (bi, &z) in codes.iter().enumerate() {
                    let c = code_weight[z][sa];
                    for j in 0..k {
                        wd[(bi, j)] = c * w_batch[(bi, j)];
                    }
                }
                matmul(h.as_mut(), Accum::Replace, wd.transpose(), w_batch.as_ref(), 1.0, Par::Seq);
                let inv = inverse_gram(&h);
                let g = weighted_phi.subrows(sa * ns, ns).to_owned();
                matmul(phi.as_mut().subrows_mut(sa * ns, ns), Accum::Add, g.as_ref(), inv.as_ref(), -eta, Par::Seq);
            }
        } else {
        // w_z ← w_z − η (ΦᵀDΦ)⁻¹ ΦᵀD δ_z, with the Φ of this step.
        for j in 0..k {
            let src = phi.col_as_slice(j);
            for ((o, p), s) in weighted_phi
                .col_as_slice_mut(j)
                .iter_mut()
                .zip(src)
                .zip(&sqrt_weight)
            {
                *o = p * s;
            }
        }
        matmul(
            gram.as_mut(),
            Accum::Replace,
            weighted_phi.transpose(),
            weighted_phi.as_ref(),
            1.0,
            Par::Seq,
        );
        let inv_phi = inverse_gram(&gram);
        for j in 0..k {
            for (o, s) in weighted_phi
                .col_as_slice_mut(j)
                .iter_mut()
                .zip(&sqrt_weight)
            {
                *o *= s;
            }
        }
        matmul(
            grad_w.as_mut(),
            Accum::Replace,
            delta.transpose(),
            weighted_phi.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(
            step_w.as_mut(),
            Accum::Replace,
            grad_w.as_ref(),
            inv_phi.as_ref(),
            1.0,
            Par::Seq,
        );

        // Φ ← Φ − η δ W (WᵀW)⁻¹: row by row the Gauss-Newton step, whatever the row's weight.
        matmul(
            gram.as_mut(),
            Accum::Replace,
            w_batch.transpose(),
            w_batch.as_ref(),
            1.0,
            Par::Seq,
        );
        let inv_w = inverse_gram(&gram);
        matmul(
            precond.as_mut(),
            Accum::Replace,
            w_batch.as_ref(),
            inv_w.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(
            phi.as_mut(),
            Accum::Add,
            delta.as_ref(),
            precond.as_ref(),
            -eta,
            Par::Seq,
        );
        }
        center_blocks(&mut phi, ns);
        for (bi, &z) in codes.iter().enumerate() {
            for j in 0..k {
                w[(z, j)] -= eta * step_w[(bi, j)];
            }
        }

        for j in 0..k {
            for (t, p) in phi_target
                .col_as_slice_mut(j)
                .iter_mut()
                .zip(phi.col_as_slice(j))
            {
                *t += tau * (p - *t);
            }
            for (t, p) in w_target
                .col_as_slice_mut(j)
                .iter_mut()
                .zip(w.col_as_slice(j))
            {
                *t += tau * (p - *t);
            }
        }
        if step % 10 == 0 || step + 1 == config.steps {
            report.loss_curve.push((step, loss));
            progress(step, loss);
        }
    }
    if std::env::var("TD_OUT")
        .map(|v| v == "target")
        .unwrap_or(false)
    {
        phi = phi_target;
        w = w_target;
    }
    let basis = Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma: config.gamma,
        phi: Mat::from_fn(n_rows, k, |i, j| f64::from(phi[(i, j)])),
        b,
        w_codes: Mat::from_fn(n_codes, k, |z, j| f64::from(w[(z, j)])),
    };
    (basis, report)
}
