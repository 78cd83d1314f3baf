//! Core ↔ loop: the plant simulator against the world model, the controller on the plant.

use firmware_sim::controller::{Controller, SolvePhase};
use firmware_sim::sim::plant::GridPlant;
use psm_core::{Artifact, RewardError, SolveError, SolveStatus, SolverConfig};
use psm_integration::fourrooms;
use psm_train::world::grid::GridWorld;
use psm_train::world::maps::GridMap;

#[test]
fn plant_moves_like_the_world_model() {
    let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.2).unwrap();
    let map = &world.map;
    let mut plant = GridPlant::new(map.width, map.height, &map.walls, 0.2, map.cells[0], 7);
    let n = 20_000;
    for s in [0usize, 5, 17, 40] {
        for a in 0..5 {
            let mut counts = vec![0usize; world.n_states()];
            for _ in 0..n {
                plant.reset(map.cells[s]);
                plant.apply(a);
                let (r, c) = plant.sense();
                counts[map.state_at(r as usize, c as usize).unwrap()] += 1;
            }
            for (s2, p) in world.transition(s, a) {
                let freq = counts[s2] as f64 / n as f64;
                assert!(
                    (freq - p).abs() < 0.015,
                    "s={s} a={a} s'={s2}: {freq} vs {p}"
                );
            }
        }
    }
}

#[test]
fn a_bad_task_is_rejected_and_the_old_policy_stays() {
    let fx = fourrooms();
    let artifact = Artifact::decode(&fx.trained.artifact).unwrap();
    let mut controller = Controller::<32>::new(SolverConfig::DEFAULT, 50);
    controller.set_task(&artifact, &[(3, 1.0)]).unwrap();
    let mut ticks = 0;
    while !controller.is_solved() {
        let tick = controller.tick(&artifact, (1, 1));
        assert!(tick.passes <= 50);
        ticks += 1;
    }
    // The solve stops at its certified gap, well inside its pass budget.
    assert!(ticks >= 1);
    assert!(
        ticks <= SolverConfig::DEFAULT.max_passes.div_ceil(50) as usize,
        "{ticks} ticks"
    );
    assert!(matches!(
        controller.phase(),
        SolvePhase::Solved {
            status: SolveStatus::Converged,
            ..
        }
    ));
    let before = *controller.weights().unwrap();
    let n = artifact.n_states() as u16;
    assert_eq!(
        controller.set_task(&artifact, &[(n, 1.0)]),
        Err(SolveError::Reward(RewardError::CellOutOfRange { cell: n }))
    );
    assert_eq!(
        controller.set_task(&artifact, &[(2, f32::NAN)]),
        Err(SolveError::Reward(RewardError::NonFinite))
    );
    let too_many: Vec<(u16, f32)> = (0..70).map(|c| (c, 0.1)).collect();
    assert!(controller.set_task(&artifact, &too_many).is_err());
    assert!(controller.is_solved());
    assert_eq!(controller.weights(), Some(&before));
}
