//! Statistics of the evaluation: means with percentile bootstrap confidence intervals and the
//! paired sign-flip permutation test between two methods scored on the same seeds.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Coverage of every interval the evaluation reports.
pub const CONFIDENCE: f64 = 0.95;

/// Bootstrap resamples per interval, unless a run's configuration says otherwise.
pub const RESAMPLES: usize = 2000;

/// Seed of the bootstrap resampling, mixed with the run's seed where a run has one.
pub const BOOTSTRAP_SEED: u64 = 0xB007_5EED;

/// Largest sample for which [`paired_test`] enumerates every sign pattern (2ⁿ of them).
pub const EXACT_PERMUTATION_MAX: usize = 20;

/// A mean with its percentile bootstrap confidence interval: the one interval type of every
/// report, table and chart.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The mean.
    pub mean: f64,
    /// Lower end of the interval.
    pub low: f64,
    /// Upper end of the interval.
    pub high: f64,
}

/// `mean [low, high]` to three decimals, as every table prints an interval.
impl std::fmt::Display for Interval {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Through `pad`, so that a width in the format string (`{:<24}`) applies.
        f.pad(&format!(
            "{:.3} [{:.3}, {:.3}]",
            self.mean, self.low, self.high
        ))
    }
}

impl Interval {
    /// Whether the mean and both ends are finite.
    pub fn is_finite(&self) -> bool {
        self.mean.is_finite() && self.low.is_finite() && self.high.is_finite()
    }
}

/// The mean of `values` and its percentile bootstrap interval of coverage `confidence`, from
/// `resamples` resamples with replacement drawn from `rng` (NaN for no values). The interval is
/// the resampled means' quantiles as they are: for a skewed sample it need not contain the mean.
pub fn bootstrap(
    values: &[f64],
    resamples: usize,
    confidence: f64,
    rng: &mut impl Rng,
) -> Interval {
    let n = values.len();
    if n == 0 {
        return Interval {
            mean: f64::NAN,
            low: f64::NAN,
            high: f64::NAN,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let mut means: Vec<f64> = (0..resamples.max(1))
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        let at = q * (means.len() - 1) as f64;
        let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
        means[lo] + (means[hi] - means[lo]) * (at - lo as f64)
    };
    let tail = (1.0 - confidence) / 2.0;
    Interval {
        mean,
        low: quantile(tail),
        high: quantile(1.0 - tail),
    }
}

/// Two methods compared on the same seeds: the differences `a − b`, their bootstrap interval
/// and a two-sided paired permutation test of "no difference".
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PairedComparison {
    /// Pairs compared.
    pub n: usize,
    /// Mean of `a − b` with its bootstrap interval.
    pub difference: Interval,
    /// Two-sided p-value of the sign-flip test (exact up to [`EXACT_PERMUTATION_MAX`] pairs).
    pub p_value: f64,
    /// Pairs where `a > b`.
    pub wins: usize,
    /// Pairs where `a < b`.
    pub losses: usize,
}

/// Compares `a[i]` with `b[i]` pairwise (same seed `i`): the bootstrap interval of the mean
/// difference and the sign-flip permutation p-value, exact for up to
/// [`EXACT_PERMUTATION_MAX`] pairs and from `resamples` random sign patterns beyond.
///
/// # Panics
/// If `a` and `b` differ in length.
pub fn paired_test(
    a: &[f64],
    b: &[f64],
    resamples: usize,
    confidence: f64,
    rng: &mut impl Rng,
) -> PairedComparison {
    assert_eq!(a.len(), b.len(), "paired samples differ in length");
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len();
    let observed = d.iter().sum::<f64>().abs();
    // Sums within this relative tolerance of the observed one count as "as extreme".
    let tie = 1e-12 * d.iter().map(|x| x.abs()).sum::<f64>();
    let extreme = |signs: &mut dyn FnMut(usize) -> bool| {
        let sum: f64 = (0..n).map(|i| if signs(i) { -d[i] } else { d[i] }).sum();
        sum.abs() >= observed - tie
    };
    let p_value = if n == 0 {
        1.0
    } else if n <= EXACT_PERMUTATION_MAX {
        let patterns = 1u64 << n;
        let hits = (0..patterns)
            .filter(|&bits| extreme(&mut |i| bits >> i & 1 == 1))
            .count();
        hits as f64 / patterns as f64
    } else {
        let draws = resamples.max(1);
        let hits = (0..draws)
            .filter(|_| extreme(&mut |_| rng.random::<bool>()))
            .count();
        (hits + 1) as f64 / (draws + 1) as f64
    };
    PairedComparison {
        n,
        difference: bootstrap(&d, resamples, confidence, rng),
        p_value,
        wins: d.iter().filter(|&&x| x > 0.0).count(),
        losses: d.iter().filter(|&&x| x < 0.0).count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn an_interval_prints_to_three_decimals_and_pads_to_a_width() {
        let i = Interval {
            mean: 0.96321,
            low: 0.9592,
            high: 0.96705,
        };
        assert_eq!(i.to_string(), "0.963 [0.959, 0.967]");
        assert_eq!(format!("{i:<24}|"), "0.963 [0.959, 0.967]    |");
    }

    #[test]
    fn the_bootstrap_interval_brackets_the_mean_and_narrows_with_more_data() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let small: Vec<f64> = (0..10).map(|i| (i % 3) as f64).collect();
        let large: Vec<f64> = (0..1000).map(|i| (i % 3) as f64).collect();
        let a = bootstrap(&small, 2000, 0.95, &mut rng);
        let b = bootstrap(&large, 2000, 0.95, &mut rng);
        assert!((a.mean - 0.9).abs() < 1e-12 && (b.mean - 0.999).abs() < 1e-12);
        assert!(a.low < a.mean && a.mean < a.high);
        // The standard error of the 1000-sample mean is 0.026: the 95% interval is ≈ ±0.05.
        assert!((b.high - b.low - 0.101).abs() < 0.02, "{b:?}");
        assert!(a.high - a.low > 3.0 * (b.high - b.low));
    }

    #[test]
    fn a_narrow_interval_of_a_skewed_sample_can_exclude_its_mean() {
        // Nine small values and one of 1000: a resample's mean is the number of times it drew
        // the large value (0 with probability 0.35) plus small noise, so the middle 5% of the
        // resampled means lies below the sample mean, and the interval is reported as it is.
        let values: Vec<f64> = (0..9)
            .map(|i| 0.1 * i as f64 + 0.013 * (i * i) as f64)
            .chain([1000.0])
            .collect();
        for seed in 0..4 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let e = bootstrap(&values, 2000, 0.05, &mut rng);
            assert!(e.low < e.high && e.high < e.mean, "{e:?}");
        }
    }

    #[test]
    fn the_exact_sign_flip_test_matches_hand_counts() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        // Ten positive differences: only the all-plus and all-minus patterns are as extreme.
        let a = [1.0; 10];
        let b = [0.0; 10];
        let t = paired_test(&a, &b, 1000, 0.95, &mut rng);
        assert_eq!((t.wins, t.losses), (10, 0));
        assert!((t.p_value - 2.0 / 1024.0).abs() < 1e-15);
        // Differences 1, 1, −1 (sum 1): every signed sum is ±1 or ±3, so p = 1.
        let t = paired_test(&[1.0, 1.0, 0.0], &[0.0, 0.0, 1.0], 100, 0.95, &mut rng);
        assert_eq!(t.p_value, 1.0);
        // Differences 3, 1, −1 (sum 3): |±3 ± 1 ± 1| ≥ 3 unless the ones oppose the three,
        // so 6 of the 8 patterns are as extreme.
        let t = paired_test(&[3.0, 1.0, 0.0], &[0.0, 0.0, 1.0], 100, 0.95, &mut rng);
        assert_eq!(t.p_value, 0.75);
        // Differences 3, 1, 1, 1 (sum 6): only the two uniform sign patterns reach 6.
        let t = paired_test(&[3.0, 1.0, 1.0, 1.0], &[0.0; 4], 100, 0.95, &mut rng);
        assert_eq!(t.p_value, 0.125);
    }

    proptest! {
        #[test]
        fn p_values_are_probabilities_and_symmetric(
            d in proptest::collection::vec(-1.0f64..1.0, 1..12)
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let zero = vec![0.0; d.len()];
            let ab = paired_test(&d, &zero, 200, 0.95, &mut rng);
            let ba = paired_test(&zero, &d, 200, 0.95, &mut rng);
            prop_assert!(ab.p_value > 0.0 && ab.p_value <= 1.0);
            prop_assert_eq!(ab.p_value, ba.p_value);
            prop_assert_eq!((ab.wins, ab.losses), (ba.losses, ba.wins));
            // The smallest possible exact p-value is 2/2ⁿ.
            prop_assert!(ab.p_value >= 2.0 / (1u64 << d.len()) as f64 - 1e-15);
        }
    }
}
