//! Generalized policy improvement (Barreto et al. 2017) over PSM's own codebook: the same
//! learned basis and code weights, but instead of solving the reward-weight LP it takes
//! `Q(s,a) = max_z (Φ w(z) + b)(s,a,·) · r`, the best code's value in every `(s, a)`. It answers
//! whether the LP adds anything beyond picking among the codes the basis was fitted to.

use super::psm::{self, Config};
use super::{Setting, ZeroShot};
use crate::learn::basis::Basis;
use faer::Mat;
use std::error::Error;

/// The tuning grid: PSM's, so both spend the same budget on the same basis settings.
pub fn tuning_grid() -> Vec<Config> {
    psm::tuning_grid()
}

/// The learned basis with its code weights (at the learner's precision, no quantization).
#[derive(Clone, Debug)]
pub struct Gpi {
    basis: Basis,
}

/// Learns PSM's basis (the configured codebook and learner); the quantization is not used.
pub fn train(setting: &Setting<'_>, config: &Config) -> Result<Gpi, Box<dyn Error>> {
    Ok(Gpi {
        basis: psm::learn(setting, config)?,
    })
}

impl ZeroShot for Gpi {
    fn q_values(&self, reward: &[f64]) -> Vec<f64> {
        let b = &self.basis;
        let (ns, n_sa, k) = (b.n_states, b.n_states * b.n_actions, b.k);
        // Per (s, a): g = Σ_{s⁺} r(s⁺) φ(s,a,s⁺) and the bias Σ_{s⁺} r(s⁺) b(s,a,s⁺).
        let mut g = Mat::<f64>::zeros(n_sa, k);
        let mut bias = vec![0.0; n_sa];
        for sa in 0..n_sa {
            for (sp, &r) in reward.iter().enumerate() {
                if r == 0.0 {
                    continue;
                }
                let row = sa * ns + sp;
                bias[sa] += r * b.b[row];
                for j in 0..k {
                    g[(sa, j)] += r * b.phi[(row, j)];
                }
            }
        }
        let q_codes = &g * b.w_codes.transpose();
        (0..n_sa)
            .map(|sa| {
                let best = (0..q_codes.ncols())
                    .map(|z| q_codes[(sa, z)])
                    .fold(f64::NEG_INFINITY, f64::max);
                // Without codes GPI has only b, the uniform policy's measure.
                bias[sa] + if best.is_finite() { best } else { 0.0 }
            })
            .collect()
    }

    fn n_actions(&self) -> usize {
        self.basis.n_actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::codebook::CodebookKind;
    use crate::data::dataset::Dataset;
    use crate::eval::tasks::SuiteSize;
    use crate::learn::training::Learner;
    use crate::methods::testing::{suite_scores_of, world};

    #[test]
    fn gpi_over_goal_codes_of_an_exact_basis_solves_single_goals() {
        // A closed-form basis of every goal code at full rank reproduces each code's measure,
        // so on a single-goal task GPI's best code is the optimal policy for it.
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let setting = Setting {
            dataset: &data,
            k: w.n_states(),
            gamma: 0.95,
            seed: 2,
        };
        let config = Config {
            codebook: CodebookKind::Goals,
            learner: Learner::ClosedForm,
            ..Config::default()
        };
        let gpi = train(&setting, &config).unwrap();
        let goals = SuiteSize {
            goals: 10,
            weighted: 0,
            hazards: 0,
        };
        let scores = suite_scores_of(&w, &gpi, 0.95, goals, 4);
        assert!(scores.normalized_return > 0.999, "{scores:?}");
        assert!(scores.success_rate > 0.999, "{scores:?}");
    }

    #[test]
    fn q_is_the_best_codes_value_and_the_bias_without_codes() {
        let w = world("open8");
        let data = Dataset::enumerate(&w);
        let setting = Setting {
            dataset: &data,
            k: 8,
            gamma: 0.95,
            seed: 1,
        };
        let config = Config {
            codes: 12,
            learner: Learner::ClosedForm,
            ..Config::default()
        };
        let gpi = train(&setting, &config).unwrap();
        let ns = w.n_states();
        let mut reward = vec![0.0; ns];
        reward[3] = 1.0;
        reward[20] = -0.5;
        let q = gpi.q_values(&reward);
        let b = &gpi.basis;
        for sa in [0, 7, 100, 5 * ns - 1] {
            let best = (0..b.w_codes.nrows())
                .map(|z| {
                    let wz: Vec<f64> = (0..b.k).map(|j| b.w_codes[(z, j)]).collect();
                    b.q_values(&wz, &reward)[sa]
                })
                .fold(f64::NEG_INFINITY, f64::max);
            assert!((q[sa] - best).abs() < 1e-12, "{sa}: {} vs {best}", q[sa]);
        }
        let empty = Gpi {
            basis: Basis {
                w_codes: Mat::zeros(0, b.k),
                ..b.clone()
            },
        };
        let zero = vec![0.0; b.k];
        assert_eq!(empty.q_values(&reward), b.q_values(&zero, &reward));
    }
}
