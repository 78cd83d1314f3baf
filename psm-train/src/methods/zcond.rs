//! What FB and HILP share: the data statistics of a tabular dataset, codes on the sphere, a small
//! code-conditioned network with manual gradients and Adam.
//!
//! The network maps a code `z ∈ R^{k_in}` to one vector in `R^{k_out}` per `(s, a)` row:
//! `f(s, a, z) = U_{s,a} h(z)` with shared features `h(z) = [relu(W z + c); 1]` (`H` hidden
//! units and a constant) and a per-row `k_out × (H + 1)` readout `U_{s,a}`. The constant
//! feature gives every row a code-independent part. A batch of codes is evaluated for every row
//! at once by one matrix product, and the gradients are exact (the loss is written by the
//! caller as a gradient on the outputs).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::data::dataset::Dataset;

/// The tabular statistics of a dataset that the learners use instead of individual transitions.
pub(crate) struct DataStats {
    /// Number of states.
    pub ns: usize,
    /// Number of actions.
    pub na: usize,
    /// Per `(s, a)` row: the empirical next-state distribution (empty without data).
    pub next: Vec<Vec<(usize, f64)>>,
    /// Per `(s, a)` row: its share of the dataset's weight (sums to 1).
    pub share: Vec<f64>,
    /// Next-state marginal `ρ(s') = Σ_{s,a} share(s,a) P̂(s'|s,a)`.
    pub rho: Vec<f64>,
}

impl DataStats {
    /// Groups the valid transitions of `dataset` by `(s, a)`.
    pub fn new(dataset: &Dataset) -> DataStats {
        let (ns, na) = (dataset.n_states, dataset.n_actions);
        let next = dataset.grouped();
        let share = dataset.pair_shares();
        let mut rho = vec![0.0; ns];
        for (row, entries) in next.iter().enumerate() {
            for &(s2, p) in entries {
                rho[s2] += share[row] * p;
            }
        }
        DataStats {
            ns,
            na,
            next,
            share,
            rho,
        }
    }

    /// A state drawn from `ρ` (state 0 if `ρ` is empty).
    pub fn sample_rho(&self, rng: &mut ChaCha8Rng) -> usize {
        let mut u: f64 = rng.random();
        for (s, &p) in self.rho.iter().enumerate() {
            if u < p {
                return s;
            }
            u -= p;
        }
        self.rho.iter().rposition(|&p| p > 0.0).unwrap_or(0)
    }
}

/// `xᵀy`.
pub(crate) fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// `√k · x / ‖x‖`, or zeros when `x` is (numerically) zero.
pub(crate) fn to_sphere(x: &[f64]) -> Vec<f64> {
    let norm = dot(x, x).sqrt();
    if norm < 1e-12 {
        return vec![0.0; x.len()];
    }
    let scale = (x.len() as f64).sqrt() / norm;
    x.iter().map(|v| v * scale).collect()
}

/// A uniformly random point on the sphere of radius `√k` in `R^k`.
pub(crate) fn sample_sphere(rng: &mut ChaCha8Rng, k: usize) -> Vec<f64> {
    loop {
        let g: Vec<f64> = (0..k).map(|_| gaussian(rng)).collect();
        if dot(&g, &g) > 1e-12 {
            return to_sphere(&g);
        }
    }
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Index of the first maximum of `xs` (0 if empty).
pub(crate) fn argmax(xs: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, x) in xs.enumerate() {
        if x > best.1 {
            best = (i, x);
        }
    }
    best.0
}

/// Adam on one parameter vector (Kingma & Ba 2015, default betas).
#[derive(Clone, Debug)]
pub(crate) struct Adam {
    lr: f64,
    t: i32,
    m: Vec<f64>,
    v: Vec<f64>,
}

impl Adam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// Adam state for `len` parameters with step size `lr`.
    pub fn new(len: usize, lr: f64) -> Adam {
        Adam {
            lr,
            t: 0,
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    /// One step on `params` along the gradient `grad`.
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        self.t += 1;
        let c1 = 1.0 - Self::BETA1.powi(self.t);
        let c2 = 1.0 - Self::BETA2.powi(self.t);
        let step = self.lr * c2.sqrt() / c1;
        for ((p, g), (m, v)) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            *m = Self::BETA1 * *m + (1.0 - Self::BETA1) * g;
            *v = Self::BETA2 * *v + (1.0 - Self::BETA2) * g * g;
            *p -= step * *m / (v.sqrt() + Self::EPS * c2.sqrt());
        }
    }
}

/// `target ← target + τ (online − target)`.
pub(crate) fn polyak(target: &mut [f64], online: &[f64], tau: f64) {
    for (t, o) in target.iter_mut().zip(online) {
        *t += tau * (o - *t);
    }
}

/// The code-conditioned network `f(s, a, z) = U_{s,a} [relu(W z + c); 1]`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ZNet {
    /// Number of `(s, a)` rows.
    pub rows: usize,
    /// Output dimension per row.
    pub k_out: usize,
    /// Code dimension.
    pub k_in: usize,
    /// Hidden units (the features have one more, the constant).
    pub hidden: usize,
    /// Readouts, column-major `(rows · k_out) × (hidden + 1)`: row `r · k_out + j` is output `j`
    /// of row `r`.
    pub u: Vec<f64>,
    /// First layer, column-major `hidden × k_in`.
    pub w: Vec<f64>,
    /// First-layer biases.
    pub c: Vec<f64>,
}

/// The features of a batch of codes: pre-activations `hidden × n` and `h` `(hidden + 1) × n`,
/// both column-major.
pub(crate) struct Features {
    /// Number of codes.
    n: usize,
    pre: Vec<f64>,
    h: Vec<f64>,
}

/// Gradients of a [`ZNet`]'s parameters, laid out like them.
pub(crate) struct Grads {
    /// Of the readouts.
    pub u: Vec<f64>,
    /// Of the first layer.
    pub w: Vec<f64>,
    /// Of the first-layer biases.
    pub c: Vec<f64>,
}

/// Adam states of a [`ZNet`]'s three parameter blocks.
pub(crate) struct NetAdam {
    u: Adam,
    w: Adam,
    c: Adam,
}

impl NetAdam {
    /// Adam states for `net` with step size `lr`.
    pub fn new(net: &ZNet, lr: f64) -> NetAdam {
        NetAdam {
            u: Adam::new(net.u.len(), lr),
            w: Adam::new(net.w.len(), lr),
            c: Adam::new(net.c.len(), lr),
        }
    }

    /// One Adam step on every parameter of `net`.
    pub fn step(&mut self, net: &mut ZNet, grads: &Grads) {
        self.u.step(&mut net.u, &grads.u);
        self.w.step(&mut net.w, &grads.w);
        self.c.step(&mut net.c, &grads.c);
    }
}

impl ZNet {
    /// A network with He-initialized first layer, zero biases and readouts uniform in
    /// `±init / √(hidden + 1)`.
    pub fn new(
        rows: usize,
        k_out: usize,
        k_in: usize,
        hidden: usize,
        init: f64,
        rng: &mut ChaCha8Rng,
    ) -> ZNet {
        let he = (6.0 / k_in.max(1) as f64).sqrt();
        let w = (0..hidden * k_in)
            .map(|_| rng.random_range(-he..he))
            .collect();
        let scale = init / ((hidden + 1) as f64).sqrt();
        let u = (0..rows * k_out * (hidden + 1))
            .map(|_| {
                if scale > 0.0 {
                    rng.random_range(-scale..scale)
                } else {
                    0.0
                }
            })
            .collect();
        ZNet {
            rows,
            k_out,
            k_in,
            hidden,
            u,
            w,
            c: vec![0.0; hidden],
        }
    }

    /// Number of outputs per code, `rows · k_out`.
    pub fn n_out(&self) -> usize {
        self.rows * self.k_out
    }

    /// The features of the codes `z`, column-major `k_in × n`.
    pub fn features(&self, z: &[f64], n: usize) -> Features {
        let (hd, ki) = (self.hidden, self.k_in);
        let mut pre = vec![0.0; hd * n];
        matmul(
            MatMut::from_column_major_slice_mut(&mut pre, hd, n),
            Accum::Replace,
            MatRef::from_column_major_slice(&self.w, hd, ki),
            MatRef::from_column_major_slice(z, ki, n),
            1.0,
            Par::Seq,
        );
        let mut h = vec![0.0; (hd + 1) * n];
        for b in 0..n {
            let col = &mut pre[b * hd..(b + 1) * hd];
            for (x, c) in col.iter_mut().zip(&self.c) {
                *x += c;
            }
            let out = &mut h[b * (hd + 1)..(b + 1) * (hd + 1)];
            for (o, x) in out.iter_mut().zip(col.iter()) {
                *o = x.max(0.0);
            }
            out[hd] = 1.0;
        }
        Features { n, pre, h }
    }

    /// The outputs for the features `f`, column-major `n_out() × n`: column `b` holds
    /// `f(s, a, z_b)` at `(s · nA + a) · k_out + j`.
    pub fn forward(&self, f: &Features) -> Vec<f64> {
        let (m, hd) = (self.n_out(), self.hidden + 1);
        let mut out = vec![0.0; m * f.n];
        matmul(
            MatMut::from_column_major_slice_mut(&mut out, m, f.n),
            Accum::Replace,
            MatRef::from_column_major_slice(&self.u, m, hd),
            MatRef::from_column_major_slice(&f.h, hd, f.n),
            1.0,
            Par::Seq,
        );
        out
    }

    /// The outputs for one code.
    pub fn eval(&self, z: &[f64]) -> Vec<f64> {
        self.forward(&self.features(z, 1))
    }

    /// The parameter gradients of a loss whose gradient on the outputs of [`ZNet::forward`] is
    /// `g_out` (same layout), for the codes `z` with features `f`.
    pub fn gradients(&self, z: &[f64], f: &Features, g_out: &[f64]) -> Grads {
        let (m, hd, h1, ki, n) = (self.n_out(), self.hidden, self.hidden + 1, self.k_in, f.n);
        let g_out = MatRef::from_column_major_slice(g_out, m, n);
        let mut u = vec![0.0; m * h1];
        matmul(
            MatMut::from_column_major_slice_mut(&mut u, m, h1),
            Accum::Replace,
            g_out,
            MatRef::from_column_major_slice(&f.h, h1, n).transpose(),
            1.0,
            Par::Seq,
        );
        let mut gh = vec![0.0; h1 * n];
        matmul(
            MatMut::from_column_major_slice_mut(&mut gh, h1, n),
            Accum::Replace,
            MatRef::from_column_major_slice(&self.u, m, h1).transpose(),
            g_out,
            1.0,
            Par::Seq,
        );
        // Through the relu; the constant feature has no parameters.
        let mut gpre = vec![0.0; hd * n];
        let mut c = vec![0.0; hd];
        for b in 0..n {
            for i in 0..hd {
                if f.pre[b * hd + i] > 0.0 {
                    let g = gh[b * h1 + i];
                    gpre[b * hd + i] = g;
                    c[i] += g;
                }
            }
        }
        let mut w = vec![0.0; hd * ki];
        matmul(
            MatMut::from_column_major_slice_mut(&mut w, hd, ki),
            Accum::Replace,
            MatRef::from_column_major_slice(&gpre, hd, n),
            MatRef::from_column_major_slice(z, ki, n).transpose(),
            1.0,
            Par::Seq,
        );
        Grads { u, w, c }
    }

    /// Moves every parameter of `self` (a target network) towards `online` by the fraction `tau`.
    pub fn polyak_towards(&mut self, online: &ZNet, tau: f64) {
        polyak(&mut self.u, &online.u, tau);
        polyak(&mut self.w, &online.w, tau);
        polyak(&mut self.c, &online.c, tau);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The gradients match central finite differences of `Σ g_out ⊙ f`.
    #[test]
    fn net_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut net = ZNet::new(3, 2, 4, 5, 1.0, &mut rng);
        net.c
            .iter_mut()
            .for_each(|c| *c = rng.random_range(-0.5..0.5));
        let n = 3;
        let z: Vec<f64> = (0..4 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g_out: Vec<f64> = (0..net.n_out() * n)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let loss = |net: &ZNet| dot(&net.forward(&net.features(&z, n)), &g_out);
        let grads = net.gradients(&z, &net.features(&z, n), &g_out);
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        type Param = fn(&mut ZNet) -> &mut Vec<f64>;
        let params: [Param; 3] = [|n| &mut n.u, |n| &mut n.w, |n| &mut n.c];
        for (param, grad) in params.into_iter().zip([&grads.u, &grads.w, &grads.c]) {
            for (i, g) in grad.iter().enumerate() {
                let (mut plus, mut minus) = (net.clone(), net.clone());
                param(&mut plus)[i] += eps;
                param(&mut minus)[i] -= eps;
                let numeric = (loss(&plus) - loss(&minus)) / (2.0 * eps);
                worst = worst.max((numeric - g).abs());
            }
        }
        assert!(worst < 1e-6, "largest gradient error {worst}");
    }

    #[test]
    fn sphere_samples_have_radius_sqrt_k_and_adam_minimizes() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let z = sample_sphere(&mut rng, 16);
        assert!((dot(&z, &z) - 16.0).abs() < 1e-9);
        assert_eq!(to_sphere(&[0.0, 0.0]), vec![0.0, 0.0]);
        // Adam on (x − 3)² reaches the minimum.
        let mut x = vec![0.0];
        let mut adam = Adam::new(1, 0.1);
        for _ in 0..500 {
            let g = vec![2.0 * (x[0] - 3.0)];
            adam.step(&mut x, &g);
        }
        assert!((x[0] - 3.0).abs() < 1e-3, "{}", x[0]);
    }
}
