//! Tasks of the continuous plants: rewards on regions of the continuous state space, their
//! projection to cells for the device, and how success is judged.
//!
//! A state's reward is the sum of the values of the regions containing it. The projection of
//! a reward to a cell is its mean over a regular grid of sample points in the cell, so a cell
//! half inside a goal region gets half its reward. Reach tasks succeed when the plant enters a
//! goal region (positive reward) before any hazard region (negative reward); hold tasks
//! succeed when the plant is in a goal region at every one of the last `hold` ticks.

use crate::world::{ContinuousEnv, PendulumEnv, PointMassEnv};
use firmware_sim::sim::plant::pendulum::wrap_angle;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::f64::consts::PI;

/// Episode length of the point-mass tasks, in ticks (6 s at the default 0.1 s tick).
pub const POINTMASS_HORIZON: usize = 60;

/// Episode length of the pendulum tasks, in ticks (15 s).
pub const PENDULUM_HORIZON: usize = 150;

/// Ticks at the end of a pendulum episode that must all be in the goal region.
pub const PENDULUM_HOLD: usize = 30;

/// A region of the state space, in the environment's [`ContinuousEnv::coords`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "shape")]
pub enum Region {
    /// The box `lo ≤ c < hi` (point mass: a rectangle of positions, any velocity).
    Rect {
        /// Lower corner.
        lo: [f64; 2],
        /// Upper corner.
        hi: [f64; 2],
    },
    /// Angles within `half_width` of `center` (wrapping), with speed at most `max_speed`.
    Arc {
        /// Centre angle.
        center: f64,
        /// Half width of the band, in rad.
        half_width: f64,
        /// Largest angular speed inside the region.
        max_speed: f64,
    },
}

impl Region {
    /// Whether the coordinates `c` lie in the region.
    pub fn contains(&self, c: [f64; 2]) -> bool {
        match *self {
            Region::Rect { lo, hi } => (0..2).all(|i| c[i] >= lo[i] && c[i] < hi[i]),
            Region::Arc {
                center,
                half_width,
                max_speed,
            } => wrap_angle(c[0] - center).abs() <= half_width && c[1].abs() <= max_speed,
        }
    }
}

/// What kind of task it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContinuousKind {
    /// Reach a region (point mass).
    Reach,
    /// Reach a region while avoiding hazard regions (point mass).
    ReachAvoid,
    /// Swing up and hold upright (pendulum).
    SwingUp,
    /// Hold at a target angle (pendulum).
    HoldAngle,
}

impl ContinuousKind {
    /// Every kind, in report order.
    pub const ALL: [ContinuousKind; 4] = [
        ContinuousKind::Reach,
        ContinuousKind::ReachAvoid,
        ContinuousKind::SwingUp,
        ContinuousKind::HoldAngle,
    ];

    /// The report name.
    pub fn name(self) -> &'static str {
        match self {
            ContinuousKind::Reach => "reach",
            ContinuousKind::ReachAvoid => "reach_avoid",
            ContinuousKind::SwingUp => "swing_up",
            ContinuousKind::HoldAngle => "hold_angle",
        }
    }
}

/// A task on a continuous plant.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContinuousTask {
    /// The kind.
    pub kind: ContinuousKind,
    /// `(region, value)`: a state's reward is the sum of the values of the regions holding it.
    pub rewards: Vec<(Region, f64)>,
    /// Episode length in ticks.
    pub horizon: usize,
    /// 0 for a reach task; otherwise the final ticks that must all be in a goal region.
    pub hold: usize,
}

impl ContinuousTask {
    /// The reward of a state with coordinates `c`.
    pub fn reward(&self, c: [f64; 2]) -> f64 {
        self.rewards
            .iter()
            .filter(|(r, _)| r.contains(c))
            .map(|(_, v)| v)
            .sum()
    }

    /// Whether `c` lies in a goal region (one of positive value).
    pub fn in_goal(&self, c: [f64; 2]) -> bool {
        self.rewards.iter().any(|(r, v)| *v > 0.0 && r.contains(c))
    }

    /// Whether `c` lies in a hazard region (one of negative value).
    pub fn in_hazard(&self, c: [f64; 2]) -> bool {
        self.rewards.iter().any(|(r, v)| *v < 0.0 && r.contains(c))
    }

    /// The reward projected to each cell of `env`: its mean over a grid of sample points.
    pub fn cell_reward<E: ContinuousEnv>(&self, env: &E) -> Vec<f64> {
        let dims = env.dims();
        // About a hundred sample points per cell.
        let per_axis = (100f64.powf(1.0 / dims as f64)).floor().max(1.0) as usize;
        let n = per_axis.pow(dims as u32);
        (0..env.n_cells())
            .map(|cell| {
                (0..n)
                    .map(|k| {
                        let t: Vec<f64> = (0..dims)
                            .map(|d| {
                                let i = k / per_axis.pow(d as u32) % per_axis;
                                (i as f64 + 0.5) / per_axis as f64
                            })
                            .collect();
                        self.reward(E::coords(&env.state_in(cell, &t)))
                    })
                    .sum::<f64>()
                    / n as f64
            })
            .collect()
    }
}

/// The nonzero entries of a cell reward, as the device receives them.
pub fn device_reward(cell_reward: &[f64]) -> Vec<(u16, f32)> {
    cell_reward
        .iter()
        .enumerate()
        .filter(|e| *e.1 != 0.0)
        .map(|(s, &r)| (s as u16, r as f32))
        .collect()
}

/// Point-mass tasks: `reach` goals (one map cell each) and `avoid` goals with two hazard map
/// cells; the same seed gives the same tasks.
pub fn pointmass_tasks(
    env: &PointMassEnv,
    reach: usize,
    avoid: usize,
    seed: u64,
) -> Vec<ContinuousTask> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC0_7A5C);
    let square = |(row, col): (usize, usize)| Region::Rect {
        lo: [col as f64, row as f64],
        hi: [col as f64 + 1.0, row as f64 + 1.0],
    };
    let mut cells = env.map.cells.clone();
    let mut tasks = Vec::new();
    for i in 0..reach + avoid {
        if i % cells.len() == 0 {
            cells.shuffle(&mut rng);
        }
        let goal = cells[i % cells.len()];
        let mut rewards = vec![(square(goal), 1.0)];
        let kind = if i < reach {
            ContinuousKind::Reach
        } else {
            let mut others: Vec<_> = env.map.cells.iter().filter(|&&c| c != goal).collect();
            others.shuffle(&mut rng);
            rewards.extend(others.iter().take(2).map(|&&c| (square(c), -1.0)));
            ContinuousKind::ReachAvoid
        };
        tasks.push(ContinuousTask {
            kind,
            rewards,
            horizon: POINTMASS_HORIZON,
            hold: 0,
        });
    }
    tasks
}

/// Pendulum tasks: `swing_up` copies of swing up and hold upright, and `hold` tasks holding a
/// target angle drawn within the reach of the torque limit around hanging.
pub fn pendulum_tasks(
    env: &PendulumEnv,
    swing_up: usize,
    hold: usize,
    seed: u64,
) -> Vec<ContinuousTask> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9E4D_5EED);
    let p = &env.params;
    // Angles off hanging the largest torque can hold with a margin.
    let reach = (0.8 * p.max_torque / (p.mass * p.gravity * p.length))
        .min(1.0)
        .asin();
    let mut tasks = Vec::new();
    for _ in 0..swing_up {
        tasks.push(ContinuousTask {
            kind: ContinuousKind::SwingUp,
            rewards: vec![(
                Region::Arc {
                    center: 0.0,
                    half_width: 0.35,
                    max_speed: 3.0,
                },
                1.0,
            )],
            horizon: PENDULUM_HORIZON,
            hold: PENDULUM_HOLD,
        });
    }
    for _ in 0..hold {
        let offset = rng.random_range(-reach..reach);
        tasks.push(ContinuousTask {
            kind: ContinuousKind::HoldAngle,
            rewards: vec![(
                Region::Arc {
                    center: wrap_angle(PI + offset),
                    half_width: 0.3,
                    max_speed: 2.0,
                },
                1.0,
            )],
            horizon: PENDULUM_HORIZON,
            hold: PENDULUM_HOLD,
        });
    }
    tasks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_and_projection() {
        let arc = Region::Arc {
            center: PI,
            half_width: 0.3,
            max_speed: 1.0,
        };
        assert!(arc.contains([-PI + 0.1, 0.5]) && arc.contains([PI - 0.2, -1.0]));
        assert!(!arc.contains([0.0, 0.0]) && !arc.contains([PI, 1.5]));
        let env = PointMassEnv::standard();
        let tasks = pointmass_tasks(&env, 3, 2, 0);
        assert_eq!(tasks.len(), 5);
        assert_eq!(tasks[4].kind, ContinuousKind::ReachAvoid);
        // A one-map-cell goal on one-cell-per-map-cell cells projects to exactly that cell.
        let r = tasks[0].cell_reward(&env);
        assert_eq!(r.iter().filter(|&&x| x == 1.0).count(), 1);
        assert_eq!(r.iter().filter(|&&x| x != 0.0).count(), 1);
        let avoid = device_reward(&tasks[4].cell_reward(&env));
        assert_eq!(avoid.len(), 3);
        assert_eq!(avoid.iter().filter(|e| e.1 < 0.0).count(), 2);
        // The upright band covers bin 0 fully and its neighbours in part.
        let pendulum = PendulumEnv::standard();
        let up = pendulum_tasks(&pendulum, 1, 0, 0)[0].cell_reward(&pendulum);
        let top = up.iter().copied().fold(0.0, f64::max);
        assert!(top > 0.5 && top <= 1.0, "{top}");
        let total: f64 = up.iter().sum();
        assert!(total > 2.0 && total < 8.0, "{total}");
    }
}
