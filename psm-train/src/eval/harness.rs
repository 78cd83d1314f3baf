//! The evaluation harness (`psm eval`): an artifact's policies on a seeded task suite of its
//! world, scored against the oracle, with means and bootstrap confidence intervals over tasks.
//!
//! Each method is a named row of [`EvalReport::methods`] and a named entry of every task's
//! [`TaskRecord::scores`], so further methods (baselines) extend the report without changing
//! its shape. Methods here: `psm_device` (the `psm-core` solver on the int8 artifact, as the
//! device runs it), `psm_exact` (the exact optimum of the same LP, by `clarabel`) and `oracle`
//! (value iteration on the true model).

use crate::artifact::export::dequantize;
use crate::eval::scoring::{horizons, optimal_policy, score, Scores};
use crate::eval::stats::{bootstrap, Interval, BOOTSTRAP_SEED, CONFIDENCE, RESAMPLES};
use crate::eval::task_spec;
use crate::eval::tasks::{generate, SuiteSize, TaskKind};
use crate::infer::device;
use crate::infer::exact::WeightProblem;
use crate::world::grid::{GridWorld, N_ACTIONS};
use psm_core::{Artifact, SolveStatus, SolverConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::error::Error;

/// Names and descriptions of the methods evaluated, in report order.
pub const METHODS: [(&str, &str); 3] = [
    (
        "psm_device",
        "int8 artifact, psm-core solver (as on the device)",
    ),
    ("psm_exact", "int8 artifact, exact LP optimum (clarabel)"),
    ("oracle", "value iteration on the true model"),
];

/// Settings of an evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalConfig {
    /// How many tasks of each kind.
    pub suite: SuiteSize,
    /// Seed of the task suite and the bootstrap.
    pub seed: u64,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            suite: SuiteSize {
                goals: 10,
                weighted: 5,
                hazards: 5,
            },
            seed: 0,
            resamples: RESAMPLES,
        }
    }
}

/// The device solver on one task, against the exact reference.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SolverRecord {
    /// Passes over the basis.
    pub passes: u32,
    /// How the solve ended (`converged`, `repaired` or `trivial`).
    pub status: &'static str,
    /// `cᵀw` of the device's weights.
    pub objective: f64,
    /// `cᵀw*` of the exact optimum.
    pub exact_objective: f64,
    /// `|cᵀw* − cᵀw| / |cᵀw*|`.
    pub relative_gap: f64,
    /// The device's certified bound on `(cᵀw* − cᵀw)/cᵀw` (absent when `cᵀw ≤ 0`).
    pub relative_gap_bound: Option<f64>,
    /// Largest constraint violation of the device's weights.
    pub max_violation: f64,
    /// Largest violation beyond the row's tolerance (≤ 0 when every row is within it).
    pub max_excess: f64,
}

/// One task of the suite and every method's scores on it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskRecord {
    /// Position in the suite.
    pub index: usize,
    /// The task's kind.
    pub kind: TaskKind,
    /// The task as a `--task` spec (for `psm solve` and `psm sim`).
    pub spec: String,
    /// Scores by method name.
    pub scores: BTreeMap<String, Scores>,
    /// The device solver's figures.
    pub solver: SolverRecord,
}

/// Means and intervals of one method over a set of the suite's tasks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Tasks summarized.
    pub tasks: usize,
    /// Normalized return.
    pub normalized_return: Interval,
    /// Goal success.
    pub success_rate: Interval,
}

/// One method on the artifact's task suite, over all tasks and per task kind. Its intervals are
/// over the tasks of one artifact, where a study's [`MethodResult`] has them over seeds.
///
/// [`MethodResult`]: crate::eval::study::report::MethodResult
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SuiteSummary {
    /// The method's name (the key of [`TaskRecord::scores`]).
    pub name: String,
    /// What the method is.
    pub description: String,
    /// Over all tasks.
    pub all: Summary,
    /// Per task kind (`goal`, `weighted_goals`, `goal_with_hazards`), for the kinds present.
    pub by_kind: BTreeMap<String, Summary>,
}

/// The device solver over the suite.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SolverSummary {
    /// Relative gap to the exact reference.
    pub relative_gap: Interval,
    /// Largest relative gap.
    pub max_relative_gap: f64,
    /// Largest certified relative gap bound (absent if a task has none).
    pub max_relative_gap_bound: Option<f64>,
    /// Largest constraint violation.
    pub max_violation: f64,
    /// Largest violation beyond the row's tolerance (≤ 0 when every row is within it).
    pub max_excess: f64,
    /// Mean passes per solve.
    pub mean_passes: f64,
}

/// What `psm eval` writes to `results.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    /// Environment name.
    pub env: String,
    /// Slip probability of the world evaluated in.
    pub slip: f64,
    /// Number of states.
    pub n_states: usize,
    /// Basis dimension of the artifact.
    pub k: usize,
    /// Discount factor.
    pub gamma: f64,
    /// Seed of the suite and the bootstrap.
    pub seed: u64,
    /// Tasks per kind.
    pub suite: SuiteSize,
    /// Coverage of the intervals.
    pub confidence: f64,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Every method's summary, in [`METHODS`] order.
    pub methods: Vec<SuiteSummary>,
    /// The device solver against the exact reference.
    pub solver: SolverSummary,
    /// Every task.
    pub tasks: Vec<TaskRecord>,
}

/// The name of a task kind, as the report writes it.
pub fn kind_name(kind: TaskKind) -> &'static str {
    kind.name()
}

/// The name of a solve status, as the report writes it.
pub fn status_name(status: SolveStatus) -> &'static str {
    match status {
        SolveStatus::Converged => "converged",
        SolveStatus::Repaired => "repaired",
        SolveStatus::Trivial => "trivial",
    }
}

/// The artifact's discount factor as the decimal it was written from (0.95, not 0.949999988).
pub fn artifact_gamma(artifact: &Artifact<'_>) -> f64 {
    let gamma = artifact.gamma();
    gamma.to_string().parse().unwrap_or(f64::from(gamma))
}

/// Evaluates `artifact` in `world` (its map, with the slip to evaluate in) on the suite of
/// `config`; `progress(done)` is called after each task.
pub fn evaluate(
    artifact: &Artifact<'_>,
    world: &GridWorld,
    config: &EvalConfig,
    mut progress: impl FnMut(usize),
) -> Result<EvalReport, Box<dyn Error>> {
    let ns = world.n_states();
    if artifact.n_states() != ns || artifact.n_actions() != N_ACTIONS {
        return Err(format!(
            "the artifact has {} states and {} actions, the world {ns} and {N_ACTIONS}",
            artifact.n_states(),
            artifact.n_actions()
        )
        .into());
    }
    let gamma = artifact_gamma(artifact);
    let basis = dequantize(artifact);
    let radius = f64::from(artifact.radius());
    let model = world.model();
    let tasks = generate(world, config.suite, config.seed);
    let allowed = device::allowed_violations(artifact, &SolverConfig::DEFAULT);
    let mut records = Vec::with_capacity(tasks.len());
    for (index, task) in tasks.iter().enumerate() {
        let reward = task.dense(ns);
        let problem = WeightProblem::new(&basis, &reward, radius);
        let solved = device::solve(artifact, &task.device_reward(), &SolverConfig::DEFAULT)?;
        let w: Vec<f64> = solved.w.iter().map(|&x| f64::from(x)).collect();
        let exact = problem.solve_exact_near(Some(&w))?;
        let optimal = optimal_policy(&model, task, gamma);
        let h = horizons(world, &optimal, task);
        let scored = |policy| score(world, &model, policy, task, gamma, &h);
        let policies = [
            solved.policy(N_ACTIONS),
            basis.greedy_policy(&exact.w, &reward),
            optimal,
        ];
        let scores = METHODS
            .iter()
            .zip(&policies)
            .map(|(&(name, _), policy)| (name.to_string(), scored(policy)))
            .collect();
        let objective = f64::from(solved.objective);
        let bound = f64::from(solved.objective_bound);
        records.push(TaskRecord {
            index,
            kind: task.kind,
            spec: task_spec::format(task, &world.map),
            scores,
            solver: SolverRecord {
                passes: solved.passes,
                status: status_name(solved.status),
                objective,
                exact_objective: problem.linear_objective(&exact.w),
                relative_gap: problem.relative_gap(&exact, &w),
                relative_gap_bound: (objective > 0.0)
                    .then(|| ((bound - objective) / objective).max(0.0)),
                max_violation: problem.max_violation(&w),
                max_excess: problem.max_excess(&w, &allowed),
            },
        });
        progress(index + 1);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ BOOTSTRAP_SEED);
    let mut summarize = |records: &[&TaskRecord], name: &str| {
        let pick = |f: fn(&Scores) -> f64| -> Vec<f64> {
            records.iter().map(|r| f(&r.scores[name])).collect()
        };
        Summary {
            tasks: records.len(),
            normalized_return: bootstrap(
                &pick(|s| s.normalized_return),
                config.resamples,
                CONFIDENCE,
                &mut rng,
            ),
            success_rate: bootstrap(
                &pick(|s| s.success_rate),
                config.resamples,
                CONFIDENCE,
                &mut rng,
            ),
        }
    };
    let all: Vec<&TaskRecord> = records.iter().collect();
    let mut methods = Vec::new();
    for (name, description) in METHODS {
        let mut by_kind = BTreeMap::new();
        for kind in TaskKind::ALL {
            let of_kind: Vec<&TaskRecord> = records.iter().filter(|r| r.kind == kind).collect();
            if !of_kind.is_empty() {
                by_kind.insert(kind_name(kind).to_string(), summarize(&of_kind, name));
            }
        }
        methods.push(SuiteSummary {
            name: name.to_string(),
            description: description.to_string(),
            all: summarize(&all, name),
            by_kind,
        });
    }
    let gaps: Vec<f64> = records.iter().map(|r| r.solver.relative_gap).collect();
    let solver = SolverSummary {
        relative_gap: bootstrap(&gaps, config.resamples, CONFIDENCE, &mut rng),
        max_relative_gap: gaps.iter().copied().fold(0.0, f64::max),
        max_relative_gap_bound: records
            .iter()
            .map(|r| r.solver.relative_gap_bound)
            .try_fold(0.0, |m, b| b.map(|b| f64::max(m, b))),
        max_violation: records
            .iter()
            .map(|r| r.solver.max_violation)
            .fold(f64::NEG_INFINITY, f64::max),
        max_excess: records
            .iter()
            .map(|r| r.solver.max_excess)
            .fold(f64::NEG_INFINITY, f64::max),
        mean_passes: records
            .iter()
            .map(|r| f64::from(r.solver.passes))
            .sum::<f64>()
            / records.len().max(1) as f64,
    };
    Ok(EvalReport {
        env: world.map.name.clone(),
        slip: world.slip,
        n_states: ns,
        k: artifact.k(),
        gamma,
        seed: config.seed,
        suite: config.suite,
        confidence: CONFIDENCE,
        resamples: config.resamples,
        methods,
        solver,
        tasks: records,
    })
}

/// The report as a short table: each method's mean and interval, then the solver's figures.
pub fn table(report: &EvalReport) -> String {
    let pct = (report.confidence * 100.0).round();
    let mut out = format!(
        "{} (slip {}, {} cells), k = {}, {} tasks (seed {}): mean [{pct}% bootstrap CI] over tasks\n",
        report.env,
        report.slip,
        report.n_states,
        report.k,
        report.tasks.len(),
        report.seed
    );
    out += &format!(
        "{:<12} {:<24} {:<24}\n",
        "method", "normalized return", "success"
    );
    for m in &report.methods {
        out += &format!(
            "{:<12} {:<24} {:<24}\n",
            m.name, m.all.normalized_return, m.all.success_rate
        );
    }
    let s = &report.solver;
    let bound = s
        .max_relative_gap_bound
        .map_or("none".to_string(), |b| format!("{b:.1e}"));
    out +=
        &format!(
        "device solver: relative gap to the exact reference {:.1e} [{:.1e}, {:.1e}], max {:.1e} \
         (certified bound {bound}), max violation {:.1e} ({} the rows' tolerances), {:.0} \
         passes per solve\n",
        s.relative_gap.mean,
        s.relative_gap.low,
        s.relative_gap.high,
        s.max_relative_gap,
        s.max_violation,
        if s.max_excess <= 0.0 { "within" } else { "BEYOND" },
        s.mean_passes
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_intervals_contain_the_mean_and_shrink_with_more_tasks() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let few: Vec<f64> = (0..10).map(|i| f64::from(i % 3)).collect();
        let many: Vec<f64> = (0..1000).map(|i| f64::from(i % 3)).collect();
        let a = bootstrap(&few, 2000, 0.95, &mut rng);
        let b = bootstrap(&many, 2000, 0.95, &mut rng);
        assert!(
            (a.mean - 0.9).abs() < 1e-12 && a.low < a.mean && a.mean < a.high,
            "{a:?}"
        );
        assert!(b.high - b.low < (a.high - a.low) / 5.0, "{a:?} {b:?}");
        // The mean of 0, 1, 2 repeated has a standard error of about sqrt(2/3)/sqrt(1000).
        let half = (b.high - b.low) / 2.0;
        assert!(
            (half - 1.96 * (2.0f64 / 3.0).sqrt() / 1000f64.sqrt()).abs() < 0.01,
            "{b:?}"
        );
        let same = bootstrap(&[0.5; 4], 100, 0.95, &mut rng);
        assert_eq!((same.low, same.mean, same.high), (0.5, 0.5, 0.5));
        assert!(bootstrap(&[], 10, 0.95, &mut rng).mean.is_nan());
        let mut r1 = ChaCha8Rng::seed_from_u64(9);
        let mut r2 = ChaCha8Rng::seed_from_u64(9);
        assert_eq!(
            bootstrap(&few, 500, 0.9, &mut r1),
            bootstrap(&few, 500, 0.9, &mut r2)
        );
    }
}
