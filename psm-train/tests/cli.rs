//! End-to-end tests of the `psm` binary: `export --npy` and `inspect`.
//!
//! They live in `psm-train` (not in `psm-integration`) because cargo sets `CARGO_BIN_EXE_psm`
//! only for the integration tests of the package that builds the binary.

use psm_core::Artifact;
use psm_train::export::{dequantize, stored_phibar};
use psm_train::npy;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh directory under the system temp dir, removed when dropped (also when a test fails).
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir =
            std::env::temp_dir().join(format!("psm-cli-{name}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn psm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_psm"))
        .args(args)
        .output()
        .expect("the psm binary runs")
}

fn inspect_json(path: &Path) -> (Option<i32>, Value) {
    let out = psm(&["inspect", path.to_str().unwrap(), "--json"]);
    let json = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "inspect printed no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code(), json)
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn export_npy_matches_the_artifact_and_inspect_reports_it() {
    let dir = TempDir::new("export");
    let out_dir = dir.0.to_str().unwrap();
    let out = psm(&[
        "export", "--env", "open8", "--steps", "40", "--out", out_dir, "--npy",
    ]);
    assert!(
        out.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let artifact_path = dir.0.join("basis.psm");
    let bytes = std::fs::read(&artifact_path).unwrap();
    let artifact = Artifact::decode(&bytes).unwrap();
    let (rows, ns, k) = (artifact.n_rows(), artifact.n_states(), artifact.k());
    assert_eq!((rows, ns, k), (64 * 5 * 64, 64, 32));

    // The files hold the dequantized basis bit for bit: `dequantize`'s f64 values rounded to
    // f32 are the f32 products `q · scale` the device forms.
    let basis = dequantize(&artifact);
    let phi: Vec<f32> = (0..rows)
        .flat_map(|i| (0..k).map(move |j| (i, j)))
        .map(|(i, j)| basis.phi[(i, j)] as f32)
        .collect();
    let device_phi: Vec<f32> = artifact
        .rows()
        .flat_map(|row| row.q.iter().map(move |&q| q as i8 as f32 * row.scale))
        .collect();
    assert_eq!(bits(&phi), bits(&device_phi));
    let b: Vec<f32> = basis.b.iter().map(|&x| x as f32).collect();
    let stored = stored_phibar(&artifact);
    let phibar: Vec<f32> = (0..ns)
        .flat_map(|s| (0..k).map(move |j| (s, j)))
        .map(|(s, j)| stored[(s, j)] as f32)
        .collect();
    for (name, shape, expected) in [
        ("phi.npy", vec![rows, k], &phi),
        ("b.npy", vec![rows], &b),
        ("phibar.npy", vec![ns, k], &phibar),
    ] {
        let (read_shape, values) = npy::read_f32(&dir.0.join(name))
            .unwrap_or_else(|e| panic!("{name} does not read back: {e}"));
        assert_eq!(read_shape, shape, "{name}");
        assert!(bits(&values) == bits(expected), "{name} differs");
    }

    let (code, json) = inspect_json(&artifact_path);
    assert_eq!(code, Some(0), "{json}");
    assert_eq!(json["env"], "open8");
    assert_eq!(json["n_states"], 64);
    assert_eq!(json["n_actions"], 5);
    assert_eq!(json["k"], 32);
    assert_eq!(json["rows"], rows);
    assert_eq!(json["gamma"], 0.95);
    assert_eq!(json["bytes"], bytes.len());
    assert_eq!(json["crc_ok"], true);
    assert_eq!(json["valid"], true);
    assert_eq!(json["quantization"], "int8_per_row");
    assert_eq!(json["blocks"]["section_bytes"]["phi"], rows * k);
    // Figures are the shortest decimals of their f32 values: they read back exactly.
    let b_max = json["blocks"]["b"]["max"].as_f64().unwrap() as f32;
    assert_eq!(b_max, b.iter().copied().fold(0.0, f32::max));
    let text = psm(&["inspect", artifact_path.to_str().unwrap()]);
    assert_eq!(text.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&text.stdout).contains("open8, grid 8 wide × 8 high, 64 cells"));

    // One flipped bit in the payload (the int8 block): reported, CRC failed, exit code 2.
    let mut corrupt = bytes.clone();
    let i = bytes.len() - 4 - rows * k / 2;
    corrupt[i] ^= 0x01;
    let corrupt_path = dir.0.join("corrupt.psm");
    std::fs::write(&corrupt_path, &corrupt).unwrap();
    let (code, json) = inspect_json(&corrupt_path);
    assert_eq!(code, Some(2), "{json}");
    assert_eq!(json["crc_ok"], false);
    assert_eq!(json["valid"], false);
    assert_eq!(json["n_states"], 64);
    assert!(json["error"].as_str().unwrap().contains("CRC-32 mismatch"));
    assert!(json["blocks"].is_object());

    // Truncated: the header still parses, the body does not.
    let truncated_path = dir.0.join("truncated.psm");
    std::fs::write(&truncated_path, &bytes[..bytes.len() - 100]).unwrap();
    let (code, json) = inspect_json(&truncated_path);
    assert_eq!(code, Some(2), "{json}");
    assert_eq!(
        (&json["crc_ok"], &json["k"]),
        (&Value::Bool(false), &Value::from(32))
    );
    assert!(json["blocks"].is_null());
}

#[test]
fn inspect_rejects_what_is_not_an_artifact_with_exit_code_1() {
    let dir = TempDir::new("reject");
    let not_psm = dir.0.join("notes.txt");
    std::fs::write(&not_psm, "hello, world\n").unwrap();
    let missing = dir.0.join("missing.psm");
    let future = dir.0.join("future.psm");
    std::fs::write(&future, b"PSMB\x09\x00\x00\x00\x00\x00\x00\x00").unwrap();
    for (path, why) in [
        (&not_psm, "magic"),
        (&missing, "cannot read"),
        (&future, "version 9"),
    ] {
        let out = psm(&["inspect", path.to_str().unwrap(), "--json"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(out.stdout.is_empty());
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.contains(path.to_str().unwrap()) && stderr.contains(why),
            "{stderr}"
        );
    }
    assert_eq!(psm(&["inspect"]).status.code(), Some(1));
    let help = psm(&["inspect", "--help"]);
    assert_eq!(help.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&help.stdout).contains("Exit codes:"));
}
