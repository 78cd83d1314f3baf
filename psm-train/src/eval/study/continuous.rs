//! The continuous part of `psm eval` (`--worlds pointmass,pendulum`): every method learned from
//! the same seeded exploration data of the plant, its greedy cell policy rolled out in the
//! continuous simulator on the seed's tasks, normalized between random actions and the fine
//! value-iteration reference, over several seeds with 95% bootstrap intervals and paired
//! tests of PSM against each baseline.
//!
//! Like the grid-world study, every method is tuned with the same budget: each candidate of its
//! tuning grid runs on the tuning seeds (apart from the evaluation seeds, with their own data
//! and tasks), and the best mean normalized return there picks the configuration the
//! evaluation seeds run. PSM and GPI use the study's codebook.

use super::per_task::{ModelRegret, TaskOutcome, TaskRecord, TaskReport};
use super::report::{
    kind_comparison_markdown, kind_comparisons, Comparison, KindSeeds, MethodResult, Metrics,
    Order, Results,
};
use super::scoring::TaskScore;
use super::{Candidate, Tuning};
use crate::data::codebook::CodebookKind;
use crate::data::explore::{explore, ExploreConfig};
use crate::eval::continuous_demo::{actions_of, ContinuousScores, ScoreList, TaskSource};
use crate::eval::continuous_reference::{Reference, ReferenceConfig};
use crate::eval::continuous_rollout::{evaluate_cells, evaluate_random, starts, Runs};
use crate::eval::continuous_tasks::{ContinuousKind, Region};
use crate::eval::stats::{bootstrap, paired_test, CONFIDENCE, RESAMPLES};
use crate::eval::study::run_parallel;
use crate::eval::study::TUNING_SEED_BASE;
use crate::learn::training::Learner;
use crate::methods::{model_based, Method, MethodConfig, Setting, ZeroShot};
use crate::world::{PendulumEnv, PointMassEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::error::Error;
use std::fmt::Write;
use std::time::Instant;

/// Mixed into a seed for the exploration data, the tasks and the starts.
pub(crate) const DATA_SEED: u64 = 0xC047_DA7A;
pub(crate) const TASK_SEED: u64 = 0xC047_7A5C;
const START_SEED: u64 = 0xC047_57A7;

/// The continuous plants the study knows, by name.
pub const CONTINUOUS_WORLDS: [&str; 2] = ["pointmass", "pendulum"];

/// Settings of the continuous study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContinuousStudyConfig {
    /// Plants, in report order (names of [`CONTINUOUS_WORLDS`]).
    pub worlds: Vec<String>,
    /// Evaluation seeds `0..seeds`.
    pub seeds: usize,
    /// Representation size of every method per plant: point mass, pendulum. Each is below
    /// the plant's cells (30 and 180): at `k ≥ 30` on the point mass Laplacian + SF's basis is
    /// complete and it is uniform-SR greedy exactly.
    pub k: (usize, usize),
    /// Tuning seeds (`TUNING_SEED_BASE + i`), each with its own data and tasks: 2 by default, as
    /// in the grid study (one did not tell the pendulum's candidates apart).
    pub tuning_seeds: usize,
    /// The codebook of PSM and GPI.
    pub codebook: CodebookKind,
    /// How PSM and GPI fit their basis.
    pub learner: Learner,
    /// Discount factor.
    pub gamma: f64,
    /// Exploration ticks per seed: point mass, pendulum.
    pub transitions: (usize, usize),
    /// Tasks per seed: point mass (reach, reach-avoid), pendulum (swing-up, hold).
    pub tasks: ((usize, usize), (usize, usize)),
    /// Rollouts (start states) per task.
    pub starts: usize,
    /// Methods, in report order.
    pub methods: Vec<Method>,
    /// The reference's fine model.
    pub reference: ReferenceConfig,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Worker threads.
    pub threads: usize,
}

impl Default for ContinuousStudyConfig {
    fn default() -> Self {
        ContinuousStudyConfig {
            worlds: CONTINUOUS_WORLDS.iter().map(|w| w.to_string()).collect(),
            seeds: 10,
            k: (16, 32),
            tuning_seeds: 2,
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            gamma: 0.95,
            transitions: (20_000, 40_000),
            tasks: ((6, 3), (1, 3)),
            starts: 50,
            methods: Method::ALL.to_vec(),
            reference: ReferenceConfig::default(),
            resamples: RESAMPLES,
            threads: 2,
        }
    }
}

/// What a plant was run on: the continuous counterpart of the grid study's
/// [`ConditionInfo`](super::report::ConditionInfo).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlantInfo {
    /// The plant.
    pub world: String,
    /// Cells (states of every method).
    pub n_cells: usize,
    /// Actions.
    pub n_actions: usize,
    /// Representation size of every method.
    pub k: usize,
    /// Fine cells of the reference.
    pub reference_cells: usize,
    /// Mean success rate of the reference over seeds and tasks.
    pub reference_success_rate: f64,
    /// Mean dataset coverage of `(cell, action)` pairs over seeds.
    pub coverage: f64,
}

/// The continuous study's results (`continuous.json`): the grid study's [`Results`] with each
/// plant a condition, without ablations (and without the Q error, which needs an exact `Q*`).
pub type ContinuousResults = Results<ContinuousStudyConfig, PlantInfo>;

/// The continuous study's task records (`continuous_tasks.json`): reward terms are regions.
pub type PlantTaskReport = TaskReport<(Region, f64)>;

/// One plant's results: what it was run on, per method (in study order) the tuning, the result
/// and the comparison of PSM with it (absent for PSM, or without PSM in the study), and the
/// evaluation seeds' task records.
struct PlantResults {
    info: PlantInfo,
    methods: Vec<(Tuning, MethodResult, Option<Comparison>)>,
    tasks: Vec<TaskRecord<(Region, f64)>>,
}

/// One seed of one plant: every method's scores, the reference's success, the coverage and the
/// seed's task records.
struct SeedRun {
    methods: Vec<ContinuousScores>,
    reference_success: f64,
    coverage: f64,
    tasks: Vec<TaskRecord<(Region, f64)>>,
}

/// A plant's data settings: exploration ticks, task counts and `k`.
#[derive(Clone, Copy)]
struct PlantData {
    transitions: usize,
    counts: (usize, usize),
    k: usize,
}

/// Learns every configuration of `methods` from seed `seed`'s data and rolls it out on the
/// seed's tasks.
fn run_seed<E: TaskSource>(
    env: &E,
    reference: &Reference<E>,
    config: &ContinuousStudyConfig,
    data: PlantData,
    methods: &[MethodConfig],
    seed: u64,
) -> Result<SeedRun, String> {
    let dataset = explore(
        env,
        &ExploreConfig::novelty(data.transitions, seed ^ DATA_SEED),
    );
    let setting = Setting {
        dataset: &dataset,
        k: data.k,
        gamma: config.gamma,
        seed,
    };
    let tasks = env.tasks(data.counts, seed ^ TASK_SEED);
    let trained = methods
        .iter()
        .map(|m| {
            m.train(&setting, env.layout()).map_err(|e| {
                let name = m.method().name();
                format!("{name} on {}, seed {seed}: {e}", env.name())
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let planner = model_based::train(&setting, &model_based::Config::default());
    let na = env.n_actions();
    let mut lists = vec![ScoreList::default(); trained.len()];
    let mut records = Vec::with_capacity(tasks.len());
    let mut reference_success = 0.0;
    for (i, task) in tasks.iter().enumerate() {
        let from = starts(env, config.starts, seed ^ START_SEED ^ ((i as u64) << 24));
        let runs = Runs {
            starts: &from,
            seed: seed.wrapping_mul(7919).wrapping_add(i as u64 * 1000),
            sensor_noise: 0.0,
        };
        let random = evaluate_random(env, task, config.gamma, &runs).mean_return;
        let best_actions = reference.plan(task, config.gamma);
        let (best, _) = evaluate_cells(
            env,
            &reference.fine,
            task,
            config.gamma,
            &runs,
            &best_actions,
        );
        reference_success += best.success_rate / tasks.len() as f64;
        let reward = task.cell_reward(env);
        let q_model = planner.q_values(&reward);
        let mut record = TaskRecord {
            seed,
            task: i,
            kind: task.kind.name(),
            rewards: task.rewards.clone(),
            model_value_max: q_model.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            methods: BTreeMap::new(),
        };
        for ((chosen, method), list) in methods.iter().zip(&trained).zip(&mut lists) {
            let actions = actions_of(&method.policy(&reward));
            let (outcome, visits) = evaluate_cells(env, env, task, config.gamma, &runs, &actions);
            let ticks: Vec<f64> = visits.iter().map(|&v| v as f64).collect();
            let (normalized_return, success_rate) =
                list.push(task, outcome, random, best.mean_return);
            record.methods.insert(
                chosen.method().name().to_string(),
                TaskOutcome {
                    normalized_return,
                    success_rate,
                    regret: ModelRegret::of(&q_model, &actions, na, &ticks),
                },
            );
        }
        records.push(record);
    }
    let methods = lists.iter().map(ScoreList::mean).collect();
    Ok(SeedRun {
        methods,
        reference_success,
        coverage: dataset.coverage(),
        tasks: records,
    })
}

/// The candidates of `method`: its tuning grid, with the study's codebook for PSM and GPI.
fn grid(config: &ContinuousStudyConfig, method: Method) -> Vec<MethodConfig> {
    method.tuning_grid_with(config.codebook, config.learner)
}

/// The tuning of every method of the study: each candidate's normalized return on every tuning
/// seed, and the first best by its mean (a method with one candidate is not tried).
fn tune<E: TaskSource>(
    env: &E,
    reference: &Reference<E>,
    config: &ContinuousStudyConfig,
    data: PlantData,
    progress: &(impl Fn() + Sync),
) -> Result<Vec<Tuning>, Box<dyn Error>> {
    let grids: Vec<Vec<MethodConfig>> = config.methods.iter().map(|&m| grid(config, m)).collect();
    let jobs: Vec<(usize, usize, u64)> = grids
        .iter()
        .enumerate()
        .filter(|(_, g)| g.len() > 1)
        .flat_map(|(m, g)| {
            (0..g.len()).flat_map(move |c| {
                (0..config.tuning_seeds as u64).map(move |t| (m, c, TUNING_SEED_BASE + t))
            })
        })
        .collect();
    let scores = run_parallel(
        &jobs,
        config.threads,
        |&(m, c, seed)| {
            let run = run_seed(env, reference, config, data, &grids[m][c..=c], seed)?;
            Ok(run.methods[0].normalized_return)
        },
        progress,
    )?;
    Ok(grids
        .into_iter()
        .enumerate()
        .map(|(m, grid)| {
            let candidates = grid
                .into_iter()
                .enumerate()
                .map(|(c, config)| Candidate {
                    config,
                    validation_normalized_return: jobs
                        .iter()
                        .zip(&scores)
                        .filter(|((jm, jc, _), _)| (*jm, *jc) == (m, c))
                        .map(|(_, &v)| v)
                        .collect(),
                })
                .collect();
            Tuning::choose(candidates)
        })
        .collect())
}

fn run_world<E: TaskSource>(
    env: &E,
    config: &ContinuousStudyConfig,
    data: PlantData,
    progress: &(impl Fn() + Sync),
) -> Result<PlantResults, Box<dyn Error>> {
    let reference = Reference::build(env, &config.reference);
    let tuned = tune(env, &reference, config, data, progress)?;
    let chosen: Vec<MethodConfig> = tuned.iter().map(|t| t.chosen_config().clone()).collect();
    let seeds: Vec<u64> = (0..config.seeds as u64).collect();
    let runs = run_parallel(
        &seeds,
        config.threads,
        |&seed| run_seed(env, &reference, config, data, &chosen, seed),
        progress,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(0xC047_B007);
    let mut estimate = |xs: &[f64]| bootstrap(xs, config.resamples, CONFIDENCE, &mut rng);
    let per_method: Vec<Vec<&ContinuousScores>> = (0..config.methods.len())
        .map(|m| runs.iter().map(|r| &r.methods[m]).collect())
        .collect();
    let returns =
        |m: usize| -> Vec<f64> { per_method[m].iter().map(|s| s.normalized_return).collect() };
    let successes =
        |m: usize| -> Vec<f64> { per_method[m].iter().map(|s| s.success_rate).collect() };
    let psm = config.methods.iter().position(|&m| m == Method::Psm);
    let kind_seeds = |m: usize| -> KindSeeds {
        let Some(first) = per_method[m].first() else {
            return KindSeeds::new();
        };
        (0..first.per_kind.len())
            .map(|j| {
                let of: Vec<f64> = per_method[m]
                    .iter()
                    .map(|s| s.per_kind[j].normalized_return)
                    .collect();
                (first.per_kind[j].kind.name().to_string(), of)
            })
            .collect()
    };
    let mut methods = Vec::new();
    for (m, tuning) in tuned.into_iter().enumerate() {
        let seeds = &per_method[m];
        let kinds: Vec<ContinuousKind> = seeds
            .first()
            .map(|s| s.per_kind.iter().map(|k| k.kind).collect())
            .unwrap_or_default();
        let mut by_kind = BTreeMap::new();
        for (j, kind) in kinds.iter().enumerate() {
            let ret: Vec<f64> = seeds
                .iter()
                .map(|s| s.per_kind[j].normalized_return)
                .collect();
            let suc: Vec<f64> = seeds.iter().map(|s| s.per_kind[j].success_rate).collect();
            let metrics = Metrics {
                normalized_return: estimate(&ret),
                success_rate: estimate(&suc),
                q_error: None,
            };
            by_kind.insert(kind.name().to_string(), metrics);
        }
        let (ret, suc) = (returns(m), successes(m));
        let comparison = psm.filter(|&p| p != m).map(|p| {
            let mut rng = ChaCha8Rng::seed_from_u64(0xC047_9A1D ^ m as u64);
            let mut test =
                |a: &[f64], b: &[f64]| paired_test(a, b, config.resamples, CONFIDENCE, &mut rng);
            let mut kind_rng = ChaCha8Rng::seed_from_u64(0xC047_4B1D ^ m as u64);
            Comparison {
                normalized_return: test(&returns(p), &ret),
                success_rate: test(&successes(p), &suc),
                by_kind: kind_comparisons(
                    &kind_seeds(p),
                    &kind_seeds(m),
                    config.resamples,
                    &mut kind_rng,
                ),
            }
        });
        let result = MethodResult {
            metrics: Metrics {
                normalized_return: estimate(&ret),
                success_rate: estimate(&suc),
                q_error: None,
            },
            per_seed: seeds
                .iter()
                .map(|s| TaskScore {
                    normalized_return: s.normalized_return,
                    success_rate: s.success_rate,
                    q_error: None,
                })
                .collect(),
            by_kind,
            config: tuning.chosen_config().clone(),
        };
        methods.push((tuning, result, comparison));
    }
    let n = runs.len().max(1) as f64;
    let info = PlantInfo {
        world: env.name().to_string(),
        n_cells: env.n_cells(),
        n_actions: env.n_actions(),
        k: data.k,
        reference_cells: reference.fine.n_cells(),
        reference_success_rate: runs.iter().map(|r| r.reference_success).sum::<f64>() / n,
        coverage: runs.iter().map(|r| r.coverage).sum::<f64>() / n,
    };
    let tasks = runs.into_iter().flat_map(|r| r.tasks).collect();
    Ok(PlantResults {
        info,
        methods,
        tasks,
    })
}

/// Tuning and seed jobs of a study (for a progress bar).
pub fn job_count(config: &ContinuousStudyConfig) -> usize {
    let tuning: usize = config
        .methods
        .iter()
        .map(|&m| grid(config, m).len())
        .filter(|&n| n > 1)
        .sum::<usize>()
        * config.tuning_seeds;
    config.worlds.len() * (tuning + config.seeds)
}

/// Runs the study, recording `command` as the command line that asked for it; `progress()` is
/// called after each seed of each plant. Returns the results and every evaluation task's record.
pub fn run(
    config: &ContinuousStudyConfig,
    command: &str,
    progress: impl Fn() + Sync,
) -> Result<(ContinuousResults, PlantTaskReport), Box<dyn Error>> {
    let start = Instant::now();
    let mut results = ContinuousResults {
        command: command.to_string(),
        elapsed_seconds: 0.0,
        config: config.clone(),
        conditions: BTreeMap::new(),
        methods: BTreeMap::new(),
        comparisons: BTreeMap::new(),
        tuning: BTreeMap::new(),
        ablations: None,
        order: Order::new(config.worlds.clone(), &config.methods),
    };
    let mut tasks = TaskReport::new(command.to_string());
    for name in &config.worlds {
        let plant = match name.as_str() {
            "pointmass" => run_world(
                &PointMassEnv::standard(),
                config,
                PlantData {
                    transitions: config.transitions.0,
                    counts: config.tasks.0,
                    k: config.k.0,
                },
                &progress,
            )?,
            "pendulum" => run_world(
                &PendulumEnv::standard(),
                config,
                PlantData {
                    transitions: config.transitions.1,
                    counts: config.tasks.1,
                    k: config.k.1,
                },
                &progress,
            )?,
            other => {
                return Err(format!(
                    "unknown continuous world '{other}' (available: {})",
                    CONTINUOUS_WORLDS.join(", ")
                )
                .into())
            }
        };
        let mut tuned = BTreeMap::new();
        for (&method, (tuning, result, comparison)) in config.methods.iter().zip(plant.methods) {
            results.insert_result(method, &plant.info.world, result);
            if let Some(comparison) = comparison {
                results.insert_comparison(method, &plant.info.world, comparison);
            }
            tuned.insert(method.name().to_string(), tuning);
        }
        results.tuning.insert(plant.info.world.clone(), tuned);
        tasks
            .conditions
            .insert(plant.info.world.clone(), plant.tasks);
        results
            .conditions
            .insert(plant.info.world.clone(), plant.info);
    }
    results.elapsed_seconds = start.elapsed().as_secs_f64();
    Ok((results, tasks))
}

/// The results as Markdown tables: one per plant, methods by row, with 95% intervals.
pub fn markdown(results: &ContinuousResults) -> String {
    let mut out = String::new();
    for world in &results.order.conditions {
        let Some(w) = results.conditions.get(world) else {
            continue;
        };
        let of = |method: &str| {
            results
                .methods
                .get(method)
                .and_then(|m| m.conditions.get(world))
        };
        let kinds: Vec<&str> = ContinuousKind::ALL
            .iter()
            .map(|k| k.name())
            .filter(|k| {
                results
                    .order
                    .methods
                    .first()
                    .and_then(|m| of(m))
                    .is_some_and(|r| r.by_kind.contains_key(*k))
            })
            .collect();
        let _ = writeln!(
            out,
            "### {} ({} cells × {} actions, k = {}, {} seeds, {} tuning seed(s), reference: VI on {} fine cells, success {:.3}; coverage {:.3})\n",
            w.world,
            w.n_cells,
            w.n_actions,
            w.k,
            results.config.seeds,
            results.config.tuning_seeds,
            w.reference_cells,
            w.reference_success_rate,
            w.coverage
        );
        let mut header = "| method | normalized return | success |".to_string();
        let mut rule = "|---|---|---|".to_string();
        for k in &kinds {
            let _ = write!(header, " {k} return | {k} success |");
            rule += "---|---|";
        }
        header += " PSM − method (p) |";
        rule += "---|";
        let _ = writeln!(out, "{header}\n{rule}");
        for method in &results.order.methods {
            let Some(r) = of(method) else {
                continue;
            };
            let mut row = format!(
                "| {method} | {} | {} |",
                r.metrics.normalized_return, r.metrics.success_rate
            );
            for k in &kinds {
                match r.by_kind.get(*k) {
                    Some(m) => {
                        let _ = write!(row, " {} | {} |", m.normalized_return, m.success_rate);
                    }
                    None => row += " – | – |",
                }
            }
            match results.comparisons.get(method).and_then(|c| c.get(world)) {
                Some(c) => {
                    let t = &c.normalized_return;
                    let _ = write!(row, " {:+.3} (p {:.3}) |", t.difference.mean, t.p_value);
                }
                None => row += " — |",
            }
            let _ = writeln!(out, "{row}");
        }
        out += "\n";
    }
    out + &kind_comparison_markdown(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiny_continuous_study_reports_every_method_with_intervals() {
        let config = ContinuousStudyConfig {
            worlds: vec!["pointmass".into()],
            seeds: 2,
            k: (8, 8),
            transitions: (3000, 3000),
            tasks: ((2, 1), (1, 1)),
            starts: 10,
            methods: vec![
                Method::Psm,
                Method::Gpi,
                Method::UniformSrGreedy,
                Method::ModelBased,
            ],
            reference: ReferenceConfig {
                factor: 2,
                samples: 8,
                seed: 0,
            },
            resamples: 100,
            ..ContinuousStudyConfig::default()
        };
        let (results, tasks) = run(&config, "test", || {}).unwrap();
        let w = &results.conditions["pointmass"];
        assert_eq!((w.world.as_str(), w.n_cells), ("pointmass", 30));
        assert_eq!(results.order.methods.len(), 4);
        assert_eq!(results.methods.len(), 4);
        for (name, entry) in &results.methods {
            let r = &entry.conditions["pointmass"];
            assert_eq!(r.per_seed.len(), 2);
            let e = r.metrics.normalized_return;
            assert!(e.low <= e.mean && e.mean <= e.high, "{r:?}");
            // The plants have no exact `Q*`: no Q error anywhere.
            assert!(r.metrics.q_error.is_none() && r.per_seed.iter().all(|s| s.q_error.is_none()));
            let kinds: Vec<&str> = r.by_kind.keys().map(|k| k.as_str()).collect();
            assert_eq!(kinds, ["reach", "reach_avoid"]);
            let compared = results.comparisons.get(name).map(|c| &c["pointmass"]);
            assert_eq!(compared.is_none(), name == "psm");
            // Every method with something to tune tries its four candidates on the two tuning
            // seeds and runs the best of them on average (PSM and GPI in closed form: four
            // advantage weights); a method with one candidate is not tried.
            let t = &results.tuning["pointmass"][name];
            assert_eq!(t.chosen_config(), &r.config);
            let tried: Vec<f64> = t
                .candidates
                .iter()
                .flat_map(|c| c.validation_normalized_return.iter().copied())
                .collect();
            assert_eq!(
                (t.candidates.len(), tried.len()),
                match name.as_str() {
                    "uniform_sr_greedy" | "model_based" => (1, 0),
                    _ => (4, 8),
                }
            );
            let means: Vec<f64> = t
                .candidates
                .iter()
                .map(|c| {
                    c.validation_normalized_return.iter().sum::<f64>() / config.tuning_seeds as f64
                })
                .collect();
            if means.len() > 1 {
                let best = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                assert_eq!(means[t.chosen], best);
            }
        }
        let json = serde_json::to_value(&results).unwrap();
        let psm = &json["methods"]["psm"]["pointmass"];
        assert!(psm["normalized_return"]["low"].is_f64() && psm.get("q_error").is_none());
        // No ablations on the plants: the field is left out.
        assert!(json.get("ablations").is_none());
        // Tuning: PSM's and GPI's four candidates on two seeds; then the two evaluation seeds.
        assert_eq!(job_count(&config), 2 * 4 + 2 * 4 + 2);
        // Every evaluation task is recorded, with each method; a seed's mean over its records
        // is the seed's score, and planning on the data's model never acts below its own best.
        let records = &tasks.conditions["pointmass"];
        assert_eq!(records.len(), 2 * 3);
        for (name, entry) in &results.methods {
            for (seed, score) in entry.conditions["pointmass"].per_seed.iter().enumerate() {
                let of_seed: Vec<f64> = records
                    .iter()
                    .filter(|r| r.seed == seed as u64)
                    .map(|r| r.methods[name].normalized_return)
                    .collect();
                let mean = of_seed.iter().sum::<f64>() / of_seed.len() as f64;
                assert!(
                    (mean - score.normalized_return).abs() < 1e-12,
                    "{name} {seed}"
                );
            }
        }
        assert!(records
            .iter()
            .all(|r| r.methods["model_based"].regret.worse_cells == 0));
        assert!(records
            .iter()
            .any(|r| r.methods["uniform_sr_greedy"].regret.worse_share > 0.0));
        assert!(records.iter().all(|r| r
            .methods
            .values()
            .all(|o| (0.0..=1.0).contains(&o.regret.worse_share))));
        assert!(tasks.markdown(&results.order).contains("### pointmass"));
        // Per task kind, PSM is paired with each baseline over the seeds: the mean difference
        // is the difference of the kinds' means.
        let gpi = &results.comparisons["gpi"]["pointmass"];
        for kind in ["reach", "reach_avoid"] {
            let t = &gpi.by_kind[kind];
            let mean = |m: &str| {
                results.methods[m].conditions["pointmass"].by_kind[kind]
                    .normalized_return
                    .mean
            };
            assert_eq!(t.n, 2);
            assert!(
                (t.difference.mean - (mean("psm") - mean("gpi"))).abs() < 1e-12,
                "{t:?}"
            );
        }
        let table = markdown(&results);
        assert!(table.contains("| gpi | reach_avoid |"), "{table}");
        assert!(table.contains("| uniform_sr_greedy |") && table.contains("reach_avoid"));
        let bad = ContinuousStudyConfig {
            worlds: vec!["moon".into()],
            ..config
        };
        assert!(run(&bad, "test", || {})
            .unwrap_err()
            .to_string()
            .contains("moon"));
    }
}
