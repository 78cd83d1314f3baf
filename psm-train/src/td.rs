//! The PSM learner (DESIGN.md §2): `φ`, `b` and one `w(z)` per code, learned by temporal
//! differences on the successor measure from dataset transitions only.
//!
//! EXPERIMENTAL VERSION.

use crate::basis::Basis;
use crate::codebook::Codebook;
use crate::dataset::Dataset;
use faer::linalg::matmul::matmul;
use faer::linalg::solvers::DenseSolveCore;
use faer::{Accum, Mat, Par, Side};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How `φ` and `w` take their gradient steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Optimizer {
    /// Adam.
    Adam,
    /// Gradient preconditioned by the inverse Gram matrix of the other factor.
    ScaledGd,
}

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
    /// Learning rate.
    pub lr: f64,
    /// Polyak rate of the target parameters.
    pub polyak: f64,
    /// Seed of the initialization and the minibatches.
    pub seed: u64,
    /// Iterations of the expected TD update that learns `b`.
    pub b_iterations: usize,
    /// Optimizer.
    pub optimizer: Optimizer,
    /// Scale of the initial `φ` entries.
    pub init_phi: f64,
    /// Adam epsilon, relative to the gradient scale.
    pub eps: f64,
    /// Final learning rate as a fraction of `lr` (cosine decay).
    pub lr_final: f64,
    /// Warmup steps.
    pub warmup: usize,
    /// Ridge of the ScaledGd Gram matrices, relative to their trace / k.
    pub ridge: f64,
}

impl Default for TdConfig {
    fn default() -> Self {
        TdConfig {
            k: 32,
            gamma: 0.95,
            steps: 1500,
            batch_codes: 64,
            lr: 3e-3,
            polyak: 0.05,
            seed: 0,
            b_iterations: 800,
            optimizer: Optimizer::Adam,
            init_phi: 1e-3,
            eps: 1e-12,
            lr_final: 1.0,
            warmup: 0,
            ridge: 1e-6,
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

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;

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
    share.iter_mut().for_each(|x| *x /= total.max(f64::MIN_POSITIVE));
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

/// `b(s,a,·) − mean_a' b(s,a',·)`: how much taking `a` in `s` moves the uniform measure.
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

fn inverse_gram(g: &Mat<f32>, ridge: f64) -> Mat<f32> {
    let k = g.nrows();
    let trace: f64 = (0..k).map(|i| g[(i, i)] as f64).sum();
    let lambda = ridge * trace / k as f64 + f64::MIN_POSITIVE;
    let g64 = Mat::from_fn(k, k, |i, j| g[(i, j)] as f64 + if i == j { lambda } else { 0.0 });
    let inv = g64.llt(Side::Lower).expect("ridged Gram matrix is positive definite").inverse();
    Mat::from_fn(k, k, |i, j| inv[(i, j)] as f32)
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
    // Transitions as (row block, next state, γ·p).
    let trans: Vec<(usize, usize, f32)> = rows
        .next
        .iter()
        .enumerate()
        .flat_map(|(sa, next)| next.iter().map(move |&(s2, p)| (sa, s2, gamma * p as f32)))
        .collect();
    let row_weight: Vec<f32> = (0..n_rows)
        .map(|i| (rows.share[i / ns] * (ns * na) as f64) as f32)
        .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let init = config.init_phi / (k as f64).sqrt();
    let mut phi = Mat::<f32>::from_fn(n_rows, k, |_, _| {
        if init > 0.0 {
            rng.random_range(-init..init) as f32
        } else {
            0.0
        }
    });
    let mut w = Mat::<f32>::from_fn(n_codes, k, |_, _| rng.random_range(-1.0f32..1.0));
    let mut phi_target = phi.clone();
    let mut w_target = w.clone();
    let (mut m_phi, mut v_phi) = (Mat::<f32>::zeros(n_rows, k), Mat::<f32>::zeros(n_rows, k));
    let (mut m_w, mut v_w) = (Mat::<f32>::zeros(n_codes, k), Mat::<f32>::zeros(n_codes, k));
    let batch = config.batch_codes.clamp(1, n_codes.max(1));
    let mut report = TdReport {
        b_residual,
        ..TdReport::default()
    };
    let mut next = vec![0.0f32; ns * ns];
    let mut delta = Mat::<f32>::zeros(n_rows, batch);
    let mut w_batch = Mat::<f32>::zeros(batch, k);
    let mut grad_phi = Mat::<f32>::zeros(n_rows, k);
    let mut grad_w = Mat::<f32>::zeros(batch, k);
    let mut gram = Mat::<f32>::zeros(k, k);
    let mut step_buf = Mat::<f32>::zeros(n_rows, k);
    let mut step_w = Mat::<f32>::zeros(batch, k);
    let mut grad_scale_phi = 0.0f32;
    let mut grad_scale_w = 0.0f32;
    for step in 0..config.steps {
        let codes: Vec<usize> = sample(&mut rng, n_codes, batch).into_vec();
        // Residual without the online prediction: −γ Σ_{s'} P̂(s'|s,a) [dev + Φ̄w̄](s', π_z(s'), ·).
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
            for &(sa, s2, gp) in &trans {
                let out = &mut col[sa * ns..(sa + 1) * ns];
                for (o, &m) in out.iter_mut().zip(&next[s2 * ns..(s2 + 1) * ns]) {
                    *o -= gp * m;
                }
            }
            for j in 0..k {
                w_batch[(bi, j)] = w[(z, j)];
            }
        }
        matmul(delta.as_mut(), Accum::Add, phi.as_ref(), w_batch.transpose(), 1.0, Par::Seq);
        let mut loss = 0.0f64;
        for bi in 0..batch {
            for (d, rw) in delta.col_as_slice_mut(bi).iter_mut().zip(&row_weight) {
                loss += (*rw * *d * *d) as f64;
            }
        }
        loss /= (batch * n_rows) as f64;
        let t = step + 1;
        let progress_frac = step as f64 / config.steps.max(1) as f64;
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress_frac).cos());
        let mut lr = config.lr * (config.lr_final + (1.0 - config.lr_final) * cosine);
        if step < config.warmup {
            lr *= t as f64 / config.warmup as f64;
        }
        match config.optimizer {
            Optimizer::Adam => {
                for bi in 0..batch {
                    for (d, rw) in delta.col_as_slice_mut(bi).iter_mut().zip(&row_weight) {
                        *d *= *rw;
                    }
                }
                matmul(grad_phi.as_mut(), Accum::Replace, delta.as_ref(), w_batch.as_ref(), 1.0, Par::Seq);
                matmul(grad_w.as_mut(), Accum::Replace, delta.transpose(), phi.as_ref(), 1.0, Par::Seq);
                // Gradient scale for a relative epsilon: running RMS of the whole gradient.
                let rms = |g: &Mat<f32>| {
                    let mut s = 0.0f64;
                    for j in 0..g.ncols() {
                        s += g.col_as_slice(j).iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>();
                    }
                    (s / (g.nrows() * g.ncols()) as f64).sqrt() as f32
                };
                let (rp, rwg) = (rms(&grad_phi), rms(&grad_w));
                grad_scale_phi = if step == 0 { rp } else { 0.99 * grad_scale_phi + 0.01 * rp };
                grad_scale_w = if step == 0 { rwg } else { 0.99 * grad_scale_w + 0.01 * rwg };
                let lr_t = (lr * (1.0 - (BETA2 as f64).powi(t as i32)).sqrt()
                    / (1.0 - (BETA1 as f64).powi(t as i32))) as f32;
                let eps_phi = config.eps as f32 * grad_scale_phi;
                for j in 0..k {
                    let p = phi.col_as_slice_mut(j);
                    let g = grad_phi.col_as_slice(j);
                    let m = m_phi.col_as_slice_mut(j);
                    let v = v_phi.col_as_slice_mut(j);
                    for (((p, g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
                        *m = BETA1 * *m + (1.0 - BETA1) * g;
                        *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                        *p -= lr_t * *m / (v.sqrt() + eps_phi);
                    }
                }
                let eps_w = config.eps as f32 * grad_scale_w;
                for (bi, &z) in codes.iter().enumerate() {
                    for j in 0..k {
                        let g = grad_w[(bi, j)];
                        let m = &mut m_w[(z, j)];
                        *m = BETA1 * *m + (1.0 - BETA1) * g;
                        let v = &mut v_w[(z, j)];
                        *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                        w[(z, j)] -= lr_t * m_w[(z, j)] / (v_w[(z, j)].sqrt() + eps_w);
                    }
                }
            }
            Optimizer::ScaledGd => {
                // Φ ← Φ − η δ W (WᵀW)⁻¹ ; w_z ← w_z − η (ΦᵀDΦ)⁻¹ ΦᵀD δ_z.
                matmul(gram.as_mut(), Accum::Replace, w_batch.transpose(), w_batch.as_ref(), 1.0, Par::Seq);
                let inv_w = inverse_gram(&gram, config.ridge);
                matmul(grad_phi.as_mut(), Accum::Replace, delta.as_ref(), w_batch.as_ref(), 1.0, Par::Seq);
                matmul(step_buf.as_mut(), Accum::Replace, grad_phi.as_ref(), inv_w.as_ref(), 1.0, Par::Seq);
                for bi in 0..batch {
                    for (d, rw) in delta.col_as_slice_mut(bi).iter_mut().zip(&row_weight) {
                        *d *= *rw;
                    }
                }
                matmul(grad_w.as_mut(), Accum::Replace, delta.transpose(), phi.as_ref(), 1.0, Par::Seq);
                for j in 0..k {
                    for (g, p) in grad_phi.col_as_slice_mut(j).iter_mut().zip(phi.col_as_slice(j)) {
                        *g = *p;
                    }
                }
                for (i, rw) in row_weight.iter().enumerate() {
                    let s = rw.sqrt();
                    for j in 0..k {
                        grad_phi[(i, j)] *= s;
                    }
                }
                matmul(gram.as_mut(), Accum::Replace, grad_phi.transpose(), grad_phi.as_ref(), 1.0, Par::Seq);
                let inv_phi = inverse_gram(&gram, config.ridge);
                matmul(step_w.as_mut(), Accum::Replace, grad_w.as_ref(), inv_phi.as_ref(), 1.0, Par::Seq);
                let eta = lr as f32;
                for j in 0..k {
                    for (p, s) in phi.col_as_slice_mut(j).iter_mut().zip(step_buf.col_as_slice(j)) {
                        *p -= eta * s;
                    }
                }
                for (bi, &z) in codes.iter().enumerate() {
                    for j in 0..k {
                        w[(z, j)] -= eta * step_w[(bi, j)];
                    }
                }
            }
        }
        let tau = config.polyak as f32;
        for j in 0..k {
            for (tg, p) in phi_target.col_as_slice_mut(j).iter_mut().zip(phi.col_as_slice(j)) {
                *tg += tau * (*p - *tg);
            }
            for (tg, p) in w_target.col_as_slice_mut(j).iter_mut().zip(w.col_as_slice(j)) {
                *tg += tau * (*p - *tg);
            }
        }
        if step % 10 == 0 || step + 1 == config.steps {
            report.loss_curve.push((step, loss));
            progress(step, loss);
        }
    }
    let basis = Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma: config.gamma,
        phi: Mat::from_fn(n_rows, k, |i, j| phi[(i, j)] as f64),
        b,
        w_codes: Mat::from_fn(n_codes, k, |z, j| w[(z, j)] as f64),
    };
    (basis, report)
}
