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

    /// Rotates the coordinates by the orthonormal Walsh–Hadamard transform ([`walsh_hadamard`]):
    /// `Φ ← ΦH`, `w ← Hw`. Measures, the span and every reward-weight problem are unchanged, but
    /// each row's weight spreads over its `k` coefficients, so its largest coefficient, and with
    /// it the step of its int8 rounding, shrinks (on the goal bases about 1.6×).
    pub fn spread_rows(&mut self) {
        let mut row = vec![0.0; self.k];
        for m in [&mut self.phi, &mut self.w_codes] {
            for i in 0..m.nrows() {
                row.iter_mut().enumerate().for_each(|(j, x)| *x = m[(i, j)]);
                walsh_hadamard(&mut row);
                row.iter().enumerate().for_each(|(j, &x)| m[(i, j)] = x);
            }
        }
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

/// Applies the orthonormal Walsh–Hadamard transform to `x` in place: one Sylvester block of
/// `2ʲ` entries per binary digit of `x.len()`, the largest first. Each block is symmetric and
/// orthogonal, so the transform is its own inverse.
pub fn walsh_hadamard(x: &mut [f64]) {
    let mut rest = x;
    while !rest.is_empty() {
        let n = 1 << rest.len().ilog2();
        let (block, tail) = rest.split_at_mut(n);
        let mut h = 1;
        while h < n {
            for pair in block.chunks_exact_mut(2 * h) {
                let (lo, hi) = pair.split_at_mut(h);
                for (a, b) in lo.iter_mut().zip(hi) {
                    (*a, *b) = (*a + *b, *a - *b);
                }
            }
            h *= 2;
        }
        let norm = (n as f64).sqrt().recip();
        block.iter_mut().for_each(|v| *v *= norm);
        rest = tail;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::export::{quantize_rows, RowEncoding};
    use crate::data::codebook::Codebook;
    use crate::data::dataset::Dataset;
    use crate::learn::closed_form::{closed_form_basis, ADVANTAGE_WEIGHT};
    use crate::world::grid::GridWorld;
    use crate::world::maps::GridMap;
    use crate::world::model::TabularModel;

    #[test]
    fn walsh_hadamard_is_an_involution_that_flattens_a_spike() {
        for k in [1, 5, 8, 24, 32] {
            let mut spike = vec![0.0; k];
            spike[0] = 1.0;
            walsh_hadamard(&mut spike);
            let block = 1usize << k.ilog2();
            let flat = (block as f64).sqrt().recip();
            assert!(
                spike[..block].iter().all(|&v| (v - flat).abs() < 1e-15),
                "k = {k}"
            );
            assert!(spike[block..].iter().all(|&v| v == 0.0), "k = {k}");
            let x: Vec<f64> = (0..k).map(|i| (i as f64 * 0.7).sin()).collect();
            let mut y = x.clone();
            walsh_hadamard(&mut y);
            let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>();
            assert!((norm(&x) - norm(&y)).abs() < 1e-12, "k = {k}");
            walsh_hadamard(&mut y);
            assert!(
                x.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-12),
                "k = {k}"
            );
        }
    }

    /// Mean `|(Φ̂ − Φ)w(z)|` over rows and codes, with `Φ̂` the artifact's int8 rows.
    fn rounding_error(basis: &Basis) -> f64 {
        let q = quantize_rows(&basis.phi, RowEncoding::F16);
        let k = basis.k;
        let rounded = Mat::from_fn(basis.n_rows(), k, |i, j| {
            f64::from(q.scales[i]) * f64::from(q.q[i * k + j])
        });
        let error = (&rounded - &basis.phi) * basis.w_codes.transpose();
        let n = (error.nrows() * error.ncols()) as f64;
        (0..error.ncols())
            .flat_map(|z| (0..error.nrows()).map(move |i| (i, z)))
            .map(|(i, z)| error[(i, z)].abs())
            .sum::<f64>()
            / n
    }

    #[test]
    fn spreading_keeps_the_measures_and_shrinks_the_int8_rounding() {
        let map = GridMap::builtin("fourrooms").unwrap();
        let dataset = Dataset::enumerate(&GridWorld::new(map, 0.0).unwrap());
        let codebook = Codebook::goals(&dataset, 64, 0.95, 0);
        let model = TabularModel::from_dataset(&dataset);
        let mut basis = closed_form_basis(&model, &codebook, 32, 0.95, ADVANTAGE_WEIGHT).unwrap();
        basis.orthonormalize();
        let k = basis.k;
        let code = |b: &Basis, z: usize| (0..k).map(|j| b.w_codes[(z, j)]).collect::<Vec<_>>();
        let before: Vec<Vec<f64>> = (0..codebook.len())
            .map(|z| basis.measure(&code(&basis, z)))
            .collect();
        let plain = rounding_error(&basis);
        basis.spread_rows();
        for (z, m) in before.iter().enumerate() {
            let after = basis.measure(&code(&basis, z));
            assert!(m.iter().zip(&after).all(|(a, b)| (a - b).abs() < 1e-12));
        }
        let gram = basis.phi.transpose() * &basis.phi;
        for i in 0..k {
            for j in 0..k {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((gram[(i, j)] - want).abs() < 1e-12);
            }
        }
        let spread = rounding_error(&basis);
        assert!(spread < 0.85 * plain, "{spread:.3e} against {plain:.3e}");
    }
}
