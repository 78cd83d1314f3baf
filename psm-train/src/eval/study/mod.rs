//! The replication study (`psm eval --out DIR`): every method on every world and slip, learned
//! from the same seeded reward-free dataset with the same `k`, tuned with the same budget on
//! validation tasks, scored on held-out tasks against value iteration on the true model, over
//! several seeds; then the ablations of PSM. [`report`] turns the runs into means with bootstrap
//! intervals and paired tests, [`figures`] into PNGs. [`continuous`] is the study of the
//! continuous plants (`--worlds pointmass,pendulum`), [`per_task`] its record of every task.
//!
//! A seed changes the dataset, the task split, the codebook and every method's initialization.
//! Tuning uses its own seeds (never the evaluation seeds) and the validation tasks only.

pub mod continuous;
pub mod figures;
pub mod per_task;
pub mod report;
pub mod scoring;

use crate::artifact::export::RowEncoding;
use crate::data::codebook::CodebookKind;
use crate::data::dataset::{Dataset, DatasetError};
use crate::eval::tasks::{generate_split, SplitSize, Task};
use crate::learn::training::Learner;
use crate::methods::psm::{self, Quantization};
use crate::methods::{Method, MethodConfig, Setting, ZeroShot};
use crate::world::grid::GridWorld;
use crate::world::maps::GridMap;
use crate::world::model::{Policy, TabularModel};
use per_task::ModelRegret;
use scoring::{TaskOracle, TaskScore};
use serde::Serialize;
use std::error::Error;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Tuning seeds start here, apart from the evaluation seeds `0, 1, …`.
pub const TUNING_SEED_BASE: u64 = 1_000_000;

/// Mixed into a seed for the dataset, the task split and the methods, so they are drawn apart.
const DATASET_SEED: u64 = 0xDA7A_5EED;
const SPLIT_SEED: u64 = 0x5B17_5EED;
const METHOD_SEED: u64 = 0x3E7D_5EED;

/// A world of the study: a map and its name in the report.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldSpec {
    /// Report name: the built-in's name or a map file's stem.
    pub name: String,
    /// The map.
    pub map: GridMap,
}

/// How each seed's reward-free dataset is collected.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum DatasetSpec {
    /// Every `(s, a, s')` weighted by its probability (no seed dependence).
    Enumerated,
    /// Random walks with uniformly random starts and actions.
    Walks {
        /// Total transitions.
        transitions: usize,
        /// Steps per walk.
        episode_len: usize,
    },
}

impl DatasetSpec {
    /// The dataset of `world` for `seed`.
    pub fn collect(&self, world: &GridWorld, seed: u64) -> Result<Dataset, DatasetError> {
        match *self {
            DatasetSpec::Enumerated => Ok(Dataset::enumerate(world)),
            DatasetSpec::Walks {
                transitions,
                episode_len,
            } => Dataset::random_walks(world, transitions, episode_len, seed ^ DATASET_SEED),
        }
    }

    /// A short label (`enumerated`, `walks 20000×50`).
    pub fn label(&self) -> String {
        match self {
            DatasetSpec::Enumerated => "enumerated".into(),
            DatasetSpec::Walks {
                transitions,
                episode_len,
            } => format!("walks {transitions}x{episode_len}"),
        }
    }
}

/// The ablations of PSM the study can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ablation {
    /// Basis dimension `k` (Laplacian + SF alongside, the other method whose size is `k`).
    K,
    /// Codebook size.
    Codebook,
    /// Dataset coverage: enumerated vs random walks of several lengths.
    Coverage,
    /// Precision of `φ` at inference: f32, int16, int8.
    Quantization,
    /// Slip probability of the world.
    Slip,
    /// TD-learned vs closed-form basis.
    Basis,
    /// Codebook kind × `k` × encoding (f64 on the host, the shipped int8 on the device solver)
    /// on every condition of the study, each basis trained once for both encodings.
    Kind,
}

impl Ablation {
    /// Every ablation.
    pub const ALL: [Ablation; 7] = [
        Ablation::K,
        Ablation::Codebook,
        Ablation::Coverage,
        Ablation::Quantization,
        Ablation::Slip,
        Ablation::Basis,
        Ablation::Kind,
    ];

    /// The report name.
    pub fn name(self) -> &'static str {
        match self {
            Ablation::K => "k",
            Ablation::Codebook => "codebook",
            Ablation::Coverage => "coverage",
            Ablation::Quantization => "quantization",
            Ablation::Slip => "slip",
            Ablation::Basis => "basis",
            Ablation::Kind => "codebook_kind",
        }
    }

    /// The ablation of a report name.
    pub fn parse(name: &str) -> Option<Ablation> {
        Ablation::ALL.into_iter().find(|a| a.name() == name)
    }
}

/// Where and how the ablations run.
#[derive(Clone, Debug, PartialEq)]
pub struct AblationConfig {
    /// Which ablations.
    pub kinds: Vec<Ablation>,
    /// Seeds per variant.
    pub seeds: usize,
    /// Basis dimensions of the `k` ablation.
    pub k_values: Vec<usize>,
    /// Codebook sizes of the codebook ablation.
    pub codes: Vec<usize>,
    /// Datasets of the coverage ablation.
    pub coverage: Vec<DatasetSpec>,
    /// Slips of the slip ablation.
    pub slips: Vec<f64>,
    /// Codebook kinds of the kind ablation.
    pub codebooks: Vec<CodebookKind>,
    /// Basis dimensions of the kind ablation.
    pub kind_k_values: Vec<usize>,
    /// Task split of the ablations (smaller than the main one: the host-exact variants are slow).
    pub split: SplitSize,
}

impl Default for AblationConfig {
    fn default() -> Self {
        AblationConfig {
            kinds: Vec::new(),
            seeds: 5,
            k_values: vec![8, 16, 32, 64, 128, 256],
            codes: vec![32, 64, 128, 256, 512],
            coverage: vec![
                DatasetSpec::Enumerated,
                DatasetSpec::Walks {
                    transitions: 2_000,
                    episode_len: 50,
                },
                DatasetSpec::Walks {
                    transitions: 5_000,
                    episode_len: 50,
                },
                DatasetSpec::Walks {
                    transitions: 20_000,
                    episode_len: 50,
                },
            ],
            slips: vec![0.0, 0.1, 0.2, 0.3],
            codebooks: CodebookKind::ALL.to_vec(),
            kind_k_values: vec![8, 16, 32, 64],
            split: SplitSize {
                goals: 20,
                validation_share: 0.0,
                weighted: 3,
                hazards: 3,
                dense: 2,
            },
        }
    }
}

/// Settings of a study.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyConfig {
    /// Worlds, in report order; the ablations run on the first.
    pub worlds: Vec<WorldSpec>,
    /// Slip probabilities each world is run with.
    pub slips: Vec<f64>,
    /// Evaluation seeds `0..seeds`.
    pub seeds: usize,
    /// Tuning seeds (`TUNING_SEED_BASE + i`), each a fresh dataset and split.
    pub tuning_seeds: usize,
    /// Representation size of every method.
    pub k: usize,
    /// Discount factor.
    pub gamma: f64,
    /// How each seed's dataset is collected.
    pub dataset: DatasetSpec,
    /// Validation and test tasks per seed.
    pub split: SplitSize,
    /// Methods compared, in report order.
    pub methods: Vec<Method>,
    /// The codebook of PSM and GPI (every candidate of their tuning grids).
    pub codebook: CodebookKind,
    /// How PSM and GPI fit their basis (every candidate of their tuning grids).
    pub learner: Learner,
    /// How PSM's artifact stores each row's scale and offset (every candidate).
    pub encoding: RowEncoding,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Worker threads.
    pub threads: usize,
    /// Ablations of PSM.
    pub ablations: AblationConfig,
}

impl StudyConfig {
    /// The candidates `method` is tuned over: its tuning grid, with the study's codebook and
    /// learner for the methods that have them.
    pub fn grid(&self, method: Method) -> Vec<MethodConfig> {
        let encoding = self.encoding;
        method
            .tuning_grid_with(self.codebook, self.learner)
            .into_iter()
            .map(|c| match c {
                MethodConfig::Psm(c) => MethodConfig::Psm(psm::Config { encoding, ..c }),
                other => other,
            })
            .collect()
    }

    /// The full study of the issue: fourrooms and maze, slip 0 and 0.2, 10 seeds.
    pub fn full() -> StudyConfig {
        let world = |name: &str| WorldSpec {
            name: name.into(),
            map: GridMap::builtin(name).expect("built-in maps parse"),
        };
        StudyConfig {
            worlds: vec![world("fourrooms"), world("maze")],
            slips: vec![0.0, 0.2],
            seeds: 10,
            tuning_seeds: 2,
            k: 32,
            gamma: 0.95,
            dataset: DatasetSpec::Walks {
                transitions: 20_000,
                episode_len: 50,
            },
            split: SplitSize {
                goals: 0,
                validation_share: 0.25,
                weighted: 5,
                hazards: 5,
                dense: 5,
            },
            methods: Method::ALL.to_vec(),
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            encoding: RowEncoding::default(),
            resamples: crate::eval::stats::RESAMPLES,
            threads: 2,
            ablations: AblationConfig::default(),
        }
    }

    /// The reduced study CI runs: fourrooms, slip 0, 5 seeds, one tuning seed, fewer tasks.
    pub fn quick() -> StudyConfig {
        let full = StudyConfig::full();
        StudyConfig {
            worlds: full.worlds[..1].to_vec(),
            slips: vec![0.0],
            seeds: 5,
            tuning_seeds: 1,
            dataset: DatasetSpec::Walks {
                transitions: 10_000,
                episode_len: 50,
            },
            split: SplitSize {
                goals: 9,
                validation_share: 1.0 / 3.0,
                weighted: 1,
                hazards: 1,
                dense: 1,
            },
            ..full
        }
    }
}

/// One world at one slip: the unit the report summarizes over seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct Condition {
    /// Index into [`StudyConfig::worlds`].
    pub world: usize,
    /// The slip.
    pub slip: f64,
    /// Report key: the world's name at slip 0, `<name>_slip<slip>` otherwise.
    pub key: String,
}

/// The conditions of a study in report order (world-major).
pub fn conditions(config: &StudyConfig) -> Vec<Condition> {
    let mut out = Vec::new();
    for (world, spec) in config.worlds.iter().enumerate() {
        for &slip in &config.slips {
            let key = if slip == 0.0 {
                spec.name.clone()
            } else {
                format!("{}_slip{slip}", spec.name)
            };
            out.push(Condition { world, slip, key });
        }
    }
    out
}

/// One candidate configuration's validation score, over the tuning seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Candidate {
    /// The configuration.
    pub config: MethodConfig,
    /// Mean normalized return on the validation tasks of each tuning seed (on a continuous
    /// plant every task of a tuning seed is a validation task).
    pub validation_normalized_return: Vec<f64>,
}

/// The tuning of one method in one condition.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Tuning {
    /// Every candidate tried (one for a method with nothing to tune, which is not trained then).
    pub candidates: Vec<Candidate>,
    /// Index of the chosen candidate: the best mean validation return (the first on ties).
    pub chosen: usize,
}

impl Tuning {
    /// The tuning that chooses among `candidates` the best mean validation return (the first on
    /// ties).
    pub fn choose(candidates: Vec<Candidate>) -> Tuning {
        let mean = |c: &Candidate| {
            let v = &c.validation_normalized_return;
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        let mut chosen = 0;
        for (g, candidate) in candidates.iter().enumerate() {
            if mean(candidate) > mean(&candidates[chosen]) {
                chosen = g;
            }
        }
        Tuning { candidates, chosen }
    }

    /// The chosen configuration.
    pub fn chosen_config(&self) -> &MethodConfig {
        &self.candidates[self.chosen].config
    }
}

/// One method on one seed of one condition: its scores on every test task.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodRun {
    /// The method.
    pub method: Method,
    /// Per test task, in split order.
    pub scores: Vec<TaskScore>,
    /// Per test task, its greedy actions against `Q*`.
    pub regrets: Vec<ModelRegret>,
    /// Greedy actions on the first test task (for the value heatmaps).
    pub first_task_actions: Vec<usize>,
}

/// One seed of one condition: the test tasks and every method's run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedRun {
    /// The seed.
    pub seed: u64,
    /// Dataset transitions.
    pub transitions: usize,
    /// Fraction of `(s, a)` pairs the dataset covers.
    pub coverage: f64,
    /// The test tasks.
    pub tasks: Vec<Task>,
    /// Per test task, the largest value of `Q*`.
    pub value_max: Vec<f64>,
    /// Runs in method order.
    pub runs: Vec<MethodRun>,
}

/// One variant of an ablation: PSM (and, for `k`, Laplacian + SF) over the ablation seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AblationRun {
    /// The ablation.
    pub ablation: Ablation,
    /// Key of the condition it ran in (the first world's for every ablation but the kind one;
    /// the slip ablation varies the slip of that world).
    pub condition: String,
    /// The variant's value as a label (`32`, `int8`, `walks 2000x50`, …).
    pub value: String,
    /// The variant's numeric value where it has one (for curves).
    pub x: Option<f64>,
    /// The method.
    pub method: Method,
    /// Mean test scores per seed.
    pub per_seed: Vec<TaskScore>,
}

/// Everything a study ran, before summarizing.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRuns {
    /// The conditions, in report order.
    pub conditions: Vec<Condition>,
    /// Tuning per condition and method (same order as `config.methods`).
    pub tuning: Vec<Vec<Tuning>>,
    /// Seed runs per condition.
    pub seeds: Vec<Vec<SeedRun>>,
    /// Ablation variants.
    pub ablations: Vec<AblationRun>,
}

/// Runs `jobs` on `threads` workers, calling `progress()` after each; results in job order.
pub(crate) fn run_parallel<J: Sync, R: Send>(
    jobs: &[J],
    threads: usize,
    work: impl Fn(&J) -> Result<R, String> + Sync,
    progress: &(impl Fn() + Sync),
) -> Result<Vec<R>, Box<dyn Error>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<R, String>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1).min(jobs.len().max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let r = work(job);
                if let Ok(mut slots) = results.lock() {
                    slots[i] = Some(r);
                }
                progress();
            });
        }
    });
    let slots = results
        .into_inner()
        .map_err(|_| "a worker thread panicked")?;
    slots
        .into_iter()
        .map(|r| match r {
            Some(Ok(r)) => Ok(r),
            Some(Err(e)) => Err(e.into()),
            None => Err("a worker thread panicked".into()),
        })
        .collect()
}

/// The true world, its model and one seed's dataset and split.
struct SeedData {
    world: GridWorld,
    model: TabularModel,
    dataset: Dataset,
    validation: Vec<TaskOracle>,
    test: Vec<TaskOracle>,
    tasks: Vec<Task>,
}

fn seed_data(
    config: &StudyConfig,
    map: &GridMap,
    slip: f64,
    dataset: DatasetSpec,
    split: SplitSize,
    seed: u64,
) -> Result<SeedData, String> {
    let world = GridWorld::new(map.clone(), slip).map_err(|e| e.to_string())?;
    let model = world.model();
    let data = dataset.collect(&world, seed).map_err(|e| e.to_string())?;
    let split = generate_split(&world, split, seed ^ SPLIT_SEED);
    let plan = |tasks: &[Task]| -> Vec<TaskOracle> {
        tasks
            .iter()
            .map(|t| TaskOracle::new(&world, &model, t, config.gamma))
            .collect()
    };
    Ok(SeedData {
        validation: plan(&split.validation),
        test: plan(&split.test),
        tasks: split.test,
        world,
        model,
        dataset: data,
    })
}

/// What a method learns from on the seed's data, at basis dimension `k`.
fn setting<'a>(config: &StudyConfig, data: &'a SeedData, k: usize, seed: u64) -> Setting<'a> {
    Setting {
        dataset: &data.dataset,
        k,
        gamma: config.gamma,
        seed: seed ^ METHOD_SEED,
    }
}

/// A method's scores on a list of tasks, with its greedy policy on each.
struct Scored {
    /// Per task.
    scores: Vec<TaskScore>,
    /// Per task, the greedy policy scored.
    policies: Vec<Policy>,
}

/// Trains `method_config` on the seed's data and scores it on `tasks`.
fn fit_and_score(
    config: &StudyConfig,
    data: &SeedData,
    k: usize,
    method_config: &MethodConfig,
    tasks: &[TaskOracle],
    seed: u64,
) -> Result<Scored, String> {
    let method = method_config
        .train(&setting(config, data, k, seed), &data.world.map)
        .map_err(|e| format!("{}: {e}", method_config.method().name()))?;
    Ok(score(config, data, method.as_ref(), tasks))
}

/// Scores a trained method on `tasks`.
fn score(
    config: &StudyConfig,
    data: &SeedData,
    method: &dyn ZeroShot,
    tasks: &[TaskOracle],
) -> Scored {
    let (scores, policies) = tasks
        .iter()
        .map(|oracle| oracle.score(&data.model, &method.q_values(&oracle.reward), config.gamma))
        .unzip();
    Scored { scores, policies }
}

/// Jobs of a study, for the progress bar.
pub fn job_count(config: &StudyConfig) -> usize {
    let n_conditions = config.worlds.len() * config.slips.len();
    let tuning: usize = config
        .methods
        .iter()
        .map(|&m| config.grid(m).len())
        .filter(|&n| n > 1)
        .sum::<usize>()
        * config.tuning_seeds;
    n_conditions * (tuning + config.seeds * config.methods.len())
        + ablation_jobs(config, n_conditions).len()
}

/// Runs the study, calling `progress()` after each job (one training with its scoring).
pub fn run(config: &StudyConfig, progress: impl Fn() + Sync) -> Result<StudyRuns, Box<dyn Error>> {
    if config.worlds.is_empty() || config.slips.is_empty() || config.methods.is_empty() {
        return Err("the study needs at least one world, slip and method".into());
    }
    if config.seeds == 0 {
        return Err("the study needs at least one seed".into());
    }
    let conditions = conditions(config);
    // Tuning: every candidate of every method with more than one, on every tuning seed.
    let mut tuning_jobs = Vec::new();
    for c in 0..conditions.len() {
        for (m, method) in config.methods.iter().enumerate() {
            let grid = config.grid(*method);
            if grid.len() > 1 {
                for (g, candidate) in grid.into_iter().enumerate() {
                    for t in 0..config.tuning_seeds {
                        tuning_jobs.push((c, m, g, candidate.clone(), TUNING_SEED_BASE + t as u64));
                    }
                }
            }
        }
    }
    let tuned = run_parallel(
        &tuning_jobs,
        config.threads,
        |(c, _, _, candidate, seed)| {
            let cond = &conditions[*c];
            let map = &config.worlds[cond.world].map;
            let data = seed_data(config, map, cond.slip, config.dataset, config.split, *seed)?;
            let scored =
                fit_and_score(config, &data, config.k, candidate, &data.validation, *seed)?;
            Ok(TaskScore::mean(scored.scores).normalized_return)
        },
        &progress,
    )?;
    let mut tuning: Vec<Vec<Tuning>> = Vec::new();
    for c in 0..conditions.len() {
        let mut per_method = Vec::new();
        for (m, method) in config.methods.iter().enumerate() {
            let candidates: Vec<Candidate> = config
                .grid(*method)
                .into_iter()
                .enumerate()
                .map(|(g, config)| Candidate {
                    config,
                    validation_normalized_return: tuning_jobs
                        .iter()
                        .zip(&tuned)
                        .filter(|((jc, jm, jg, _, _), _)| (*jc, *jm, *jg) == (c, m, g))
                        .map(|(_, &v)| v)
                        .collect(),
                })
                .collect();
            per_method.push(Tuning::choose(candidates));
        }
        tuning.push(per_method);
    }
    // Evaluation: every seed of every condition, all methods on the same data (one job per
    // method and seed, so the workers stay busy; the seed's data is rebuilt identically).
    let seed_jobs: Vec<(usize, u64, usize)> = (0..conditions.len())
        .flat_map(|c| {
            (0..config.seeds as u64)
                .flat_map(move |s| (0..config.methods.len()).map(move |m| (c, s, m)))
        })
        .collect();
    let method_runs = run_parallel(
        &seed_jobs,
        config.threads,
        |&(c, seed, m)| {
            let cond = &conditions[c];
            let map = &config.worlds[cond.world].map;
            let data = seed_data(config, map, cond.slip, config.dataset, config.split, seed)?;
            let chosen = tuning[c][m].chosen_config();
            let scored = fit_and_score(config, &data, config.k, chosen, &data.test, seed)?;
            let regrets = data
                .test
                .iter()
                .zip(&scored.policies)
                .map(|(oracle, policy)| oracle.regret(&data.model, policy, config.gamma))
                .collect();
            let first_task_actions = scored.policies.first().map_or_else(Vec::new, |p| {
                (0..data.model.n_states).map(|s| p.action(s)).collect()
            });
            let run = MethodRun {
                method: config.methods[m],
                scores: scored.scores,
                regrets,
                first_task_actions,
            };
            let seed_run = (m == 0).then(|| SeedRun {
                seed,
                transitions: data.dataset.transitions.len(),
                coverage: data.dataset.coverage(),
                value_max: data.test.iter().map(TaskOracle::value_max).collect(),
                tasks: data.tasks,
                runs: Vec::new(),
            });
            Ok((run, seed_run))
        },
        &progress,
    )?;
    let mut seeds: Vec<Vec<SeedRun>> = vec![Vec::new(); conditions.len()];
    for (&(c, _, _), (run, seed_run)) in seed_jobs.iter().zip(method_runs) {
        if let Some(seed_run) = seed_run {
            seeds[c].push(seed_run);
        }
        if let Some(last) = seeds[c].last_mut() {
            last.runs.push(run);
        }
    }
    // Ablations: each method's configuration chosen in the ablation's condition (the first
    // world at slip 0 unless the ablation runs on every condition; the method's default when it
    // is not in the study), one factor varied.
    let base = conditions
        .iter()
        .position(|c| c.world == 0 && c.slip == 0.0)
        .unwrap_or(0);
    let chosen = |c: usize, method: Method| {
        config
            .methods
            .iter()
            .position(|&m| m == method)
            .map(|m| tuning[c][m].chosen_config().clone())
            .unwrap_or_else(|| config.grid(method).swap_remove(0))
    };
    let jobs = ablation_jobs(config, conditions.len());
    let ablations = run_parallel(
        &jobs,
        config.threads,
        |job| {
            let (world, slip, key) = match job.condition {
                Some(c) => (conditions[c].world, conditions[c].slip, &conditions[c].key),
                None => (0, job.slip.unwrap_or(0.0), &config.worlds[0].name),
            };
            let map = &config.worlds[world].map;
            let method_config = match chosen(job.condition.unwrap_or(base), job.method) {
                MethodConfig::Psm(c) => MethodConfig::Psm(psm::Config {
                    codes: job.codes.unwrap_or(c.codes),
                    codebook: job.codebook.unwrap_or(c.codebook),
                    learner: job.basis.unwrap_or(c.learner),
                    ..c
                }),
                other => other,
            };
            let k = job.k.unwrap_or(config.k);
            let dataset = job.dataset.unwrap_or(config.dataset);
            let split = config.ablations.split;
            let mut per_variant = vec![Vec::new(); job.variants.len()];
            for seed in 0..config.ablations.seeds as u64 {
                let data = seed_data(config, map, slip, dataset, split, seed)?;
                let setting = setting(config, &data, k, seed);
                let err = |e: Box<dyn Error>| format!("{}: {e}", job.method.name());
                match &method_config {
                    // One basis for every encoding of the job.
                    MethodConfig::Psm(c) => {
                        let basis = psm::learn(&setting, c).map_err(err)?;
                        for (scores, (_, encoding)) in per_variant.iter_mut().zip(&job.variants) {
                            let method = psm::prepare(
                                basis.clone(),
                                map,
                                encoding.unwrap_or(c.quantization),
                                c.encoding,
                            )
                            .map_err(err)?;
                            scores.push(TaskScore::mean(
                                score(config, &data, &method, &data.test).scores,
                            ));
                        }
                    }
                    other => {
                        let method = other.train(&setting, map).map_err(err)?;
                        let mean = TaskScore::mean(
                            score(config, &data, method.as_ref(), &data.test).scores,
                        );
                        per_variant.iter_mut().for_each(|scores| scores.push(mean));
                    }
                }
            }
            Ok(job
                .variants
                .iter()
                .zip(per_variant)
                .map(|((value, _), per_seed)| AblationRun {
                    ablation: job.ablation,
                    condition: key.clone(),
                    value: value.clone(),
                    x: job.x,
                    method: job.method,
                    per_seed,
                })
                .collect::<Vec<_>>())
        },
        &progress,
    )?
    .into_iter()
    .flatten()
    .collect();
    Ok(StudyRuns {
        conditions,
        tuning,
        seeds,
        ablations,
    })
}

/// One ablation job: a method's training per ablation seed, scored as one or more variants.
#[derive(Clone, Debug)]
struct AblationJob {
    ablation: Ablation,
    /// Each variant's label and PSM encoding (`None`: the tuned one); PSM's variants share
    /// the job's trained basis.
    variants: Vec<(String, Option<Quantization>)>,
    x: Option<f64>,
    method: Method,
    /// Index of the condition it runs in; `None`: the first world at `slip` (0 unless set).
    condition: Option<usize>,
    k: Option<usize>,
    codes: Option<usize>,
    codebook: Option<CodebookKind>,
    dataset: Option<DatasetSpec>,
    slip: Option<f64>,
    basis: Option<Learner>,
}

fn ablation_jobs(config: &StudyConfig, n_conditions: usize) -> Vec<AblationJob> {
    let a = &config.ablations;
    let base = |ablation, value: String, x: Option<f64>| AblationJob {
        ablation,
        variants: vec![(value, None)],
        x,
        method: Method::Psm,
        condition: None,
        k: None,
        codes: None,
        codebook: None,
        dataset: None,
        slip: None,
        basis: None,
    };
    let mut jobs = Vec::new();
    for &kind in &a.kinds {
        match kind {
            Ablation::K => {
                for &k in &a.k_values {
                    for method in [Method::Psm, Method::LaplacianSf] {
                        jobs.push(AblationJob {
                            method,
                            k: Some(k),
                            ..base(kind, k.to_string(), Some(k as f64))
                        });
                    }
                }
            }
            Ablation::Codebook => {
                for &codes in &a.codes {
                    jobs.push(AblationJob {
                        codes: Some(codes),
                        ..base(kind, codes.to_string(), Some(codes as f64))
                    });
                }
            }
            Ablation::Coverage => {
                for &d in &a.coverage {
                    jobs.push(AblationJob {
                        dataset: Some(d),
                        ..base(kind, d.label(), None)
                    });
                }
            }
            Ablation::Quantization => {
                let encodings = [Quantization::F64, Quantization::Int16, Quantization::Int8];
                jobs.push(AblationJob {
                    variants: encodings.map(|q| (q.name().to_string(), Some(q))).to_vec(),
                    ..base(kind, String::new(), None)
                });
            }
            Ablation::Slip => {
                for &slip in &a.slips {
                    jobs.push(AblationJob {
                        slip: Some(slip),
                        ..base(kind, slip.to_string(), Some(slip))
                    });
                }
            }
            Ablation::Basis => {
                for (b, label) in [(Learner::Td, "td"), (Learner::ClosedForm, "closed_form")] {
                    jobs.push(AblationJob {
                        basis: Some(b),
                        ..base(kind, label.into(), None)
                    });
                }
            }
            Ablation::Kind => {
                // Largest k first, so that the slowest jobs do not finish last.
                let mut ks = a.kind_k_values.clone();
                ks.sort_unstable_by(|x, y| y.cmp(x));
                for &k in &ks {
                    for condition in 0..n_conditions {
                        for &codebook in &a.codebooks {
                            let encodings = [Quantization::F64, Quantization::Int8];
                            jobs.push(AblationJob {
                                variants: encodings
                                    .map(|q| (format!("{} {}", codebook.name(), q.name()), Some(q)))
                                    .to_vec(),
                                condition: Some(condition),
                                k: Some(k),
                                codebook: Some(codebook),
                                ..base(kind, String::new(), Some(k as f64))
                            });
                        }
                    }
                }
            }
        }
    }
    jobs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> StudyConfig {
        StudyConfig {
            worlds: vec![WorldSpec {
                name: "open8".into(),
                map: GridMap::builtin("open8").unwrap(),
            }],
            slips: vec![0.0, 0.2],
            seeds: 3,
            tuning_seeds: 1,
            k: 16,
            gamma: 0.95,
            dataset: DatasetSpec::Enumerated,
            split: SplitSize {
                goals: 8,
                validation_share: 0.5,
                weighted: 1,
                hazards: 1,
                dense: 1,
            },
            methods: vec![
                Method::LaplacianSf,
                Method::UniformSrGreedy,
                Method::ModelBased,
            ],
            codebook: CodebookKind::DEFAULT,
            learner: Learner::DEFAULT,
            encoding: RowEncoding::default(),
            resamples: 200,
            threads: 2,
            ablations: AblationConfig::default(),
        }
    }

    #[test]
    fn a_tiny_study_tunes_on_validation_tasks_and_planning_on_enumerated_data_is_the_oracle() {
        let config = tiny();
        let calls = AtomicUsize::new(0);
        let runs = run(&config, || {
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
        assert_eq!(calls.into_inner(), job_count(&config));
        let keys: Vec<&str> = runs.conditions.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys, ["open8", "open8_slip0.2"]);
        for (c, seeds) in runs.seeds.iter().enumerate() {
            assert_eq!(seeds.len(), 3);
            for seed in seeds {
                // 4 test goals and one task of each other kind.
                assert_eq!(seed.tasks.len(), 7);
                assert_eq!(seed.runs.len(), 3);
                for s in &seed.runs[2].scores {
                    assert!((s.normalized_return - 1.0).abs() < 1e-9, "{s:?}");
                    assert!(s.q_error.unwrap() < 1e-6, "{s:?}");
                }
            }
            // Laplacian + SF: four candidates, the chosen one has the best validation return.
            let t = &runs.tuning[c][0];
            assert_eq!(t.candidates.len(), 4);
            let best = t
                .candidates
                .iter()
                .map(|c| c.validation_normalized_return[0])
                .fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(t.candidates[t.chosen].validation_normalized_return[0], best);
            assert_eq!(runs.tuning[c][1].candidates.len(), 1);
        }
        // Every test task's record: the oracle's actions are never below Q*; wherever greedy on
        // the uniform policy's measure falls short, some action of it is.
        let tasks = per_task::GridTaskReport::of_study(&runs, "test".into());
        for records in tasks.conditions.values() {
            assert_eq!(records.len(), 3 * 7);
            for r in records {
                assert_eq!(r.methods["model_based"].regret.worse_cells, 0, "{r:?}");
                let usr = r.methods["uniform_sr_greedy"];
                if usr.normalized_return < 1.0 - 1e-6 {
                    let regret = usr.regret;
                    assert!(regret.worse_cells > 0 && regret.worse_share > 0.0, "{r:?}");
                    assert!(regret.largest_gap <= r.model_value_max, "{r:?}");
                }
            }
        }
        assert!(tasks
            .markdown(&report::Order::new(
                keys.iter().map(|k| k.to_string()).collect(),
                &config.methods
            ))
            .is_empty());
        let results = report::summarize(&config, &runs, "test", 0.0);
        let mb = &results.methods["model_based"].conditions["open8_slip0.2"];
        assert!((mb.metrics.normalized_return.mean - 1.0).abs() < 1e-9);
        let usr = &results.methods["uniform_sr_greedy"].conditions["open8"];
        let e = usr.metrics.normalized_return;
        assert!(e.low <= e.mean && e.mean <= e.high && e.mean < 1.0, "{e:?}");
        assert_eq!(report::csv(&results).lines().count(), 1 + 3 * 2 * 3);
        // No PSM in the study: nothing to compare, and no claim about PSM.
        assert!(results.comparisons.is_empty());
        let md = report::markdown(&results);
        assert!(md.contains("| uniform_sr_greedy |"), "{md}");
        assert!(
            !md.contains("PSM − baseline") && !md.contains("PSM's"),
            "{md}"
        );
    }

    #[test]
    fn every_ablation_varies_its_factor_and_reaches_the_report_and_the_k_curve() {
        let mut config = tiny();
        config.slips = vec![0.0];
        config.seeds = 1;
        config.methods = vec![Method::LaplacianSf, Method::UniformSrGreedy];
        config.ablations = AblationConfig {
            kinds: Ablation::ALL.to_vec(),
            seeds: 2,
            k_values: vec![8, 32],
            codes: vec![32, 64],
            coverage: vec![
                DatasetSpec::Enumerated,
                DatasetSpec::Walks {
                    transitions: 2_000,
                    episode_len: 50,
                },
            ],
            slips: vec![0.0, 0.2],
            codebooks: vec![CodebookKind::Random, CodebookKind::Goals],
            kind_k_values: vec![8, 16],
            split: SplitSize {
                goals: 6,
                validation_share: 0.0,
                weighted: 1,
                hazards: 1,
                dense: 1,
            },
        };
        let runs = run(&config, || {}).unwrap();
        // k: PSM and Laplacian + SF at 2 values; 2 codebooks, 2 datasets, 3 precisions,
        // 2 slips, 2 bases; 2 kinds × 2 k × 2 encodings.
        assert_eq!(runs.ablations.len(), 4 + 2 + 2 + 3 + 2 + 2 + 8);
        for r in &runs.ablations {
            assert_eq!(r.per_seed.len(), 2, "{} {}", r.ablation.name(), r.value);
        }
        let results = report::summarize(&config, &runs, "test", 0.0);
        let names: Vec<&str> = results
            .ablations
            .iter()
            .flatten()
            .map(|(k, _)| k.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "basis",
                "codebook",
                "codebook_kind",
                "coverage",
                "k",
                "quantization",
                "slip"
            ]
        );
        let get = |ablation: &str, value: &str, method: Method| {
            results
                .ablation(ablation)
                .unwrap()
                .iter()
                .find(|r| r.value == value && r.method == method)
                .map(|r| r.normalized_return.mean)
                .unwrap()
        };
        // Eight Laplacian eigenvectors cannot express goals on open8; 32 nearly can.
        let (lap8, lap32) = (
            get("k", "8", Method::LaplacianSf),
            get("k", "32", Method::LaplacianSf),
        );
        assert!(
            lap32 > lap8 + 0.2,
            "Laplacian + SF: k=8 {lap8}, k=32 {lap32}"
        );
        // PSM at k = 32 is near-optimal, and the int8 artifact costs little against f32.
        let psm32 = get("k", "32", Method::Psm);
        assert!(psm32 > 0.8, "PSM k=32: {psm32}");
        let (f32_return, int8) = (
            get("quantization", "f64", Method::Psm),
            get("quantization", "int8", Method::Psm),
        );
        assert!(
            (f32_return - int8).abs() < 0.05,
            "f32 {f32_return}, int8 {int8}"
        );
        assert!(get("coverage", "walks 2000x50", Method::Psm) > 0.0);
        assert!(get("basis", "closed_form", Method::Psm) > 0.8);
        let slip = results.ablation("slip").unwrap();
        assert_eq!(
            slip.iter().filter_map(|r| r.x).collect::<Vec<_>>(),
            [0.0, 0.2]
        );
        let table = report::ablation_markdown(&results);
        assert!(
            table.contains("**Ablation: quantization** (2 seeds, open8)"),
            "{table}"
        );
        assert_eq!(table.matches("| psm |").count(), 2 + 2 + 2 + 3 + 2 + 2);
        // The kind ablation: both encodings of each kind scored on one basis per seed; at
        // k = 16 goal codes serve open8's tasks better than random ones, and int8 loses little.
        let kind = |value: &str, k: f64| {
            results
                .ablation("codebook_kind")
                .unwrap()
                .iter()
                .find(|r| r.value == value && r.x == Some(k) && r.condition == "open8")
                .map(|r| r.normalized_return.mean)
                .unwrap()
        };
        assert!(
            kind("goals f64", 16.0) > kind("random f64", 16.0),
            "goals {} random {}",
            kind("goals f64", 16.0),
            kind("random f64", 16.0)
        );
        assert!((kind("goals int8", 16.0) - kind("goals f64", 16.0)).abs() < 0.05);
        assert!(
            table.contains("**Ablation: codebook kind × k × encoding, open8** (2 seeds;"),
            "{table}"
        );
        assert!(table.contains("| goals int8 |") && table.contains("| random: int8 − f64 |"));
        assert!(
            table.contains("| codebook, encoding | k = 8 | k = 16 |"),
            "{table}"
        );

        let dir = std::env::temp_dir().join(format!("psm-study-ablations-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = figures::write(&dir, &config, &runs, &results).unwrap();
        assert!(
            files.iter().any(|f| f.ends_with("ablation_k.png"))
                && files
                    .iter()
                    .any(|f| f.ends_with("ablation_codebook_kind_open8.png")),
            "{files:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
