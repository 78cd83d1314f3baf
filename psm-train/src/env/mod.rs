//! Environments: text grid maps and the slippery grid world built on them.

pub mod grid;
pub mod maps;

pub use grid::{GridWorld, WorldError, ACTION_ARROWS, ACTION_NAMES, N_ACTIONS};
pub use maps::{GridMap, MapError, MapErrorKind, BUILTIN_MAPS};
