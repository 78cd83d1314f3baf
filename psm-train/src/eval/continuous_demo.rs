//! `psm demo --env pointmass|pendulum`: exploration data → train on cells → int8 export →
//! device solve → rollouts in the continuous simulator, and the firmware controller driving the
//! plant through its noisy sensor; the report has the tabular demo's fields.

use crate::artifact::export::dequantize;
use crate::data::codebook::CodebookKind;
use crate::data::explore::{explore, ExploreConfig};
use crate::eval::continuous_reference::{Reference, ReferenceConfig};
use crate::eval::continuous_rollout::{
    evaluate, evaluate_cells, evaluate_random, normalize, starts, Outcome, Runs,
};
use crate::eval::continuous_tasks::ContinuousTask;
use crate::eval::continuous_tasks::{
    device_reward, pendulum_tasks, pointmass_tasks, ContinuousKind,
};
use crate::eval::demo::SolverStats;
use crate::infer::device;
use crate::infer::exact::WeightProblem;
use crate::learn::td::TdConfig;
use crate::learn::training::Learner;
use crate::learn::training::{self, TrainConfig};
use crate::methods::uniform_sr;
use crate::methods::{Setting, ZeroShot};
use crate::world::model::Policy;
use crate::world::{ContinuousEnv, PendulumEnv, PointMassEnv};
use firmware_sim::hal::Sensor;
use psm_core::{Artifact, SolverConfig};
use serde::Serialize;
use std::error::Error;

/// Settings of a continuous demo run.
#[derive(Clone, Debug)]
pub struct ContinuousDemoConfig {
    /// Seed of the data, the codebook, the tasks, the starts and the plant noise.
    pub seed: u64,
    /// Codes of the codebook, at most.
    pub n_codes: usize,
    /// Which policies the codes are.
    pub codebook: CodebookKind,
    /// How the basis is fitted.
    pub learner: Learner,
    /// TD learner settings (`k`, `γ`, steps, …).
    pub td: TdConfig,
    /// The exploration that collects the dataset (its seed is replaced by the demo's).
    pub explore: ExploreConfig,
    /// The reference's fine model.
    pub reference: ReferenceConfig,
    /// `(first, second)` task counts: point mass reach / reach-avoid, pendulum swing-up / hold.
    pub tasks: (usize, usize),
    /// Rollouts (start states) per task.
    pub starts: usize,
    /// Sensor noise of the plant in the controller loop (cells' units: cells, rad).
    pub sensor_noise: f64,
}

impl ContinuousDemoConfig {
    /// The defaults of the point mass: 20 000 novelty-exploration ticks, `k = 16` (the study's:
    /// below its 30 cells, which bound the closed form's rank), 10 reach and 5 reach-avoid
    /// tasks, 100 starts each, sensor noise 0.05 cells.
    pub fn pointmass() -> ContinuousDemoConfig {
        ContinuousDemoConfig {
            seed: 0,
            n_codes: 256,
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            td: TdConfig {
                k: 16,
                ..TdConfig::default()
            },
            explore: ExploreConfig {
                episode_len: 100,
                ..ExploreConfig::novelty(20_000, 0)
            },
            reference: ReferenceConfig::default(),
            tasks: (10, 5),
            starts: 100,
            sensor_noise: 0.05,
        }
    }

    /// The defaults of the pendulum: 40 000 novelty-exploration ticks, 1 swing-up and 3 hold
    /// tasks, 100 starts each, sensor noise 0.02 rad.
    pub fn pendulum() -> ContinuousDemoConfig {
        ContinuousDemoConfig {
            explore: ExploreConfig {
                transitions: 40_000,
                episode_len: 200,
                ..ContinuousDemoConfig::pointmass().explore
            },
            tasks: (1, 3),
            sensor_noise: 0.02,
            td: TdConfig::default(),
            ..ContinuousDemoConfig::pointmass()
        }
    }
}

/// Mean scores of one task kind.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KindScores {
    /// The task kind.
    pub kind: ContinuousKind,
    /// Tasks of this kind.
    pub tasks: usize,
    /// Mean normalized return.
    pub normalized_return: f64,
    /// Mean success rate.
    pub success_rate: f64,
}

/// One controller's scores over the tasks, from continuous rollouts.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ContinuousScores {
    /// Mean over tasks of `(R − R_random)/(R_reference − R_random)`.
    pub normalized_return: f64,
    /// Mean over tasks of the fraction of successful episodes.
    pub success_rate: f64,
    /// The same per task kind.
    pub per_kind: Vec<KindScores>,
}

/// Per task, the normalized return and success of one controller.
#[derive(Clone, Debug, Default)]
pub(crate) struct ScoreList(pub(crate) Vec<(ContinuousKind, f64, f64)>);

impl ScoreList {
    /// Adds a task's outcome and returns its normalized return and success rate.
    pub(crate) fn push(
        &mut self,
        task: &ContinuousTask,
        o: Outcome,
        random: f64,
        reference: f64,
    ) -> (f64, f64) {
        let n = normalize(o.mean_return, random, reference);
        self.0.push((task.kind, n, o.success_rate));
        (n, o.success_rate)
    }

    pub(crate) fn mean(&self) -> ContinuousScores {
        let mean = |xs: &[(ContinuousKind, f64, f64)]| {
            let n = xs.len().max(1) as f64;
            (
                xs.iter().map(|x| x.1).sum::<f64>() / n,
                xs.iter().map(|x| x.2).sum::<f64>() / n,
            )
        };
        let mut kinds: Vec<ContinuousKind> = self.0.iter().map(|x| x.0).collect();
        kinds.dedup();
        let per_kind = kinds
            .into_iter()
            .map(|kind| {
                let of: Vec<_> = self.0.iter().copied().filter(|x| x.0 == kind).collect();
                let (normalized_return, success_rate) = mean(&of);
                KindScores {
                    kind,
                    tasks: of.len(),
                    normalized_return,
                    success_rate,
                }
            })
            .collect();
        let (normalized_return, success_rate) = mean(&self.0);
        ContinuousScores {
            normalized_return,
            success_rate,
            per_kind,
        }
    }
}

/// Closed-loop episodes of the firmware controller on the plant through its noisy sensor.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ControllerStats {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that succeeded.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Sensor noise standard deviation.
    pub sensor_noise: f64,
    /// Largest number of solver passes in one tick.
    pub max_passes_per_tick: u32,
    /// Ticks spent solving before the first action of each task, summed.
    pub solve_ticks: usize,
    /// Normalized return and success of these episodes, over all tasks and per kind.
    pub scores: ContinuousScores,
}

/// The continuous demo's report: the tabular demo's fields, scored by continuous rollouts.
#[derive(Clone, Debug, Serialize)]
pub struct ContinuousDemoReport {
    /// Environment name.
    pub env: String,
    /// Basis dimension.
    pub k: usize,
    /// Seed.
    pub seed: u64,
    /// Discount factor.
    pub gamma: f64,
    /// Number of cells (states of the artifact).
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// Number of dataset transitions.
    pub dataset_transitions: usize,
    /// Fraction of `(cell, action)` pairs the dataset covers.
    pub dataset_coverage: f64,
    /// The exploration scheme.
    pub exploration: String,
    /// Size of the exported artifact in bytes.
    pub artifact_bytes: usize,
    /// Largest relative objective gap of the device solution vs the exact reference on the artifact.
    pub solver_gap: f64,
    /// Device-solver figures.
    pub solver: SolverStats,
    /// Number of tasks.
    pub n_tasks: usize,
    /// Rollouts per task.
    pub starts: usize,
    /// PSM, int8 artifact, solved by the device core, acting on the true state's cell.
    pub psm_device: ContinuousScores,
    /// PSM, f64 basis, solved exactly on the host.
    pub psm_host: ContinuousScores,
    /// Greedy on the uniform policy's successor measure (same data).
    pub uniform_sr_greedy: ContinuousScores,
    /// The reference: value iteration on the fine discretization of the true dynamics.
    pub reference: ContinuousScores,
    /// Mean return of uniformly random actions over the tasks (the normalization's zero).
    pub random_mean_return: f64,
    /// The firmware controller with the int8 artifact, driving the plant through its noisy sensor.
    pub controller: ControllerStats,
    /// Final TD loss.
    pub final_td_loss: f64,
}

/// The tasks of a demo or study run on `env` (by its name) with `counts` and `seed`.
pub trait TaskSource: ContinuousEnv {
    /// The environment's tasks.
    fn tasks(&self, counts: (usize, usize), seed: u64) -> Vec<ContinuousTask>;
}

impl TaskSource for PointMassEnv {
    fn tasks(&self, counts: (usize, usize), seed: u64) -> Vec<ContinuousTask> {
        pointmass_tasks(self, counts.0, counts.1, seed)
    }
}

impl TaskSource for PendulumEnv {
    fn tasks(&self, counts: (usize, usize), seed: u64) -> Vec<ContinuousTask> {
        pendulum_tasks(self, counts.0, counts.1, seed)
    }
}

/// The actions of a deterministic policy per cell.
pub(crate) fn actions_of(policy: &Policy) -> Vec<usize> {
    (0..policy.n_states).map(|s| policy.action(s)).collect()
}

/// Runs the continuous demo on `env`; `log` receives one line per stage.
pub fn run<E: TaskSource>(
    env: &E,
    config: &ContinuousDemoConfig,
    mut log: impl FnMut(&str),
) -> Result<ContinuousDemoReport, Box<dyn Error>> {
    let (ns, na) = (env.n_cells(), env.n_actions());
    let explore_config = ExploreConfig {
        seed: config.seed,
        ..config.explore
    };
    let dataset = explore(env, &explore_config);
    log(&format!(
        "dataset: {} ticks of {} exploration over {ns} cells × {na} actions, coverage {:.3}",
        dataset.transitions.len(),
        explore_config.scheme.label(),
        dataset.coverage()
    ));
    let train_config = TrainConfig {
        seed: config.seed,
        n_codes: config.n_codes,
        codebook: config.codebook,
        learner: config.learner,
        td: config.td.clone(),
        held_out_codes: 0,
        ..TrainConfig::default()
    };
    let trained = training::train(&dataset, env.layout(), &train_config, |_, _| {})?;
    let (basis, bytes) = (&trained.basis, &trained.artifact);
    let gamma = basis.gamma;
    log(&format!(
        "train + export: k={} {}, artifact {} bytes",
        basis.k,
        config.learner.describe(trained.report.final_loss),
        bytes.len()
    ));
    let artifact = Artifact::decode(bytes)?;
    let device_basis = dequantize(&artifact);
    let radius = f64::from(artifact.radius());
    let setting = Setting {
        dataset: &dataset,
        k: basis.k,
        gamma,
        seed: config.seed,
    };
    let usr = uniform_sr::train(&setting, &uniform_sr::Config::default());
    let reference = Reference::build(
        env,
        &ReferenceConfig {
            seed: config.seed,
            ..config.reference
        },
    );
    log(&format!(
        "reference: value iteration on {} fine cells",
        reference.fine.n_cells()
    ));
    let tasks = env.tasks(config.tasks, config.seed);
    let mut solver = SolverStats::default();
    let (mut dev, mut host, mut uni, mut refr) = (
        ScoreList::default(),
        ScoreList::default(),
        ScoreList::default(),
        ScoreList::default(),
    );
    let mut random_total = 0.0;
    let mut in_loop = ScoreList::default();
    let mut controller = ControllerStats {
        sensor_noise: config.sensor_noise,
        ..ControllerStats::default()
    };
    for (i, task) in tasks.iter().enumerate() {
        let reward = task.cell_reward(env);
        let sparse = device_reward(&reward);
        let exact = WeightProblem::new(&device_basis, &reward, radius).solve_exact()?;
        let solved = device::solve(&artifact, &sparse, &SolverConfig::DEFAULT)?;
        let w_dev: Vec<f64> = solved.w.iter().map(|&x| f64::from(x)).collect();
        let problem = WeightProblem::new(&device_basis, &reward, radius);
        let gap = problem.relative_gap(&exact, &w_dev);
        solver.max_gap = solver.max_gap.max(gap);
        solver.mean_gap += gap / tasks.len() as f64;
        solver.max_violation = solver.max_violation.max(problem.max_violation(&w_dev));
        solver.mean_passes += f64::from(solved.passes) / tasks.len() as f64;
        solver.max_passes = solver.max_passes.max(solved.passes);
        let host_w = WeightProblem::new(basis, &reward, radius).solve_exact()?.w;

        let from = starts(env, config.starts, config.seed ^ ((i as u64) << 20));
        let runs = Runs {
            starts: &from,
            seed: config.seed.wrapping_add(1000 * i as u64),
            sensor_noise: 0.0,
        };
        let random = evaluate_random(env, task, gamma, &runs).mean_return;
        let best_actions = reference.plan(task, gamma);
        let (best, _) = evaluate_cells(env, &reference.fine, task, gamma, &runs, &best_actions);
        random_total += random / tasks.len() as f64;
        let cells = |actions: &[usize]| evaluate_cells(env, env, task, gamma, &runs, actions).0;
        dev.push(task, cells(&solved.actions), random, best.mean_return);
        let host_actions = actions_of(&basis.greedy_policy(&host_w, &reward));
        host.push(task, cells(&host_actions), random, best.mean_return);
        uni.push(
            task,
            cells(&actions_of(&usr.policy(&reward))),
            random,
            best.mean_return,
        );
        refr.push(task, best, random, best.mean_return);

        let (stats, outcome) = controller_loop(
            env,
            &artifact,
            task,
            gamma,
            &Runs {
                sensor_noise: config.sensor_noise,
                ..runs
            },
        )?;
        in_loop.push(task, outcome, random, best.mean_return);
        controller.episodes += stats.episodes;
        controller.successes += stats.successes;
        controller.solve_ticks += stats.solve_ticks;
        controller.max_passes_per_tick = controller
            .max_passes_per_tick
            .max(stats.max_passes_per_tick);
    }
    controller.success_rate = controller.successes as f64 / controller.episodes.max(1) as f64;
    controller.scores = in_loop.mean();
    log(&format!(
        "device: {} tasks solved, max gap {:.2e}; controller loop {}/{} episodes succeeded",
        tasks.len(),
        solver.max_gap,
        controller.successes,
        controller.episodes
    ));
    Ok(ContinuousDemoReport {
        env: env.name().to_string(),
        k: basis.k,
        seed: config.seed,
        gamma,
        n_states: ns,
        n_actions: na,
        dataset_transitions: dataset.transitions.len(),
        dataset_coverage: dataset.coverage(),
        exploration: explore_config.scheme.label(),
        artifact_bytes: bytes.len(),
        solver_gap: solver.max_gap,
        solver,
        n_tasks: tasks.len(),
        starts: config.starts,
        psm_device: dev.mean(),
        psm_host: host.mean(),
        uniform_sr_greedy: uni.mean(),
        reference: refr.mean(),
        random_mean_return: random_total,
        controller,
        final_td_loss: trained.report.final_loss,
    })
}

/// The firmware controller on `artifact` solving `task` (in slices of passes while the plant
/// is not yet started), then driving the plant from every start through its sensor; its loop
/// figures (without per-kind scores) and the episodes' outcome.
pub fn controller_loop<E: ContinuousEnv>(
    env: &E,
    artifact: &Artifact<'_>,
    task: &ContinuousTask,
    gamma: f64,
    runs: &Runs<'_, E::State>,
) -> Result<(ControllerStats, Outcome), Box<dyn Error>> {
    let mut ctl = device::controller(artifact.k())?;
    ctl.set_task(artifact, &device_reward(&task.cell_reward(env)))?;
    let mut stats = ControllerStats {
        sensor_noise: runs.sensor_noise,
        ..ControllerStats::default()
    };
    let nowhere = (u16::MAX, u16::MAX);
    while !ctl.is_solved() {
        let tick = ctl.tick(artifact, nowhere);
        stats.max_passes_per_tick = stats.max_passes_per_tick.max(tick.passes);
        stats.solve_ticks += 1;
    }
    let outcome = evaluate(env, task, gamma, runs, &mut |plant| {
        let reading = Sensor::cell(plant).unwrap_or(nowhere);
        let tick = ctl.tick(artifact, reading);
        stats.max_passes_per_tick = stats.max_passes_per_tick.max(tick.passes);
        tick.action
    });
    stats.episodes = runs.starts.len();
    stats.successes = (outcome.success_rate * runs.starts.len() as f64).round() as usize;
    stats.success_rate = outcome.success_rate;
    Ok((stats, outcome))
}

/// The report as a short human-readable table.
pub fn table(report: &ContinuousDemoReport) -> String {
    let mut out = format!(
        "env {} ({} cells × {} actions), k={}, seed {}, {} tasks × {} starts, artifact {} bytes\n\
         dataset: {} ticks of {} exploration, coverage {:.3}\n\
         normalized return and success over all tasks, by continuous rollouts\n",
        report.env,
        report.n_states,
        report.n_actions,
        report.k,
        report.seed,
        report.n_tasks,
        report.starts,
        report.artifact_bytes,
        report.dataset_transitions,
        report.exploration,
        report.dataset_coverage,
    );
    out += &format!(
        "{:<20} {:>10} {:>10}  per kind (return/success)\n",
        "method", "return", "success"
    );
    for (name, s) in [
        ("psm_device (int8)", &report.psm_device),
        ("psm_host (f64)", &report.psm_host),
        ("uniform_sr_greedy", &report.uniform_sr_greedy),
        ("reference (fine VI)", &report.reference),
    ] {
        out += &format!(
            "{name:<20} {:>10.4} {:>10.4} ",
            s.normalized_return, s.success_rate
        );
        for k in &s.per_kind {
            out += &format!(
                " {} {:.3}/{:.3}",
                k.kind.name(),
                k.normalized_return,
                k.success_rate
            );
        }
        out += "\n";
    }
    let c = &report.controller;
    out += &report.solver.line();
    out += &format!(
        "controller loop (int8, sensor noise {}): {}/{} episodes succeeded ({:.3}), max {} passes per tick\n",
        c.sensor_noise, c.successes, c.episodes, c.success_rate, c.max_passes_per_tick
    );
    for k in &c.scores.per_kind {
        out += &format!(
            "  {}: normalized return {:.3}, success {:.3}\n",
            k.kind.name(),
            k.normalized_return,
            k.success_rate
        );
    }
    out
}
