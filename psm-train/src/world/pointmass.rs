//! The point mass in a maze as a [`ContinuousEnv`]: firmware-sim's [`PointMass`] on a map, with
//! its cell discretization ([`PointMassCells`]: position sub-cells of the map cells × velocity
//! bins).

use super::continuous::{layout_of, ContinuousEnv};
use crate::world::maps::GridMap;
use firmware_sim::sim::plant::pointmass::{
    PointMass, PointMassCells, PointMassParams, PointMassState,
};
use rand::Rng;

/// The built-in maze of the point mass: 6 × 7 map cells, 30 free, with two loops.
pub const POINTMASS_MAZE: &str = "\
...#...
.#...#.
.#.#.#.
...#...
##.#.##
.......
";

/// The point mass on a map with its physics and cells.
#[derive(Clone, Debug)]
pub struct PointMassEnv {
    /// The maze (its walls bound the motion).
    pub map: GridMap,
    /// Physical constants.
    pub params: PointMassParams,
    /// The cell discretization.
    pub cells: PointMassCells,
    layout: GridMap,
}

impl PointMassEnv {
    /// The point mass on `map` with `params` and `cells`.
    pub fn new(map: GridMap, params: PointMassParams, cells: PointMassCells) -> PointMassEnv {
        let (rows, cols) = cells.grid(map.width, map.height);
        let layout = layout_of("pointmass", rows, cols, |r, c| {
            let (mr, mc) = cells.map_cell((r as u16, c as u16));
            map.state_at(mr, mc).is_some()
        });
        PointMassEnv {
            map,
            params,
            cells,
            layout,
        }
    }

    /// The built-in maze with the default physics and cells (one cell per map cell).
    pub fn standard() -> PointMassEnv {
        let map = GridMap::parse("pointmass", POINTMASS_MAZE).expect("the built-in maze parses");
        PointMassEnv::new(map, PointMassParams::default(), PointMassCells::default())
    }
}

impl ContinuousEnv for PointMassEnv {
    type State = PointMassState;
    type Plant<'a> = PointMass<'a>;

    fn name(&self) -> &str {
        "pointmass"
    }

    fn n_actions(&self) -> usize {
        firmware_sim::MOVES.len()
    }

    fn layout(&self) -> &GridMap {
        &self.layout
    }

    fn cell(&self, state: &PointMassState) -> Option<usize> {
        let (row, col) = self.cells.cell(state, self.map.width, self.map.height);
        self.layout.state_at(usize::from(row), usize::from(col))
    }

    fn plant(&self, start: PointMassState, seed: u64, sensor_noise: f64) -> PointMass<'_> {
        PointMass::new(
            self.map.width,
            self.map.height,
            &self.map.walls,
            self.params,
            self.cells,
            start,
            seed,
        )
        .with_sensor_noise(sensor_noise)
    }

    fn state_of(plant: &PointMass<'_>) -> PointMassState {
        plant.state()
    }

    fn reset(plant: &mut PointMass<'_>, state: PointMassState) {
        plant.reset(state);
    }

    fn random_state(&self, rng: &mut dyn rand::RngCore) -> PointMassState {
        let (row, col) = self.map.cells[rng.random_range(0..self.map.n_states())];
        PointMassState {
            x: col as f64 + rng.random::<f64>(),
            y: row as f64 + rng.random::<f64>(),
            vx: 0.0,
            vy: 0.0,
        }
    }

    fn home(&self) -> PointMassState {
        let (row, col) = self.map.cells[0];
        PointMassState {
            x: col as f64 + 0.5,
            y: row as f64 + 0.5,
            vx: 0.0,
            vy: 0.0,
        }
    }

    fn dims(&self) -> usize {
        4
    }

    fn state_in(&self, cell: usize, t: &[f64]) -> PointMassState {
        let (row, col) = self.layout.cells[cell];
        self.cells
            .state_in((row as u16, col as u16), [t[0], t[1], t[2], t[3]])
    }

    fn columns(&self) -> &'static [&'static str] {
        // The virtual grid's row is `(y bin, vy bin)` and its column `(x bin, vx bin)`.
        &["y", "vy", "x", "vx"]
    }

    fn values(state: &PointMassState) -> Vec<f64> {
        vec![state.y, state.vy, state.x, state.vx]
    }

    fn coords(state: &PointMassState) -> [f64; 2] {
        [state.x, state.y]
    }

    fn refined(&self, factor: u16) -> PointMassEnv {
        let cells = PointMassCells {
            sub: self.cells.sub * factor,
            velocity_bins: self.cells.velocity_bins * factor + 1 - factor % 2,
            max_speed: self.params.max_speed,
        };
        PointMassEnv::new(self.map.clone(), self.params, cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_cell_maps_back_to_itself_and_free_space_has_a_cell() {
        let base = PointMassEnv::standard();
        assert_eq!(base.n_cells(), 30);
        let fine = base.refined(2);
        assert_eq!(fine.n_cells(), 30 * 4 * 9);
        for env in [&base, &fine] {
            for cell in 0..env.n_cells() {
                for t in [[0.5; 4], [0.01, 0.99, 0.3, 0.7]] {
                    assert_eq!(env.cell(&env.state_in(cell, &t)), Some(cell));
                }
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..1000 {
            let s = base.random_state(&mut rng);
            assert!(base.cell(&s).is_some() && fine.cell(&s).is_some());
        }
    }
}
