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
        self.visit_nonzero(&mut f);
    }

    /// [`Reward::for_each_nonzero`] through one non-generic body, so the device's flash holds a
    /// single copy of the loop whatever the callers (a call per entry; rewards are short).
    #[inline(never)]
    fn visit_nonzero(&self, f: &mut dyn FnMut(usize, f32)) {
        match self {
            Reward::Sparse(entries) => entries
                .iter()
                .filter(|(_, r)| *r != 0.0)
                .for_each(|&(c, r)| f(c as usize, r)),
            Reward::Dense(values) => values
                .iter()
                .enumerate()
                .filter(|(_, r)| **r != 0.0)
                .for_each(|(c, &r)| f(c, r)),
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
