//! Host side of PSM-embedded: grid worlds, reward-free datasets, the exact oracle, PSM basis
//! learning (TD and closed form), the exact inference reference, the int8 artifact export, the
//! evaluation harness, plots and the `psm` command-line tool.
//!
//! The modules follow the data flow (see `docs/ARCHITECTURE.md`): [`world`] → [`data`] →
//! [`learn`] → [`artifact`] (the artifact psm-core decodes) → [`infer`] (the exact reference;
//! psm-core's solver and firmware-sim's controller, run on the host) → [`eval`] (scoring,
//! harness, demo and study against the oracle), with [`methods`] (PSM and every baseline behind
//! one interface) and [`plot`] (the PNG charts).
//!
//! ```
//! use psm_train::data::dataset::Dataset;
//! use psm_train::world::{GridMap, GridWorld};
//!
//! // A 3 × 3 room with a pillar: 8 free cells, 5 actions, no slip.
//! let map = GridMap::parse("pillar", "...\n.#.\n...\n").unwrap();
//! let world = GridWorld::new(map, 0.0).unwrap();
//! assert_eq!(world.n_states(), 8);
//! // Every (s, a, s') with its probability: 8 cells × 5 actions, deterministic moves.
//! let data = Dataset::enumerate(&world);
//! assert!(data.coverage() > 0.999);
//! // The optimal value of reaching cell 0 falls with the distance to it.
//! let distance = world.distances_to(&[0]);
//! assert_eq!(distance[0], Some(0));
//! assert_eq!(distance.iter().flatten().max(), Some(&4));
//! ```

pub mod artifact;
pub mod data;
pub mod eval;
pub mod infer;
pub mod learn;
pub mod methods;
pub mod plot;
pub mod world;
