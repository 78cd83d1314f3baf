//! A point mass in a maze: 2-D position and velocity, five force actions (none, up, down, left,
//! right), walls from a grid map, linear friction, semi-implicit Euler integration at a fixed
//! step, optional actuation noise, and a position/velocity sensor with optional noise.
//!
//! Coordinates are in map cells: map cell `(row, col)` is the square `x ∈ [col, col + 1)`,
//! `y ∈ [row, row + 1)`, with `y` growing downwards (action "up" pushes towards `y − 1`).
//!
//! **Cell discretization** ([`PointMassCells`]): each map cell is split into `sub × sub`
//! position cells, and each velocity component into `velocity_bins` uniform bins over
//! `[−max_speed, max_speed]`. The device's cell is laid out on a virtual grid: row
//! `⌊y·sub⌋·velocity_bins + bin(v_y)`, column `⌊x·sub⌋·velocity_bins + bin(v_x)`; the cells of the
//! artifact are those whose position lies in a free map cell.

use super::bins::Bins;
use super::gaussian;
use crate::hal::{Actuator, Sensor};
use crate::MOVES;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// How far from a wall a blocked move stops, in cells.
const WALL_GAP: f64 = 1e-6;

/// Physical constants of the point mass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMassParams {
    /// Acceleration of a force action, in cells/s².
    pub force: f64,
    /// Linear friction rate, in 1/s (the velocity decays as `e^{−friction·t}` without force).
    pub friction: f64,
    /// Speed limit per component, in cells/s; `max_speed · dt` must stay below one cell.
    pub max_speed: f64,
    /// Integration step, in s.
    pub dt: f64,
    /// Integration steps per control tick.
    pub substeps: u32,
    /// Standard deviation of the force noise per component, as a fraction of `force`, drawn
    /// once per tick.
    pub actuation_noise: f64,
}

impl Default for PointMassParams {
    fn default() -> Self {
        PointMassParams {
            force: 150.0,
            friction: 30.0,
            max_speed: 8.0,
            dt: 0.01,
            substeps: 10,
            actuation_noise: 0.0,
        }
    }
}

/// Position and velocity of the point mass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PointMassState {
    /// Horizontal position (columns).
    pub x: f64,
    /// Vertical position (rows, downwards).
    pub y: f64,
    /// Horizontal velocity.
    pub vx: f64,
    /// Vertical velocity.
    pub vy: f64,
}

/// The cell discretization of the point mass's state space (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMassCells {
    /// Position cells per map cell along each axis (at least 1).
    pub sub: u16,
    /// Velocity bins per component (at least 1).
    pub velocity_bins: u16,
    /// The velocity range the bins cover, `[−max_speed, max_speed]`.
    pub max_speed: f64,
}

impl Default for PointMassCells {
    fn default() -> Self {
        PointMassCells {
            sub: 1,
            velocity_bins: 1,
            max_speed: 8.0,
        }
    }
}

impl PointMassCells {
    fn stride(&self) -> usize {
        usize::from(self.sub.max(1)) * usize::from(self.velocity_bins.max(1))
    }

    /// `(rows, columns)` of the virtual cell grid of a `width × height` map.
    pub fn grid(&self, width: usize, height: usize) -> (usize, usize) {
        (height * self.stride(), width * self.stride())
    }

    /// The virtual `(row, col)` of `state` (a position off the map is clamped to its edge).
    pub fn cell(&self, state: &PointMassState, width: usize, height: usize) -> (u16, u16) {
        let sub = self.sub.max(1);
        let rows = Bins::new(0.0, height as f64, (height as u16).saturating_mul(sub));
        let cols = Bins::new(0.0, width as f64, (width as u16).saturating_mul(sub));
        let v = Bins::symmetric(self.max_speed, self.velocity_bins);
        let vb = self.velocity_bins.max(1);
        (
            rows.index(state.y)
                .saturating_mul(vb)
                .saturating_add(v.index(state.vy)),
            cols.index(state.x)
                .saturating_mul(vb)
                .saturating_add(v.index(state.vx)),
        )
    }

    /// The map cell `(row, col)` a virtual cell's position lies in.
    pub fn map_cell(&self, (row, col): (u16, u16)) -> (usize, usize) {
        (
            usize::from(row) / self.stride(),
            usize::from(col) / self.stride(),
        )
    }

    /// The state at fractions `t = [tx, ty, tvx, tvy]` (each in `[0, 1)`) across the virtual
    /// cell `(row, col)`; `[0.5; 4]` is its centre.
    pub fn state_in(&self, (row, col): (u16, u16), t: [f64; 4]) -> PointMassState {
        let (sub, vb) = (f64::from(self.sub.max(1)), self.velocity_bins.max(1));
        let v = Bins::symmetric(self.max_speed, self.velocity_bins);
        let [tx, ty, tvx, tvy] = t;
        PointMassState {
            x: (f64::from(col / vb) + tx) / sub,
            y: (f64::from(row / vb) + ty) / sub,
            vx: v.at(col % vb, tvx),
            vy: v.at(row % vb, tvy),
        }
    }
}

/// The point mass on a row-major wall grid (`true` = wall; cells beyond `walls` and off the grid
/// count as walls), with its own seeded actuation and sensor noise.
#[derive(Clone, Debug)]
pub struct PointMass<'w> {
    width: usize,
    height: usize,
    walls: &'w [bool],
    params: PointMassParams,
    cells: PointMassCells,
    sensor_noise: f64,
    state: PointMassState,
    rng: ChaCha8Rng,
}

impl<'w> PointMass<'w> {
    /// A point mass at rest at `start` on a `width × height` wall grid, sensed without noise.
    pub fn new(
        width: usize,
        height: usize,
        walls: &'w [bool],
        params: PointMassParams,
        cells: PointMassCells,
        start: PointMassState,
        seed: u64,
    ) -> Self {
        PointMass {
            width,
            height,
            walls,
            params,
            cells,
            sensor_noise: 0.0,
            state: start,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The same plant whose sensor adds Gaussian noise of standard deviation `std` to each of
    /// the position (cells) and velocity (cells/s) readings.
    pub fn with_sensor_noise(mut self, std: f64) -> Self {
        self.sensor_noise = std;
        self
    }

    /// The cell discretization the sensor maps to.
    pub fn cells(&self) -> &PointMassCells {
        &self.cells
    }

    /// The true state.
    pub fn state(&self) -> PointMassState {
        self.state
    }

    /// Puts the point mass in `state` (the start of an episode).
    pub fn reset(&mut self, state: PointMassState) {
        self.state = state;
    }

    /// Whether the point `(x, y)` lies in a free map cell.
    pub fn is_free(&self, x: f64, y: f64) -> bool {
        if !(x >= 0.0 && y >= 0.0) {
            return false;
        }
        let (col, row) = (libm::floor(x) as usize, libm::floor(y) as usize);
        row < self.height
            && col < self.width
            && self.walls.get(row * self.width + col) == Some(&false)
    }

    /// The virtual cell of the true state.
    pub fn cell(&self) -> (u16, u16) {
        self.cells.cell(&self.state, self.width, self.height)
    }

    /// A sensor reading mapped to its virtual cell, or `None` when the noisy position falls
    /// into a wall or off the map.
    pub fn sense(&mut self) -> Option<(u16, u16)> {
        let mut reading = self.state;
        if self.sensor_noise > 0.0 {
            reading.x += self.sensor_noise * gaussian(&mut self.rng);
            reading.y += self.sensor_noise * gaussian(&mut self.rng);
            reading.vx += self.sensor_noise * gaussian(&mut self.rng);
            reading.vy += self.sensor_noise * gaussian(&mut self.rng);
        }
        self.is_free(reading.x, reading.y)
            .then(|| self.cells.cell(&reading, self.width, self.height))
    }

    /// Applies `action` (an out-of-range one is no force) for one control tick.
    pub fn apply(&mut self, action: usize) {
        let p = self.params;
        let (dy, dx) = MOVES.get(action).copied().unwrap_or((0, 0));
        let (mut ax, mut ay) = (p.force * f64::from(dx), p.force * f64::from(dy));
        if p.actuation_noise > 0.0 {
            ax += p.actuation_noise * p.force * gaussian(&mut self.rng);
            ay += p.actuation_noise * p.force * gaussian(&mut self.rng);
        }
        let limit = p.max_speed.min(0.99 / p.dt);
        for _ in 0..p.substeps {
            let mut s = self.state;
            s.vx = (s.vx + p.dt * (ax - p.friction * s.vx)).clamp(-limit, limit);
            s.vy = (s.vy + p.dt * (ay - p.friction * s.vy)).clamp(-limit, limit);
            let nx = s.x + p.dt * s.vx;
            (s.x, s.vx) = if self.is_free(nx, s.y) {
                (nx, s.vx)
            } else {
                (stop_before_wall(s.x, nx), 0.0)
            };
            let ny = s.y + p.dt * s.vy;
            (s.y, s.vy) = if self.is_free(s.x, ny) {
                (ny, s.vy)
            } else {
                (stop_before_wall(s.y, ny), 0.0)
            };
            self.state = s;
        }
    }
}

/// Where a move along one axis from `from` towards `to` (less than a cell away) stops when
/// the cell it enters is a wall: just inside the current cell.
fn stop_before_wall(from: f64, to: f64) -> f64 {
    if to > from {
        libm::floor(from) + 1.0 - WALL_GAP
    } else {
        libm::floor(from) + WALL_GAP
    }
}

impl Sensor for PointMass<'_> {
    fn cell(&mut self) -> Option<(u16, u16)> {
        self.sense()
    }
}

impl Actuator for PointMass<'_> {
    fn apply(&mut self, action: usize) {
        PointMass::apply(self, action);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// A 4 × 3 map: a wall column in the middle with a gap in the bottom row.
    const W: usize = 4;
    const H: usize = 3;
    #[rustfmt::skip]
    const WALLS: [bool; 12] = [
        false, true, false, false,
        false, true, false, false,
        false, false, false, false,
    ];

    fn plant(params: PointMassParams, cells: PointMassCells, seed: u64) -> PointMass<'static> {
        let start = PointMassState {
            x: 0.5,
            y: 0.5,
            ..Default::default()
        };
        PointMass::new(W, H, &WALLS, params, cells, start, seed)
    }

    #[test]
    fn random_forces_never_carry_the_mass_into_a_wall_or_off_the_map() {
        let params = PointMassParams {
            actuation_noise: 0.5,
            ..PointMassParams::default()
        };
        let mut p = plant(params, PointMassCells::default(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut visited = [false; 12];
        for _ in 0..20_000 {
            // Action repeat, so the mass builds up speed against the walls.
            let a = rng.random_range(0..5);
            for _ in 0..rng.random_range(1..6) {
                p.apply(a);
                let s = p.state();
                assert!(p.is_free(s.x, s.y), "inside a wall at {s:?}");
                visited[libm::floor(s.y) as usize * W + libm::floor(s.x) as usize] = true;
            }
        }
        // It got through the gap to the other side.
        assert!(visited[3] && visited[2]);
        assert!(!visited[1] && !visited[5]);
    }

    #[test]
    fn friction_brings_the_mass_to_rest_and_force_moves_it_the_right_way() {
        let mut p = plant(PointMassParams::default(), PointMassCells::default(), 1);
        p.reset(PointMassState {
            x: 0.5,
            y: 0.5,
            vx: 0.0,
            vy: 0.0,
        });
        for _ in 0..3 {
            p.apply(2);
        }
        let s = p.state();
        assert!(s.y > 1.0 && s.vy > 0.0 && s.x == 0.5, "{s:?}");
        for _ in 0..30 {
            p.apply(0);
        }
        assert!(p.state().vy.abs() < 1e-3);
        // Pushing right at x = 0.5 hits the wall column at x = 1.
        p.reset(PointMassState {
            x: 0.5,
            y: 0.5,
            vx: 0.0,
            vy: 0.0,
        });
        for _ in 0..10 {
            p.apply(4);
        }
        let s = p.state();
        assert!(s.x < 1.0 && s.x > 0.99 && s.vx == 0.0, "{s:?}");
    }

    #[test]
    fn cells_round_trip_through_their_sample_points() {
        let cells = PointMassCells {
            sub: 2,
            velocity_bins: 3,
            max_speed: 6.0,
        };
        let (rows, cols) = cells.grid(W, H);
        assert_eq!((rows, cols), (18, 24));
        for row in 0..rows as u16 {
            for col in 0..cols as u16 {
                for t in [[0.5; 4], [0.01, 0.99, 0.2, 0.8], [0.99, 0.01, 0.99, 0.01]] {
                    let s = cells.state_in((row, col), t);
                    assert_eq!(cells.cell(&s, W, H), (row, col), "{s:?}");
                }
                let (r, c) = cells.map_cell((row, col));
                let s = cells.state_in((row, col), [0.5; 4]);
                assert_eq!(
                    (r, c),
                    (libm::floor(s.y) as usize, libm::floor(s.x) as usize)
                );
            }
        }
        // Speeds beyond the range fall into the outer bins.
        let fast = PointMassState {
            x: 0.1,
            y: 0.1,
            vx: 50.0,
            vy: -50.0,
        };
        assert_eq!(cells.cell(&fast, W, H), (0, 2));
    }

    #[test]
    fn the_noisy_sensor_reads_near_cells_and_reports_walls_as_unusable() {
        let cells = PointMassCells {
            sub: 2,
            ..PointMassCells::default()
        };
        let mut exact = plant(PointMassParams::default(), cells, 0);
        assert_eq!(exact.sense(), Some(exact.cell()));
        let mut noisy = plant(PointMassParams::default(), cells, 0).with_sensor_noise(0.3);
        noisy.reset(PointMassState {
            x: 0.9,
            y: 0.5,
            ..Default::default()
        });
        let readings: [Option<(u16, u16)>; 200] = core::array::from_fn(|_| noisy.sense());
        assert!(readings.iter().any(Option::is_none));
        assert!(readings.contains(&Some(noisy.cell())));
        assert!(readings.iter().flatten().any(|&c| c != noisy.cell()));
    }
}
