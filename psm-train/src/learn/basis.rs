//! An affine basis of successor measures, `m(s,a,s⁺) = φ(s,a,s⁺)ᵀw + b(s,a,s⁺)`, on the host.

use crate::world::model::Policy;
use faer::prelude::SolveLstsq;
use faer::Mat;

/// A learned (or closed-form) PSM basis with the weights of the codes it was fitted on.
///
/// Row `i = (s·nA + a)·nS + s⁺` of `phi` is `φ(s,a,s⁺)ᵀ`; `b` is the successor measure of the
/// uniform random policy, so `w = 0` is a valid, strictly positive measure.
#[derive(Clone, Debug)]
pub struct Basis {
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// Basis dimension.
    pub k: usize,
    /// Discount factor.
    pub gamma: f64,
    /// `φ`, `rows × k`.
    pub phi: Mat<f64>,
    /// `b`, one value per row.
    pub b: Vec<f64>,
    /// Weights `w(z)` of the training codes, `codes × k`.
    pub w_codes: Mat<f64>,
}

impl Basis {
    /// Number of rows `nS · nA · nS`.
    pub fn n_rows(&self) -> usize {
        self.n_states * self.n_actions * self.n_states
    }

    /// The measure `Φw + b` for weights `w`.
    pub fn measure(&self, w: &[f64]) -> Vec<f64> {
        let wv = Mat::from_fn(self.k, 1, |j, _| w[j]);
        let m = &self.phi * &wv;
        (0..self.n_rows()).map(|i| m[(i, 0)] + self.b[i]).collect()
    }

    /// The least-squares weights `argmin_w ‖Φw + b − m‖₂` of a measure `m`.
    pub fn fit_weights(&self, m: &[f64]) -> Vec<f64> {
        let rhs = Mat::from_fn(self.n_rows(), 1, |i, _| m[i] - self.b[i]);
        let qr = self.phi.col_piv_qr();
        let x = qr.solve_lstsq(&rhs);
        (0..self.k).map(|j| x[(j, 0)]).collect()
    }

    /// Relative Frobenius error `‖Φw* + b − m‖ / ‖m‖` of the best weights for `m`.
    pub fn relative_error(&self, m: &[f64]) -> f64 {
        let fit = self.measure(&self.fit_weights(m));
        let err: f64 = fit.iter().zip(m).map(|(a, b)| (a - b) * (a - b)).sum();
        let norm: f64 = m.iter().map(|x| x * x).sum();
        (err / norm).sqrt()
    }

    /// Re-expresses the basis with orthonormal columns (`ΦᵀΦ = I`); measures are unchanged.
    pub fn orthonormalize(&mut self) {
        let qr = self.phi.qr();
        let q = qr.compute_thin_Q();
        let r = qr.thin_R().to_owned();
        // Φ w = Q (R w): the new weights are R w.
        self.w_codes = &self.w_codes * r.transpose();
        self.phi = q;
    }

    /// `φ̄(s⁺) = Σ_{s,a} ρ(s,a) φ(s,a,s⁺)` for the uniform `ρ`, as an `nS × k` matrix.
    pub fn phibar(&self) -> Mat<f64> {
        let (ns, na) = (self.n_states, self.n_actions);
        let scale = 1.0 / (ns * na) as f64;
        let mut out = Mat::zeros(ns, self.k);
        for sa in 0..ns * na {
            for sp in 0..ns {
                for j in 0..self.k {
                    out[(sp, j)] += scale * self.phi[(sa * ns + sp, j)];
                }
            }
        }
        out
    }

    /// `b̄(s⁺) = Σ_{s,a} ρ(s,a) b(s,a,s⁺)` for the uniform `ρ`.
    pub fn bbar(&self) -> Vec<f64> {
        let (ns, na) = (self.n_states, self.n_actions);
        let mut out = vec![0.0; ns];
        for (i, b) in self.b.iter().enumerate() {
            out[i % ns] += b / (ns * na) as f64;
        }
        out
    }

    /// The largest norm of a training code's weights.
    pub fn max_code_norm(&self) -> f64 {
        (0..self.w_codes.nrows())
            .map(|z| {
                (0..self.k)
                    .map(|j| self.w_codes[(z, j)].powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0, f64::max)
    }

    /// `Q(s,a) = Σ_{s⁺} r(s⁺) (φ(s,a,s⁺)ᵀw + b(s,a,s⁺))`, laid out `s·nA + a`.
    pub fn q_values(&self, w: &[f64], reward: &[f64]) -> Vec<f64> {
        let ns = self.n_states;
        let m = self.measure(w);
        (0..ns * self.n_actions)
            .map(|sa| (0..ns).map(|sp| m[sa * ns + sp] * reward[sp]).sum())
            .collect()
    }

    /// The greedy policy on `Q` for weights `w` and a reward.
    pub fn greedy_policy(&self, w: &[f64], reward: &[f64]) -> Policy {
        Policy::greedy(&self.q_values(w, reward), self.n_states, self.n_actions)
    }
}
