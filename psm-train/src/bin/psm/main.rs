//! The `psm` command-line tool.

mod act;
mod config;
mod eval;
mod inspect;
mod learn;
mod progress;
mod render;
mod serial;

use clap::{CommandFactory, Parser, Subcommand};
use psm_core::Artifact;
use psm_train::artifact::export::RowEncoding;
use psm_train::artifact::map::{check_map, map_of};
use psm_train::data::codebook::CodebookKind;
use psm_train::infer::device;
use psm_train::learn::training::Learner;
use psm_train::world::maps::{GridMap, BUILTIN_MAPS};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "psm",
    version,
    about = "Zero-shot RL on microcontrollers with Proto Successor Measures",
    args_override_self = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run dataset → train → export → device solve → controller loop and print a table.
    #[command(after_help = EXIT_CODES)]
    Demo(learn::DemoArgs),
    /// Collect a reward-free dataset of transitions and save it as JSON (with --npy, also .npy).
    #[command(after_help = EXIT_CODES)]
    Collect(learn::CollectArgs),
    /// Train a basis from a dataset; write DIR/basis.psm and DIR/train.json.
    #[command(after_help = EXIT_CODES)]
    Train(learn::TrainArgs),
    /// Train a basis and write its artifact to DIR/basis.psm (with --npy, also as .npy files).
    #[command(after_help = EXIT_CODES)]
    Export(learn::ExportArgs),
    /// Evaluate an artifact against the oracle, or (without one) run the study of every method.
    #[command(after_help = eval::EXIT_CODES)]
    Eval(Box<eval::EvalArgs>),
    /// Solve a task with the device core on the host and print the greedy policy on the map.
    #[command(after_help = task_help())]
    Solve(act::SolveArgs),
    /// Run the device controller on the simulated plant from a start cell and print the path.
    #[command(after_help = task_help())]
    Sim(act::SimArgs),
    /// Train and evaluate per seed and k, and draw the README's figures into DIR as PNG.
    #[command(after_help = EXIT_CODES)]
    Plot(learn::PlotArgs),
    /// Print a summary of an artifact: header, CRC, quantization and per-block statistics.
    #[command(after_help = inspect::EXIT_CODES)]
    Inspect(inspect::InspectArgs),
    /// Talk to a device over a serial port or TCP: upload a basis, send tasks, show its state.
    #[command(after_help = device_help())]
    Device(serial::DeviceArgs),
}

/// The exit codes of every subcommand but `inspect`.
const EXIT_CODES: &str = "\
Config files: --config FILE.toml sets flags by their long names (env = \"open8\", k = 32,
json = true); [SUBCOMMAND] sections apply to one subcommand only; flags given on the
command line override the file.

Exit codes:
  0  success
  1  usage, input or config error: one sentence on stderr naming the flag, file or line";

fn device_help() -> String {
    format!(
        "The flags --port, --tcp, --baud, --timeout, --attempts and --config go before or after the\n\
         command's name; a config file's [device] section sets them (tcp = \"127.0.0.1:4444\").\n\n{}\n\n{EXIT_CODES}",
        psm_train::eval::task_spec::SYNTAX
    )
}

fn task_help() -> String {
    format!("{}\n\n{EXIT_CODES}", psm_train::eval::task_spec::SYNTAX)
}

/// The config file flag every subcommand takes.
#[derive(clap::Args)]
struct ConfigArg {
    /// Read flags from a TOML file: keys are long flags (`k = 32`, `env = "open8"`); flags
    /// given on the command line override it.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
}

/// The world of the subcommands that build one: a built-in map or a map file, and slip.
#[derive(clap::Args)]
struct WorldArgs {
    /// Built-in environment [default: open8]; `psm demo` and `psm collect` also run the
    /// continuous plants pointmass and pendulum.
    #[arg(long, conflicts_with = "map", value_parser = clap::builder::PossibleValuesParser::new(BUILTIN_MAPS.iter().chain(&CONTINUOUS_ENVS)))]
    env: Option<String>,
    /// A map file to use instead of a built-in environment (`#` wall, `.` floor).
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// Slip probability: the action is replaced by a uniformly random one.
    #[arg(long, default_value_t = 0.0, value_parser = parse_slip)]
    slip: f64,
}

/// Settings of TD training shared by `demo`, `export` and `train`.
#[derive(clap::Args)]
struct LearnArgs {
    /// Basis dimension (8, 16, 32, 64, 128 or 256).
    #[arg(long, default_value_t = 32, value_parser = parse_k)]
    k: usize,
    /// TD training steps [default: 200].
    #[arg(long)]
    steps: Option<usize>,
    /// Which policies the basis is fitted to: goals (one goal-reaching policy per cell, under
    /// the data's empirical model), random (the paper's random deterministic policies), mixed
    /// (half of each) or adversarial (goals grown by the policies the basis serves worst).
    #[arg(long, value_enum, default_value_t = CodebookKind::DEFAULT)]
    codebook: CodebookKind,
    /// How the basis is fitted to the codes: td (temporal differences on the transitions, the
    /// paper's algorithm) or closed-form (the best rank-k fit of the codes' exact measures on
    /// the data's empirical model).
    #[arg(long, value_enum, default_value_t = Learner::DEFAULT)]
    learner: Learner,
    /// Weight of the action deviations in the closed-form fit: 1 is the plain (Frobenius) fit,
    /// larger values fit the part that decides the greedy action more closely [default: 30].
    #[arg(long, value_parser = parse_advantage_weight)]
    advantage_weight: Option<f64>,
    /// How the artifact stores each row's scale and offset: f16 (binary16 with a shift per
    /// array, k + 4 bytes per row) or f32 (k + 8 bytes per row).
    #[arg(long, value_enum, default_value_t = RowEncoding::default())]
    encoding: RowEncoding,
}

type Failure = Box<dyn std::error::Error>;

/// `--k`: one of the basis dimensions the device solver is built for.
fn parse_k(text: &str) -> Result<usize, String> {
    let k: usize = text.parse().map_err(|e| format!("{e}"))?;
    if device::SUPPORTED_K.contains(&k) {
        Ok(k)
    } else {
        Err(format!(
            "k = {k} is not supported; use one of {:?}",
            device::SUPPORTED_K
        ))
    }
}

/// `--advantage-weight`: a positive, finite weight.
fn parse_advantage_weight(text: &str) -> Result<f64, String> {
    let beta: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if beta.is_finite() && beta > 0.0 {
        Ok(beta)
    } else {
        Err(format!(
            "the advantage weight must be positive and finite, got {beta}"
        ))
    }
}

/// `--slip`: a probability.
fn parse_slip(text: &str) -> Result<f64, String> {
    let p: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if p.is_finite() && (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("slip must be a probability in [0, 1], got {p}"))
    }
}

/// The continuous plants `psm demo --env` and `psm eval --worlds` run.
const CONTINUOUS_ENVS: [&str; 2] = ["pointmass", "pendulum"];

impl WorldArgs {
    /// The map named by `--map` or `--env` (open8 when neither is given).
    fn map(&self) -> Result<GridMap, Failure> {
        if let Some(env) = self.env.as_deref().filter(|e| CONTINUOUS_ENVS.contains(e)) {
            return Err(format!(
                "--env {env} is a continuous plant: only `psm demo`, `psm collect` and `psm eval --worlds` run it"
            )
            .into());
        }
        Ok(match &self.map {
            Some(path) => GridMap::load(path)?,
            None => GridMap::builtin(self.env.as_deref().unwrap_or("open8"))?,
        })
    }
}

/// Reads an artifact file (decoded by [`decode`]).
fn read_artifact(path: &Path) -> Result<Vec<u8>, Failure> {
    std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()).into())
}

/// Decodes and verifies the artifact read from `path`.
fn decode<'a>(bytes: &'a [u8], path: &Path) -> Result<Artifact<'a>, Failure> {
    Artifact::decode(bytes).map_err(|e| {
        format!(
            "{} is not a valid PSM artifact: {e} (`psm inspect` tells more)",
            path.display()
        )
        .into()
    })
}

/// The artifact's map: its own cell table, or the `--map` file after checking that it matches.
fn artifact_world_map(artifact: &Artifact<'_>, map: Option<&Path>) -> Result<GridMap, Failure> {
    match map {
        Some(path) => {
            let map = GridMap::load(path)?;
            check_map(artifact, &map).map_err(|e| format!("--map {}: {e}", path.display()))?;
            Ok(map)
        }
        None => Ok(map_of(artifact)
            .map_err(|e| format!("the artifact's cell table is not a valid map: {e}"))?),
    }
}

/// Writes `value` as pretty JSON to `path`.
fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), Failure> {
    let text = serde_json::to_string_pretty(value)?;
    write_file(path, text + "\n")
}

/// Writes `contents` to `path`; the error names the file.
fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), Failure> {
    std::fs::write(path, contents)
        .map_err(|e| format!("cannot write {}: {e}", path.display()).into())
}

/// Ends the process quietly, with exit code 0, when its output is closed early (`psm … | head`):
/// `println!` panics on a broken pipe, and the default hook would report that as a crash.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to std") && message.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    quiet_on_broken_pipe();
    let args: Vec<OsString> = std::env::args_os().collect();
    let args = match config::expand(&Cli::command(), args) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    // Usage errors exit with 1 (clap's default is 2, which `psm inspect` reserves for artifacts
    // that fail verification); `--help` and `--version` exit with 0.
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let result = match cli.command {
        Command::Demo(args) => learn::demo(args),
        Command::Collect(args) => learn::collect(args),
        Command::Train(args) => learn::train(args),
        Command::Export(args) => learn::export(args),
        Command::Eval(args) => eval::eval(*args),
        Command::Solve(args) => act::solve(args),
        Command::Sim(args) => act::sim(args),
        Command::Plot(args) => learn::plot(args),
        Command::Inspect(args) => inspect::inspect(args),
        Command::Device(args) => serial::device(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
