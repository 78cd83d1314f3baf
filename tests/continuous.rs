//! The continuous plants end to end: the point mass driven by the device application (artifact
//! uploaded over the framed link into flash, tasks as messages) through its noisy position
//! sensor, and PSM against random torques and the baselines on the pendulum's swing-up and
//! holds, both scored in the continuous simulator.

use firmware_sim::app::{App, Budget};
use firmware_sim::flash::SimFlash;
use firmware_sim::sim::rig::Rig;
use firmware_sim::sim::wire::Wire;
use psm_core::SolverConfig;
use psm_train::data::explore::{explore, ExploreConfig};
use psm_train::eval::continuous_reference::{Reference, ReferenceConfig};
use psm_train::eval::continuous_rollout::{
    evaluate_cells, evaluate_random, normalize, starts, Runs,
};
use psm_train::eval::continuous_tasks::{device_reward, pendulum_tasks, pointmass_tasks};
use psm_train::learn::td::TdConfig;
use psm_train::learn::training::{self, TrainConfig};
use psm_train::methods::{Method, Setting};
use psm_train::world::{ContinuousEnv, PendulumEnv, PointMassEnv};

/// Standard deviation of the position and velocity readings, in cells and cells/s.
const SENSOR_NOISE: f64 = 0.05;

#[test]
fn the_device_drives_the_point_mass_to_goals_from_random_starts_through_a_noisy_sensor() {
    let env = PointMassEnv::standard();
    let dataset = explore(&env, &ExploreConfig::novelty(20_000, 0));
    // The point-mass study's k: the closed form's rank is at most the 30 cells' goal codes.
    let defaults = TrainConfig::default();
    let config = TrainConfig {
        held_out_codes: 0,
        td: TdConfig {
            k: 16,
            ..defaults.td.clone()
        },
        ..defaults
    };
    let trained = training::train(&dataset, env.layout(), &config, |_, _| {}).unwrap();

    let flash = SimFlash::new(4096, 128).unwrap();
    let app = App::<_, 16>::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT);
    let plant = env.plant(env.home(), 5, SENSOR_NOISE);
    let mut rig: Rig<_, _, 16, 4096> = Rig::new(app, Wire::new(), plant);
    rig.upload(3, &trained.artifact).unwrap();

    let solve_ticks = SolverConfig::DEFAULT
        .max_passes
        .div_ceil(Budget::DEFAULT.passes)
        + 10;
    let (mut episodes, mut reached) = (0, 0);
    for (id, task) in pointmass_tasks(&env, 6, 0, 1).iter().enumerate() {
        rig.set_task(id as u32, &device_reward(&task.cell_reward(&env)))
            .unwrap();
        assert!(rig.wait_solved(solve_ticks), "task {id} not solved");
        for start in starts(&env, 20, 100 + id as u64) {
            rig.plant.reset(start);
            episodes += 1;
            for _ in 0..task.horizon {
                rig.tick();
                if task.in_goal(PointMassEnv::coords(&rig.plant.state())) {
                    reached += 1;
                    break;
                }
            }
        }
    }
    let rate = f64::from(reached) / f64::from(episodes);
    eprintln!(
        "point mass, sensor noise {SENSOR_NOISE}, over the link: {reached}/{episodes} reached, {:?}",
        rig.stats()
    );
    assert!(rate >= 0.9, "success {rate}");
    assert!(rig.stats().max_passes <= Budget::DEFAULT.passes);
}

#[test]
fn psm_on_the_pendulum_is_far_above_random_and_near_the_baselines_on_the_same_data() {
    let env = PendulumEnv::standard();
    let dataset = explore(&env, &ExploreConfig::novelty(40_000, 0));
    let setting = Setting {
        dataset: &dataset,
        k: 32,
        gamma: 0.95,
        seed: 0,
    };
    let configs = [
        Method::Psm.tuning_grid()[0].clone(),
        Method::UniformSrGreedy.tuning_grid()[0].clone(),
        Method::ModelBased.tuning_grid()[0].clone(),
    ];
    let trained: Vec<_> = configs
        .iter()
        .map(|c| c.train(&setting, env.layout()).unwrap())
        .collect();
    let reference = Reference::build(&env, &ReferenceConfig::default());
    let mut scores = [0.0; 3];
    let tasks = pendulum_tasks(&env, 1, 2, 0);
    for (i, task) in tasks.iter().enumerate() {
        let from = starts(&env, 20, 7 + i as u64);
        let runs = Runs {
            starts: &from,
            seed: 0,
            sensor_noise: 0.0,
        };
        let random = evaluate_random(&env, task, 0.95, &runs).mean_return;
        let best = reference.plan(task, 0.95);
        let best = evaluate_cells(&env, &reference.fine, task, 0.95, &runs, &best)
            .0
            .mean_return;
        let reward = task.cell_reward(&env);
        for (score, method) in scores.iter_mut().zip(&trained) {
            let policy = method.policy(&reward);
            let actions: Vec<usize> = (0..env.n_cells()).map(|s| policy.action(s)).collect();
            let ret = evaluate_cells(&env, &env, task, 0.95, &runs, &actions)
                .0
                .mean_return;
            *score += normalize(ret, random, best) / tasks.len() as f64;
        }
    }
    eprintln!(
        "pendulum normalized return (swing-up + 2 holds): psm, uniform-SR, model-based {scores:?}"
    );
    // Normalized return: 0 is random torques, 1 the reference. This configuration run with
    // seed s in place of 0 (data, method, tasks, starts 7 + i + 1000 s, rollouts) over s in
    // 0..10 gave PSM 0.707–0.929 (mean 0.858), PSM − uniform-SR −0.042 to +0.276 (at least
    // +0.03 on only 6 seeds) and PSM − model-based −0.151 to +0.085; the bounds below hold on
    // all ten (seed 0: 0.880, 0.794, 0.941). A lead of PSM over uniform-SR greedy is a matter
    // for the study's paired test over seeds, not for one seed. FB is left out: it ranged
    // 0.63–0.95 over the same seeds and costs a training run of its own.
    let [psm, uniform, model_based] = scores;
    assert!(psm > 0.65, "{scores:?}");
    assert!(psm > uniform - 0.08, "{scores:?}");
    assert!(psm > model_based - 0.2, "{scores:?}");
}
