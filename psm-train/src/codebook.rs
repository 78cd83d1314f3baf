//! The codebook: a code `z` names the deterministic policy `π_z(s) = uniform_action(z, hash(s))`,
//! an independent uniformly random action in every state (DESIGN.md §2).

use crate::model::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finalizer: a fast, well-mixed 64-bit hash.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The action code `code` takes in state `state`, uniform over `0..n_actions`.
pub fn code_action(code: u64, state: usize, n_actions: usize) -> usize {
    let h = mix(code ^ mix(state as u64));
    // Lemire's multiply-shift maps the 64-bit hash to 0..n without modulo bias worth noting.
    ((h as u128 * n_actions as u128) >> 64) as usize
}

/// A set of codes, each naming one deterministic policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Codebook {
    /// The codes.
    pub codes: Vec<u64>,
    /// Number of states the policies act on.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
}

impl Codebook {
    /// Samples `n_codes` codes from a seeded generator.
    pub fn sample(n_codes: usize, n_states: usize, n_actions: usize, seed: u64) -> Codebook {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Codebook {
            codes: (0..n_codes).map(|_| rng.random()).collect(),
            n_states,
            n_actions,
        }
    }

    /// Number of codes.
    pub fn len(&self) -> usize {
        self.codes.len()
    }

    /// Whether the codebook has no code.
    pub fn is_empty(&self) -> bool {
        self.codes.is_empty()
    }

    /// The action of code number `i` in every state.
    pub fn actions(&self, i: usize) -> Vec<usize> {
        (0..self.n_states)
            .map(|s| code_action(self.codes[i], s, self.n_actions))
            .collect()
    }

    /// The deterministic policy of code number `i`.
    pub fn policy(&self, i: usize) -> Policy {
        Policy::deterministic(&self.actions(i), self.n_actions)
    }

    /// Splits off the last `n_held_out` codes, e.g. to test a basis on policies it never saw.
    pub fn split(&self, n_held_out: usize) -> (Codebook, Codebook) {
        let cut = self.codes.len().saturating_sub(n_held_out);
        let part = |codes: &[u64]| Codebook {
            codes: codes.to_vec(),
            n_states: self.n_states,
            n_actions: self.n_actions,
        };
        (part(&self.codes[..cut]), part(&self.codes[cut..]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_are_deterministic_and_uniform() {
        let book = Codebook::sample(400, 50, 5, 7);
        assert_eq!(book.actions(3), book.actions(3));
        let mut counts = [0usize; 5];
        for i in 0..book.len() {
            for a in book.actions(i) {
                counts[a] += 1;
            }
        }
        // 20 000 draws: each action within 5% of 4 000 (about 8 standard deviations).
        for c in counts {
            assert!((3800..=4200).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn different_codes_give_different_policies() {
        let book = Codebook::sample(2, 64, 5, 1);
        let same = book
            .actions(0)
            .iter()
            .zip(book.actions(1))
            .filter(|(a, b)| **a == *b)
            .count();
        assert!(same < 30, "{same} of 64 states agree");
    }
}
