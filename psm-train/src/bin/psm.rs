//! The `psm` command-line tool.

use clap::{Parser, Subcommand};
use psm_train::demo::{self, DemoConfig};
use psm_train::env::grid::GridWorld;
use psm_train::env::maps::GridMap;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "psm",
    version,
    about = "Zero-shot RL on microcontrollers with Proto Successor Measures"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run dataset → train → export → device solve → controller loop and print a table.
    Demo(DemoArgs),
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Built-in environment (open8, fourrooms, maze).
    #[arg(long, default_value = "open8", conflicts_with = "map")]
    env: String,
    /// A map file to use instead of a built-in environment.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Slip probability: the action is replaced by a uniformly random one.
    #[arg(long, default_value_t = 0.0)]
    slip: f64,
    /// Basis dimension (8, 16, 32, 64, 128 or 256).
    #[arg(long, default_value_t = 32)]
    k: usize,
    /// Seed of the codebook, initialization, tasks and plant.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TD training steps.
    #[arg(long)]
    steps: Option<usize>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    report: Option<PathBuf>,
}

fn demo(args: DemoArgs) -> Result<(), Box<dyn std::error::Error>> {
    if !psm_train::device::SUPPORTED_K.contains(&args.k) {
        return Err(format!(
            "--k {} is not supported; use one of {:?}",
            args.k,
            psm_train::device::SUPPORTED_K
        )
        .into());
    }
    let map = match &args.map {
        Some(path) => GridMap::load(path)?,
        None => GridMap::builtin(&args.env)?,
    };
    let world = GridWorld::new(map, args.slip)?;
    let mut config = DemoConfig {
        seed: args.seed,
        ..DemoConfig::default()
    };
    config.td.k = args.k;
    if let Some(steps) = args.steps {
        config.td.steps = steps;
    }
    let report = demo::run(&world, &config, |line| eprintln!("{line}"))?;
    print!("{}", demo::table(&report));
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .map_err(|e| format!("cannot write report {}: {e}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
