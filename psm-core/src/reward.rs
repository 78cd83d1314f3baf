//! Task rewards as they arrive on the device: a sparse list of `(cell, reward)` pairs or a
//! dense per-cell vector, validated before any solve.

use crate::error::RewardError;

/// Most entries a sparse reward may have.
pub const MAX_SPARSE_REWARDS: usize = 64;
/// Largest reward magnitude accepted.
pub const MAX_ABS_REWARD: f32 = 1.0e3;

/// A reward over cells, collected on arriving in a cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reward<'a> {
    /// A few cells with a reward each (goals > 0, hazards < 0); all other cells are 0.
    Sparse(&'a [(u16, f32)]),
    /// One reward per cell.
    Dense(&'a [f32]),
}

fn check_value(r: f32) -> Result<(), RewardError> {
    if !r.is_finite() {
        Err(RewardError::NonFinite)
    } else if r.abs() > MAX_ABS_REWARD {
        Err(RewardError::TooLarge)
    } else {
        Ok(())
    }
}

impl Reward<'_> {
    /// Checks the reward against a world of `n_states` cells: finite values, bounded
    /// magnitude, cells in range, no duplicates, bounded length.
    pub fn validate(&self, n_states: usize) -> Result<(), RewardError> {
        match self {
            Reward::Sparse(entries) => {
                if entries.is_empty() || entries.len() > MAX_SPARSE_REWARDS {
                    return Err(RewardError::BadLength);
                }
                for (i, &(cell, r)) in entries.iter().enumerate() {
                    if cell as usize >= n_states {
                        return Err(RewardError::CellOutOfRange { cell });
                    }
                    check_value(r)?;
                    if entries.iter().take(i).any(|&(c, _)| c == cell) {
                        return Err(RewardError::DuplicateCell { cell });
                    }
                }
                Ok(())
            }
            Reward::Dense(values) => {
                if values.len() != n_states {
                    return Err(RewardError::DenseLength { expected: n_states });
                }
                values.iter().try_for_each(|&r| check_value(r))
            }
        }
    }

    /// Calls `f(cell, reward)` for every cell with a nonzero reward.
    pub fn for_each_nonzero(&self, mut f: impl FnMut(usize, f32)) {
        self.visit(false, &mut f);
    }

    /// Calls `f(cell, weight)` for every cell the greedy policy weighs, and returns the constant
    /// `r̄` taken off the reward for them: a sparse reward's nonzero entries as they are
    /// (`r̄ = 0`), and every cell of a dense reward less its mean `r̄` (but cells at the mean).
    ///
    /// A constant reward is worth the same to every policy (every successor measure has mass 1),
    /// but not to the stored rows, whose masses are off by their rounding: centred, a dense
    /// reward's mean no longer reaches `Q` through those errors. A sparse reward is not centred:
    /// that would weigh every cell, a row read per cell instead of per entry, for rewards whose
    /// few cells carry little constant part.
    pub fn for_each_centred(&self, mut f: impl FnMut(usize, f32)) -> f32 {
        self.visit(true, &mut f)
    }

    /// Calls `f` for the cells with a nonzero weight (a dense reward's less its mean when
    /// `centred`) and returns the constant taken off. Generic: each of the two callers inlines
    /// its own copy, which on the device is smaller than one body behind `dyn FnMut`.
    fn visit(&self, centred: bool, f: &mut impl FnMut(usize, f32)) -> f32 {
        match self {
            Reward::Sparse(entries) => {
                entries
                    .iter()
                    .filter(|(_, r)| *r != 0.0)
                    .for_each(|&(c, r)| f(c as usize, r));
                0.0
            }
            Reward::Dense(values) => {
                let centre = if centred {
                    values.iter().sum::<f32>() / values.len().max(1) as f32
                } else {
                    0.0
                };
                values
                    .iter()
                    .map(|r| r - centre)
                    .enumerate()
                    .filter(|(_, r)| *r != 0.0)
                    .for_each(|(c, r)| f(c, r));
                centre
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_goals_and_hazards() {
        let r = [(3u16, 1.0f32), (5, -1.0), (7, 0.5)];
        assert_eq!(Reward::Sparse(&r).validate(8), Ok(()));
        let mut seen = 0.0;
        Reward::Sparse(&r).for_each_nonzero(|c, v| seen += c as f32 * v);
        assert_eq!(seen, 3.0 - 5.0 + 3.5);
    }

    #[test]
    fn a_dense_reward_is_weighed_less_its_mean_and_a_sparse_one_as_it_is() {
        let dense = [0.5f32, 1.0, 0.0, 2.5];
        // Cell 1 is at the mean: it has no weight and is not visited.
        let mut seen = [9.0f32; 4];
        let centre = Reward::Dense(&dense).for_each_centred(|c, v| seen[c] = v);
        assert_eq!((centre, seen), (1.0, [-0.5, 9.0, -1.0, 1.5]));
        let sparse = [(3u16, 1.0f32), (5, -1.0)];
        let mut terms = [(0u16, 0.0f32); 2];
        let mut n = 0;
        let centre = Reward::Sparse(&sparse).for_each_centred(|c, v| {
            terms[n] = (c as u16, v);
            n += 1;
        });
        assert_eq!((centre, n, terms), (0.0, 2, sparse));
    }

    #[test]
    fn rejects_bad_rewards_with_typed_errors() {
        assert_eq!(
            Reward::Sparse(&[(8, 1.0)]).validate(8),
            Err(RewardError::CellOutOfRange { cell: 8 })
        );
        assert_eq!(
            Reward::Sparse(&[(1, f32::NAN)]).validate(8),
            Err(RewardError::NonFinite)
        );
        assert_eq!(
            Reward::Sparse(&[(1, 1.0), (1, 2.0)]).validate(8),
            Err(RewardError::DuplicateCell { cell: 1 })
        );
        assert_eq!(Reward::Sparse(&[]).validate(8), Err(RewardError::BadLength));
        let many = [(0u16, 1.0f32); MAX_SPARSE_REWARDS + 1];
        assert_eq!(
            Reward::Sparse(&many).validate(100),
            Err(RewardError::BadLength)
        );
        assert_eq!(
            Reward::Dense(&[1.0; 7]).validate(8),
            Err(RewardError::DenseLength { expected: 8 })
        );
        assert_eq!(
            Reward::Dense(&[2.0e3; 8]).validate(8),
            Err(RewardError::TooLarge)
        );
    }
}
