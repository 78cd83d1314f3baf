//! Closed-loop episodes: controller and plant, one action per tick, until a goal or a horizon.

use crate::controller::Controller;
use crate::sim::plant::GridPlant;
use psm_core::Artifact;

/// Most ticks an episode waits for a first solution before it gives up.
pub const MAX_SOLVE_TICKS: usize = 100_000;

/// The outcome of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Episode {
    /// Whether a goal cell was reached within the horizon.
    pub reached: bool,
    /// Ticks until the goal (or the horizon).
    pub steps: usize,
    /// Largest number of solver passes in one tick.
    pub max_passes_per_tick: u32,
}

/// Runs the loop from the plant's current position until it senses a goal or `horizon` ticks pass.
///
/// Ticks spent solving before the first solution count toward the horizon only when
/// `count_solve_ticks` is set; otherwise the episode clock starts once the policy is ready.
pub fn run<const K: usize>(
    artifact: &Artifact<'_>,
    controller: &mut Controller<K>,
    plant: &mut GridPlant<'_>,
    goals: &[(u16, u16)],
    horizon: usize,
    count_solve_ticks: bool,
) -> Episode {
    let mut steps = 0;
    let mut max_passes = 0;
    let mut ticks = 0usize;
    loop {
        ticks += 1;
        if goals.contains(&plant.sense()) {
            return Episode {
                reached: true,
                steps,
                max_passes_per_tick: max_passes,
            };
        }
        if steps >= horizon || ticks > horizon + MAX_SOLVE_TICKS {
            return Episode {
                reached: false,
                steps,
                max_passes_per_tick: max_passes,
            };
        }
        let tick = controller.tick(artifact, plant.sense());
        max_passes = max_passes.max(tick.passes);
        plant.apply(tick.action);
        if tick.solved || count_solve_ticks {
            steps += 1;
        }
    }
}
