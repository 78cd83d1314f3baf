//! `psm inspect`: an artifact's header, CRC status and per-block statistics.

use super::{ConfigArg, Failure};
use psm_core::crc::crc32;
use psm_core::{Artifact, DecodeError, Header, FORMAT_VERSION, SCHEMA_HASH};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The exit codes of `psm inspect`.
pub const EXIT_CODES: &str = "\
Exit codes:
  0  the artifact verifies (CRC-32 and every check of the device decoder)
  1  usage or input error: the file cannot be read, is not a PSM artifact, or has a format
     version this psm does not read (one sentence on stderr, nothing on stdout)
  2  the header parses but the artifact fails verification (CRC-32 mismatch, schema hash,
     dimensions, non-finite values); it is still reported, with crc_ok or valid false.
     When only the CRC fails, the block statistics are computed as if it matched.";

/// `psm inspect FILE [--json]`.
#[derive(clap::Args)]
pub struct InspectArgs {
    /// The artifact (a basis.psm written by `psm export` or `psm train`).
    file: PathBuf,
    /// Print one JSON object instead of the text summary.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    config: ConfigArg,
}

/// The name of an artifact's quantization scheme code.
fn quantization(code: u8) -> String {
    match code {
        1 => "int8_per_row".into(),
        2 => "int8_per_row_f16".into(),
        _ => format!("unknown ({code})"),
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

/// The `codebook` section of the `train.json` that `psm train` wrote beside the artifact, if
/// there is one (the artifact itself does not record how it was trained).
fn training_codebook(artifact: &Path) -> Option<serde_json::Value> {
    let path = artifact.parent()?.join("train.json");
    let text = std::fs::read_to_string(path).ok()?;
    let report: serde_json::Value = serde_json::from_str(&text).ok()?;
    report.get("codebook").cloned()
}

/// One line on a codebook section: kind, size, how many codes of each origin, the seed.
fn codebook_line(c: &serde_json::Value) -> String {
    let goals = c["goal_cells"].as_array().map_or(0, Vec::len);
    format!(
        "{}, {} codes ({goals} goal-reaching, {} random, {} adversarial), seed {}",
        c["kind"].as_str().unwrap_or("?"),
        c["size"],
        c["random_codes"],
        c["adversarial_codes"],
        c["seed"]
    )
}

/// Runs `psm inspect`: exit code 0 when the artifact verifies, 2 when it does not.
pub fn inspect(args: InspectArgs) -> Result<ExitCode, Failure> {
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
    let codebook = training_codebook(path);
    if args.json {
        let report = json!({
            "file": path.display().to_string(),
            "bytes": bytes.len(),
            "format_version": FORMAT_VERSION,
            "schema_hash": format!("0x{:08x}", header.schema),
            "schema_ok": header.schema == SCHEMA_HASH,
            "env": String::from_utf8_lossy(header.env),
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
            "codebook": codebook,
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let status = match &error {
            None => format!("ok (CRC-32 0x{stored:08x}, schema hash, dimensions, finite values)"),
            Some(e) => format!("FAILED: {e}"),
        };
        let quant = match header.quant {
            1 => "int8, one f32 scale and offset per row".to_string(),
            2 => format!(
                "int8, one binary16 scale and offset per row (times 2^-{} and 2^-{})",
                header.scale_shift, header.b_shift
            ),
            _ => quantization(header.quant),
        };
        println!(
            "{}: PSM artifact, format {FORMAT_VERSION}, {} bytes",
            path.display(),
            bytes.len()
        );
        println!("  verification  {status}");
        println!(
            "  environment   {}, grid {} wide × {} high, {ns} cells",
            String::from_utf8_lossy(header.env),
            header.width,
            header.height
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
        if let Some(c) = &codebook {
            println!(
                "  codebook      {} (from train.json beside it)",
                codebook_line(c)
            );
        }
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
