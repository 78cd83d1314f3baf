//! The `psm` command-line tool.

use clap::{Parser, Subcommand};
use psm_core::crc::crc32;
use psm_core::{Artifact, DecodeError, Header, QuantScheme, FORMAT_VERSION, SCHEMA_HASH};
use psm_train::demo::{self, DemoConfig};
use psm_train::env::grid::GridWorld;
use psm_train::env::maps::GridMap;
use psm_train::export::stored_phibar;
use psm_train::npy;
use serde_json::json;
use std::path::{Path, PathBuf};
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
    /// Train a basis and write its artifact to DIR/basis.psm (with --npy, also as .npy files).
    Export(ExportArgs),
    /// Print a summary of an artifact: header, CRC, quantization and per-block statistics.
    #[command(after_help = INSPECT_EXIT_CODES)]
    Inspect(InspectArgs),
}

const INSPECT_EXIT_CODES: &str = "\
Exit codes:
  0  the artifact verifies (CRC-32 and every check of the device decoder)
  1  usage or input error: the file cannot be read, is not a PSM artifact, or has a format
     version this psm does not read (one sentence on stderr, nothing on stdout)
  2  the header parses but the artifact fails verification (CRC-32 mismatch, schema hash,
     dimensions, non-finite values); it is still reported, with crc_ok or valid false.
     When only the CRC fails, the block statistics are computed as if it matched.";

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
    /// Also write the dequantized basis as NumPy files: DIR/phi.npy [nS·nA·nS, k] (`scale · q`
    /// in f32, as the device computes it), DIR/b.npy [nS·nA·nS] and DIR/phibar.npy [nS, k];
    /// row (s, a, s⁺) is (s·nA + a)·nS + s⁺.
    #[arg(long)]
    npy: bool,
}

#[derive(clap::Args)]
struct InspectArgs {
    /// The artifact (a basis.psm written by `psm export`).
    file: PathBuf,
    /// Print one JSON object instead of the text summary.
    #[arg(long)]
    json: bool,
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

fn demo(args: DemoArgs) -> Result<ExitCode, Failure> {
    let (world, config) = args.world.load()?;
    let report = demo::run(&world, &config, |line| eprintln!("{line}"))?;
    print!("{}", demo::table(&report));
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .map_err(|e| format!("cannot write report {}: {e}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn export(args: ExportArgs) -> Result<ExitCode, Failure> {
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
    if args.npy {
        write_npy(&args.out, &trained.artifact)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes phi.npy, b.npy and phibar.npy of the artifact `blob` into `dir`, dequantized in `f32`.
fn write_npy(dir: &Path, blob: &[u8]) -> Result<(), Failure> {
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

/// The name of an artifact's quantization scheme code.
fn quantization(code: u8) -> String {
    if code == QuantScheme::Int8PerRow.code() {
        "int8_per_row".into()
    } else {
        format!("unknown ({code})")
    }
}

/// Minimum, maximum and mean of a block of `f32` values.
struct Summary {
    min: f32,
    max: f32,
    mean: f64,
}

impl Summary {
    fn of(values: impl Iterator<Item = f32>) -> Summary {
        let (mut min, mut max, mut sum, mut n) = (f32::INFINITY, f32::NEG_INFINITY, 0.0, 0usize);
        for v in values {
            (min, max, sum, n) = (min.min(v), max.max(v), sum + v as f64, n + 1);
        }
        Summary {
            min,
            max,
            mean: sum / n as f64,
        }
    }

    fn json(&self) -> serde_json::Value {
        json!({"min": short(self.min), "max": short(self.max), "mean": self.mean})
    }

    fn text(&self) -> String {
        format!(
            "min {:.4e}, max {:.4e}, mean {:.4e}",
            self.min, self.max, self.mean
        )
    }
}

/// The shortest decimal that reads back as `x`, as an f64 (so JSON shows 0.95, not 0.949999988).
fn short(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::NAN)
}

/// Sizes and statistics of the decoded blocks.
struct Blocks {
    sections: Vec<(&'static str, usize)>,
    rows: usize,
    entries: usize,
    scales: Summary,
    smallest_nonzero_scale: Option<f32>,
    zero_rows: usize,
    zero_entries: usize,
    saturated_entries: usize,
    b: Summary,
    phibar: Summary,
    w_feasible_norm: f64,
}

impl Blocks {
    fn of(artifact: &Artifact<'_>) -> Blocks {
        let parts = artifact.parts();
        let rows = artifact.n_rows();
        let q = || parts.phi.iter().map(|&q| q as i8);
        let scales = || artifact.rows().map(|row| row.scale);
        Blocks {
            sections: vec![
                ("cells", parts.cells.len()),
                ("phi_scales", parts.phi_scales.len()),
                ("b", parts.b.len()),
                ("phibar", parts.phibar.len()),
                ("w_feasible", parts.w_feasible.len()),
                ("phi", parts.phi.len()),
            ],
            rows,
            entries: parts.phi.len(),
            scales: Summary::of(scales()),
            smallest_nonzero_scale: scales().filter(|&s| s != 0.0).reduce(f32::min),
            zero_rows: artifact
                .rows()
                .filter(|row| row.scale == 0.0 || row.q.iter().all(|&q| q == 0))
                .count(),
            zero_entries: q().filter(|&q| q == 0).count(),
            saturated_entries: q().filter(|&q| q.unsigned_abs() == 127).count(),
            b: Summary::of(artifact.rows().map(|row| row.b)),
            phibar: Summary::of((0..artifact.n_states()).flat_map(|s| artifact.phibar(s))),
            w_feasible_norm: artifact
                .w_feasible()
                .map(|w| w as f64 * w as f64)
                .sum::<f64>()
                .sqrt(),
        }
    }

    fn json(&self) -> serde_json::Value {
        let sizes: serde_json::Map<_, _> = self
            .sections
            .iter()
            .map(|&(name, bytes)| (name.to_string(), json!(bytes)))
            .collect();
        json!({
            "section_bytes": sizes,
            "phi_scales": {
                "min": short(self.scales.min),
                "max": short(self.scales.max),
                "mean": self.scales.mean,
                "smallest_nonzero": self.smallest_nonzero_scale.map(short),
            },
            "phi": {
                "zero_rows": self.zero_rows,
                "zero_row_fraction": fraction(self.zero_rows, self.rows),
                "zero_entry_fraction": fraction(self.zero_entries, self.entries),
                "saturated_entry_fraction": fraction(self.saturated_entries, self.entries),
            },
            "b": self.b.json(),
            "phibar": self.phibar.json(),
            "w_feasible_norm": self.w_feasible_norm,
        })
    }

    fn print(&self) {
        let sizes: Vec<String> = self
            .sections
            .iter()
            .map(|(name, bytes)| format!("{name} {bytes}"))
            .collect();
        let nonzero = self
            .smallest_nonzero_scale
            .map_or("none".into(), |s| format!("{s:.4e}"));
        println!("  section bytes {}", sizes.join(", "));
        println!(
            "  phi scales    {}, smallest nonzero {nonzero}",
            self.scales.text()
        );
        println!(
            "  phi (int8)    all-zero rows {} of {} ({:.1} %), zero entries {:.1} %, at ±127 {:.1} %",
            self.zero_rows,
            self.rows,
            100.0 * fraction(self.zero_rows, self.rows),
            100.0 * fraction(self.zero_entries, self.entries),
            100.0 * fraction(self.saturated_entries, self.entries),
        );
        println!("  b             {}", self.b.text());
        println!("  phibar        {}", self.phibar.text());
        println!("  w_feasible    norm {:.4e}", self.w_feasible_norm);
    }
}

fn fraction(count: usize, of: usize) -> f64 {
    count as f64 / of.max(1) as f64
}

fn inspect(args: InspectArgs) -> Result<ExitCode, Failure> {
    let path = &args.file;
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let header = Header::read(&bytes)
        .map_err(|why| format!("{} is not a readable PSM artifact: {why}", path.display()))?;
    let Some((body, stored)) = bytes.split_last_chunk::<4>() else {
        return Err(format!("{} is too short to be a PSM artifact", path.display()).into());
    };
    let (stored, computed) = (u32::from_le_bytes(*stored), crc32(body));
    let crc_ok = stored == computed;
    // A CRC mismatch stops the device decoder before the body; the body is then checked as if
    // the CRC matched, so that a corrupted file is still described.
    let resealed = [body, &computed.to_le_bytes()[..]].concat();
    let (blocks, error) = match Artifact::decode(&bytes) {
        Ok(artifact) => (Some(Blocks::of(&artifact)), None),
        Err(DecodeError::BadCrc) => {
            let mismatch =
                format!("CRC-32 mismatch: stored 0x{stored:08x}, computed 0x{computed:08x}");
            match Artifact::decode(&resealed) {
                Ok(artifact) => (Some(Blocks::of(&artifact)), Some(mismatch)),
                Err(e) => (
                    None,
                    Some(format!("{mismatch}; the body is rejected too: {e}")),
                ),
            }
        }
        Err(e) => (None, Some(e.to_string())),
    };
    let (ns, na) = (usize::from(header.n_states), usize::from(header.n_actions));
    let rows = ns * na * ns;
    if args.json {
        let report = json!({
            "file": path.display().to_string(),
            "bytes": bytes.len(),
            "format_version": FORMAT_VERSION,
            "schema_hash": format!("0x{:08x}", header.schema),
            "schema_ok": header.schema == SCHEMA_HASH,
            "env": header.env,
            "width": header.width,
            "height": header.height,
            "n_states": header.n_states,
            "n_actions": header.n_actions,
            "k": header.k,
            "rows": rows,
            "gamma": short(header.gamma),
            "radius": short(header.radius),
            "norm_bound": short(header.norm_bound),
            "quantization": quantization(header.quant),
            "crc_stored": format!("0x{stored:08x}"),
            "crc_computed": format!("0x{computed:08x}"),
            "crc_ok": crc_ok,
            "valid": error.is_none(),
            "error": error,
            "blocks": blocks.as_ref().map(Blocks::json),
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let status = match &error {
            None => format!("ok (CRC-32 0x{stored:08x}, schema hash, dimensions, finite values)"),
            Some(e) => format!("FAILED: {e}"),
        };
        let quant = if header.quant == QuantScheme::Int8PerRow.code() {
            "int8, one f32 scale per row".to_string()
        } else {
            quantization(header.quant)
        };
        println!(
            "{}: PSM artifact, format {FORMAT_VERSION}, {} bytes",
            path.display(),
            bytes.len()
        );
        println!("  verification  {status}");
        println!(
            "  environment   {}, grid {} wide × {} high, {ns} cells",
            header.env, header.width, header.height
        );
        println!(
            "  dimensions    n_states {ns}, n_actions {na}, k {}, rows {rows}",
            header.k
        );
        println!(
            "  parameters    gamma {}, radius {}, norm bound {}",
            header.gamma, header.radius, header.norm_bound
        );
        println!("  quantization  {quant}");
        match &blocks {
            Some(blocks) => {
                if !crc_ok {
                    println!("  (the blocks below are read from a body whose CRC-32 fails)");
                }
                blocks.print();
            }
            None => println!("  (no block statistics: the body does not decode)"),
        }
    }
    Ok(if error.is_none() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn main() -> ExitCode {
    // Usage errors exit with 1 (clap's default is 2, which `psm inspect` reserves for artifacts
    // that fail verification); `--help` and `--version` exit with 0.
    let cli = match Cli::try_parse() {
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
        Command::Demo(args) => demo(args),
        Command::Export(args) => export(args),
        Command::Inspect(args) => inspect(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
