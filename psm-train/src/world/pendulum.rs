//! The pendulum as a [`ContinuousEnv`]: firmware-sim's [`Pendulum`] with its cell
//! discretization ([`PendulumCells`]: angle bins, bin 0 upright, × velocity bins).

use super::continuous::{layout_of, ContinuousEnv};
use crate::world::maps::GridMap;
use firmware_sim::sim::plant::pendulum::{Pendulum, PendulumCells, PendulumParams, PendulumState};
use rand::Rng;
use std::f64::consts::PI;

/// The pendulum with its physics and cells.
#[derive(Clone, Debug)]
pub struct PendulumEnv {
    /// Physical constants.
    pub params: PendulumParams,
    /// The cell discretization.
    pub cells: PendulumCells,
    layout: GridMap,
}

impl PendulumEnv {
    /// The pendulum with `params` and `cells`.
    pub fn new(params: PendulumParams, cells: PendulumCells) -> PendulumEnv {
        let (rows, cols) = cells.grid();
        PendulumEnv {
            params,
            cells,
            layout: layout_of("pendulum", rows, cols, |_, _| true),
        }
    }

    /// The default physics (torque limit 6 N·m against `m g l = 10`, 3 torques) and cells
    /// (20 angle × 9 velocity bins).
    pub fn standard() -> PendulumEnv {
        PendulumEnv::new(PendulumParams::default(), PendulumCells::default())
    }
}

impl ContinuousEnv for PendulumEnv {
    type State = PendulumState;
    type Plant<'a> = Pendulum;

    fn name(&self) -> &str {
        "pendulum"
    }

    fn n_actions(&self) -> usize {
        self.params.n_actions()
    }

    fn layout(&self) -> &GridMap {
        &self.layout
    }

    fn cell(&self, state: &PendulumState) -> Option<usize> {
        let (row, col) = self.cells.cell(state);
        self.layout.state_at(usize::from(row), usize::from(col))
    }

    fn plant(&self, start: PendulumState, seed: u64, sensor_noise: f64) -> Pendulum {
        Pendulum::new(self.params, self.cells, start, seed).with_sensor_noise(sensor_noise)
    }

    fn state_of(plant: &Pendulum) -> PendulumState {
        plant.state()
    }

    fn reset(plant: &mut Pendulum, state: PendulumState) {
        plant.reset(state);
    }

    fn random_state(&self, rng: &mut dyn rand::RngCore) -> PendulumState {
        let v = self.params.max_speed / 3.0;
        PendulumState {
            angle: rng.random_range(-PI..PI),
            velocity: rng.random_range(-v..v),
        }
    }

    fn home(&self) -> PendulumState {
        PendulumState {
            angle: -PI,
            velocity: 0.0,
        }
    }

    fn dims(&self) -> usize {
        2
    }

    fn state_in(&self, cell: usize, t: &[f64]) -> PendulumState {
        let (row, col) = self.layout.cells[cell];
        self.cells.state_in((row as u16, col as u16), [t[0], t[1]])
    }

    fn columns(&self) -> &'static [&'static str] {
        // The grid's row is the velocity bin and its column the angle bin.
        &["velocity", "angle"]
    }

    fn values(state: &PendulumState) -> Vec<f64> {
        vec![state.velocity, state.angle]
    }

    fn coords(state: &PendulumState) -> [f64; 2] {
        [state.angle, state.velocity]
    }

    fn refined(&self, factor: u16) -> PendulumEnv {
        let cells = PendulumCells {
            angle_bins: self.cells.angle_bins * factor,
            velocity_bins: self.cells.velocity_bins * factor + 1 - factor % 2,
            max_speed: self.params.max_speed,
        };
        PendulumEnv::new(self.params, cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_cover_the_state_space_and_map_back() {
        let env = PendulumEnv::standard();
        assert_eq!(env.n_cells(), 20 * 9);
        assert_eq!(env.n_actions(), 3);
        let fine = env.refined(3);
        assert_eq!(fine.n_cells(), 60 * 27);
        for e in [&env, &fine] {
            for cell in 0..e.n_cells() {
                assert_eq!(e.cell(&e.state_in(cell, &[0.5, 0.5])), Some(cell));
                assert_eq!(e.cell(&e.state_in(cell, &[0.02, 0.97])), Some(cell));
            }
        }
        let up = env.cell(&PendulumState::default()).unwrap();
        assert_eq!(env.layout().cells[up], (4, 0));
    }
}
