//! The PSM learner (DESIGN.md §2): `φ`, `b` and one `w(z)` per code, learned by temporal
//! differences on the successor measure from dataset transitions only.
//!
//! `b` is the successor measure of the uniform random policy, learned by its own expected TD
//! iteration on the same transitions (it is the particular solution of the affine set, strictly
//! positive wherever the data reaches). `φ` and `w(z)` minimize, with Adam, the measure TD loss
//! `(m_z(s,a,s⁺) − [(1-γ)1[s'=s⁺] + γ m̄_z(s', π_z(s'), s⁺)])²` averaged over the transitions,
//! a minibatch of codes and every target `s⁺`, with Polyak-averaged targets `m̄`.
//! Transitions sharing `(s, a)` are averaged together, which gives the exact full-batch gradient
//! over the dataset.

use crate::basis::Basis;
use crate::codebook::Codebook;
use crate::dataset::Dataset;
use faer::Mat;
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
    /// Adam learning rate.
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
            steps: 1500,
            batch_codes: 64,
            lr: 3e-3,
            polyak: 0.05,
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

struct Adam {
    m: Vec<f64>,
    v: Vec<f64>,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;

impl Adam {
    fn new(n: usize) -> Adam {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }
}

#[inline]
fn adam_step(param: &mut f64, grad: f64, m: &mut f64, v: &mut f64, lr_t: f64) {
    *m = BETA1 * *m + (1.0 - BETA1) * grad;
    *v = BETA2 * *v + (1.0 - BETA2) * grad * grad;
    *param -= lr_t * *m / (v.sqrt() + 1e-12);
}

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
    let gamma = config.gamma;
    let rows = rows_of(dataset);
    let (b, b_residual) = learn_uniform_measure(dataset, &rows, gamma, config.b_iterations);
    let actions: Vec<Vec<usize>> = (0..n_codes).map(|z| codebook.actions(z)).collect();

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let init_phi = 1e-3 / (k as f64).sqrt();
    let mut phi = Mat::from_fn(n_rows, k, |_, _| rng.random_range(-init_phi..init_phi));
    let mut w = Mat::from_fn(n_codes, k, |_, _| rng.random_range(-1.0..1.0));
    let mut phi_target = phi.clone();
    let mut w_target = w.clone();
    let mut adam_phi = Adam::new(n_rows * k);
    let mut adam_w = Adam::new(n_codes * k);
    let batch = config.batch_codes.clamp(1, n_codes.max(1));
    let mut report = TdReport {
        b_residual,
        ..TdReport::default()
    };
    let mut next_pred = vec![0.0; ns * ns];

    let mut delta = Mat::<f64>::zeros(n_rows, batch);
    for step in 0..config.steps {
        let codes: Vec<usize> = sample(&mut rng, n_codes, batch).into_vec();
        // Targets: (1-γ) P̂(s⁺|s,a) + γ Σ_{s'} P̂(s'|s,a) m̄_z(s', π_z(s'), s⁺), stored negated.
        for (bi, &z) in codes.iter().enumerate() {
            for s2 in 0..ns {
                let base = (s2 * na + actions[z][s2]) * ns;
                let out = &mut next_pred[s2 * ns..(s2 + 1) * ns];
                out.copy_from_slice(&b[base..base + ns]);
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
            for (sa, next) in rows.next.iter().enumerate() {
                let out = &mut col[sa * ns..(sa + 1) * ns];
                for &(s2, p) in next {
                    let pred = &next_pred[s2 * ns..(s2 + 1) * ns];
                    for (o, &m) in out.iter_mut().zip(pred) {
                        *o -= p * gamma * m;
                    }
                    out[s2] -= p * (1.0 - gamma);
                }
            }
        }
        let w_batch = Mat::from_fn(batch, k, |bi, j| w[(codes[bi], j)]);
        delta += &phi * w_batch.transpose();
        let mut loss = 0.0;
        let norm = 1.0 / (batch * ns) as f64;
        for bi in 0..batch {
            let col = delta.col_as_slice_mut(bi);
            for (i, (x, bv)) in col.iter_mut().zip(&b).enumerate() {
                let d = *x + bv;
                let weight = rows.share[i / ns] * norm;
                loss += weight * d * d;
                *x = 2.0 * weight * d;
            }
        }
        let grad_phi = &delta * &w_batch;
        let grad_w = delta.transpose() * &phi;
        let t = (step + 1) as i32;
        let lr_t = config.lr * (1.0 - BETA2.powi(t)).sqrt() / (1.0 - BETA1.powi(t));
        let tau = config.polyak;
        for j in 0..k {
            let p = phi.col_as_slice_mut(j);
            let g = grad_phi.col_as_slice(j);
            let target = phi_target.col_as_slice_mut(j);
            let (m, v) = (
                &mut adam_phi.m[j * n_rows..(j + 1) * n_rows],
                &mut adam_phi.v[j * n_rows..(j + 1) * n_rows],
            );
            for ((((p, g), m), v), tg) in p.iter_mut().zip(g).zip(m).zip(v).zip(target) {
                adam_step(p, *g, m, v, lr_t);
                *tg += tau * (*p - *tg);
            }
        }
        for (bi, &z) in codes.iter().enumerate() {
            for j in 0..k {
                let i = z * k + j;
                adam_step(
                    &mut w[(z, j)],
                    grad_w[(bi, j)],
                    &mut adam_w.m[i],
                    &mut adam_w.v[i],
                    lr_t,
                );
            }
        }
        w_target = &w_target * faer::Scale(1.0 - tau) + &w * faer::Scale(tau);
        if step % 10 == 0 || step + 1 == config.steps {
            report.loss_curve.push((step, loss));
            progress(step, loss);
        }
    }
    let basis = Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma,
        phi,
        b,
        w_codes: w,
    };
    (basis, report)
}
