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

use crate::data::codebook::CodebookKind;
use crate::data::explore::{explore, ExploreConfig};
use crate::eval::continuous_demo::{actions_of, ScoreList, TaskSource};
use crate::eval::continuous_reference::{Reference, ReferenceConfig};
use crate::eval::continuous_rollout::{evaluate_cells, evaluate_random, starts, Runs};
use crate::eval::continuous_tasks::ContinuousKind;
use crate::eval::stats::{
    bootstrap, paired_test, Interval, PairedComparison, CONFIDENCE, RESAMPLES,
};
use crate::eval::study::run_parallel;
use crate::eval::study::TUNING_SEED_BASE;
use crate::learn::training::Learner;
use crate::methods::{Method, MethodConfig, Setting};
use crate::world::{PendulumEnv, PointMassEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::error::Error;
use std::fmt::Write;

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
    /// Tuning seeds (`TUNING_SEED_BASE + i`), each with its own data and tasks.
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
            tuning_seeds: 1,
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

/// One method on one seed: its mean scores over the seed's tasks.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedScores {
    /// The seed.
    pub seed: u64,
    /// Mean normalized return over all tasks.
    pub normalized_return: f64,
    /// Mean success rate over all tasks.
    pub success_rate: f64,
    /// `(kind, normalized return, success rate)` per task kind.
    pub per_kind: Vec<(ContinuousKind, f64, f64)>,
}

/// Means over seeds of one task kind.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KindEstimate {
    /// The task kind.
    pub kind: ContinuousKind,
    /// Normalized return.
    pub normalized_return: Interval,
    /// Success rate.
    pub success_rate: Interval,
}

/// One method on one plant.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodSummary {
    /// The method.
    pub method: Method,
    /// The configuration the tuning chose.
    pub config: MethodConfig,
    /// Mean normalized return of every candidate on the tuning seeds, in grid order.
    pub tuning: Vec<f64>,
    /// Normalized return over all tasks.
    pub normalized_return: Interval,
    /// Success rate over all tasks.
    pub success_rate: Interval,
    /// The same per task kind.
    pub per_kind: Vec<KindEstimate>,
    /// PSM minus this method on normalized return, paired by seed (absent for PSM).
    pub psm_minus_this: Option<PairedComparison>,
    /// Per-seed scores, in seed order.
    pub per_seed: Vec<SeedScores>,
}

/// One plant's results.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WorldSummary {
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
    /// The methods.
    pub methods: Vec<MethodSummary>,
}

/// The continuous study's results (`continuous.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContinuousResults {
    /// The settings.
    pub config: ContinuousStudyConfig,
    /// Per plant.
    pub worlds: Vec<WorldSummary>,
}

/// One seed of one plant: every method's scores, the reference's success and the coverage.
struct SeedRun {
    methods: Vec<SeedScores>,
    reference_success: f64,
    coverage: f64,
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
    let mut lists = vec![ScoreList::default(); trained.len()];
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
        let best = evaluate_cells(
            env,
            &reference.fine,
            task,
            config.gamma,
            &runs,
            &best_actions,
        );
        reference_success += best.success_rate / tasks.len() as f64;
        let reward = task.cell_reward(env);
        for (method, list) in trained.iter().zip(&mut lists) {
            let actions = actions_of(&method.policy(&reward));
            let outcome = evaluate_cells(env, env, task, config.gamma, &runs, &actions);
            list.push(task, outcome, random, best.mean_return);
        }
    }
    let methods = lists
        .iter()
        .map(|list| {
            let mean = list.mean();
            SeedScores {
                seed,
                normalized_return: mean.normalized_return,
                success_rate: mean.success_rate,
                per_kind: mean
                    .per_kind
                    .iter()
                    .map(|k| (k.kind, k.normalized_return, k.success_rate))
                    .collect(),
            }
        })
        .collect();
    Ok(SeedRun {
        methods,
        reference_success,
        coverage: dataset.coverage(),
    })
}

/// The candidates of `method`: its tuning grid, with the study's codebook for PSM and GPI.
fn grid(config: &ContinuousStudyConfig, method: Method) -> Vec<MethodConfig> {
    method.tuning_grid_with(config.codebook, config.learner)
}

/// One method's tuning: the chosen configuration (the first best) and every candidate's mean
/// normalized return on the tuning seeds (empty for a method with one candidate, not tried).
type Tuned = (MethodConfig, Vec<f64>);

/// The tuning of every method of the study.
fn tune<E: TaskSource>(
    env: &E,
    reference: &Reference<E>,
    config: &ContinuousStudyConfig,
    data: PlantData,
    progress: &(impl Fn() + Sync),
) -> Result<Vec<Tuned>, Box<dyn Error>> {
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
            let means: Vec<f64> = (0..grid.len())
                .map(|c| {
                    let mine: Vec<f64> = jobs
                        .iter()
                        .zip(&scores)
                        .filter(|((jm, jc, _), _)| (*jm, *jc) == (m, c))
                        .map(|(_, &v)| v)
                        .collect();
                    mine.iter().sum::<f64>() / mine.len().max(1) as f64
                })
                .collect();
            let mut chosen = 0;
            for (c, &v) in means.iter().enumerate() {
                if v > means[chosen] {
                    chosen = c;
                }
            }
            let tried = if grid.len() > 1 { means } else { Vec::new() };
            (grid[chosen].clone(), tried)
        })
        .collect())
}

fn run_world<E: TaskSource>(
    env: &E,
    config: &ContinuousStudyConfig,
    data: PlantData,
    progress: &(impl Fn() + Sync),
) -> Result<WorldSummary, Box<dyn Error>> {
    let reference = Reference::build(env, &config.reference);
    let tuned = tune(env, &reference, config, data, progress)?;
    let chosen: Vec<MethodConfig> = tuned.iter().map(|t| t.0.clone()).collect();
    let seeds: Vec<u64> = (0..config.seeds as u64).collect();
    let runs = run_parallel(
        &seeds,
        config.threads,
        |&seed| run_seed(env, &reference, config, data, &chosen, seed),
        progress,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(0xC047_B007);
    let mut estimate = |xs: &[f64]| bootstrap(xs, config.resamples, CONFIDENCE, &mut rng);
    let per_method: Vec<Vec<SeedScores>> = (0..config.methods.len())
        .map(|m| runs.iter().map(|r| r.methods[m].clone()).collect())
        .collect();
    let returns =
        |m: usize| -> Vec<f64> { per_method[m].iter().map(|s| s.normalized_return).collect() };
    let psm = config.methods.iter().position(|&m| m == Method::Psm);
    let mut methods = Vec::new();
    for (m, &method) in config.methods.iter().enumerate() {
        let seeds = &per_method[m];
        let kinds: Vec<ContinuousKind> = seeds
            .first()
            .map(|s| s.per_kind.iter().map(|k| k.0).collect())
            .unwrap_or_default();
        let per_kind = kinds
            .iter()
            .enumerate()
            .map(|(j, &kind)| {
                let ret: Vec<f64> = seeds.iter().map(|s| s.per_kind[j].1).collect();
                let suc: Vec<f64> = seeds.iter().map(|s| s.per_kind[j].2).collect();
                KindEstimate {
                    kind,
                    normalized_return: estimate(&ret),
                    success_rate: estimate(&suc),
                }
            })
            .collect();
        let ret = returns(m);
        let suc: Vec<f64> = seeds.iter().map(|s| s.success_rate).collect();
        let psm_minus_this = psm.filter(|&p| p != m).map(|p| {
            let mut rng = ChaCha8Rng::seed_from_u64(0xC047_9A1D ^ m as u64);
            paired_test(&returns(p), &ret, config.resamples, CONFIDENCE, &mut rng)
        });
        methods.push(MethodSummary {
            method,
            config: tuned[m].0.clone(),
            tuning: tuned[m].1.clone(),
            normalized_return: estimate(&ret),
            success_rate: estimate(&suc),
            per_kind,
            psm_minus_this,
            per_seed: seeds.clone(),
        });
    }
    let n = runs.len().max(1) as f64;
    Ok(WorldSummary {
        world: env.name().to_string(),
        n_cells: env.n_cells(),
        n_actions: env.n_actions(),
        k: data.k,
        reference_cells: reference.fine.n_cells(),
        reference_success_rate: runs.iter().map(|r| r.reference_success).sum::<f64>() / n,
        coverage: runs.iter().map(|r| r.coverage).sum::<f64>() / n,
        methods,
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

/// Runs the study; `progress()` is called after each seed of each plant.
pub fn run(
    config: &ContinuousStudyConfig,
    progress: impl Fn() + Sync,
) -> Result<ContinuousResults, Box<dyn Error>> {
    let mut worlds = Vec::new();
    for name in &config.worlds {
        worlds.push(match name.as_str() {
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
        });
    }
    Ok(ContinuousResults {
        config: config.clone(),
        worlds,
    })
}

/// The results as Markdown tables: one per plant, methods by row, with 95% intervals.
pub fn markdown(results: &ContinuousResults) -> String {
    let mut out = String::new();
    for w in &results.worlds {
        let kinds: Vec<ContinuousKind> = w
            .methods
            .first()
            .map(|m| m.per_kind.iter().map(|k| k.kind).collect())
            .unwrap_or_default();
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
            let _ = write!(header, " {} return | {} success |", k.name(), k.name());
            rule += "---|---|";
        }
        header += " PSM − method (p) |";
        rule += "---|";
        let _ = writeln!(out, "{header}\n{rule}");
        for m in &w.methods {
            let mut row = format!(
                "| {} | {} | {} |",
                m.method.name(),
                m.normalized_return,
                m.success_rate
            );
            for k in &m.per_kind {
                let _ = write!(row, " {} | {} |", k.normalized_return, k.success_rate);
            }
            match &m.psm_minus_this {
                Some(c) => {
                    let _ = write!(row, " {:+.3} (p {:.3}) |", c.difference.mean, c.p_value);
                }
                None => row += " — |",
            }
            let _ = writeln!(out, "{row}");
        }
        out += "\n";
    }
    out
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
            methods: vec![Method::Psm, Method::Gpi, Method::UniformSrGreedy],
            reference: ReferenceConfig {
                factor: 2,
                samples: 8,
                seed: 0,
            },
            resamples: 100,
            ..ContinuousStudyConfig::default()
        };
        let results = run(&config, || {}).unwrap();
        let w = &results.worlds[0];
        assert_eq!(
            (w.world.as_str(), w.n_cells, w.methods.len()),
            ("pointmass", 30, 3)
        );
        for m in &w.methods {
            assert_eq!(m.per_seed.len(), 2);
            let e = m.normalized_return;
            assert!(e.low <= e.mean && e.mean <= e.high, "{m:?}");
            assert_eq!(m.per_kind.len(), 2);
            assert_eq!(m.psm_minus_this.is_none(), m.method == Method::Psm);
            // PSM and GPI try their whole grid on the tuning seed and run the best of it: two
            // candidates in closed form (the TD settings drop out), four for the others.
            let tried = m.tuning.len();
            assert_eq!(
                tried,
                match m.method {
                    Method::UniformSrGreedy => 0,
                    Method::Psm | Method::Gpi => 2,
                    _ => 4,
                }
            );
            if tried > 0 {
                let best = m.tuning.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let chosen = grid(&config, m.method).iter().position(|c| *c == m.config);
                assert_eq!(m.tuning[chosen.unwrap()], best, "{m:?}");
            }
        }
        // Tuning: PSM's and GPI's two candidates on one seed; then the two evaluation seeds.
        assert_eq!(job_count(&config), 2 + 2 + 2);
        let table = markdown(&results);
        assert!(table.contains("| uniform_sr_greedy |") && table.contains("reach_avoid"));
        let bad = ContinuousStudyConfig {
            worlds: vec!["moon".into()],
            ..config
        };
        assert!(run(&bad, || {}).unwrap_err().to_string().contains("moon"));
    }
}
