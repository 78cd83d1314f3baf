//! The simulated plants: the gridworld (walls, slip, a position sensor), and in the submodules
//! the continuous [`pointmass`] and [`pendulum`] with the [`bins`] their sensors map to cells.
//!
//! They are `no_std` (walls are borrowed, the noise is a seeded ChaCha8 stream), so the QEMU
//! binary drives the same plants as the host tests and the host's data collection.

pub mod bins;
pub mod pendulum;
pub mod pointmass;

use crate::hal::{Actuator, Sensor};
use crate::MOVES;
use psm_core::Artifact;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A standard normal sample (Box–Muller) from `rng`.
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(core::f64::consts::TAU * u2)
}

/// A robot on a grid: with probability `slip` an action is replaced by a uniformly random one;
/// a move into a wall or off the grid leaves it in place.
#[derive(Clone, Debug)]
pub struct GridPlant<'w> {
    width: usize,
    height: usize,
    walls: &'w [bool],
    slip: f64,
    position: (usize, usize),
    rng: ChaCha8Rng,
}

impl<'w> GridPlant<'w> {
    /// A plant over a row-major wall grid (`true` = wall), starting at `start`, with its own
    /// seeded noise. Cells beyond the end of `walls` count as walls.
    pub fn new(
        width: usize,
        height: usize,
        walls: &'w [bool],
        slip: f64,
        start: (usize, usize),
        seed: u64,
    ) -> Self {
        GridPlant {
            width,
            height,
            walls,
            slip,
            position: start,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// A slip-free plant over the map of `artifact`'s own cell table, starting in its cell 0:
    /// `walls` (at least width × height long, else `None`) is filled with that map's walls.
    pub fn of_artifact(artifact: &Artifact<'_>, walls: &'w mut [bool], seed: u64) -> Option<Self> {
        let parts = artifact.parts();
        let (width, height) = (usize::from(parts.width), usize::from(parts.height));
        let walls = walls.get_mut(..width * height)?;
        walls.fill(true);
        for s in 0..artifact.n_states() {
            if let Some((r, c)) = artifact.cell(s) {
                if let Some(w) = walls.get_mut(usize::from(r) * width + usize::from(c)) {
                    *w = false;
                }
            }
        }
        let home = artifact.cell(0).unwrap_or((0, 0));
        let start = (usize::from(home.0), usize::from(home.1));
        Some(GridPlant::new(width, height, walls, 0.0, start, seed))
    }

    /// Moves the robot to `position` (the start of an episode).
    pub fn reset(&mut self, position: (usize, usize)) {
        self.position = position;
    }

    /// The sensor reading: the robot's `(row, col)`.
    pub fn sense(&self) -> (u16, u16) {
        (self.position.0 as u16, self.position.1 as u16)
    }

    fn free(&self, row: i32, col: i32) -> bool {
        row >= 0
            && col >= 0
            && (row as usize) < self.height
            && (col as usize) < self.width
            && self.walls.get(row as usize * self.width + col as usize) == Some(&false)
    }

    /// Applies `action` for one tick (an out-of-range action is treated as stay).
    pub fn apply(&mut self, action: usize) {
        let mut action = if action < MOVES.len() { action } else { 0 };
        if self.slip > 0.0 && self.rng.random::<f64>() < self.slip {
            action = self.rng.random_range(0..MOVES.len());
        }
        let (dr, dc) = MOVES.get(action).copied().unwrap_or((0, 0));
        let (row, col) = (self.position.0 as i32 + dr, self.position.1 as i32 + dc);
        if self.free(row, col) {
            self.position = (row as usize, col as usize);
        }
    }
}

impl Sensor for GridPlant<'_> {
    fn cell(&mut self) -> Option<(u16, u16)> {
        Some(self.sense())
    }
}

impl Actuator for GridPlant<'_> {
    fn apply(&mut self, action: usize) {
        GridPlant::apply(self, action);
    }
}
