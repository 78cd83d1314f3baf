//! `psm eval`: an artifact's policies on a seeded task suite, against the oracle.

use super::{
    artifact_world_map, decode, parse_slip, read_artifact, write_json, ConfigArg, Failure,
};
use psm_train::env::grid::GridWorld;
use psm_train::harness::{self, EvalConfig};
use psm_train::progress;
use psm_train::tasks::SuiteSize;
use std::path::PathBuf;
use std::process::ExitCode;

/// `psm eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// The artifact (a basis.psm written by `psm train` or `psm export`).
    artifact: PathBuf,
    /// Slip probability of the world the policies are scored in.
    #[arg(long, default_value_t = 0.0, value_parser = parse_slip)]
    slip: f64,
    /// Single-goal tasks in the suite.
    #[arg(long, value_name = "N", default_value_t = 10)]
    goals: usize,
    /// Weighted 2–3-goal tasks in the suite.
    #[arg(long, value_name = "N", default_value_t = 5)]
    weighted: usize,
    /// Goal-with-hazards tasks in the suite.
    #[arg(long, value_name = "N", default_value_t = 5)]
    hazards: usize,
    /// Bootstrap resamples of each confidence interval.
    #[arg(long, value_name = "N", default_value_t = 2000)]
    resamples: usize,
    /// Seed of the task suite and the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A map file to check the artifact's world against (by default the artifact's own cell
    /// table is the map).
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// Print the results as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write the results as JSON to this file (e.g. results.json), besides the table.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArg,
}

/// Runs `psm eval`: the task suite, its table and results.json.
pub fn eval(args: EvalArgs) -> Result<ExitCode, Failure> {
    let bytes = read_artifact(&args.artifact)?;
    let artifact = decode(&bytes, &args.artifact)?;
    let map = artifact_world_map(&artifact, args.map.as_deref())?;
    let world = GridWorld::new(map, args.slip)?;
    let suite = SuiteSize {
        goals: args.goals,
        weighted: args.weighted,
        hazards: args.hazards,
    };
    let n_tasks = suite.goals + suite.weighted + suite.hazards;
    if n_tasks == 0 {
        return Err("the suite is empty: give --goals, --weighted or --hazards at least 1".into());
    }
    if args.resamples == 0 {
        return Err("--resamples must be at least 1".into());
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
