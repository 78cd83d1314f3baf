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
    /// Train a basis and write its artifact to DIR/basis.psm.
    Export(ExportArgs),
}

/// The world and training settings shared by the subcommands.
#[derive(clap::Args)]
struct WorldArgs {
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
}

#[derive(clap::Args)]
struct DemoArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Write the report as JSON to this file.
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ExportArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Directory that receives basis.psm (created if missing).
    #[arg(long)]
    out: PathBuf,
}

type Failure = Box<dyn std::error::Error>;

impl WorldArgs {
    fn load(&self) -> Result<(GridWorld, DemoConfig), Failure> {
        if !psm_train::device::SUPPORTED_K.contains(&self.k) {
            return Err(format!(
                "--k {} is not supported; use one of {:?}",
                self.k,
                psm_train::device::SUPPORTED_K
            )
            .into());
        }
        let map = match &self.map {
            Some(path) => GridMap::load(path)?,
            None => GridMap::builtin(&self.env)?,
        };
        let world = GridWorld::new(map, self.slip)?;
        let mut config = DemoConfig {
            seed: self.seed,
            ..DemoConfig::default()
        };
        config.td.k = self.k;
        if let Some(steps) = self.steps {
            config.td.steps = steps;
        }
        Ok((world, config))
    }
}

fn demo(args: DemoArgs) -> Result<(), Failure> {
    let (world, config) = args.world.load()?;
    let report = demo::run(&world, &config, |line| eprintln!("{line}"))?;
    print!("{}", demo::table(&report));
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .map_err(|e| format!("cannot write report {}: {e}", path.display()))?;
    }
    Ok(())
}

fn export(args: ExportArgs) -> Result<(), Failure> {
    let (world, config) = args.world.load()?;
    let trained = demo::train(&world, &config, |line| eprintln!("{line}"))?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    let path = args.out.join("basis.psm");
    std::fs::write(&path, &trained.artifact)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    println!(
        "wrote {} ({} bytes, {} cells, k = {})",
        path.display(),
        trained.artifact.len(),
        world.n_states(),
        trained.basis.k
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo(args),
        Command::Export(args) => export(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
