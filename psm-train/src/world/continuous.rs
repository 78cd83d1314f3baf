//! The interface of the continuous plants controlled through cells ([`ContinuousEnv`]): the
//! point mass in a maze ([`crate::world::pointmass`]) and the pendulum
//! ([`crate::world::pendulum`]) of `firmware-sim`, as the host sees them.
//!
//! The physics stays continuous (the same `no_std` code the device loop drives); the host and
//! the device only share a cell discretization. Its cells are laid out as the free cells of a
//! virtual [`GridMap`] (the [`ContinuousEnv::layout`]), so the cell index is the state index
//! of datasets, bases and artifacts, and training, export and the device solver run on
//! cell-level data unchanged. The stages follow the data flow:
//! [`crate::data::explore`] (reward-free data) → the methods →
//! [`crate::eval::continuous_tasks`] (rewards on continuous states, projected to cells) →
//! [`crate::eval::continuous_rollout`] (returns in the continuous simulator) against
//! [`crate::eval::continuous_reference`] (value iteration on a fine discretization of the true
//! dynamics); [`crate::eval::continuous_demo`] and [`crate::eval::study::continuous`] put them
//! together.

use crate::world::maps::GridMap;
use firmware_sim::hal::{Actuator, Sensor};
use rand::Rng;
use std::fmt::Debug;

/// A continuous plant with its cell discretization, as the host trains and evaluates on it.
pub trait ContinuousEnv: Sync {
    /// The plant's continuous state.
    type State: Copy + Debug + Send + Sync;
    /// The simulated plant (shared with the device loop).
    type Plant<'a>: Sensor + Actuator
    where
        Self: 'a;

    /// The environment's name (`pointmass`, `pendulum`).
    fn name(&self) -> &str;

    /// Number of actions.
    fn n_actions(&self) -> usize;

    /// The cells as the free cells of a virtual grid: cell `i` is `layout().cells[i]`, the
    /// `(row, col)` the device's sensor reports.
    fn layout(&self) -> &GridMap;

    /// Number of cells.
    fn n_cells(&self) -> usize {
        self.layout().n_states()
    }

    /// The cell of `state`, or `None` if it lies in no cell (inside a wall).
    fn cell(&self, state: &Self::State) -> Option<usize>;

    /// A plant in `start`, with its actuation noise seeded by `seed` and a sensor of noise
    /// standard deviation `sensor_noise`.
    fn plant(&self, start: Self::State, seed: u64, sensor_noise: f64) -> Self::Plant<'_>;

    /// The plant's true state.
    fn state_of(plant: &Self::Plant<'_>) -> Self::State;

    /// Puts the plant in `state`.
    fn reset(plant: &mut Self::Plant<'_>, state: Self::State);

    /// A start state drawn uniformly from the plant's start distribution (point mass: anywhere
    /// in the free space at rest; pendulum: any angle, velocity in a third of the range).
    fn random_state(&self, rng: &mut dyn rand::RngCore) -> Self::State;

    /// The fixed start of an exploration run that does not reset anywhere (point mass: the
    /// first free cell's centre; pendulum: hanging at rest).
    fn home(&self) -> Self::State;

    /// Coordinates per state the cell sampling varies (4 for the point mass, 2 for the pendulum).
    fn dims(&self) -> usize;

    /// The state at fractions `t` (one per [`ContinuousEnv::dims`], each in `[0, 1)`) across
    /// cell `cell`.
    fn state_in(&self, cell: usize, t: &[f64]) -> Self::State;

    /// Names of the state's coordinates, the columns of its logged transitions
    /// ([`crate::data::transitions`]), in the order of the cell grid's axes: a cell spec that
    /// lists them in this order with the plant's bins has the plant's cells.
    fn columns(&self) -> &'static [&'static str];

    /// The state's coordinates in the order of [`ContinuousEnv::columns`].
    fn values(state: &Self::State) -> Vec<f64>;

    /// The two coordinates regions are drawn in (point mass: `x, y`; pendulum: angle, velocity).
    fn coords(state: &Self::State) -> [f64; 2];

    /// The same plant with each axis of its cell discretization `factor` times finer (the
    /// reference's fine grid).
    fn refined(&self, factor: u16) -> Self
    where
        Self: Sized;

    /// A state drawn uniformly within `cell`.
    fn random_in_cell(&self, cell: usize, rng: &mut dyn rand::RngCore) -> Self::State {
        let t: Vec<f64> = (0..self.dims()).map(|_| rng.random::<f64>()).collect();
        self.state_in(cell, &t)
    }
}

/// Free cells of a virtual `rows × cols` grid, row-major, as a [`GridMap`] named `name`.
pub(crate) fn layout_of(
    name: &str,
    rows: usize,
    cols: usize,
    free: impl Fn(usize, usize) -> bool,
) -> GridMap {
    let walls: Vec<bool> = (0..rows * cols)
        .map(|k| !free(k / cols, k % cols))
        .collect();
    let cells = (0..rows * cols)
        .filter(|&k| !walls[k])
        .map(|k| (k / cols, k % cols))
        .collect();
    GridMap {
        name: name.to_string(),
        width: cols,
        height: rows,
        walls,
        cells,
    }
}
