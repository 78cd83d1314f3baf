//! Hilbert foundation policies (HILP; Park, Kreiman & Levine 2024): a temporal-distance
//! embedding `φ`, successor features of the directional rewards it induces, and a reward
//! regression at test time.
//!
//! 1. **Temporal distances.** `φ(s) ∈ R^k` (tabular) is trained so that
//!    `V(s, g) = −‖φ(s) − φ(g)‖` is the goal-conditioned value of the reward `−1` per step
//!    before reaching `g` (discount `phi_gamma`), by action-free IQL: expectile regression of
//!    `V(s, g)` on `−1 + γ_φ V̄(s', g)` over the dataset's transitions `(s, s')`, with a
//!    Polyak-averaged target `φ̄`. An expectile `τ > 1/2` makes the value optimistic (towards
//!    the best action's), so `‖φ(s) − φ(g)‖` grows with the number of steps from `s` to `g`.
//!    Goals are relabeled with every dataset state, weighted by its frequency `ρ`; the
//!    expectations over `(s, s')` and goals are exact sums over the grouped transitions
//!    (full-batch Adam steps).
//! 2. **Whitening.** The features are re-expressed as `φ_w = Λ^{-1/2} Vᵀ φ`, with
//!    `V Λ Vᵀ = E[ΔΔᵀ]` the second moment of the steps `Δ = φ(s') − φ(s)`. This is a linear
//!    change of the code coordinates: the family of rewards `⟨φ(s') − φ(s), z⟩` and of their
//!    policies is unchanged, but the reward regression becomes well conditioned. Without it the
//!    regression's codes point along the tiny, poorly learned directions of `φ` and the policies
//!    they select are no better than random.
//! 3. **Successor features.** For a code `z`, the intrinsic reward of a transition is
//!    `⟨φ_w(s') − φ_w(s), z⟩`; `ψ(s, a, z) ∈ R^k` is learned by TD on
//!    `ψ(s,a,z) = E[(1-γ)(φ_w(s') − φ_w(s)) + γ ψ̄(s', π_z(s'), z)]` with
//!    `π_z(s) = argmax_a ψ(s, a, z)ᵀ z`, using the code-conditioned network of `zcond`
//!    (`ψ(s, a, z)/(1-γ) = U_{s,a} [relu(W z + c); 1]`), full-batch over the grouped
//!    transitions for a minibatch of codes per step: uniform on the sphere of radius `√k`, a
//!    fraction of them replaced by the regression codes of single dataset goals (the analogue of
//!    FB's `normalize(B(s))` codes).
//! 4. **Inference.** `z_r` is the least-squares fit of `r(s') ≈ ⟨φ_w(s') − φ_w(s), z⟩` over the
//!    dataset's transitions (weighted by their share), and
//!    `Q(s, a) = ψ(s, a, √k·normalize(z_r))ᵀ z_r`, in the oracle's `(1-γ)`-normalized scale,
//!    with the Polyak-averaged (target) `ψ̄`.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::zcond::{argmax, dot, polyak, sample_sphere, to_sphere, Adam, DataStats, NetAdam, ZNet};
use super::{Setting, ZeroShot, TUNING_BUDGET};

/// Mixed into the setting's seed.
const SEED: u64 = 0x4117_9B0C_0000_0002;

/// Scale of the initial readouts of `ψ`.
const INIT_PSI: f64 = 0.1;

/// Half-width of the initial entries of `φ`.
const INIT_PHI: f64 = 0.5;

/// Added to squared distances before the square root, so that gradients stay finite.
const DIST_EPS: f64 = 1e-6;

/// Hyperparameters of HILP training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Discount of the temporal-distance value `V(s, g) = −‖φ(s) − φ(g)‖`.
    pub phi_gamma: f64,
    /// Expectile `τ` of the value regression (`τ > 1/2` is optimistic).
    pub expectile: f64,
    /// Full-batch Adam steps on `φ`.
    pub phi_steps: usize,
    /// Adam step size of `φ`.
    pub phi_lr: f64,
    /// Polyak rate of the target `φ̄`.
    pub phi_polyak: f64,
    /// Gradient steps on `ψ`.
    pub steps: usize,
    /// Codes per step of `ψ`.
    pub batch_codes: usize,
    /// Hidden units of the code features of `ψ`.
    pub hidden: usize,
    /// Adam step size of `ψ`.
    pub lr: f64,
    /// Polyak rate of the target `ψ̄`.
    pub polyak: f64,
    /// Fraction of training codes that are the regression codes of single goals `g ~ ρ` (the
    /// analogue of FB's `normalize(B(g))` codes) instead of uniform on the sphere.
    pub z_from_goals: f64,
    /// Directions of `φ(s') − φ(s)` whose variance is below this fraction of the largest are
    /// dropped when the features are whitened.
    pub eigen_floor: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            phi_gamma: 0.9,
            expectile: 0.7,
            phi_steps: 1500,
            phi_lr: 0.05,
            phi_polyak: 0.05,
            steps: 1200,
            batch_codes: 4,
            hidden: 32,
            lr: 3e-3,
            polyak: 0.05,
            z_from_goals: 0.5,
            eigen_floor: 1e-6,
        }
    }
}

/// The candidate configurations of the tuning budget, the default first.
pub fn tuning_grid() -> Vec<Config> {
    let d = Config::default();
    let grid = vec![
        d.clone(),
        // The paper's optimistic expectile: closer to shortest-path distances.
        Config {
            expectile: 0.9,
            ..d.clone()
        },
        Config {
            phi_gamma: 0.95,
            ..d.clone()
        },
        Config {
            polyak: 0.1,
            z_from_goals: 0.2,
            ..d
        },
    ];
    debug_assert_eq!(grid.len(), TUNING_BUDGET);
    grid
}

/// A trained HILP model.
#[derive(Clone, Debug, PartialEq)]
pub struct Hilp {
    psi: ZNet,
    /// `φ`, column-major `k × nS`.
    phi: Vec<f64>,
    /// The whitened `φ_w` in which codes are expressed, column-major `k × nS`.
    phi_w: Vec<f64>,
    /// Per state `s'`, the regression's coefficient vector of `r(s')`, column-major `k × nS`.
    regression: Vec<f64>,
    gamma: f64,
    n_actions: usize,
    k: usize,
}

impl Hilp {
    /// `φ(s) ∈ R^k`.
    pub fn phi(&self, s: usize) -> &[f64] {
        &self.phi[s * self.k..(s + 1) * self.k]
    }

    /// The whitened features `φ_w(s)`: the intrinsic reward of code `z` is `⟨φ_w(s') − φ_w(s), z⟩`.
    pub fn features(&self, s: usize) -> &[f64] {
        &self.phi_w[s * self.k..(s + 1) * self.k]
    }

    /// The learned temporal distance `‖φ(s) − φ(g)‖`.
    pub fn distance(&self, s: usize, g: usize) -> f64 {
        distance(self.phi(s), self.phi(g))
    }

    /// The least-squares code of `reward`: `argmin_z E[(r(s') − ⟨φ_w(s') − φ_w(s), z⟩)²]` over the
    /// dataset's transitions.
    pub fn task_code(&self, reward: &[f64]) -> Vec<f64> {
        let mut z = vec![0.0; self.k];
        for (col, &r) in self.regression.chunks_exact(self.k).zip(reward) {
            for (zj, c) in z.iter_mut().zip(col) {
                *zj += r * c;
            }
        }
        z
    }

    /// `ψ(s, a, z)` for every `(s, a)`, laid out `[(s · nA + a) · k + j]`.
    pub fn successor_features(&self, z: &[f64]) -> Vec<f64> {
        let scale = 1.0 - self.gamma;
        self.psi.eval(z).into_iter().map(|x| scale * x).collect()
    }
}

impl ZeroShot for Hilp {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        let z = self.task_code(reward);
        let psi = self.successor_features(&to_sphere(&z));
        psi.chunks_exact(self.k).map(|row| dot(row, &z)).collect()
    }

    fn n_actions(&self) -> usize {
        self.n_actions
    }
}

/// `‖x − y‖`.
fn distance(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt()
}

/// Per state: its share of the data as a source, and its action-free next-state distribution.
fn action_free(stats: &DataStats) -> (Vec<f64>, Vec<Vec<(usize, f64)>>) {
    let (ns, na) = (stats.ns, stats.na);
    let mut source = vec![0.0; ns];
    let mut succ = vec![Vec::new(); ns];
    for s in 0..ns {
        let mut dense = vec![0.0; ns];
        for a in 0..na {
            let d = stats.share[s * na + a];
            source[s] += d;
            for &(s2, p) in &stats.next[s * na + a] {
                dense[s2] += d * p;
            }
        }
        if source[s] > 0.0 {
            succ[s] = dense
                .iter()
                .enumerate()
                .filter(|e| *e.1 > 0.0)
                .map(|(s2, &w)| (s2, w / source[s]))
                .collect();
        }
    }
    (source, succ)
}

/// `‖x_i − x_j‖` for all pairs of the columns of `x` (column-major `k × n`), row-major `n × n`,
/// through the Gram matrix.
fn pairwise_distances(x: &[f64], k: usize, n: usize) -> Vec<f64> {
    let mut gram = vec![0.0; n * n];
    let x_ref = MatRef::from_column_major_slice(x, k, n);
    matmul(
        MatMut::from_column_major_slice_mut(&mut gram, n, n),
        Accum::Replace,
        x_ref.transpose(),
        x_ref,
        1.0,
        Par::Seq,
    );
    let sq: Vec<f64> = (0..n).map(|i| gram[i * n + i]).collect();
    for i in 0..n {
        for j in 0..n {
            let d2 = sq[i] + sq[j] - 2.0 * gram[i * n + j];
            gram[i * n + j] = if i == j { 0.0 } else { d2.max(0.0).sqrt() };
        }
    }
    gram
}

/// Learns `φ` (column-major `k × nS`) by expectile regression of the goal-conditioned value.
fn train_phi(stats: &DataStats, k: usize, config: &Config, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let ns = stats.ns;
    let (source, succ) = action_free(stats);
    let goal = &stats.rho;
    let mut phi: Vec<f64> = (0..k * ns)
        .map(|_| rng.random_range(-INIT_PHI..INIT_PHI))
        .collect();
    let mut phi_t = phi.clone();
    let mut adam = Adam::new(phi.len(), config.phi_lr);
    let (gamma, tau) = (config.phi_gamma, config.expectile);
    // c[s·nS + g] = ∂L/∂V(s, g) / ‖φ(s) − φ(g)‖, then symmetrized.
    let mut c = vec![0.0; ns * ns];
    let mut grad = vec![0.0; k * ns];
    for _ in 0..config.phi_steps {
        let dist_t = pairwise_distances(&phi_t, k, ns);
        let dist = pairwise_distances(&phi, k, ns);
        c.iter_mut().for_each(|x| *x = 0.0);
        for s in (0..ns).filter(|&s| source[s] > 0.0) {
            for g in (0..ns).filter(|&g| g != s && goal[g] > 0.0) {
                let norm = (dist[s * ns + g].powi(2) + DIST_EPS).sqrt();
                let v = -norm;
                // ∂/∂V of E_{s'} ℓ_τ(−1 + γ V̄(s', g) − V).
                let mut g_v = 0.0;
                for &(s2, w) in &succ[s] {
                    let u = -1.0 - gamma * dist_t[s2 * ns + g] - v;
                    let weight = if u < 0.0 { 1.0 - tau } else { tau };
                    g_v -= 2.0 * w * weight * u;
                }
                c[s * ns + g] = g_v * source[s] * goal[g] / norm;
            }
        }
        // V = −‖φ(s) − φ(g)‖: ∂L/∂φ(s) = −Σ_g c[s,g](φ(s) − φ(g)) + Σ_{s2} c[s2,s](φ(s2) − φ(s)),
        // i.e. grad = Φ (C + Cᵀ) − Φ diag(row sums + column sums of C).
        for s in 0..ns {
            for g in 0..s {
                let sym = c[s * ns + g] + c[g * ns + s];
                c[s * ns + g] = sym;
                c[g * ns + s] = sym;
            }
        }
        let diag: Vec<f64> = (0..ns)
            .map(|s| c[s * ns..(s + 1) * ns].iter().sum::<f64>() - c[s * ns + s])
            .collect();
        for s in 0..ns {
            c[s * ns + s] = -diag[s];
        }
        matmul(
            MatMut::from_column_major_slice_mut(&mut grad, k, ns),
            Accum::Replace,
            MatRef::from_column_major_slice(&phi, k, ns),
            MatRef::from_column_major_slice(&c, ns, ns),
            1.0,
            Par::Seq,
        );
        adam.step(&mut phi, &grad);
        polyak(&mut phi_t, &phi, config.phi_polyak);
    }
    phi
}

/// Whitens the features: with `A = E[ΔΔᵀ] = V Λ Vᵀ`, `Δ = φ(s') − φ(s)` over the transitions
/// weighted by their share, returns `φ_w = Λ^{-1/2} Vᵀ φ` (directions with `λ` below
/// `floor · λ_max` dropped, i.e. zero) and the regression coefficients `D(s') = E[1[s'] Δ_w]`,
/// both column-major `k × nS`. Since `E[Δ_w Δ_wᵀ]` is the identity on the kept directions,
/// the least-squares code of a reward `r` is `Σ_{s'} r(s') D(s')`.
fn whiten(stats: &DataStats, phi: &[f64], k: usize, floor: f64) -> (Vec<f64>, Vec<f64>) {
    let (ns, na) = (stats.ns, stats.na);
    let mut a = Mat::<f64>::zeros(k, k);
    for (sa, next) in stats.next.iter().enumerate() {
        let s = sa / na;
        for &(s2, p) in next {
            let w = stats.share[sa] * p;
            let delta: Vec<f64> = (0..k).map(|j| phi[s2 * k + j] - phi[s * k + j]).collect();
            for i in 0..k {
                for j in 0..k {
                    a[(i, j)] += w * delta[i] * delta[j];
                }
            }
        }
    }
    // A symmetric matrix always has an eigendecomposition; an empty basis is the safe fallback.
    let mut transform = Mat::<f64>::zeros(k, k);
    if let Ok(eigen) = a.self_adjoint_eigen(Side::Lower) {
        let (u, lambda) = (eigen.U(), eigen.S().column_vector());
        let top = (0..k).map(|i| lambda[i]).fold(0.0, f64::max);
        for i in 0..k {
            if lambda[i] > floor * top && lambda[i] > 0.0 {
                let scale = 1.0 / lambda[i].sqrt();
                for j in 0..k {
                    transform[(i, j)] = scale * u[(j, i)];
                }
            }
        }
    }
    let mut phi_w = vec![0.0; k * ns];
    matmul(
        MatMut::from_column_major_slice_mut(&mut phi_w, k, ns),
        Accum::Replace,
        transform.as_ref(),
        MatRef::from_column_major_slice(phi, k, ns),
        1.0,
        Par::Seq,
    );
    let mut coef = vec![0.0; k * ns];
    for (sa, next) in stats.next.iter().enumerate() {
        let s = sa / na;
        for &(s2, p) in next {
            let w = stats.share[sa] * p;
            for j in 0..k {
                coef[s2 * k + j] += w * (phi_w[s2 * k + j] - phi_w[s * k + j]);
            }
        }
    }
    (phi_w, coef)
}

/// Trains HILP on the setting's dataset: `φ`, its whitening and the reward regression, then `ψ`.
pub fn train(setting: &Setting, config: &Config) -> Hilp {
    let stats = DataStats::new(setting.dataset);
    let (ns, na, k) = (stats.ns, stats.na, setting.k);
    let n_sa = ns * na;
    let n_out = n_sa * k;
    let gamma = setting.gamma;
    let nz = config.batch_codes.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(setting.seed ^ SEED);
    let phi = train_phi(&stats, k, config, &mut rng);
    let (phi_w, regression) = whiten(&stats, &phi, k, config.eigen_floor);

    // E[φ_w(s') − φ_w(s) | s, a], the code-independent part of the TD target of ψ/(1-γ).
    let mut reward = vec![0.0; n_out];
    for (sa, next) in stats.next.iter().enumerate() {
        let s = sa / na;
        for &(s2, p) in next {
            for j in 0..k {
                reward[sa * k + j] += p * (phi_w[s2 * k + j] - phi_w[s * k + j]);
            }
        }
    }
    let mut net = ZNet::new(n_sa, k, k, config.hidden, INIT_PSI, &mut rng);
    let mut net_t = net.clone();
    let mut adam = NetAdam::new(&net, config.lr);
    let row_weight: Vec<f64> = stats.share.iter().map(|d| 2.0 * d / nz as f64).collect();
    let mut z = vec![0.0; k * nz];
    let mut g = vec![0.0; n_out * nz];
    let mut actions = vec![0usize; ns];
    let mut target = vec![0.0; k];
    for _ in 0..config.steps {
        for code in z.chunks_exact_mut(k) {
            // A goal's code, unless it is zero (a goal the data never reaches).
            let goal_code = (rng.random::<f64>() < config.z_from_goals)
                .then(|| {
                    let goal = stats.sample_rho(&mut rng);
                    to_sphere(&regression[goal * k..(goal + 1) * k])
                })
                .filter(|c| dot(c, c) > 0.0);
            let c = goal_code.unwrap_or_else(|| sample_sphere(&mut rng, k));
            code.copy_from_slice(&c);
        }
        let feats = net.features(&z, nz);
        let psi = net.forward(&feats);
        let psi_t = net_t.forward(&net_t.features(&z, nz));
        for bi in 0..nz {
            let code = &z[bi * k..(bi + 1) * k];
            let col_t = &psi_t[bi * n_out..(bi + 1) * n_out];
            for (s, act) in actions.iter_mut().enumerate() {
                *act = argmax(
                    (0..na).map(|a| dot(&col_t[(s * na + a) * k..(s * na + a + 1) * k], code)),
                );
            }
            for (sa, next) in stats.next.iter().enumerate() {
                target.copy_from_slice(&reward[sa * k..(sa + 1) * k]);
                for &(s2, p) in next {
                    let row = (s2 * na + actions[s2]) * k;
                    for (t, x) in target.iter_mut().zip(&col_t[row..row + k]) {
                        *t += gamma * p * x;
                    }
                }
                let i = bi * n_out + sa * k;
                for ((o, x), t) in g[i..i + k].iter_mut().zip(&psi[i..i + k]).zip(&target) {
                    *o = row_weight[sa] * (x - t);
                }
            }
        }
        let grads = net.gradients(&z, &feats, &g);
        adam.step(&mut net, &grads);
        net_t.polyak_towards(&net, config.polyak);
    }
    Hilp {
        psi: net_t,
        phi,
        phi_w,
        regression,
        gamma,
        n_actions: na,
        k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::eval::oracle::successor_measure;
    use crate::methods::testing::{correlation, relative_error, suite_scores, world};
    use crate::world::model::Policy;
    use crate::world::{GridMap, GridWorld};

    fn setting(data: &Dataset, k: usize, seed: u64) -> Setting<'_> {
        Setting {
            dataset: data,
            k,
            gamma: 0.95,
            seed,
        }
    }

    #[test]
    fn solves_open8_tasks_from_the_enumerated_dataset() {
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let hilp = train(&setting(&data, 32, 0), &Config::default());
        let scores = suite_scores(&w, &hilp, 0.95);
        println!("HILP on open8: {scores:?}");
        // Measured 0.710 and 0.810 (seeds 1 and 2: 0.676 and 0.863 normalized return).
        assert!(scores.normalized_return > 0.55, "{scores:?}");
        assert!(scores.success_rate > 0.6, "{scores:?}");
    }

    #[test]
    fn temporal_distances_follow_shortest_paths() {
        let w = world("fourrooms");
        let data = Dataset::enumerate(&w);
        let ns = w.n_states();
        let distances = |config: &Config| {
            let hilp = train(&setting(&data, 32, 0), config);
            let (mut learned, mut bfs) = (Vec::new(), Vec::new());
            for g in 0..ns {
                for (s, d) in w.distances_to(&[g]).into_iter().enumerate() {
                    if s != g {
                        learned.push(hilp.distance(s, g));
                        bfs.push(d.unwrap() as f64);
                    }
                }
            }
            correlation(&learned, &bfs)
        };
        // φ only: no successor-feature steps.
        let default = distances(&Config {
            steps: 0,
            ..Config::default()
        });
        let optimistic = distances(&Config {
            steps: 0,
            expectile: 0.9,
            ..Config::default()
        });
        println!("correlation with BFS distances: {default:.3}, expectile 0.9: {optimistic:.3}");
        // Measured 0.847 and 0.959: the more optimistic expectile follows shortest paths closer.
        assert!(default > 0.75, "{default}");
        assert!(optimistic > 0.9, "{optimistic}");
        assert!(optimistic > default);
    }

    #[test]
    fn learns_the_successor_features_of_its_policies_at_full_rank() {
        // A ring of 8 cells with slip, k = nS, the codes of single goals.
        let map = GridMap::parse("ring", "...\n.#.\n...").unwrap();
        let w = GridWorld::new(map, 0.1).unwrap();
        let data = Dataset::enumerate(&w);
        let model = w.model();
        let (ns, na) = (w.n_states(), model.n_actions);
        let s = setting(&data, ns, 0);
        let hilp = train(&s, &Config::default());
        let k = s.k;
        for goal in 0..ns {
            let mut reward = vec![0.0; ns];
            reward[goal] = 1.0;
            let z = to_sphere(&hilp.task_code(&reward));
            let psi = hilp.successor_features(&z);
            let q: Vec<f64> = psi.chunks_exact(k).map(|row| dot(row, &z)).collect();
            let policy = Policy::greedy(&q, ns, na);
            // ψ = (1-γ)(E_{s⁺~m}[φ_w(s⁺)] − φ_w(s)) with m the exact successor measure.
            let m = successor_measure(&model, &policy, s.gamma);
            let exact: Vec<f64> = (0..ns * na)
                .flat_map(|sa| {
                    let m = &m;
                    let hilp = &hilp;
                    (0..k).map(move |j| {
                        let mean: f64 = (0..ns)
                            .map(|sp| m[sa * ns + sp] * hilp.features(sp)[j])
                            .sum();
                        (1.0 - s.gamma) * (mean - hilp.features(sa / na)[j])
                    })
                })
                .collect();
            let err = relative_error(&psi, &exact);
            println!("code of goal {goal}: relative error {err:.3}");
            // Measured 0.06 to 0.10; without the (1-γ) normalization the error would be ~19.
            assert!(err < 0.2, "goal {goal}: relative error {err}");
        }
    }

    #[test]
    fn training_is_seeded() {
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let config = Config {
            phi_steps: 30,
            steps: 30,
            ..Config::default()
        };
        let q = |seed| {
            let mut reward = vec![0.0; w.n_states()];
            reward[10] = 1.0;
            reward[40] = -1.0;
            train(&setting(&data, 8, seed), &config).q_values(&reward)
        };
        let (a, b, c) = (q(3), q(3), q(4));
        assert_eq!(a.len(), w.n_states() * 5);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
