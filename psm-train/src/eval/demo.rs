//! `psm demo`: dataset → train → export → device solve → controller loop, with a report.

use crate::artifact::export::dequantize;
use crate::artifact::export::RowEncoding;
use crate::data::codebook::CodebookKind;
use crate::data::dataset::Dataset;
use crate::eval::scoring::{horizons, optimal_policy, score, ScoreSum, Scores};
use crate::eval::tasks::{generate, SuiteSize};
use crate::eval::tasks::{Task, TaskKind};
use crate::infer::device::{self, LoopStats};
use crate::infer::exact::WeightProblem;
use crate::learn::td::TdConfig;
use crate::learn::training::{self, Learner, TrainConfig, Trained};
use crate::methods::{uniform_sr, Setting, ZeroShot};
use crate::world::grid::GridWorld;
use crate::world::model::Policy;
use psm_core::{Artifact, SolverConfig};
use serde::Serialize;
use std::error::Error;

/// Settings of a demo run.
#[derive(Clone, Debug)]
pub struct DemoConfig {
    /// Seed of the codebook, the initialization, the tasks and the plant.
    pub seed: u64,
    /// Number of codes (policies) in the codebook, at most.
    pub n_codes: usize,
    /// Which policies the codes are.
    pub codebook: CodebookKind,
    /// How the basis is fitted.
    pub learner: Learner,
    /// TD learner settings (`k`, `γ`, steps, …).
    pub td: TdConfig,
    /// Size of the task suite.
    pub suite: SuiteSize,
    /// Closed-loop episodes per start cell and task.
    pub episodes_per_start: usize,
    /// How the artifact stores each row's scale and offset.
    pub encoding: RowEncoding,
}

impl Default for DemoConfig {
    fn default() -> Self {
        DemoConfig {
            seed: 0,
            n_codes: 256,
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            td: TdConfig::default(),
            suite: SuiteSize {
                goals: 10,
                weighted: 5,
                hazards: 5,
            },
            episodes_per_start: 1,
            encoding: RowEncoding::default(),
        }
    }
}

/// Device-solver figures over the task suite.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SolverStats {
    /// Largest relative objective gap of the device solution vs the exact reference.
    pub max_gap: f64,
    /// Mean relative objective gap.
    pub mean_gap: f64,
    /// Largest constraint violation of a device solution.
    pub max_violation: f64,
    /// Mean passes over the basis per solve.
    pub mean_passes: f64,
    /// Largest passes over the basis per solve.
    pub max_passes: u32,
}

impl SolverStats {
    /// One line of the demo tables: gap, violation and passes.
    pub fn line(&self) -> String {
        format!(
            "device solver: max gap {:.2e}, max violation {:.1e}, mean passes {:.0}\n",
            self.max_gap, self.max_violation, self.mean_passes
        )
    }
}

/// One method's scores over the whole suite and per task kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MethodScores {
    /// Mean normalized return over all tasks.
    pub normalized_return: f64,
    /// Mean success rate over all tasks.
    pub success_rate: f64,
    /// Single-goal tasks only.
    pub goal: Scores,
    /// Weighted multi-goal tasks only.
    pub weighted_goals: Scores,
    /// Goal-with-hazards tasks only.
    pub goal_with_hazards: Scores,
}

#[derive(Default)]
struct MethodSum {
    all: ScoreSum,
    goal: ScoreSum,
    weighted: ScoreSum,
    hazards: ScoreSum,
}

impl MethodSum {
    fn add(&mut self, task: &Task, s: Scores) {
        self.all.add(s);
        match task.kind {
            TaskKind::Goal => self.goal.add(s),
            TaskKind::WeightedGoals => self.weighted.add(s),
            TaskKind::GoalWithHazards => self.hazards.add(s),
            TaskKind::Dense => {}
        }
    }

    fn mean(&self) -> MethodScores {
        let all = self.all.mean();
        MethodScores {
            normalized_return: all.normalized_return,
            success_rate: all.success_rate,
            goal: self.goal.mean(),
            weighted_goals: self.weighted.mean(),
            goal_with_hazards: self.hazards.mean(),
        }
    }
}

/// The demo's report (`--report OUT.json`).
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    /// Environment name.
    pub env: String,
    /// Slip probability.
    pub slip: f64,
    /// Basis dimension.
    pub k: usize,
    /// Seed.
    pub seed: u64,
    /// Discount factor.
    pub gamma: f64,
    /// Number of states.
    pub n_states: usize,
    /// Number of dataset transitions.
    pub dataset_transitions: usize,
    /// Size of the exported artifact in bytes.
    pub artifact_bytes: usize,
    /// Largest relative objective gap of the device solution vs the exact reference on the artifact.
    pub solver_gap: f64,
    /// Device-solver figures.
    pub solver: SolverStats,
    /// Number of tasks.
    pub n_tasks: usize,
    /// PSM, int8 artifact, solved by the device core.
    pub psm_device: MethodScores,
    /// PSM, f64 basis, solved exactly on the host.
    pub psm_host: MethodScores,
    /// Greedy on the uniform policy's successor measure (same data).
    pub uniform_sr_greedy: MethodScores,
    /// The optimal policy (value iteration on the true model).
    pub oracle: MethodScores,
    /// Closed-loop episodes of the controller on the plant.
    pub controller: LoopStats,
    /// Final TD loss.
    pub final_td_loss: f64,
}

/// Collects the enumerated dataset of `world`, fits the basis with the configured learner and
/// exports it ([`training::train`]).
pub fn train(
    world: &GridWorld,
    config: &DemoConfig,
    mut log: impl FnMut(&str),
) -> Result<Trained, Box<dyn Error>> {
    let dataset = Dataset::enumerate(world);
    log(&format!(
        "dataset: {} enumerated transitions over {} cells",
        dataset.transitions.len(),
        world.n_states()
    ));
    let train_config = TrainConfig {
        seed: config.seed,
        n_codes: config.n_codes,
        codebook: config.codebook,
        learner: config.learner,
        td: config.td.clone(),
        held_out_codes: 0,
        encoding: config.encoding,
    };
    let trained = training::train(&dataset, &world.map, &train_config, |_, _| {})?;
    let report = &trained.report;
    log(&format!(
        "train: k={} codes={} ({}) {}",
        report.k,
        report.n_codes,
        report.codebook.kind,
        config.learner.describe(report.final_loss),
    ));
    log(&format!(
        "export: {} bytes (int8 rows, {} scale and offset per row, {} bytes a row)",
        trained.artifact.len(),
        config.encoding.name(),
        config.encoding.row_bytes(config.td.k)
    ));
    Ok(trained)
}

/// Runs the whole pipeline on `world`; `log` receives one line per stage.
pub fn run(
    world: &GridWorld,
    config: &DemoConfig,
    mut log: impl FnMut(&str),
) -> Result<DemoReport, Box<dyn Error>> {
    let trained = train(world, config, &mut log)?;
    evaluate(world, &trained, config, log)
}

/// Solves the task suite on the device and exactly on the host, scores every method against
/// the oracle, and runs the controller loop.
pub fn evaluate(
    world: &GridWorld,
    trained: &Trained,
    config: &DemoConfig,
    mut log: impl FnMut(&str),
) -> Result<DemoReport, Box<dyn Error>> {
    let (ns, na) = (world.n_states(), crate::world::grid::N_ACTIONS);
    let (dataset, basis, bytes) = (&trained.dataset, &trained.basis, &trained.artifact);
    let gamma = basis.gamma;
    let final_loss = trained.report.final_loss;
    let artifact = Artifact::decode(bytes)?;
    let device_basis = dequantize(&artifact);
    let radius = artifact.radius() as f64;

    let true_model = world.model();
    let setting = Setting {
        dataset,
        k: basis.k,
        gamma,
        seed: config.seed,
    };
    let uniform = uniform_sr::train(&setting, &uniform_sr::Config::default());
    let tasks = generate(world, config.suite, config.seed);
    let (mut dev, mut host, mut usr, mut orc) = (
        MethodSum::default(),
        MethodSum::default(),
        MethodSum::default(),
        MethodSum::default(),
    );
    let mut solver = SolverStats::default();
    let mut controller = LoopStats::default();
    for (i, task) in tasks.iter().enumerate() {
        let reward = task.dense(ns);
        let device_reward = task.device_reward();
        let reference = WeightProblem::new(&device_basis, &reward, radius);
        let solved = device::solve(&artifact, &device_reward, &SolverConfig::DEFAULT)?;
        let w_dev: Vec<f64> = solved.w.iter().map(|&x| x as f64).collect();
        let exact = reference.solve_exact_near(Some(&w_dev))?;
        let gap = reference.relative_gap(&exact, &w_dev);
        solver.max_gap = solver.max_gap.max(gap);
        solver.mean_gap += gap / tasks.len() as f64;
        solver.max_violation = solver.max_violation.max(reference.max_violation(&w_dev));
        solver.mean_passes += solved.passes as f64 / tasks.len() as f64;
        solver.max_passes = solver.max_passes.max(solved.passes);

        let host_w = WeightProblem::new(basis, &reward, radius)
            .solve_exact_near(Some(&w_dev))?
            .w;
        let optimal = optimal_policy(&true_model, task, gamma);
        let h = horizons(world, &optimal, task);
        let s = |p: &Policy| score(world, &true_model, p, task, gamma, &h);
        dev.add(task, s(&solved.policy(na)));
        host.add(task, s(&basis.greedy_policy(&host_w, &reward)));
        usr.add(task, s(&uniform.policy(&reward)));
        orc.add(task, s(&optimal));
        let stats = device::closed_loop(
            &artifact,
            world,
            &device_reward,
            &task.goals(),
            &h,
            config.episodes_per_start,
            config.seed + i as u64,
        )?;
        controller.episodes += stats.episodes;
        controller.reached += stats.reached;
        controller.steps += stats.steps;
        controller.optimal_steps += stats.optimal_steps;
        controller.solve_ticks += stats.solve_ticks;
        controller.max_passes_per_tick = controller
            .max_passes_per_tick
            .max(stats.max_passes_per_tick);
    }
    log(&format!(
        "device: {} tasks solved, max gap {:.2e}, max violation {:.1e}",
        tasks.len(),
        solver.max_gap,
        solver.max_violation
    ));
    Ok(DemoReport {
        env: world.map.name.clone(),
        slip: world.slip,
        k: basis.k,
        seed: config.seed,
        gamma,
        n_states: ns,
        dataset_transitions: dataset.transitions.len(),
        artifact_bytes: bytes.len(),
        solver_gap: solver.max_gap,
        solver,
        n_tasks: tasks.len(),
        psm_device: dev.mean(),
        psm_host: host.mean(),
        uniform_sr_greedy: usr.mean(),
        oracle: orc.mean(),
        controller,
        final_td_loss: final_loss,
    })
}

/// The report as a short human-readable table.
pub fn table(report: &DemoReport) -> String {
    let mut out = format!(
        "env {} (slip {}, {} cells), k={}, seed {}, {} tasks, artifact {} bytes\n\
         normalized return and success over all tasks | success per task kind\n",
        report.env,
        report.slip,
        report.n_states,
        report.k,
        report.seed,
        report.n_tasks,
        report.artifact_bytes
    );
    out += &format!(
        "{:<20} {:>10} {:>10} | {:>10} {:>10} {:>10}\n",
        "method", "return", "success", "goal", "weighted", "hazards"
    );
    for (name, s) in [
        ("psm_device (int8)", report.psm_device),
        ("psm_host (f64)", report.psm_host),
        ("uniform_sr_greedy", report.uniform_sr_greedy),
        ("oracle", report.oracle),
    ] {
        out += &format!(
            "{name:<20} {:>10.4} {:>10.4} | {:>10.4} {:>10.4} {:>10.4}\n",
            s.normalized_return,
            s.success_rate,
            s.goal.success_rate,
            s.weighted_goals.success_rate,
            s.goal_with_hazards.success_rate
        );
    }
    let c = &report.controller;
    out += &report.solver.line();
    out += &format!(
        "controller loop: {}/{} episodes reached the goal, steps/optimal {:.3}, max {} passes per tick\n",
        c.reached,
        c.episodes,
        c.steps as f64 / c.optimal_steps.max(1) as f64,
        c.max_passes_per_tick
    );
    out
}
