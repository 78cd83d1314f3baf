//! The Bellman-flow affine set (`docs/DESIGN.md` §1): visitations `d^π` of all policies satisfy
//! `(E - γP)ᵀ d = (1-γ) μ`, an affine set `d = N w + b` that does not depend on the policy, and every
//! `d ≥ 0` in it is the visitation of `π(a|s) ∝ d(s,a)`.
//!
//! Rows are `(s, a)` pairs laid out `s * nA + a`; `E[(s,a), s'] = 1[s = s']`.
//!
//! Test code: the theorem check is compiled only with the tests (`#[cfg(test)]` in
//! [`crate::learn`]); no learner depends on it.

use std::fmt;

use faer::linalg::solvers::{PartialPivLu, Solve};
use faer::Mat;

use crate::eval::oracle::resolvent;
use crate::world::model::{Policy, TabularModel};

/// Why a [`FlowAffineSet`] could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum AffineError {
    /// The discount is not a finite number in `[0, 1)`.
    InvalidGamma(f64),
    /// The model has no states or no actions.
    EmptyModel,
    /// The singular value decomposition did not converge.
    Svd,
    /// The numerical null-space dimension of `(E - γP)ᵀ` differs from `nS (nA - 1)`.
    RankMismatch {
        /// `nS (nA - 1)`.
        expected: usize,
        /// The dimension found.
        found: usize,
    },
}

impl fmt::Display for AffineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AffineError::InvalidGamma(g) => write!(f, "discount must be in [0, 1), got {g}"),
            AffineError::EmptyModel => write!(f, "the model has no states or no actions"),
            AffineError::Svd => write!(f, "the SVD of the flow matrix did not converge"),
            AffineError::RankMismatch { expected, found } => write!(
                f,
                "null space of the flow constraints has dimension {found}, expected nS(nA-1) = {expected}"
            ),
        }
    }
}

impl std::error::Error for AffineError {}

/// The state-action visitation `d^π(s,a) = (1-γ) Σ_t γ^t Pr(s_t = s, a_t = a)` with `s_0 ~ μ`, by a
/// linear solve; it sums to `Σ μ`.
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn visitation(model: &TabularModel, policy: &Policy, mu: &[f64], gamma: f64) -> Vec<f64> {
    assert_eq!(mu.len(), model.n_states, "mu length");
    let (_, lu) = resolvent(model, policy, gamma);
    let mut rhs = Mat::from_fn(model.n_states, 1, |s, _| (1.0 - gamma) * mu[s]);
    lu.solve_transpose_in_place(&mut rhs);
    spread(policy, |s| rhs[(s, 0)])
}

/// `d(s,a) = ν(s) π(a|s)`.
fn spread(policy: &Policy, nu: impl Fn(usize) -> f64) -> Vec<f64> {
    let na = policy.n_actions;
    (0..policy.n_states * na)
        .map(|row| nu(row / na) * policy.probs[row])
        .collect()
}

/// State-action successor measures of the given rows `(s * nA + a)`: for each, the vector over
/// `(s+, a+)` of `(1-γ) Σ_t γ^t Pr(s_{t+1} = s+, a_{t+1} = a+ | s_0 = s, a_0 = a)`, i.e. the
/// [`visitation`] with `μ = P(·|s,a)`. Summing over `a+` gives
/// [`crate::eval::oracle::successor_measure`].
///
/// # Panics
/// If dimensions mismatch, a row is out of range or `γ ∉ [0, 1)`.
pub fn state_action_successor_rows(
    model: &TabularModel,
    policy: &Policy,
    gamma: f64,
    rows: &[usize],
) -> Vec<Vec<f64>> {
    let ns = model.n_states;
    let (_, lu) = resolvent(model, policy, gamma);
    let mut rhs = Mat::from_fn(ns, rows.len(), |s2, j| {
        (1.0 - gamma) * model.p[rows[j] * ns + s2]
    });
    lu.solve_transpose_in_place(&mut rhs);
    (0..rows.len())
        .map(|j| spread(policy, |s| rhs[(s, j)]))
        .collect()
}

/// The affine set `{d : (E - γP)ᵀ d = (1-γ) μ}` of a model: an orthonormal basis of the null space of
/// `(E - γP)ᵀ` plus particular solutions for any `μ`.
#[derive(Debug, Clone)]
pub struct FlowAffineSet {
    /// Number of state-action rows, `nS · nA`.
    pub n_rows: usize,
    /// Dimension of the null space, `nS (nA - 1)`.
    pub dim: usize,
    /// Orthonormal basis of `null((E - γP)ᵀ)`, `(nS · nA) × dim`.
    pub basis: Mat<f64>,
    n_states: usize,
    n_actions: usize,
    gamma: f64,
    /// `E - γP`, `(nS · nA) × nS`.
    flow: Mat<f64>,
    /// Orthonormal basis of `range(E - γP)`, the orthogonal complement of `basis`.
    range: Mat<f64>,
    /// LU of `I - γ P^unif` for particular solutions.
    uniform_lu: PartialPivLu<f64>,
    /// Smallest nonzero singular value of `E - γP`.
    sigma_min: f64,
}

impl FlowAffineSet {
    /// Builds the set from the full SVD of `E - γP`; fails unless the numerical null space of
    /// `(E - γP)ᵀ` has dimension `nS (nA - 1)`.
    pub fn new(model: &TabularModel, gamma: f64) -> Result<FlowAffineSet, AffineError> {
        if !gamma.is_finite() || !(0.0..1.0).contains(&gamma) {
            return Err(AffineError::InvalidGamma(gamma));
        }
        let (ns, na) = (model.n_states, model.n_actions);
        if ns == 0 || na == 0 {
            return Err(AffineError::EmptyModel);
        }
        let n_rows = ns * na;
        let flow = Mat::from_fn(n_rows, ns, |row, s2| {
            let e = if row / na == s2 { 1.0 } else { 0.0 };
            e - gamma * model.p[row * ns + s2]
        });
        let svd = flow.svd().map_err(|_| AffineError::Svd)?;
        let sv = svd.S().column_vector();
        let s_max = (0..ns).map(|i| sv[i]).fold(0.0, f64::max);
        let tol = n_rows as f64 * f64::EPSILON * s_max;
        let rank = (0..ns).filter(|&i| sv[i] > tol).count();
        let expected = n_rows - ns;
        let found = n_rows - rank;
        if found != expected {
            return Err(AffineError::RankMismatch { expected, found });
        }
        let sigma_min = (0..ns).map(|i| sv[i]).fold(f64::INFINITY, f64::min);
        let u = svd.U();
        let range = Mat::from_fn(n_rows, ns, |i, j| u[(i, j)]);
        let basis = Mat::from_fn(n_rows, expected, |i, j| u[(i, ns + j)]);
        let (_, uniform_lu) = resolvent(model, &Policy::uniform(ns, na), gamma);
        Ok(FlowAffineSet {
            n_rows,
            dim: expected,
            basis,
            n_states: ns,
            n_actions: na,
            gamma,
            flow,
            range,
            uniform_lu,
            sigma_min,
        })
    }

    /// The smallest singular value of `E - γP` (how well-conditioned the flow constraints are).
    pub fn sigma_min(&self) -> f64 {
        self.sigma_min
    }

    /// A particular solution of `(E - γP)ᵀ d = (1-γ) μ`: the uniform policy's visitation from `μ`.
    ///
    /// # Panics
    /// If `mu.len() != nS`.
    pub fn particular(&self, mu: &[f64]) -> Vec<f64> {
        assert_eq!(mu.len(), self.n_states, "mu length");
        let mut rhs = Mat::from_fn(self.n_states, 1, |s, _| (1.0 - self.gamma) * mu[s]);
        self.uniform_lu.solve_transpose_in_place(&mut rhs);
        let inv = 1.0 / self.n_actions as f64;
        (0..self.n_rows)
            .map(|row| rhs[(row / self.n_actions, 0)] * inv)
            .collect()
    }

    /// `‖(E - γP)ᵀ d - (1-γ) μ‖_∞`, the violation of the flow constraints.
    ///
    /// # Panics
    /// If `d.len() != nS·nA` or `mu.len() != nS`.
    pub fn flow_residual(&self, d: &[f64], mu: &[f64]) -> f64 {
        assert_eq!(d.len(), self.n_rows, "d length");
        assert_eq!(mu.len(), self.n_states, "mu length");
        (0..self.n_states)
            .map(|s2| {
                let lhs: f64 = (0..self.n_rows)
                    .map(|row| self.flow[(row, s2)] * d[row])
                    .sum();
                (lhs - (1.0 - self.gamma) * mu[s2]).abs()
            })
            .fold(0.0, f64::max)
    }

    /// Distance of `d` from the affine set: the max of the Euclidean norm of the component of
    /// `d - particular(μ)` orthogonal to [`basis`](Self::basis) and of [`flow_residual`](Self::flow_residual).
    ///
    /// # Panics
    /// If `d.len() != nS·nA` or `mu.len() != nS`.
    pub fn residual(&self, d: &[f64], mu: &[f64]) -> f64 {
        let b = self.particular(mu);
        let x: Vec<f64> = d.iter().zip(&b).map(|(di, bi)| di - bi).collect();
        // Component in range(E - γP) = null((E - γP)ᵀ)^⊥; its norm is ‖rangeᵀ x‖₂.
        let ortho = (0..self.n_states)
            .map(|j| {
                let c: f64 = (0..self.n_rows).map(|i| self.range[(i, j)] * x[i]).sum();
                c * c
            })
            .sum::<f64>()
            .sqrt();
        ortho.max(self.flow_residual(d, mu))
    }

    /// The policy `π(a|s) ∝ d(s,a)` (negative entries clamped to 0; uniform where a state's row sums
    /// to 0).
    ///
    /// # Panics
    /// If `d.len() != nS·nA`.
    pub fn policy_of(&self, d: &[f64]) -> Policy {
        assert_eq!(d.len(), self.n_rows, "d length");
        let na = self.n_actions;
        let mut probs: Vec<f64> = d.iter().map(|&x| x.max(0.0)).collect();
        for row in probs.chunks_exact_mut(na) {
            let sum: f64 = row.iter().sum();
            if sum > 0.0 {
                row.iter_mut().for_each(|x| *x /= sum);
            } else {
                row.iter_mut().for_each(|x| *x = 1.0 / na as f64);
            }
        }
        Policy {
            n_states: self.n_states,
            n_actions: na,
            probs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::oracle::successor_measure;
    use crate::world::{GridMap, GridWorld, N_ACTIONS};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const GAMMA: f64 = 0.95;

    fn fourrooms() -> TabularModel {
        GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.2)
            .unwrap()
            .model()
    }

    /// Half deterministic (uniform random actions), half Dirichlet(1) stochastic.
    fn random_policies(rng: &mut ChaCha8Rng, n: usize, ns: usize) -> Vec<Policy> {
        (0..n)
            .map(|i| {
                if i % 2 == 0 {
                    let actions: Vec<usize> =
                        (0..ns).map(|_| rng.random_range(0..N_ACTIONS)).collect();
                    Policy::deterministic(&actions, N_ACTIONS)
                } else {
                    let mut probs = vec![0.0; ns * N_ACTIONS];
                    for row in probs.chunks_exact_mut(N_ACTIONS) {
                        row.iter_mut()
                            .for_each(|x| *x = -(1.0 - rng.random::<f64>()).ln());
                        let sum: f64 = row.iter().sum();
                        row.iter_mut().for_each(|x| *x /= sum);
                    }
                    Policy {
                        n_states: ns,
                        n_actions: N_ACTIONS,
                        probs,
                    }
                }
            })
            .collect()
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        let u1 = 1.0 - rng.random::<f64>();
        let u2 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    #[test]
    fn basis_dimension_and_orthonormality() {
        let m = fourrooms();
        let set = FlowAffineSet::new(&m, GAMMA).unwrap();
        assert_eq!((set.n_rows, set.dim), (340, 272));
        assert_eq!((set.basis.nrows(), set.basis.ncols()), (340, 272));
        // NᵀN = I and (E - γP)ᵀ N = 0.
        let mut worst_orth: f64 = 0.0;
        for i in 0..set.dim {
            for j in i..set.dim {
                let dot: f64 = (0..340)
                    .map(|r| set.basis[(r, i)] * set.basis[(r, j)])
                    .sum();
                let target = if i == j { 1.0 } else { 0.0 };
                worst_orth = worst_orth.max((dot - target).abs());
            }
        }
        assert!(worst_orth < 1e-12, "{worst_orth}");
        let mut worst_null: f64 = 0.0;
        for j in 0..set.dim {
            for s2 in 0..68 {
                let v: f64 = (0..340)
                    .map(|r| set.flow[(r, s2)] * set.basis[(r, j)])
                    .sum();
                worst_null = worst_null.max(v.abs());
            }
        }
        assert!(worst_null < 1e-12, "{worst_null}");
        assert!(set.sigma_min() > 0.01, "sigma_min {}", set.sigma_min());
        assert!(matches!(
            FlowAffineSet::new(&m, 1.0),
            Err(AffineError::InvalidGamma(_))
        ));
    }

    /// The theorem check, part 1 and 2: every policy's visitation and every state-action successor
    /// row lie in the policy-independent affine set.
    #[test]
    fn visitations_and_successor_rows_lie_in_affine_set() {
        let m = fourrooms();
        let (ns, na) = (m.n_states, m.n_actions);
        let set = FlowAffineSet::new(&m, GAMMA).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let policies = random_policies(&mut rng, 100, ns);
        let mu_uniform = vec![1.0 / ns as f64; ns];
        let (mut worst_vis, mut worst_row, mut worst_sum) = (0.0f64, 0.0f64, 0.0f64);
        for pi in &policies {
            let d = visitation(&m, pi, &mu_uniform, GAMMA);
            assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            worst_vis = worst_vis.max(set.residual(&d, &mu_uniform));

            let rows: Vec<usize> = (0..20).map(|_| rng.random_range(0..ns * na)).collect();
            let sm = successor_measure(&m, pi, GAMMA);
            for (row, sa) in rows
                .iter()
                .zip(state_action_successor_rows(&m, pi, GAMMA, &rows))
            {
                let mu = &m.p[row * ns..(row + 1) * ns];
                worst_row = worst_row.max(set.residual(&sa, mu));
                for s_plus in 0..ns {
                    let summed: f64 = sa[s_plus * na..(s_plus + 1) * na].iter().sum();
                    worst_sum = worst_sum.max((summed - sm[row * ns + s_plus]).abs());
                }
            }
        }
        eprintln!(
            "affine check: visitation residual {worst_vis:.3e}, successor-row residual \
             {worst_row:.3e}, sum-over-a+ error {worst_sum:.3e}"
        );
        assert!(worst_vis <= 1e-9, "{worst_vis}");
        assert!(worst_row <= 1e-9, "{worst_row}");
        assert!(worst_sum <= 1e-10, "{worst_sum}");
    }

    /// The theorem check, part 3: a random nonnegative point of the polytope is the visitation of
    /// the policy it induces; a perturbed point is detected.
    #[test]
    fn polytope_points_are_visitations() {
        let m = fourrooms();
        let ns = m.n_states;
        let set = FlowAffineSet::new(&m, GAMMA).unwrap();
        let mu = vec![1.0 / ns as f64; ns];
        let b = set.particular(&mu);
        let b_min = b.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(b_min > 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut worst_fix, mut worst_res, mut min_entry) = (0.0f64, 0.0f64, f64::INFINITY);
        let mut detected = f64::INFINITY;
        for trial in 0..20 {
            let x: Vec<f64> = (0..set.dim).map(|_| gaussian(&mut rng)).collect();
            let dir: Vec<f64> = (0..set.n_rows)
                .map(|i| (0..set.dim).map(|j| set.basis[(i, j)] * x[j]).sum())
                .collect();
            let t_max = dir
                .iter()
                .zip(&b)
                .filter(|(v, _)| **v < 0.0)
                .map(|(v, bi)| bi / -v)
                .fold(f64::INFINITY, f64::min);
            assert!(t_max.is_finite() && t_max > 0.0);
            let t = 0.5 * t_max;
            let d: Vec<f64> = b.iter().zip(&dir).map(|(bi, v)| bi + t * v).collect();
            min_entry = min_entry.min(d.iter().copied().fold(f64::INFINITY, f64::min));
            worst_res = worst_res.max(set.residual(&d, &mu));
            let pi = set.policy_of(&d);
            let back = visitation(&m, &pi, &mu, GAMMA);
            let err = back
                .iter()
                .zip(&d)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            worst_fix = worst_fix.max(err);

            let mut bad = d.clone();
            bad[(trial * 37) % set.n_rows] += 1e-3;
            detected = detected.min(set.residual(&bad, &mu));
        }
        eprintln!(
            "polytope check: residual {worst_res:.3e}, |visitation(policy_of(d)) - d| {worst_fix:.3e}, \
             min entry {min_entry:.3e}, perturbed residual >= {detected:.3e}"
        );
        assert!(min_entry > 0.0);
        assert!(worst_res <= 1e-9, "{worst_res}");
        assert!(worst_fix <= 1e-9, "{worst_fix}");
        assert!(detected > 1e-6, "{detected}");
    }

    #[test]
    fn policy_of_normalizes_and_handles_zero_rows() {
        let m = GridWorld::new(GridMap::parse("pair", "..").unwrap(), 0.0)
            .unwrap()
            .model();
        let set = FlowAffineSet::new(&m, 0.5).unwrap();
        assert_eq!(set.dim, 8);
        let d = [1.0, 3.0, 0.0, 0.0, -1e-18, 0.0, 0.0, 0.0, 0.0, 0.0];
        let pi = set.policy_of(&d);
        assert_eq!(pi.probs[..5], [0.25, 0.75, 0.0, 0.0, 0.0]);
        assert_eq!(pi.probs[5..], [0.2; 5]);
        // Visitation of "always right" from state 0 with γ = 0.5: ν = (0.5, 0.5).
        let right = Policy::deterministic(&[4, 4], N_ACTIONS);
        let v = visitation(&m, &right, &[1.0, 0.0], 0.5);
        assert!((v[4] - 0.5).abs() < 1e-15 && (v[9] - 0.5).abs() < 1e-15);
        assert!(set.residual(&v, &[1.0, 0.0]) < 1e-14);
    }
}
