//! Forward–backward representations (Touati & Ollivier 2021; Touati, Rapin & Ollivier 2023):
//! the successor measure of the policy `π_z` is factored as
//! `M^{π_z}(s, a, s⁺) ≈ F(s, a, z)ᵀ B(s⁺) ρ(s⁺)`, with `ρ` the dataset's next-state distribution,
//! and `π_z(s) = argmax_a F(s, a, z)ᵀ z`.
//!
//! Parameterization: `B` is tabular (`nS × k`); `F(s, a, z) = U_{s,a} h(z)` is the
//! code-conditioned network of `zcond` (shared code features `h(z) = [relu(W z + c); 1]`,
//! a per-`(s, a)` readout).
//!
//! Loss (with Polyak-averaged targets `F̄`, `B̄`, in this project's normalization
//! `M = (1-γ) Σ_t γ^t P_{t+1}`):
//! `E_{(s,a,s'), s⁺~ρ}[(F(s,a,z)ᵀB(s⁺) − γ F̄(s',π_z(s'),z)ᵀB̄(s⁺))²] − 2(1-γ) E_{(s,a,s')}[F(s,a,z)ᵀB(s')]`
//! plus `λ ‖E_ρ[B Bᵀ] − I‖²_F`. Its minimizer over the measure density is
//! `M^{π_z}(s,a,·)/ρ`, so `Q_r^{π_z}(s,a) = Σ_{s⁺} M r = F(s,a,z)ᵀ E_ρ[r B]`. The expectations are
//! taken exactly over the grouped transitions (`(s, a)` rows weighted by their data share, the
//! empirical next-state distributions, all `s⁺`), for a minibatch of codes per step: the
//! gradient equals the full-batch gradient of the sampled loss, and only the codes are random.
//! Training codes are uniform on the sphere of radius `√k`, a fraction of them replaced by
//! `√k · normalize(B(s))` for `s ~ ρ`.
//!
//! Inference: `z_r = E_ρ[r B]`, the policy code `√k · normalize(z_r)`, and
//! `Q(s, a) = F(s, a, √k·normalize(z_r))ᵀ z_r`, an estimate of `Q^{π_z}` in the oracle's
//! convention. The trained model holds the Polyak-averaged (target) parameters, which average
//! out the noise of the last steps.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::zcond::{argmax, dot, polyak, sample_sphere, to_sphere, Adam, DataStats, NetAdam, ZNet};
use super::{Setting, ZeroShot, TUNING_BUDGET};

/// Mixed into the setting's seed.
const SEED: u64 = 0xF0B4_4A7D_0000_0001;

/// Scale of the initial readouts of `F`.
const INIT_F: f64 = 0.1;

/// Hyperparameters of FB training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Gradient steps.
    pub steps: usize,
    /// Codes per step.
    pub batch_codes: usize,
    /// Hidden units of the code features of `F`.
    pub hidden: usize,
    /// Adam step size of `F` and `B`.
    pub lr: f64,
    /// Polyak rate of the target networks `F̄`, `B̄`.
    pub polyak: f64,
    /// Weight `λ` of the orthonormality regularizer `‖E_ρ[B Bᵀ] − I‖²`.
    pub orth: f64,
    /// Fraction of training codes taken as `√k · normalize(B(s))`, `s ~ ρ`, instead of uniform.
    pub z_from_b: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            steps: 1200,
            batch_codes: 4,
            hidden: 32,
            lr: 3e-3,
            polyak: 0.05,
            orth: 1.0,
            z_from_b: 0.5,
        }
    }
}

/// The candidate configurations of the tuning budget, the default first.
pub fn tuning_grid() -> Vec<Config> {
    let d = Config::default();
    let grid = vec![
        d.clone(),
        Config {
            orth: 0.1,
            ..d.clone()
        },
        Config {
            lr: 1e-3,
            ..d.clone()
        },
        Config { z_from_b: 0.8, ..d },
    ];
    debug_assert_eq!(grid.len(), TUNING_BUDGET);
    grid
}

/// A trained forward–backward representation.
#[derive(Clone, Debug, PartialEq)]
pub struct Fb {
    forward: ZNet,
    /// `B`, column-major `k × nS` (state `s`'s vector at `s·k..(s+1)·k`).
    backward: Vec<f64>,
    rho: Vec<f64>,
    n_states: usize,
    n_actions: usize,
    k: usize,
}

impl Fb {
    /// `B(s) ∈ R^k`.
    pub fn backward(&self, s: usize) -> &[f64] {
        &self.backward[s * self.k..(s + 1) * self.k]
    }

    /// `F(s, a, z)` for every `(s, a)`, laid out `[(s · nA + a) · k + j]`.
    pub fn forward(&self, z: &[f64]) -> Vec<f64> {
        self.forward.eval(z)
    }

    /// The predicted successor measure of `π_z`, `F(s, a, z)ᵀ B(s⁺) ρ(s⁺)`, laid out like
    /// [`crate::eval::oracle::successor_measure`]: `[(s · nA + a) · nS + s⁺]`.
    pub fn successor_measure(&self, z: &[f64]) -> Vec<f64> {
        let f = self.forward(z);
        f.chunks_exact(self.k)
            .flat_map(|row| {
                (0..self.n_states).map(move |sp| dot(row, self.backward(sp)) * self.rho[sp])
            })
            .collect()
    }

    /// The task code `z_r = Σ_s ρ(s) r(s) B(s)`.
    pub fn task_code(&self, reward: &[f64]) -> Vec<f64> {
        let mut z = vec![0.0; self.k];
        for (s, (&r, &p)) in reward.iter().zip(&self.rho).enumerate() {
            for (zj, bj) in z.iter_mut().zip(self.backward(s)) {
                *zj += p * r * bj;
            }
        }
        z
    }
}

impl ZeroShot for Fb {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        let z = self.task_code(reward);
        let f = self.forward(&to_sphere(&z));
        f.chunks_exact(self.k).map(|row| dot(row, &z)).collect()
    }

    fn n_actions(&self) -> usize {
        self.n_actions
    }
}

/// `Σ_s ρ(s) x(s) y(s)ᵀ` for `x, y` column-major `k × nS`, column-major `k × k`.
fn weighted_gram(x: &[f64], y: &[f64], rho: &[f64], k: usize) -> Vec<f64> {
    let ns = rho.len();
    let scaled: Vec<f64> = y
        .chunks_exact(k)
        .zip(rho)
        .flat_map(|(col, &p)| col.iter().map(move |v| v * p))
        .collect();
    let mut out = vec![0.0; k * k];
    matmul(
        MatMut::from_column_major_slice_mut(&mut out, k, k),
        Accum::Replace,
        MatRef::from_column_major_slice(x, k, ns),
        MatRef::from_column_major_slice(&scaled, k, ns).transpose(),
        1.0,
        Par::Seq,
    );
    out
}

/// Trains FB on the setting's dataset.
pub fn train(setting: &Setting, config: &Config) -> Fb {
    let stats = DataStats::new(setting.dataset);
    let (ns, na, k) = (stats.ns, stats.na, setting.k);
    let n_sa = ns * na;
    let n_out = n_sa * k;
    let gamma = setting.gamma;
    let nz = config.batch_codes.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(setting.seed ^ SEED);
    let mut net = ZNet::new(n_sa, k, k, config.hidden, INIT_F, &mut rng);
    let limit = 3f64.sqrt();
    let mut b: Vec<f64> = (0..k * ns)
        .map(|_| rng.random_range(-limit..limit))
        .collect();
    let mut net_t = net.clone();
    let mut b_t = b.clone();
    let mut adam_net = NetAdam::new(&net, config.lr);
    let mut adam_b = Adam::new(b.len(), config.lr);
    // Row weights of the per-code loss.
    let row_weight: Vec<f64> = stats.share.iter().map(|d| 2.0 * d / nz as f64).collect();

    let mut z = vec![0.0; k * nz];
    let mut target = vec![0.0; n_out * nz];
    let mut g = vec![0.0; n_out * nz];
    let mut gd = vec![0.0; n_out * nz];
    let mut b_hat = vec![0.0; n_out];
    let mut actions = vec![0usize; ns];
    for _ in 0..config.steps {
        for code in z.chunks_exact_mut(k) {
            let c = if rng.random::<f64>() < config.z_from_b {
                let s = stats.sample_rho(&mut rng);
                to_sphere(&b[s * k..(s + 1) * k])
            } else {
                sample_sphere(&mut rng, k)
            };
            code.copy_from_slice(&c);
        }
        let feats = net.features(&z, nz);
        let f = net.forward(&feats);
        let f_t = net_t.forward(&net_t.features(&z, nz));

        // T_z(s,a) = γ Σ_{s'} P̂(s'|s,a) F̄(s', π_z(s'), z), π_z greedy in F̄ᵀz.
        target.iter_mut().for_each(|x| *x = 0.0);
        for bi in 0..nz {
            let code = &z[bi * k..(bi + 1) * k];
            let col_t = &f_t[bi * n_out..(bi + 1) * n_out];
            for (s, act) in actions.iter_mut().enumerate() {
                *act = argmax(
                    (0..na).map(|a| dot(&col_t[(s * na + a) * k..(s * na + a + 1) * k], code)),
                );
            }
            let col = &mut target[bi * n_out..(bi + 1) * n_out];
            for (sa, next) in stats.next.iter().enumerate() {
                let out = &mut col[sa * k..(sa + 1) * k];
                for &(s2, p) in next {
                    let row = (s2 * na + actions[s2]) * k;
                    for (o, x) in out.iter_mut().zip(&col_t[row..row + k]) {
                        *o += gamma * p * x;
                    }
                }
            }
        }
        // B̂(s,a) = Σ_{s'} P̂(s'|s,a) B(s').
        b_hat.iter_mut().for_each(|x| *x = 0.0);
        for (sa, next) in stats.next.iter().enumerate() {
            let out = &mut b_hat[sa * k..(sa + 1) * k];
            for &(s2, p) in next {
                for (o, x) in out.iter_mut().zip(&b[s2 * k..(s2 + 1) * k]) {
                    *o += p * x;
                }
            }
        }
        let sigma = weighted_gram(&b, &b, &stats.rho, k);
        let cross = weighted_gram(&b, &b_t, &stats.rho, k);

        // ∂/∂F(s,a,z) = 2 d(s,a)/n (Σ_B F − C T − (1-γ) B̂), C = E_ρ[B B̄ᵀ].
        let cols = n_sa * nz;
        matmul(
            MatMut::from_column_major_slice_mut(&mut g, k, cols),
            Accum::Replace,
            MatRef::from_column_major_slice(&sigma, k, k),
            MatRef::from_column_major_slice(&f, k, cols),
            1.0,
            Par::Seq,
        );
        matmul(
            MatMut::from_column_major_slice_mut(&mut g, k, cols),
            Accum::Add,
            MatRef::from_column_major_slice(&cross, k, k),
            MatRef::from_column_major_slice(&target, k, cols),
            -1.0,
            Par::Seq,
        );
        for (i, (block, fblock)) in g.chunks_exact_mut(k).zip(f.chunks_exact(k)).enumerate() {
            let sa = i % n_sa;
            let w = row_weight[sa];
            let bh = &b_hat[sa * k..(sa + 1) * k];
            for (x, h) in block.iter_mut().zip(bh) {
                *x = w * (*x - (1.0 - gamma) * h);
            }
            let dblock = &mut gd[i * k..(i + 1) * k];
            for (x, v) in dblock.iter_mut().zip(fblock) {
                *x = 0.5 * w * v;
            }
        }

        // ∂/∂B(s⁺) = 2ρ(A₁B(s⁺) − A₂B̄(s⁺)) − 2(1-γ) Σ d P̂(s⁺|s,a) F̄ₙ(s,a) + 4λρ(Σ_B − I)B(s⁺),
        // A₁ = Σ d F Fᵀ/n, A₂ = Σ d F Tᵀ/n, F̄ₙ the mean of F over the codes.
        let mut a1 = vec![0.0; k * k];
        let mut a2 = vec![0.0; k * k];
        for (dst, other) in [(&mut a1, &f), (&mut a2, &target)] {
            matmul(
                MatMut::from_column_major_slice_mut(dst, k, k),
                Accum::Replace,
                MatRef::from_column_major_slice(&gd, k, cols),
                MatRef::from_column_major_slice(other, k, cols).transpose(),
                1.0,
                Par::Seq,
            );
        }
        let mut grad_b = vec![0.0; k * ns];
        let mut tmp = vec![0.0; k * ns];
        matmul(
            MatMut::from_column_major_slice_mut(&mut tmp, k, ns),
            Accum::Replace,
            MatRef::from_column_major_slice(&a1, k, k),
            MatRef::from_column_major_slice(&b, k, ns),
            1.0,
            Par::Seq,
        );
        matmul(
            MatMut::from_column_major_slice_mut(&mut tmp, k, ns),
            Accum::Add,
            MatRef::from_column_major_slice(&a2, k, k),
            MatRef::from_column_major_slice(&b_t, k, ns),
            -1.0,
            Par::Seq,
        );
        let mut orth = sigma.clone();
        (0..k).for_each(|i| orth[i * k + i] -= 1.0);
        matmul(
            MatMut::from_column_major_slice_mut(&mut tmp, k, ns),
            Accum::Add,
            MatRef::from_column_major_slice(&orth, k, k),
            MatRef::from_column_major_slice(&b, k, ns),
            2.0 * config.orth,
            Par::Seq,
        );
        for (s, (gcol, tcol)) in grad_b
            .chunks_exact_mut(k)
            .zip(tmp.chunks_exact(k))
            .enumerate()
        {
            for (x, t) in gcol.iter_mut().zip(tcol) {
                *x = 2.0 * stats.rho[s] * t;
            }
        }
        for (sa, next) in stats.next.iter().enumerate() {
            let coef = -2.0 * (1.0 - gamma) * stats.share[sa] / nz as f64;
            for bi in 0..nz {
                let fcol = &f[bi * n_out + sa * k..bi * n_out + (sa + 1) * k];
                for &(s2, p) in next {
                    for (x, v) in grad_b[s2 * k..(s2 + 1) * k].iter_mut().zip(fcol) {
                        *x += coef * p * v;
                    }
                }
            }
        }

        let grads = net.gradients(&z, &feats, &g);
        adam_net.step(&mut net, &grads);
        adam_b.step(&mut b, &grad_b);
        net_t.polyak_towards(&net, config.polyak);
        polyak(&mut b_t, &b, config.polyak);
    }
    Fb {
        forward: net_t,
        backward: b_t,
        rho: stats.rho,
        n_states: ns,
        n_actions: na,
        k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::eval::oracle::successor_measure;
    use crate::methods::testing::{relative_error, suite_scores, world};
    use crate::world::model::Policy;
    use crate::world::{GridMap, GridWorld};

    #[test]
    fn solves_open8_tasks_from_the_enumerated_dataset() {
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let setting = Setting {
            dataset: &data,
            k: 32,
            gamma: 0.95,
            seed: 0,
        };
        let fb = train(&setting, &Config::default());
        let scores = suite_scores(&w, &fb, setting.gamma);
        println!("FB on open8: {scores:?}");
        // Measured 0.692 and 0.735 (seeds 1 and 2: 0.780 and 0.799 normalized return).
        assert!(scores.normalized_return > 0.55, "{scores:?}");
        assert!(scores.success_rate > 0.55, "{scores:?}");
    }

    #[test]
    fn learns_the_successor_measures_of_its_policies_at_full_rank() {
        // A ring of 8 cells with slip; k = nS, so F Bᵀ can represent every measure exactly.
        let map = GridMap::parse("ring", "...\n.#.\n...").unwrap();
        let w = GridWorld::new(map, 0.1).unwrap();
        let data = Dataset::enumerate(&w);
        let model = w.model();
        let (ns, na) = (w.n_states(), model.n_actions);
        let setting = Setting {
            dataset: &data,
            k: ns,
            gamma: 0.9,
            seed: 0,
        };
        let fb = train(&setting, &Config::default());
        for goal in 0..ns {
            let z = to_sphere(fb.backward(goal));
            let f = fb.forward(&z);
            let q: Vec<f64> = f.chunks_exact(setting.k).map(|row| dot(row, &z)).collect();
            let policy = Policy::greedy(&q, ns, na);
            let exact = successor_measure(&model, &policy, setting.gamma);
            let err = relative_error(&fb.successor_measure(&z), &exact);
            println!("code of goal {goal}: relative error {err:.3}");
            // Measured 0.12 to 0.15; a wrong normalization of the measure gives errors near 1.
            assert!(err < 0.3, "goal {goal}: relative error {err}");
        }
    }

    #[test]
    fn training_is_seeded() {
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let config = Config {
            steps: 30,
            ..Config::default()
        };
        let q = |seed| {
            let setting = Setting {
                dataset: &data,
                k: 8,
                gamma: 0.95,
                seed,
            };
            let mut reward = vec![0.0; w.n_states()];
            reward[10] = 1.0;
            reward[40] = -1.0;
            train(&setting, &config).q_values(&reward)
        };
        let (a, b, c) = (q(3), q(3), q(4));
        assert_eq!(a.len(), w.n_states() * 5);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
