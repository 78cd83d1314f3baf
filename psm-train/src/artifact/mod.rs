//! The artifact, the stage between host and device: [`export`] quantizes a host basis into the
//! int8 artifact psm-core decodes (`docs/DESIGN.md` §4, `docs/ARTIFACT.md`) with the feasible
//! [`anchor`] the device starts from, and [`map`] rebuilds the map an artifact was learned on
//! from the grid size and cell table it carries; [`frontier`] holds the measured bytes
//! against return of each `k` and encoding and picks the best setting for a flash budget.
//!
//! In flows a [`crate::learn::basis::Basis`] with its world's map; out flow the artifact's
//! bytes (to `infer`, the device and `psm` files) and, back from an artifact, its map.

pub mod anchor;
pub mod export;
pub mod frontier;
pub mod map;
