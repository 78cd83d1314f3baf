//! The worlds, the first stage of the data flow: text grid maps and the slippery grid world
//! built on them, the dense tabular models and policies every later stage plans with, and the
//! continuous plants (point mass, pendulum) seen through their cells as a [`ContinuousEnv`].
//!
//! Nothing flows in; out flow a world's transitions (to `data`), its exact model (to the oracle
//! and the learners) and, for artifacts, its map.

pub mod continuous;
pub mod grid;
pub mod maps;
pub mod model;
pub mod pendulum;
pub mod pointmass;

pub use continuous::ContinuousEnv;
pub use grid::{GridWorld, WorldError, ACTION_ARROWS, ACTION_NAMES, N_ACTIONS};
pub use maps::{GridMap, MapError, MapErrorKind, BUILTIN_MAPS};
pub use pendulum::PendulumEnv;
pub use pointmass::PointMassEnv;
