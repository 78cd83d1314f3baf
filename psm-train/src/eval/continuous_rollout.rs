//! Returns and success of a controller measured by rollouts in the continuous simulator.
//!
//! The return of an episode is `Σ_{t<H} γ^t (1−γ) r(s_{t+1})` with `r` the task's reward on the
//! continuous state (the convention of the oracle's value iteration). Every method of a task is
//! rolled out from the same start states with the same actuation-noise seeds. The normalized
//! return is `(R − R_random)/(R_reference − R_random)` of the mean returns over the starts.

use crate::eval::continuous_tasks::ContinuousTask;
use crate::world::ContinuousEnv;
use firmware_sim::hal::Actuator;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Mixed into the start seed to seed the actuation noise of each rollout.
const NOISE_SEED: u64 = 0x0A11_0075;

/// The mean outcome of a controller over the start states of a task.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Outcome {
    /// Mean discounted return.
    pub mean_return: f64,
    /// Fraction of episodes that succeeded.
    pub success_rate: f64,
}

/// `n` start states drawn from the environment's start distribution with `seed`.
pub fn starts<E: ContinuousEnv>(env: &E, n: usize, seed: u64) -> Vec<E::State> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| env.random_state(&mut rng)).collect()
}

/// How a rollout runs: the starts, the seed of episode 0 (episode `i` gets `seed + i`), and the
/// standard deviation of the plant's sensor noise.
#[derive(Clone, Copy, Debug)]
pub struct Runs<'s, S> {
    /// The start state of every episode.
    pub starts: &'s [S],
    /// Seed of the first episode's plant noise.
    pub seed: u64,
    /// Sensor noise of the plant (only controllers that read the sensor see it).
    pub sensor_noise: f64,
}

/// A controller: picks the action of a tick from the plant (its true state or its sensor).
pub type Control<'c, 'a, E> = dyn FnMut(&mut <E as ContinuousEnv>::Plant<'a>) -> usize + 'c;

/// The return and success of one episode of `controller` from `start`.
pub fn episode<'a, E: ContinuousEnv>(
    env: &'a E,
    task: &ContinuousTask,
    gamma: f64,
    (start, seed, sensor_noise): (E::State, u64, f64),
    controller: &mut Control<'_, 'a, E>,
) -> (f64, bool) {
    let mut plant = env.plant(start, seed ^ NOISE_SEED, sensor_noise);
    let (mut ret, mut discount) = (0.0, 1.0 - gamma);
    let (mut reached, mut failed) = (false, false);
    let mut held = 0;
    for t in 0..task.horizon {
        let action = controller(&mut plant);
        plant.apply(action);
        let c = E::coords(&E::state_of(&plant));
        ret += discount * task.reward(c);
        discount *= gamma;
        if task.hold == 0 {
            failed |= !reached && task.in_hazard(c);
            reached |= !failed && task.in_goal(c);
        } else if t + task.hold >= task.horizon {
            held += usize::from(task.in_goal(c));
        }
    }
    let success = if task.hold == 0 {
        reached
    } else {
        held >= task.hold.min(task.horizon)
    };
    (ret, success)
}

/// The mean outcome of `controller` over the episodes of `runs`.
pub fn evaluate<'a, E: ContinuousEnv>(
    env: &'a E,
    task: &ContinuousTask,
    gamma: f64,
    runs: &Runs<'_, E::State>,
    controller: &mut Control<'_, 'a, E>,
) -> Outcome {
    let (mut ret, mut wins) = (0.0, 0usize);
    for (i, &start) in runs.starts.iter().enumerate() {
        let seed = runs.seed.wrapping_add(i as u64);
        let (r, s) = episode(
            env,
            task,
            gamma,
            (start, seed, runs.sensor_noise),
            controller,
        );
        ret += r;
        wins += usize::from(s);
    }
    let n = runs.starts.len().max(1) as f64;
    Outcome {
        mean_return: ret / n,
        success_rate: wins as f64 / n,
    }
}

/// The outcome of acting by `actions[cell]` in the cell of the true state of `cells` (a finer
/// copy of `env` for the reference; action 0 where a state has no cell), with the number of
/// ticks each cell of `cells` chose the action in.
pub fn evaluate_cells<E: ContinuousEnv>(
    env: &E,
    cells: &E,
    task: &ContinuousTask,
    gamma: f64,
    runs: &Runs<'_, E::State>,
    actions: &[usize],
) -> (Outcome, Vec<usize>) {
    let mut visits = vec![0; actions.len()];
    let outcome = evaluate(env, task, gamma, runs, &mut |p| {
        cells.cell(&E::state_of(p)).map_or(0, |c| {
            visits[c] += 1;
            actions[c]
        })
    });
    (outcome, visits)
}

/// The outcome of uniformly random actions (the normalization's lower end).
pub fn evaluate_random<E: ContinuousEnv>(
    env: &E,
    task: &ContinuousTask,
    gamma: f64,
    runs: &Runs<'_, E::State>,
) -> Outcome {
    let mut rng = ChaCha8Rng::seed_from_u64(runs.seed ^ 0x5A4D_0000);
    let na = env.n_actions();
    evaluate(env, task, gamma, runs, &mut |_| rng.random_range(0..na))
}

/// `(R − R_random)/(R_reference − R_random)`, or 0 when the reference does not beat random.
pub fn normalize(ret: f64, random: f64, reference: f64) -> f64 {
    let span = reference - random;
    if span > 1e-12 {
        (ret - random) / span
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::continuous_tasks::{pointmass_tasks, Region};
    use crate::world::PointMassEnv;

    #[test]
    fn returns_count_rewards_on_arrival_and_hazards_end_a_reach() {
        let env = PointMassEnv::standard();
        let mut task = pointmass_tasks(&env, 1, 0, 0).remove(0);
        // Start inside the goal and stay: reward every tick, success at once.
        let Region::Rect { lo, .. } = task.rewards[0].0 else {
            unreachable!()
        };
        let inside = firmware_sim::sim::plant::pointmass::PointMassState {
            x: lo[0] + 0.5,
            y: lo[1] + 0.5,
            ..Default::default()
        };
        let (r, ok) = episode(&env, &task, 0.9, (inside, 0, 0.0), &mut |_| 0);
        assert!(ok);
        assert!((r - (1.0 - 0.9f64.powi(task.horizon as i32))).abs() < 1e-12);
        // The same square as a hazard too: entering it first is a failure.
        task.rewards.push((task.rewards[0].0, -2.0));
        let (r, ok) = episode(&env, &task, 0.9, (inside, 0, 0.0), &mut |_| 0);
        assert!(!ok && r < 0.0);
        assert_eq!(normalize(0.5, 0.0, 1.0), 0.5);
        assert_eq!(normalize(0.5, 1.0, 1.0), 0.0);
    }
}
