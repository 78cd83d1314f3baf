//! `psm eval`: with an artifact, its policies on a seeded task suite against the oracle; without
//! one, the replication study (every method, world, slip and seed, tuning and ablations).

use super::{
    artifact_world_map, decode, parse_k, parse_slip, read_artifact, write_file, write_json,
    ConfigArg, Failure,
};
use crate::progress;
use psm_train::artifact::export::RowEncoding;
use psm_train::data::codebook::CodebookKind;
use psm_train::eval::harness::{self, EvalConfig};
use psm_train::eval::study::continuous::{
    self as continuous_study, ContinuousStudyConfig, CONTINUOUS_WORLDS,
};
use psm_train::eval::study::per_task::GridTaskReport;
use psm_train::eval::study::{self, report, Ablation, DatasetSpec, StudyConfig, WorldSpec};
use psm_train::eval::tasks::SuiteSize;
use psm_train::learn::training::Learner;
use psm_train::methods::Method;
use psm_train::world::grid::GridWorld;
use psm_train::world::maps::GridMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Exit codes of `psm eval`.
pub const EXIT_CODES: &str = "\
Config files: --config FILE.toml sets flags by their long names (seeds = 10, k = 32,
worlds = [\"fourrooms\", \"maze\"], map = [\"a.txt\", \"b.txt\"]); [eval] applies to this
subcommand only; flags given on the command line override the file.

Exit codes:
  0  success
  1  usage, input or config error: one sentence on stderr naming the flag, file or line
  3  --quick: PSM's normalized return on fourrooms was not above the uniform-SR greedy
     baseline's upper 95% CI bound";

/// `psm eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// An artifact (basis.psm) to evaluate; without it, the study runs.
    artifact: Option<PathBuf>,
    /// Artifact mode: the slip of the world the policies are scored in.
    #[arg(long, default_value_t = 0.0, value_parser = parse_slip)]
    slip: f64,
    /// Single-goal tasks (artifact mode, default 10; study: over both splits, default every
    /// cell).
    #[arg(long, value_name = "N")]
    goals: Option<usize>,
    /// Weighted 2–3-goal tasks (artifact mode: default 5; study: per split, default 5).
    #[arg(long, value_name = "N")]
    weighted: Option<usize>,
    /// Goal-with-hazards tasks (artifact mode: default 5; study: per split, default 5).
    #[arg(long, value_name = "N")]
    hazards: Option<usize>,
    /// Bootstrap resamples of each confidence interval.
    #[arg(long, value_name = "N", default_value_t = 2000)]
    resamples: usize,
    /// Artifact mode: seed of the task suite and the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A map file: artifact mode, the world to check the artifact against; study, a world added
    /// to --worlds under its file stem (repeatable; without --worlds, the maps alone).
    #[arg(long, value_name = "FILE")]
    map: Vec<PathBuf>,
    /// Print the results as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Artifact mode: write the results as JSON to this file. Study: the directory that
    /// receives results.json, results.csv, results.md, tasks.json (every test task's outcome per
    /// method) and the PNG figures.
    #[arg(long, value_name = "PATH")]
    out: Option<PathBuf>,
    /// Study: the reduced study CI runs (fourrooms, slip 0, 5 seeds, 6 validation and 9 test tasks); it fails
    /// (exit 3) unless PSM's mean is above uniform-SR greedy's upper CI bound.
    #[arg(long)]
    quick: bool,
    /// Study: built-in worlds, comma-separated (default fourrooms,maze; --quick fourrooms);
    /// the continuous plants pointmass and pendulum run their own study into
    /// DIR/continuous.json, DIR/continuous_tasks.json (every task's outcome per method) and
    /// DIR/continuous.md (--seeds, --tuning-seeds, --k, --codebook, --methods, --threads apply).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    worlds: Vec<String>,
    /// Study: slip probabilities, comma-separated (default 0,0.2; --quick 0).
    #[arg(long, value_delimiter = ',', value_name = "LIST", value_parser = parse_slip)]
    slips: Vec<f64>,
    /// Study: evaluation seeds 0..N (default 10; --quick 5).
    #[arg(long, value_name = "N")]
    seeds: Option<usize>,
    /// Study: tuning seeds, apart from the evaluation seeds (default 2; --quick 1).
    #[arg(long, value_name = "N")]
    tuning_seeds: Option<usize>,
    /// Study: representation size of every method.
    #[arg(long, value_parser = parse_k)]
    k: Option<usize>,
    /// Study: dataset transitions per seed, random walks (default 20000; --quick 10000).
    #[arg(long, value_name = "N")]
    transitions: Option<usize>,
    /// Study: steps per random walk.
    #[arg(long, value_name = "N")]
    episode_len: Option<usize>,
    /// Study: use the enumerated dataset instead of random walks.
    #[arg(long)]
    enumerated: bool,
    /// Study: dense shaped tasks per split (default 5; --quick 2).
    #[arg(long, value_name = "N")]
    dense: Option<usize>,
    /// Study: methods, comma-separated (default all: psm, gpi, fb, laplacian_sf, hilp,
    /// uniform_sr_greedy, model_based).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    methods: Vec<String>,
    /// Study: the codebook of PSM and GPI (random: the paper's random deterministic policies;
    /// goals: one goal-reaching policy per cell; mixed: half of each; adversarial: goals grown
    /// by the policies the basis serves worst).
    #[arg(long, value_enum)]
    codebook: Option<CodebookKind>,
    /// Study: how PSM and GPI fit their basis (td: temporal differences, the paper's
    /// algorithm; closed-form: the best rank-k fit of the codes' exact measures on the data's
    /// empirical model).
    #[arg(long, value_enum)]
    learner: Option<Learner>,
    /// Study: how PSM's artifact stores each row's scale and offset (f16: binary16, k + 4 bytes
    /// per row, the default; f32: k + 8 bytes per row).
    #[arg(long, value_enum)]
    encoding: Option<RowEncoding>,
    /// Study: ablations of PSM, comma-separated (k, codebook, coverage, quantization, slip,
    /// basis, codebook_kind, or all; default none). codebook_kind runs on every condition of
    /// the study, the others on the first world.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    ablations: Vec<String>,
    /// Study: seeds per ablation variant.
    #[arg(long, value_name = "N")]
    ablation_seeds: Option<usize>,
    /// Study: basis dimensions of the k and codebook_kind ablations, comma-separated (default
    /// 8,16,32,64,128,256 and 8,16,32,64).
    #[arg(long, value_delimiter = ',', value_name = "LIST", value_parser = parse_k)]
    ablation_k: Vec<usize>,
    /// Study: codebook kinds of the codebook_kind ablation, comma-separated (default all:
    /// random, goals, mixed, adversarial).
    #[arg(long, value_enum, value_delimiter = ',', value_name = "LIST")]
    ablation_codebooks: Vec<CodebookKind>,
    /// Study: codebook sizes of the codebook ablation, comma-separated (default
    /// 32,64,128,256,512).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    ablation_codes: Vec<usize>,
    /// Study: worker threads.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    #[command(flatten)]
    config: ConfigArg,
}

/// Runs `psm eval`.
pub fn eval(args: EvalArgs) -> Result<ExitCode, Failure> {
    if args.resamples == 0 {
        return Err("--resamples must be at least 1".into());
    }
    match args.artifact.clone() {
        Some(path) => eval_artifact(&args, &path),
        None => eval_study(&args),
    }
}

fn eval_artifact(args: &EvalArgs, path: &Path) -> Result<ExitCode, Failure> {
    if args.quick || !args.worlds.is_empty() || args.seeds.is_some() || !args.methods.is_empty() {
        return Err(
            "--quick, --worlds, --seeds and --methods are for the study: drop the artifact".into(),
        );
    }
    if args.map.len() > 1 {
        return Err("with an artifact, give --map at most once".into());
    }
    let bytes = read_artifact(path)?;
    let artifact = decode(&bytes, path)?;
    let map = artifact_world_map(&artifact, args.map.first().map(PathBuf::as_path))?;
    let world = GridWorld::new(map, args.slip)?;
    let suite = SuiteSize {
        goals: args.goals.unwrap_or(10),
        weighted: args.weighted.unwrap_or(5),
        hazards: args.hazards.unwrap_or(5),
    };
    let n_tasks = suite.goals + suite.weighted + suite.hazards;
    if n_tasks == 0 {
        return Err("the suite is empty: give --goals, --weighted or --hazards at least 1".into());
    }
    let config = EvalConfig {
        suite,
        seed: args.seed,
        resamples: args.resamples,
    };
    let bar = progress::bar(n_tasks as u64, "eval");
    let report = harness::evaluate(&artifact, &world, &config, |done| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    if let Some(path) = &args.out {
        write_json(path, &report)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", harness::table(&report));
        if let Some(path) = &args.out {
            println!("wrote {}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The study's settings: the full or quick base, then every flag given.
fn study_config(args: &EvalArgs) -> Result<StudyConfig, Failure> {
    let mut c = if args.quick {
        StudyConfig::quick()
    } else {
        StudyConfig::full()
    };
    let grid_worlds: Vec<&String> = args
        .worlds
        .iter()
        .filter(|w| !CONTINUOUS_WORLDS.contains(&w.as_str()))
        .collect();
    if !grid_worlds.is_empty() {
        c.worlds = grid_worlds
            .into_iter()
            .map(|name| {
                Ok(WorldSpec {
                    name: name.clone(),
                    map: GridMap::builtin(name)?,
                })
            })
            .collect::<Result<_, Failure>>()?;
    } else if !args.map.is_empty() {
        c.worlds.clear();
    }
    for path in &args.map {
        let map = GridMap::load(path)?;
        let name = path
            .file_stem()
            .map_or_else(|| map.name.clone(), |s| s.to_string_lossy().into_owned());
        if c.worlds.iter().any(|w| w.name == name) {
            return Err(format!(
                "--map {}: a world named '{name}' is already in the study",
                path.display()
            )
            .into());
        }
        c.worlds.push(WorldSpec { name, map });
    }
    if !args.slips.is_empty() {
        c.slips = args.slips.clone();
    }
    c.seeds = args.seeds.unwrap_or(c.seeds);
    c.tuning_seeds = args.tuning_seeds.unwrap_or(c.tuning_seeds);
    c.k = args.k.unwrap_or(c.k);
    if args.enumerated {
        c.dataset = DatasetSpec::Enumerated;
    } else if let DatasetSpec::Walks {
        transitions,
        episode_len,
    } = c.dataset
    {
        c.dataset = DatasetSpec::Walks {
            transitions: args.transitions.unwrap_or(transitions),
            episode_len: args.episode_len.unwrap_or(episode_len),
        };
        if args.transitions == Some(0) || args.episode_len == Some(0) {
            return Err("--transitions and --episode-len must be at least 1".into());
        }
    }
    c.split.goals = args.goals.unwrap_or(c.split.goals);
    c.split.weighted = args.weighted.unwrap_or(c.split.weighted);
    c.split.hazards = args.hazards.unwrap_or(c.split.hazards);
    c.split.dense = args.dense.unwrap_or(c.split.dense);
    if !args.methods.is_empty() {
        c.methods = parse_methods(&args.methods)?;
    }
    for name in &args.ablations {
        if name == "all" {
            c.ablations.kinds = Ablation::ALL.to_vec();
            continue;
        }
        let a = Ablation::parse(name).ok_or_else(|| {
            let known: Vec<&str> = Ablation::ALL.iter().map(|a| a.name()).collect();
            format!(
                "--ablations: unknown ablation '{name}' (known: {}, all)",
                known.join(", ")
            )
        })?;
        if !c.ablations.kinds.contains(&a) {
            c.ablations.kinds.push(a);
        }
    }
    c.ablations.seeds = args.ablation_seeds.unwrap_or(c.ablations.seeds);
    if !args.ablation_k.is_empty() {
        c.ablations.k_values = args.ablation_k.clone();
        c.ablations.kind_k_values = args.ablation_k.clone();
    }
    if args.ablation_codes.contains(&0) {
        return Err("--ablation-codes: a codebook needs at least one code".into());
    }
    if !args.ablation_codebooks.is_empty() {
        c.ablations.codebooks = args.ablation_codebooks.clone();
    }
    if !args.ablation_codes.is_empty() {
        c.ablations.codes = args.ablation_codes.clone();
    }
    c.resamples = args.resamples;
    c.codebook = args.codebook.unwrap_or(c.codebook);
    c.learner = args.learner.unwrap_or(c.learner);
    c.encoding = args.encoding.unwrap_or(c.encoding);
    c.threads = args.threads.unwrap_or(c.threads).max(1);
    if c.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    if args.quick && !c.methods.contains(&Method::Psm) {
        return Err("--quick checks PSM against uniform_sr_greedy: keep both in --methods".into());
    }
    Ok(c)
}

fn eval_study(args: &EvalArgs) -> Result<ExitCode, Failure> {
    let dir = args
        .out
        .clone()
        .ok_or("the study writes its results into a directory: give --out DIR")?;
    let continuous: Vec<String> = args
        .worlds
        .iter()
        .filter(|w| CONTINUOUS_WORLDS.contains(&w.as_str()))
        .cloned()
        .collect();
    let grid =
        continuous.len() < args.worlds.len() || args.worlds.is_empty() || !args.map.is_empty();
    if !continuous.is_empty() {
        if args.quick {
            return Err(
                "--quick runs the grid-world study only: drop pointmass and pendulum from --worlds"
                    .into(),
            );
        }
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        eval_continuous(args, continuous, &dir)?;
        if !grid {
            return Ok(ExitCode::SUCCESS);
        }
    }
    let config = study_config(args)?;
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let command = command_line();
    let start = Instant::now();
    let bar = progress::bar(study::job_count(&config) as u64, "eval");
    let runs = study::run(&config, || bar.inc(1))?;
    bar.finish_and_clear();
    let results = report::summarize(&config, &runs, &command, start.elapsed().as_secs_f64());
    write_json(&dir.join("results.json"), &results)?;
    write_file(&dir.join("results.csv"), report::csv(&results))?;
    let tasks = GridTaskReport::of_study(&runs, command);
    write_json(&dir.join("tasks.json"), &tasks)?;
    let markdown = report::markdown(&results)
        + "\n"
        + &report::ablation_markdown(&results)
        + &tasks.markdown(&results.order);
    write_file(&dir.join("results.md"), &markdown)?;
    let figures = study::figures::write(&dir, &config, &runs, &results)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print!("{markdown}");
        println!(
            "wrote {}/results.json, results.csv, results.md, tasks.json and {} figures ({:.0} s)",
            dir.display(),
            figures.len(),
            results.elapsed_seconds
        );
    }
    if args.quick {
        return Ok(quick_check(&results));
    }
    Ok(ExitCode::SUCCESS)
}

/// The command line as a report records it (`psm eval …`).
fn command_line() -> String {
    std::iter::once("psm".to_string())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The continuous study of `worlds` (`--seeds`, `--k`, `--methods`, `--threads`,
/// `--resamples` apply), written to DIR/continuous.json, DIR/continuous_tasks.json and
/// DIR/continuous.md.
fn eval_continuous(args: &EvalArgs, worlds: Vec<String>, dir: &Path) -> Result<(), Failure> {
    let mut config = ContinuousStudyConfig {
        worlds,
        ..ContinuousStudyConfig::default()
    };
    config.seeds = args.seeds.unwrap_or(config.seeds);
    config.tuning_seeds = args.tuning_seeds.unwrap_or(config.tuning_seeds);
    if let Some(k) = args.k {
        config.k = (k, k);
    }
    config.codebook = args.codebook.unwrap_or(config.codebook);
    config.learner = args.learner.unwrap_or(config.learner);
    config.threads = args.threads.unwrap_or(config.threads).max(1);
    config.resamples = args.resamples;
    if config.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    if !args.methods.is_empty() {
        config.methods = parse_methods(&args.methods)?;
    }
    let bar = progress::bar(continuous_study::job_count(&config) as u64, "eval");
    let (results, tasks) = continuous_study::run(&config, &command_line(), || bar.inc(1))?;
    bar.finish_and_clear();
    write_json(&dir.join("continuous.json"), &results)?;
    write_json(&dir.join("continuous_tasks.json"), &tasks)?;
    let markdown = continuous_study::markdown(&results) + &tasks.markdown(&results.order);
    write_file(&dir.join("continuous.md"), &markdown)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print!("{markdown}");
        println!(
            "wrote {}/continuous.json, continuous_tasks.json and continuous.md ({:.0} s)",
            dir.display(),
            results.elapsed_seconds
        );
    }
    Ok(())
}

/// `--methods` names as methods.
fn parse_methods(names: &[String]) -> Result<Vec<Method>, Failure> {
    names
        .iter()
        .map(|name| {
            Method::parse(name).ok_or_else(|| {
                let known: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
                format!(
                    "--methods: unknown method '{name}' (known: {})",
                    known.join(", ")
                )
                .into()
            })
        })
        .collect()
}

/// The CI check: PSM's mean normalized return on fourrooms above uniform-SR greedy's upper 95%
/// bound (a real margin, not a tie).
fn quick_check(results: &report::Results) -> ExitCode {
    let get = |m: &str| {
        results
            .methods
            .get(m)
            .and_then(|e| e.conditions.get("fourrooms"))
            .map(|r| r.metrics.normalized_return)
    };
    match (get("psm"), get("uniform_sr_greedy")) {
        (Some(psm), Some(usr)) if psm.mean > usr.high => {
            eprintln!(
                "quick check passed: PSM {:.3} > uniform-SR greedy's upper bound {:.3} on fourrooms",
                psm.mean, usr.high
            );
            ExitCode::SUCCESS
        }
        (Some(psm), Some(usr)) => {
            eprintln!(
                "quick check FAILED: PSM {:.3} <= uniform-SR greedy's upper bound {:.3} on fourrooms",
                psm.mean, usr.high
            );
            ExitCode::from(3)
        }
        _ => {
            eprintln!(
                "quick check FAILED: fourrooms, psm or uniform_sr_greedy missing from the study"
            );
            ExitCode::from(3)
        }
    }
}
