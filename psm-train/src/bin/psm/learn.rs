//! The learning side: `psm demo`, `psm collect`, `psm train` and `psm export`.

use super::{write_file, write_json, ConfigArg, Failure, LearnArgs, WorldArgs};
use crate::progress;
use psm_core::Artifact;
use psm_train::artifact::export::stored_phibar;
use psm_train::artifact::frontier;
use psm_train::data::dataset::{Dataset, DatasetSource};
use psm_train::data::explore::{self, ExploreConfig};
use psm_train::data::npy;
use psm_train::data::transitions;
use psm_train::eval::continuous_demo;
use psm_train::eval::continuous_demo::{ContinuousDemoConfig, TaskSource};
use psm_train::eval::demo::{self, DemoConfig};
use psm_train::learn::training::{self, Learner, TrainConfig};
use psm_train::world::grid::{GridWorld, N_ACTIONS};
use psm_train::world::maps::GridMap;
use psm_train::world::{ContinuousEnv, PendulumEnv, PointMassEnv};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `psm demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    learn: LearnArgs,
    /// Seed of the codebook, initialization, tasks and plant.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the report as JSON to this file.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArg,
}

/// `psm plot`.
#[derive(clap::Args)]
pub struct PlotArgs {
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    learn: LearnArgs,
    /// Seeds of the runs (comma-separated); the bars' and the ablation's 95% intervals are over
    /// these seeds.
    #[arg(long, value_delimiter = ',', default_values_t = [0u64, 1, 2])]
    seeds: Vec<u64>,
    /// Basis dimensions of the `k` ablation (comma-separated; --k is always run, and the
    /// ablation figure needs two or more).
    #[arg(long, value_delimiter = ',', default_values_t = [8usize, 16, 32, 64])]
    k_values: Vec<usize>,
    /// Instead of running the pipeline, draw DIR/frontier.png, artifact bytes against
    /// normalized return, from the `psm eval` results.json files in FRONTIER or its
    /// subdirectories (one per k and encoding, as docs/eval/frontier/).
    #[arg(
        long,
        value_name = "FRONTIER",
        conflicts_with_all = ["seeds", "k_values", "k", "encoding", "env", "map"]
    )]
    frontier: Option<PathBuf>,
    /// Directory that receives the PNG files and figures.json (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
}

/// `psm export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    learn: LearnArgs,
    /// Seed of the codebook and the initialization.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Directory that receives basis.psm (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Choose k and the encoding from the measured frontier instead of --k and --encoding
    /// (which it conflicts with): the setting with the best measured normalized return whose
    /// artifact, sized exactly for this map, fits in BYTES; fails naming the smallest size
    /// when none fits.
    #[arg(
        long,
        value_name = "BYTES",
        conflicts_with_all = ["k", "encoding"],
        value_parser = clap::value_parser!(u64).range(1..)
    )]
    flash_budget: Option<u64>,
    /// With --flash-budget, read the measurements from the results.json files in DIR or its
    /// subdirectories instead of the ones built in (docs/eval/frontier/ at build time).
    #[arg(long, value_name = "DIR", requires = "flash_budget")]
    frontier: Option<PathBuf>,
    /// Also write the dequantized basis as NumPy files: DIR/phi.npy [nS·nA·nS, k] (`scale · q`
    /// in f32, as the device computes it), DIR/b.npy [nS·nA·nS] and DIR/phibar.npy [nS, k];
    /// row (s, a, s⁺) is (s·nA + a)·nS + s⁺.
    #[arg(long)]
    npy: bool,
    #[command(flatten)]
    config: ConfigArg,
}

/// How `psm collect` gathers transitions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Every (s, a, s') of the model, weighted by its probability.
    Enumerate,
    /// Random walks with uniformly random starts and actions, weight 1.
    Walks,
    /// Exploration of a continuous plant (--env pointmass or pendulum): count-based novelty
    /// from uniformly random starts, recorded between its cells.
    Explore,
}

/// `psm collect`.
#[derive(clap::Args)]
pub struct CollectArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// How to collect [default: enumerate on a grid world, explore on a continuous plant].
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Total transitions of the random walks or the exploration [default: 10000].
    #[arg(long, value_name = "N")]
    length: Option<usize>,
    /// Steps per random walk or exploration episode.
    #[arg(long, value_name = "N", default_value_t = 50)]
    episode_len: usize,
    /// Seed of the random walks or the exploration.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The dataset file (JSON, read by `psm train --dataset`).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Also write the transitions as NumPy files next to FILE: STEM.transitions.npy, int64
    /// `[N, 3]` with columns s, a, s_next, and STEM.weights.npy, float64 `[N]`.
    #[arg(long)]
    npy: bool,
    /// Also write the continuous plant's rows (observation, action, next observation) to
    /// ROWS.csv or ROWS.npy, the format `psm train --transitions` reads.
    #[arg(long, value_name = "ROWS")]
    transitions: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArg,
}

/// `psm train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// A dataset written by `psm collect`; without it, the enumerated dataset of --env/--map.
    #[arg(long, value_name = "FILE", conflicts_with = "slip")]
    dataset: Option<PathBuf>,
    /// Logged transitions of a plant (.csv with a header, or .npy), cut into cells by --cells.
    #[arg(
        long,
        value_name = "FILE",
        requires = "cells",
        conflicts_with_all = ["dataset", "env", "map", "slip"]
    )]
    transitions: Option<PathBuf>,
    /// The cell spec of --transitions (TOML: `actions` and one `[[dimension]]` per observation
    /// column with `column`, `min`, `max`, `bins` and optional `wrap`).
    #[arg(long, value_name = "SPEC.toml", requires = "transitions")]
    cells: Option<PathBuf>,
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    learn: LearnArgs,
    /// Codes (deterministic policies) the basis is fitted to, at most (a goal codebook has one
    /// per cell the data visits).
    #[arg(long, value_name = "N", default_value_t = 256)]
    codes: usize,
    /// Held-out codes whose exact measures train.json reports the fit to (0: skip).
    #[arg(long, value_name = "N", default_value_t = 16)]
    held_out: usize,
    /// Seed of the codebook, the initialization and the minibatches.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Directory that receives basis.psm and train.json (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
}

/// The world and demo settings of `demo` and `export`.
fn demo_config(
    world: &WorldArgs,
    learn: &LearnArgs,
    seed: u64,
) -> Result<(GridWorld, DemoConfig), Failure> {
    let world = GridWorld::new(world.map()?, world.slip)?;
    let mut config = DemoConfig {
        seed,
        codebook: learn.codebook,
        learner: learn.learner,
        encoding: learn.encoding,
        ..DemoConfig::default()
    };
    config.td.k = learn.k;
    if let Some(steps) = learn.steps {
        config.td.steps = steps;
    }
    if let Some(beta) = learn.advantage_weight {
        config.td.advantage_weight = beta;
    }
    Ok((world, config))
}

/// Runs `psm demo`: the whole pipeline and its table.
pub fn demo(args: DemoArgs) -> Result<ExitCode, Failure> {
    match args.world.env.as_deref() {
        Some("pointmass") => return continuous_demo(&PointMassEnv::standard(), &args),
        Some("pendulum") => return continuous_demo(&PendulumEnv::standard(), &args),
        _ => {}
    }
    let (world, config) = demo_config(&args.world, &args.learn, args.seed)?;
    let report = demo::run(&world, &config, |line| eprintln!("{line}"))?;
    print!("{}", demo::table(&report));
    if let Some(path) = &args.report {
        write_json(path, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `psm demo --env pointmass|pendulum`: the continuous pipeline and its table.
fn continuous_demo<E: TaskSource>(env: &E, args: &DemoArgs) -> Result<ExitCode, Failure> {
    if args.world.slip != 0.0 {
        return Err("--slip applies to grid worlds; the continuous plants have no slip".into());
    }
    let mut config = match env.name() {
        "pendulum" => ContinuousDemoConfig::pendulum(),
        _ => ContinuousDemoConfig::pointmass(),
    };
    config.seed = args.seed;
    config.codebook = args.learn.codebook;
    config.learner = args.learn.learner;
    config.td.k = args.learn.k;
    if let Some(steps) = args.learn.steps {
        config.td.steps = steps;
    }
    if let Some(beta) = args.learn.advantage_weight {
        config.td.advantage_weight = beta;
    }
    let report = continuous_demo::run(env, &config, |line| eprintln!("{line}"))?;
    print!("{}", continuous_demo::table(&report));
    if let Some(path) = &args.report {
        write_json(path, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `psm plot`: one demo run per seed and `k`, then the README's figures in DIR; with
/// `--frontier`, only the frontier figure from measured results.
pub fn plot(args: PlotArgs) -> Result<ExitCode, Failure> {
    if let Some(dir) = &args.frontier {
        let settings = frontier::sized_on_their_world(&frontier::read_dir(dir)?)?;
        std::fs::create_dir_all(&args.out)
            .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
        let path = args.out.join("frontier.png");
        psm_train::plot::frontier::frontier(&path, &frontier::chart(&settings))?;
        println!("wrote {}", path.display());
        return Ok(ExitCode::SUCCESS);
    }
    let (world, demo) = demo_config(&args.world, &args.learn, 0)?;
    let config = psm_train::plot::readme::FigureConfig {
        demo,
        seeds: args.seeds,
        k_values: args.k_values,
    };
    let figures = psm_train::plot::readme::readme_figures(&args.out, &world, &config, |line| {
        eprintln!("{line}")
    })?;
    write_json(&args.out.join("figures.json"), &figures)?;
    for file in &figures.files {
        println!("wrote {}", file.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `psm export`: trains on the enumerated dataset and writes DIR/basis.psm; with
/// `--flash-budget`, at the k and encoding chosen from the measured frontier.
pub fn export(mut args: ExportArgs) -> Result<ExitCode, Failure> {
    if let Some(budget) = args.flash_budget {
        let map = args.world.map()?;
        let measured = match &args.frontier {
            Some(dir) => frontier::read_dir(dir)?,
            None => frontier::embedded()?,
        };
        let settings = frontier::sized(&measured, &map, N_ACTIONS)?;
        let budget = usize::try_from(budget).unwrap_or(usize::MAX);
        let (chosen, why) = choose_for_budget(&settings, budget, &map.name)?;
        println!("{why}");
        args.learn.k = chosen.measured.k;
        args.learn.encoding = chosen.measured.encoding;
    }
    let (world, config) = demo_config(&args.world, &args.learn, args.seed)?;
    let trained = demo::train(&world, &config, |line| eprintln!("{line}"))?;
    let path = write_artifact(&args.out, &trained.artifact)?;
    println!(
        "wrote {} ({} bytes, {} cells, k = {})",
        path.display(),
        trained.artifact.len(),
        world.n_states(),
        trained.basis.k
    );
    if args.npy {
        write_basis_npy(&args.out, &trained.artifact)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The setting `--flash-budget BYTES` exports on map `map_name`, with the sentence saying why;
/// the error names the smallest size a measured setting reaches.
fn choose_for_budget<'s>(
    settings: &'s [frontier::Setting],
    budget: usize,
    map_name: &str,
) -> Result<(&'s frontier::Setting, String), Failure> {
    let describe =
        |s: &frontier::Setting| format!("k = {}, {}", s.measured.k, s.measured.encoding.name());
    match frontier::choose(settings, budget) {
        Ok(s) => {
            let m = &s.measured;
            let fits = settings.iter().filter(|s| s.bytes <= budget).count();
            let elsewhere = if m.world == map_name {
                String::new()
            } else {
                format!(
                    "; returns were measured on {}, the sizes are {map_name}'s",
                    m.world
                )
            };
            Ok((
                s,
                format!(
                    "flash budget {budget} B: chose {} ({} B on {map_name}; best measured normalized \
                     return of the {fits} of {} settings that fit: {:.4} [{:.4}, {:.4}] over {} \
                     seeds on {}{elsewhere})",
                    describe(s),
                    s.bytes,
                    settings.len(),
                    m.normalized_return.mean,
                    m.normalized_return.low,
                    m.normalized_return.high,
                    m.seeds,
                    m.world,
                ),
            ))
        }
        Err(Some(smallest)) => Err(format!(
            "--flash-budget {budget}: no measured setting fits on {map_name}; the smallest \
             artifact is {} B ({})",
            smallest.bytes,
            describe(smallest)
        )
        .into()),
        Err(None) => Err("--flash-budget: the frontier holds no measured setting".into()),
    }
}

/// Creates `dir` and writes `dir/basis.psm`.
fn write_artifact(dir: &Path, artifact: &[u8]) -> Result<PathBuf, Failure> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let path = dir.join("basis.psm");
    write_file(&path, artifact)?;
    Ok(path)
}

/// Writes phi.npy, b.npy and phibar.npy of the artifact `blob` into `dir`, dequantized in `f32`.
fn write_basis_npy(dir: &Path, blob: &[u8]) -> Result<(), Failure> {
    let artifact = Artifact::decode(blob)
        .map_err(|e| format!("the artifact just written does not decode: {e}"))?;
    let (rows, ns, k) = (artifact.n_rows(), artifact.n_states(), artifact.k());
    // The f32 product the device forms (`Row::add_scaled_to` with α = 1); it equals `dequantize`'s
    // f64 product rounded to f32, because `scale · q` is exact in f64 (24 + 7 significant bits).
    let phi: Vec<f32> = artifact
        .rows()
        .flat_map(|row| row.q.iter().map(move |&q| q as i8 as f32 * row.scale))
        .collect();
    let b: Vec<f32> = artifact.rows().map(|row| row.b).collect();
    // `φ̄` is stored as f32, so its f64 copy converts back exactly.
    let phibar_mat = stored_phibar(&artifact);
    let phibar: Vec<f32> = (0..ns)
        .flat_map(|s| (0..k).map(move |j| (s, j)))
        .map(|(s, j)| phibar_mat[(s, j)] as f32)
        .collect();
    for (name, shape, data) in [
        ("phi.npy", vec![rows, k], &phi),
        ("b.npy", vec![rows], &b),
        ("phibar.npy", vec![ns, k], &phibar),
    ] {
        let path = dir.join(name);
        npy::write_f32(&path, &shape, data)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("wrote {} (f32, shape {shape:?})", path.display());
    }
    Ok(())
}

/// The .npy files `psm collect --npy` writes next to the dataset file `out`.
fn dataset_npy_paths(out: &Path) -> (PathBuf, PathBuf) {
    let stem = out.file_stem().map_or_else(
        || "dataset".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    (
        out.with_file_name(format!("{stem}.transitions.npy")),
        out.with_file_name(format!("{stem}.weights.npy")),
    )
}

/// Explores the continuous plant `env` (`psm collect --env pointmass|pendulum`) and returns
/// the cell-level dataset with the plant's rows of every tick.
fn explore_plant<E: ContinuousEnv>(
    env: &E,
    args: &CollectArgs,
) -> Result<(Dataset, Vec<transitions::Row>, &'static [&'static str]), Failure> {
    if args.world.slip != 0.0 {
        return Err("--slip applies to grid worlds; the continuous plants have no slip".into());
    }
    if args.mode.is_some_and(|m| m != Mode::Explore) {
        return Err(format!(
            "--env {} is a continuous plant: collect it with --mode explore",
            env.name()
        )
        .into());
    }
    let length = args.length.unwrap_or(10_000);
    if length == 0 || args.episode_len == 0 {
        return Err("--length and --episode-len must be at least 1".into());
    }
    let config = ExploreConfig {
        episode_len: args.episode_len,
        ..ExploreConfig::novelty(length, args.seed)
    };
    let mut rows = Vec::with_capacity(length);
    let dataset = explore::explore_with(env, &config, |state, action, next| {
        rows.push(transitions::Row {
            observation: E::values(state),
            action: action as u8,
            next: E::values(next),
        });
    });
    Ok((dataset, rows, env.columns()))
}

/// The dataset of `psm collect` on a grid world.
fn grid_dataset(args: &CollectArgs, world: &GridWorld) -> Result<Dataset, Failure> {
    if args.transitions.is_some() {
        return Err(
            "--transitions writes the rows of a continuous plant: use --env pointmass or pendulum"
                .into(),
        );
    }
    Ok(match args.mode.unwrap_or(Mode::Enumerate) {
        Mode::Enumerate => {
            if args.length.is_some() {
                return Err("--length applies to --mode walks only".into());
            }
            Dataset::enumerate(world)
        }
        Mode::Walks => {
            let length = args.length.unwrap_or(10_000);
            if length == 0 || args.episode_len == 0 {
                return Err("--length and --episode-len must be at least 1".into());
            }
            Dataset::random_walks(world, length, args.episode_len, args.seed)?
        }
        Mode::Explore => {
            return Err(
                "--mode explore runs a continuous plant: use --env pointmass or pendulum".into(),
            )
        }
    })
}

/// Runs `psm collect`: the dataset file, its summary and optionally its .npy files and the
/// plant's rows.
pub fn collect(args: CollectArgs) -> Result<ExitCode, Failure> {
    if let Some(path) = &args.transitions {
        transitions::check_format(path)?;
    }
    let (dataset, rows, world) = match args.world.env.as_deref() {
        Some("pointmass") => {
            let (d, rows, columns) = explore_plant(&PointMassEnv::standard(), &args)?;
            (d, Some((rows, columns)), "pointmass".to_string())
        }
        Some("pendulum") => {
            let (d, rows, columns) = explore_plant(&PendulumEnv::standard(), &args)?;
            (d, Some((rows, columns)), "pendulum".to_string())
        }
        _ => {
            let world = GridWorld::new(args.world.map()?, args.world.slip)?;
            let dataset = grid_dataset(&args, &world)?;
            let label = format!("{} (slip {})", dataset.env, world.slip);
            (dataset, None, label)
        }
    };
    dataset.save(&args.out)?;
    let pairs = dataset.n_states * dataset.n_actions;
    let coverage = dataset.coverage();
    let source = match &dataset.source {
        DatasetSource::Enumerated => "enumerated, weighted by probability".to_string(),
        DatasetSource::RandomWalk {
            episodes,
            episode_len,
            seed,
        } => format!("{episodes} random walks of up to {episode_len} steps, seed {seed}"),
        DatasetSource::Exploration {
            scheme,
            episodes,
            episode_len,
            seed,
        } => format!("{episodes} {scheme} exploration runs of {episode_len} ticks, seed {seed}"),
        DatasetSource::Logged { file } => format!("logged in {file}"),
    };
    println!(
        "wrote {}: {} transitions ({source}) on {world}, {} cells × {} actions",
        args.out.display(),
        dataset.transitions.len(),
        dataset.n_states,
        dataset.n_actions
    );
    println!(
        "coverage: {:.1} % of the {pairs} (s, a) pairs have a transition",
        100.0 * coverage
    );
    if args.npy {
        let (transitions, weights) = dataset_npy_paths(&args.out);
        let n = dataset.transitions.len();
        let sas: Vec<i64> = dataset
            .transitions
            .iter()
            .flat_map(|t| [i64::from(t.s), i64::from(t.a), i64::from(t.s_next)])
            .collect();
        let w: Vec<f64> = dataset.transitions.iter().map(|t| t.weight).collect();
        for (path, result) in [
            (&transitions, npy::write(&transitions, &[n, 3], &sas)),
            (&weights, npy::write(&weights, &[n], &w)),
        ] {
            result.map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        println!(
            "wrote {} (int64 [{n}, 3]: s, a, s_next) and {} (float64 [{n}])",
            transitions.display(),
            weights.display()
        );
    }
    if let (Some(path), Some((rows, columns))) = (&args.transitions, &rows) {
        transitions::write(path, columns, rows)?;
        println!(
            "wrote {} ({} rows: {}, action, next_…)",
            path.display(),
            rows.len(),
            columns.join(", ")
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The dataset and map `psm train` learns from.
fn training_data(args: &TrainArgs) -> Result<(Dataset, GridMap), Failure> {
    if let (Some(file), Some(spec)) = (&args.transitions, &args.cells) {
        return Ok(transitions::import(file, spec)?);
    }
    let Some(path) = &args.dataset else {
        let map = args.world.map()?;
        let world = GridWorld::new(map.clone(), args.world.slip)?;
        return Ok((Dataset::enumerate(&world), map));
    };
    let dataset = Dataset::load(path)?;
    let map = match (&args.world.map, &args.world.env) {
        (Some(file), _) => GridMap::load(file)?,
        (None, Some(env)) if *env != dataset.env => {
            return Err(format!(
                "--env {env} does not match dataset {}, which was collected on '{}'",
                path.display(),
                dataset.env
            )
            .into())
        }
        (None, _) if dataset.env == "pointmass" => PointMassEnv::standard().layout().clone(),
        (None, _) if dataset.env == "pendulum" => PendulumEnv::standard().layout().clone(),
        (None, _) => GridMap::builtin(&dataset.env).map_err(|_| {
            format!(
                "dataset {} was collected on map '{}', which is not built in: pass its map file with --map",
                path.display(),
                dataset.env
            )
        })?,
    };
    if map.n_states() != dataset.n_states {
        return Err(format!(
            "map '{}' has {} free cells but dataset {} has {} states",
            map.name,
            map.n_states(),
            path.display(),
            dataset.n_states
        )
        .into());
    }
    Ok((dataset, map))
}

/// Runs `psm train`: trains from a dataset and writes DIR/basis.psm and DIR/train.json.
pub fn train(args: TrainArgs) -> Result<ExitCode, Failure> {
    let (dataset, map) = training_data(&args)?;
    let mut config = TrainConfig {
        seed: args.seed,
        n_codes: args.codes,
        codebook: args.learn.codebook,
        learner: args.learn.learner,
        held_out_codes: args.held_out,
        encoding: args.learn.encoding,
        ..TrainConfig::default()
    };
    config.td.k = args.learn.k;
    if let Some(steps) = args.learn.steps {
        config.td.steps = steps;
    }
    if let Some(beta) = args.learn.advantage_weight {
        config.td.advantage_weight = beta;
    }
    if config.n_codes == 0 {
        return Err("--codes must be at least 1".into());
    }
    let bar = progress::bar(config.td.steps as u64, "train");
    let trained = training::train(&dataset, &map, &config, |step, loss| {
        bar.set_position(step as u64 + 1);
        bar.set_message(format!("TD loss {loss:.3e}"));
    })?;
    bar.finish_and_clear();
    let artifact_path = write_artifact(&args.out, &trained.artifact)?;
    let report_path = args.out.join("train.json");
    write_json(&report_path, &trained.report)?;
    let r = &trained.report;
    let first = r.loss.first().map_or(f64::NAN, |p| p.loss);
    println!(
        "trained k = {} on {} transitions of {} ({} cells), {} {} codes, seed {}",
        r.k, r.dataset_transitions, r.env, r.n_states, r.n_codes, r.codebook.kind, r.seed
    );
    match r.learner {
        Learner::Td => println!(
            "TD loss {first:.3e} → {:.3e} in {} steps",
            r.final_loss, r.steps
        ),
        Learner::ClosedForm => println!("closed-form fit on the data's empirical model"),
    }
    if let Some(fit) = &r.held_out {
        println!(
            "held-out fit ({} codes): relative error {:.3} (b alone {:.3})",
            fit.codes, fit.relative_error, fit.b_only_relative_error
        );
    }
    println!(
        "wrote {} ({} bytes) and {}",
        artifact_path.display(),
        r.artifact_bytes,
        report_path.display()
    );
    Ok(ExitCode::SUCCESS)
}
