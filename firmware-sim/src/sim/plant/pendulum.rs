//! A torque-limited pendulum: angle and angular velocity, a few torque levels, gravity, viscous
//! damping, semi-implicit Euler integration at a fixed step, optional actuation noise, and an
//! angle/velocity sensor with optional noise.
//!
//! The angle `θ ∈ [−π, π)` is measured from upright (`θ = 0`; hanging is `θ = ±π`), so
//! `θ̈ = (g/l) sin θ − c·θ̇ + u/(m l²)`. With the default torque limit below `m g l` the
//! pendulum cannot be lifted directly: it has to be swung up.
//!
//! Action 0 is no torque; actions `1, 2, …` alternate `+u₁, −u₁, +u₂, −u₂` with the levels
//! `u_j = j · max_torque / ⌈(n − 1)/2⌉`, so 3 actions are `{0, +u, −u}` and 5 are
//! `{0, +u/2, −u/2, +u, −u}`.
//!
//! **Cell discretization** ([`PendulumCells`]): `angle_bins` equal angle bins, bin 0 centred on
//! upright, times `velocity_bins` uniform bins over `[−max_speed, max_speed]`; the device's cell
//! is `(row, col) = (velocity bin, angle bin)`.

use super::bins::Bins;
use super::gaussian;
use crate::hal::{Actuator, Sensor};
use core::f64::consts::{PI, TAU};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Physical constants of the pendulum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PendulumParams {
    /// Gravity, in m/s².
    pub gravity: f64,
    /// Length, in m.
    pub length: f64,
    /// Point mass at the end, in kg.
    pub mass: f64,
    /// Viscous damping rate, in 1/s.
    pub damping: f64,
    /// Largest torque, in N·m.
    pub max_torque: f64,
    /// Number of torque actions (3 to 5).
    pub torques: u8,
    /// Speed limit, in rad/s.
    pub max_speed: f64,
    /// Integration step, in s.
    pub dt: f64,
    /// Integration steps per control tick.
    pub substeps: u32,
    /// Standard deviation of the torque noise, as a fraction of `max_torque`, drawn once per tick.
    pub actuation_noise: f64,
}

impl Default for PendulumParams {
    fn default() -> Self {
        PendulumParams {
            gravity: 10.0,
            length: 1.0,
            mass: 1.0,
            damping: 0.1,
            max_torque: 6.0,
            torques: 3,
            max_speed: 8.0,
            dt: 0.01,
            substeps: 10,
            actuation_noise: 0.0,
        }
    }
}

impl PendulumParams {
    /// Number of actions (`torques` clamped to 3..=5).
    pub fn n_actions(&self) -> usize {
        usize::from(self.torques.clamp(3, 5))
    }

    /// The torque of `action` (an out-of-range action is no torque).
    pub fn torque(&self, action: usize) -> f64 {
        if action == 0 || action >= self.n_actions() {
            return 0.0;
        }
        let levels = (self.n_actions() - 1).div_ceil(2) as f64;
        let level = action.div_ceil(2) as f64;
        let sign = if action % 2 == 1 { 1.0 } else { -1.0 };
        sign * level * self.max_torque / levels
    }

    /// Total energy `½ m l² θ̇² + m g l cos θ` (largest at rest upright).
    pub fn energy(&self, state: &PendulumState) -> f64 {
        let inertia = self.mass * self.length * self.length;
        0.5 * inertia * state.velocity * state.velocity
            + self.mass * self.gravity * self.length * libm::cos(state.angle)
    }
}

/// Angle from upright and angular velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PendulumState {
    /// Angle in `[−π, π)`, 0 upright.
    pub angle: f64,
    /// Angular velocity, in rad/s.
    pub velocity: f64,
}

/// `θ` wrapped into `[−π, π)`.
pub fn wrap_angle(theta: f64) -> f64 {
    theta - TAU * libm::floor((theta + PI) / TAU)
}

/// The cell discretization of the pendulum's state space (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PendulumCells {
    /// Angle bins (at least 1), bin 0 centred on upright.
    pub angle_bins: u16,
    /// Velocity bins (at least 1).
    pub velocity_bins: u16,
    /// The velocity range the bins cover, `[−max_speed, max_speed]`.
    pub max_speed: f64,
}

impl Default for PendulumCells {
    fn default() -> Self {
        PendulumCells {
            angle_bins: 20,
            velocity_bins: 9,
            max_speed: 8.0,
        }
    }
}

impl PendulumCells {
    fn angle_width(&self) -> f64 {
        TAU / f64::from(self.angle_bins.max(1))
    }

    /// `(rows, columns)` of the cell grid: velocity bins × angle bins.
    pub fn grid(&self) -> (usize, usize) {
        (
            usize::from(self.velocity_bins.max(1)),
            usize::from(self.angle_bins.max(1)),
        )
    }

    /// The `(velocity bin, angle bin)` of `state`.
    pub fn cell(&self, state: &PendulumState) -> (u16, u16) {
        let n = self.angle_bins.max(1);
        let k = libm::round(wrap_angle(state.angle) / self.angle_width());
        // `k ∈ [−n/2, n/2]`; bin `n/2` (from `θ` just below π) is the same bin as `−n/2`.
        let angle = (k as i32).rem_euclid(i32::from(n)) as u16;
        (
            Bins::symmetric(self.max_speed, self.velocity_bins).index(state.velocity),
            angle,
        )
    }

    /// The state at fractions `t = [t_angle, t_velocity]` (each in `[0, 1)`) across cell
    /// `(row, col)`; `[0.5; 2]` is its centre.
    pub fn state_in(&self, (row, col): (u16, u16), t: [f64; 2]) -> PendulumState {
        PendulumState {
            angle: wrap_angle((f64::from(col) + t[0] - 0.5) * self.angle_width()),
            velocity: Bins::symmetric(self.max_speed, self.velocity_bins).at(row, t[1]),
        }
    }
}

/// The pendulum with its own seeded actuation and sensor noise.
#[derive(Clone, Debug)]
pub struct Pendulum {
    params: PendulumParams,
    cells: PendulumCells,
    sensor_noise: f64,
    state: PendulumState,
    rng: ChaCha8Rng,
}

impl Pendulum {
    /// A pendulum in `start`, sensed without noise.
    pub fn new(
        params: PendulumParams,
        cells: PendulumCells,
        start: PendulumState,
        seed: u64,
    ) -> Self {
        Pendulum {
            params,
            cells,
            sensor_noise: 0.0,
            state: start,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The same plant whose sensor adds Gaussian noise of standard deviation `std` to each of
    /// the angle (rad) and velocity (rad/s) readings.
    pub fn with_sensor_noise(mut self, std: f64) -> Self {
        self.sensor_noise = std;
        self
    }

    /// The physical constants.
    pub fn params(&self) -> &PendulumParams {
        &self.params
    }

    /// The cell discretization the sensor maps to.
    pub fn cells(&self) -> &PendulumCells {
        &self.cells
    }

    /// The true state.
    pub fn state(&self) -> PendulumState {
        self.state
    }

    /// Puts the pendulum in `state` (the start of an episode).
    pub fn reset(&mut self, state: PendulumState) {
        self.state = state;
    }

    /// The cell of the true state.
    pub fn cell(&self) -> (u16, u16) {
        self.cells.cell(&self.state)
    }

    /// A sensor reading mapped to its cell.
    pub fn sense(&mut self) -> (u16, u16) {
        let mut reading = self.state;
        if self.sensor_noise > 0.0 {
            reading.angle += self.sensor_noise * gaussian(&mut self.rng);
            reading.velocity += self.sensor_noise * gaussian(&mut self.rng);
        }
        self.cells.cell(&reading)
    }

    /// Applies `action`'s torque for one control tick.
    pub fn apply(&mut self, action: usize) {
        let p = self.params;
        let mut u = p.torque(action);
        if p.actuation_noise > 0.0 {
            u += p.actuation_noise * p.max_torque * gaussian(&mut self.rng);
        }
        let u = u.clamp(-p.max_torque, p.max_torque);
        let inertia = p.mass * p.length * p.length;
        let s = &mut self.state;
        for _ in 0..p.substeps {
            let accel =
                p.gravity / p.length * libm::sin(s.angle) - p.damping * s.velocity + u / inertia;
            s.velocity = (s.velocity + p.dt * accel).clamp(-p.max_speed, p.max_speed);
            s.angle = wrap_angle(s.angle + p.dt * s.velocity);
        }
    }
}

impl Sensor for Pendulum {
    fn cell(&mut self) -> Option<(u16, u16)> {
        Some(self.sense())
    }
}

impl Actuator for Pendulum {
    fn apply(&mut self, action: usize) {
        Pendulum::apply(self, action);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_damping_or_torque_the_energy_is_nearly_conserved() {
        let params = PendulumParams {
            damping: 0.0,
            max_speed: 100.0,
            ..PendulumParams::default()
        };
        for start in [2.0, 0.3, -3.0] {
            let s0 = PendulumState {
                angle: start,
                velocity: 1.0,
            };
            let mut p = Pendulum::new(params, PendulumCells::default(), s0, 0);
            let e0 = params.energy(&s0);
            let mut worst: f64 = 0.0;
            // 100 s of simulated time.
            for _ in 0..1000 {
                p.apply(0);
                worst = worst.max((params.energy(&p.state()) - e0).abs());
            }
            // Semi-implicit Euler is symplectic: the energy error stays bounded, it does not drift.
            assert!(
                worst < 0.05 * params.mass * params.gravity * params.length,
                "{worst}"
            );
        }
    }

    #[test]
    fn damping_dissipates_and_the_torque_limit_forces_a_swing() {
        let params = PendulumParams::default();
        let hanging = PendulumState {
            angle: -PI,
            velocity: 0.0,
        };
        let mut p = Pendulum::new(params, PendulumCells::default(), hanging, 0);
        p.reset(PendulumState {
            angle: 2.5,
            velocity: 0.0,
        });
        let e0 = params.energy(&p.state());
        for _ in 0..100 {
            p.apply(0);
        }
        assert!(params.energy(&p.state()) < e0 - 0.1);
        // Full torque one way from hanging never gets it above horizontal.
        p.reset(hanging);
        for _ in 0..200 {
            p.apply(1);
            assert!(p.state().angle.abs() > PI / 2.0, "{:?}", p.state());
        }
    }

    #[test]
    fn torque_levels_alternate_in_sign() {
        let three = PendulumParams::default();
        let t: [f64; 3] = core::array::from_fn(|a| three.torque(a));
        assert_eq!(t, [0.0, 6.0, -6.0]);
        let five = PendulumParams {
            torques: 5,
            ..three
        };
        let t: [f64; 6] = core::array::from_fn(|a| five.torque(a));
        assert_eq!(t, [0.0, 3.0, -3.0, 6.0, -6.0, 0.0]);
        assert_eq!(five.n_actions(), 5);
    }

    #[test]
    fn cells_round_trip_and_upright_is_the_centre_of_bin_zero() {
        let cells = PendulumCells::default();
        assert_eq!(cells.grid(), (9, 20));
        assert_eq!(
            cells.cell(&PendulumState {
                angle: 0.0,
                velocity: 0.0
            }),
            (4, 0)
        );
        for row in 0..9 {
            for col in 0..20 {
                for t in [[0.5, 0.5], [0.02, 0.98], [0.98, 0.02]] {
                    let s = cells.state_in((row, col), t);
                    assert_eq!(cells.cell(&s), (row, col), "{s:?}");
                }
            }
        }
        // Hanging from either side is one bin.
        let a = cells.cell(&PendulumState {
            angle: PI - 1e-9,
            velocity: 0.0,
        });
        let b = cells.cell(&PendulumState {
            angle: -PI,
            velocity: 0.0,
        });
        assert_eq!(a, b);
        assert!((wrap_angle(3.0 * PI) + PI).abs() < 1e-12);
    }
}
