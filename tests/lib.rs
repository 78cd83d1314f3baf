//! Shared fixtures of the cross-crate tests: one trained basis per world, built once per test
//! binary and shared by its tests.

use psm_train::eval::demo::{self, DemoConfig};
use psm_train::learn::training::Trained;
use psm_train::world::grid::GridWorld;
use psm_train::world::maps::GridMap;
use std::sync::OnceLock;

/// A world and its trained, exported basis.
pub struct Fixture {
    /// The world.
    pub world: GridWorld,
    /// The trained basis and artifact.
    pub trained: Trained,
    /// The configuration it was trained with.
    pub config: DemoConfig,
}

fn build(name: &str, slip: f64) -> Fixture {
    let world = GridWorld::new(GridMap::builtin(name).expect("built-in map"), slip).expect("world");
    let config = DemoConfig::default();
    let trained = demo::train(&world, &config, |line| eprintln!("{line}")).expect("training");
    Fixture {
        world,
        trained,
        config,
    }
}

/// `fourrooms` without slip, default demo configuration (`k = 32`).
pub fn fourrooms() -> &'static Fixture {
    static CELL: OnceLock<Fixture> = OnceLock::new();
    CELL.get_or_init(|| build("fourrooms", 0.0))
}

/// `fourrooms` with slip 0.2, default demo configuration (`k = 32`).
pub fn fourrooms_slip() -> &'static Fixture {
    static CELL: OnceLock<Fixture> = OnceLock::new();
    CELL.get_or_init(|| build("fourrooms", 0.2))
}
