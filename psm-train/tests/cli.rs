//! End-to-end tests of the `psm` binary on `open8`: every subcommand, config files, errors.
//!
//! They live in `psm-train` (not in `psm-integration`) because cargo sets `CARGO_BIN_EXE_psm`
//! only for the integration tests of the package that builds the binary.

use psm_core::Artifact;
use psm_train::artifact::export::{dequantize, stored_phibar};
use psm_train::data::dataset::{Dataset, DatasetSource};
use psm_train::data::npy;
use psm_train::data::transitions;
use psm_train::world::{ContinuousEnv, GridMap, GridWorld, PointMassEnv};
use serde_json::Value;
use std::ffi::OsStr;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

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

fn psm<S: AsRef<OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_psm"))
        .args(args)
        .output()
        .expect("the psm binary runs")
}

/// `psm … | head`: a reader that closes the pipe before the output is written ends `psm`
/// quietly with exit code 0, not with a panic.
#[test]
fn a_closed_pipe_ends_psm_quietly() {
    let artifact = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../firmware-sim/device/basis.psm"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_psm"))
        .args(["inspect", artifact])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the psm binary runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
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
        "export", "--env", "open8", "--k", "8", "--steps", "10", "--out", out_dir, "--npy",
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
    assert_eq!((rows, ns, k), (64 * 5 * 64, 64, 8));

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
    assert_eq!(json["k"], 8);
    assert_eq!(json["rows"], rows);
    assert_eq!(json["gamma"], 0.95);
    assert_eq!(json["bytes"], bytes.len());
    assert_eq!(json["crc_ok"], true);
    assert_eq!(json["valid"], true);
    // The default encoding: binary16 scales and offsets, two bytes each per row.
    assert_eq!(json["quantization"], "int8_per_row_f16");
    assert_eq!(json["blocks"]["section_bytes"]["phi"], rows * k);
    assert_eq!(json["blocks"]["section_bytes"]["phi_scales"], 2 * rows);
    assert_eq!(json["blocks"]["section_bytes"]["b"], 2 * rows);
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
        (&Value::Bool(false), &Value::from(8))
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

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The words of `line` as arguments, each `{}` replaced by the next of `paths`.
fn argv(line: &str, paths: &[&Path]) -> Vec<String> {
    let mut paths = paths.iter();
    line.split_whitespace()
        .map(|word| match word {
            "{}" => paths.next().expect("a path per {}").display().to_string(),
            _ => word.to_string(),
        })
        .collect()
}

/// Runs `psm` and asserts that it succeeded and drew no progress bar (stderr is a pipe).
fn psm_ok<S: AsRef<OsStr> + Debug>(args: &[S]) -> Output {
    let out = psm(args);
    let err = stderr(&out);
    assert!(out.status.success(), "psm {args:?} failed: {err}");
    assert!(
        !err.contains("ETA") && !err.contains('\r'),
        "a progress bar: {err}"
    );
    out
}

/// Runs `psm` and asserts exit code 1 with one line on stderr containing every `needle`.
fn psm_fails<S: AsRef<OsStr> + Debug>(args: &[S], needles: &[&str]) {
    let out = psm(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "psm {args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "psm {args:?}: {err}");
    for needle in needles {
        assert!(err.contains(needle), "psm {args:?}: {err} lacks {needle:?}");
    }
}

fn json_of(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(out)))
}

fn json_file(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn f(value: &Value) -> f64 {
    value
        .as_f64()
        .unwrap_or_else(|| panic!("not a number: {value}"))
}

/// One small `open8` artifact (k = 8, 64 codes, 20 TD steps) shared by the tests that only
/// read it, written once per test run.
fn artifact() -> &'static Path {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let name = format!("psm-cli-{}", std::process::id());
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
        let line = "train --env open8 --k 8 --codes 64 --steps 20 --held-out 0 --out {}";
        psm_ok(&argv(line, &[&dir]));
        dir.join("basis.psm")
    })
}

#[test]
fn collect_writes_datasets_and_npy_that_read_back_bit_for_bit() {
    let dir = TempDir::new("collect");
    let file = dir.0.join("enum.json");
    let out = psm_ok(&argv(
        "collect --env open8 --slip 0.2 --npy --out {}",
        &[&file],
    ));
    let text = stdout(&out);
    let world = GridWorld::new(GridMap::builtin("open8").unwrap(), 0.2).unwrap();
    let expected = Dataset::enumerate(&world);
    let n = expected.transitions.len();
    assert!(text.contains(&format!("{n} transitions")), "{text}");
    assert!(
        text.contains("coverage: 100.0 % of the 320 (s, a) pairs"),
        "{text}"
    );
    let saved = Dataset::load(&file).unwrap();
    assert_eq!(
        (saved.env.as_str(), saved.n_states, saved.transitions.len()),
        ("open8", 64, n)
    );
    assert_eq!(saved.source, DatasetSource::Enumerated);

    // The .npy files hold exactly the transitions: indices as int64, weights as their f64 bits.
    let (shape, sas) = npy::read::<i64>(&dir.0.join("enum.transitions.npy")).unwrap();
    assert_eq!(shape, [n, 3]);
    let want: Vec<i64> = expected
        .transitions
        .iter()
        .flat_map(|t| [t.s.into(), t.a.into(), t.s_next.into()])
        .collect();
    assert_eq!(sas, want);
    let (shape, weights) = npy::read::<f64>(&dir.0.join("enum.weights.npy")).unwrap();
    assert_eq!(shape, [n]);
    let weight_bits: Vec<u64> = weights.iter().map(|w| w.to_bits()).collect();
    let want_bits: Vec<u64> = expected
        .transitions
        .iter()
        .map(|t| t.weight.to_bits())
        .collect();
    assert_eq!(weight_bits, want_bits);
    assert!(weights.iter().any(|&w| w != 1.0 && w != 0.0));
    assert!(matches!(
        npy::read::<f32>(&dir.0.join("enum.weights.npy")),
        Err(npy::NpyError::UnsupportedDtype { .. })
    ));

    // Random walks: the library's dataset for the same seed, with its coverage reported.
    let walks = dir.0.join("walks.json");
    let line = "collect --mode walks --length 500 --episode-len 25 --seed 3 --out {}";
    let out = psm_ok(&argv(line, &[&walks]));
    let saved = Dataset::load(&walks).unwrap();
    assert_eq!(saved, Dataset::random_walks(&open8(), 500, 25, 3).unwrap());
    assert_eq!(
        saved.source,
        DatasetSource::RandomWalk {
            episodes: 20,
            episode_len: 25,
            seed: 3
        }
    );
    let coverage = saved.coverage();
    assert!(coverage > 0.3 && coverage < 1.0, "{coverage}");
    let text = stdout(&out);
    assert!(
        text.contains(&format!("coverage: {:.1} %", 100.0 * coverage)),
        "{text}"
    );
    let line = "collect --length 10 --out {}";
    psm_fails(&argv(line, &[&walks]), &["--length", "walks"]);
}

/// The point mass's cells as a cell spec: one bin per map cell along `y` and `x`, one
/// velocity bin, in the order of its grid's axes.
const POINTMASS_CELLS: &str = "\
name = \"pointmass\"
actions = 5

[[dimension]]
column = \"y\"
min = 0
max = 6
bins = 6

[[dimension]]
column = \"vy\"
min = -8.0
max = 8.0
bins = 1

[[dimension]]
column = \"x\"
min = 0
max = 7
bins = 7

[[dimension]]
column = \"vx\"
min = -8.0
max = 8.0
bins = 1
";

#[test]
fn transitions_logged_on_the_point_mass_train_the_same_basis_bit_for_bit() {
    let dir = TempDir::new("transitions");
    let path = |name: &str| dir.0.join(name);
    let (data, csv, rows_npy, spec) = (
        path("pm.json"),
        path("pm.csv"),
        path("pm.npy"),
        path("cells.toml"),
    );
    std::fs::write(&spec, POINTMASS_CELLS).unwrap();
    let collect = "collect --env pointmass --length 3000 --seed 2 --out {} --transitions {}";
    let out = psm_ok(&argv(collect, &[&data, &csv]));
    let text = stdout(&out);
    assert!(
        text.contains("3000 transitions") && text.contains("30 cells × 5 actions"),
        "{text}"
    );
    assert!(text.contains("3000 rows: y, vy, x, vx, action"), "{text}");
    psm_ok(&argv(collect, &[&path("again.json"), &rows_npy]));
    let header = std::fs::read_to_string(&csv).unwrap();
    assert!(
        header.starts_with("y,vy,x,vx,action,next_y,next_vy,next_x,next_vx\n"),
        "{}",
        &header[..80]
    );

    // The rows cut by the spec are the exploration's cell-level dataset, transition by transition.
    let explored = Dataset::load(&data).unwrap();
    for file in [&csv, &rows_npy] {
        let (imported, map) = transitions::import(file, &spec).unwrap();
        assert_eq!(imported.transitions, explored.transitions);
        assert_eq!((imported.n_states, imported.n_actions), (30, 5));
        assert_eq!(map.cells, PointMassEnv::standard().layout().cells);
    }

    // And so the basis trained on them is the one trained on the dataset, byte for byte.
    let train = "train --k 8 --steps 20 --codes 64 --held-out 0 --seed 3";
    let (a, b, c) = (path("a"), path("b"), path("c"));
    psm_ok(&argv(
        &format!("{train} --dataset {{}} --out {{}}"),
        &[&data, &a],
    ));
    let line = format!("{train} --transitions {{}} --cells {{}} --out {{}}");
    let out = psm_ok(&argv(&line, &[&csv, &spec, &b]));
    assert!(stdout(&out).contains("3000 transitions of pointmass (30 cells)"));
    psm_ok(&argv(&line, &[&rows_npy, &spec, &c]));
    let bytes = |dir: &Path| std::fs::read(dir.join("basis.psm")).unwrap();
    let direct = bytes(&a);
    assert!(direct == bytes(&b) && direct == bytes(&c));
    assert_eq!(Artifact::decode(&direct).unwrap().n_states(), 30);
    let report = json_file(&b.join("train.json"));
    assert_eq!(
        report["dataset_source"]["Logged"]["file"],
        csv.display().to_string()
    );

    // Bad input is refused with the file, line and column, and nothing is written.
    let lines: Vec<&str> = header.lines().collect();
    let edited = |line: usize, field: usize, value: &str| {
        let mut rows = lines.clone();
        let mut fields: Vec<&str> = rows[line - 1].split(',').collect();
        fields[field] = value;
        let joined = fields.join(",");
        rows[line - 1] = &joined;
        let file = path(&format!("bad-{line}-{field}.csv"));
        std::fs::write(&file, rows.join("\n")).unwrap();
        file
    };
    let out = path("refused");
    let refused = |file: &Path, spec: &Path, needles: &[&str]| {
        psm_fails(&argv(&line, &[file, spec, &out]), needles);
        assert!(!out.exists(), "{} was written", out.display());
    };
    let nan = edited(7, 3, "NaN");
    refused(
        &nan,
        &spec,
        &[&nan.display().to_string(), "line 7, column `vx`", "NaN"],
    );
    let action = edited(12, 4, "5");
    refused(
        &action,
        &spec,
        &["line 12, column `action`", "out of range", "5 actions"],
    );
    let missing = edited(1, 8, "next_speed");
    refused(
        &missing,
        &spec,
        &["line 1, column `next_speed`", "[[dimension]]"],
    );
    let empty = path("empty.csv");
    std::fs::write(&empty, "").unwrap();
    refused(
        &empty,
        &spec,
        &["empty.csv", "empty, without a header line"],
    );
    let header_only = path("header.csv");
    std::fs::write(&header_only, lines[0]).unwrap();
    refused(&header_only, &spec, &["header.csv", "no transitions"]);
    let three = path("three.toml");
    let without_vx = POINTMASS_CELLS.rsplit_once("\n[[dimension]]").unwrap().0;
    std::fs::write(&three, without_vx).unwrap();
    refused(&csv, &three, &["pm.csv, line 1, column `vx`", "three.toml"]);
    let typo = path("typo.toml");
    std::fs::write(&typo, POINTMASS_CELLS.replace("bins = 7", "bin = 7")).unwrap();
    refused(&csv, &typo, &["typo.toml, line 20", "unknown key `bin`"]);
    psm_fails(
        &argv(
            "collect --env open8 --out {} --transitions {}",
            &[&path("g.json"), &csv],
        ),
        &["--transitions", "continuous plant"],
    );
    psm_fails(
        &argv(
            "collect --env pointmass --out {} --transitions {}",
            &[&path("p.json"), &path("p.txt")],
        ),
        &["p.txt", ".csv or .npy"],
    );
    assert!(!path("g.json").exists() && !path("p.json").exists());
}

#[test]
fn train_with_goal_codes_fits_one_goal_reaching_code_per_visited_cell() {
    let dir = TempDir::new("train-goals");
    let (data, run) = (dir.0.join("walks.json"), dir.0.join("run"));
    psm_ok(&argv(
        "collect --mode walks --length 6000 --seed 1 --out {}",
        &[&data],
    ));
    let line = "train --dataset {} --k 8 --steps 5 --codebook goals --held-out 0 --out {}";
    let out = psm_ok(&argv(line, &[&data, &run]));
    assert!(stdout(&out).contains("64 goals codes"), "{}", stdout(&out));
    let report = json_file(&run.join("train.json"));
    let codebook = &report["codebook"];
    assert_eq!(
        (&report["n_codes"], &codebook["kind"]),
        (&64.into(), &"goals".into())
    );
    assert_eq!(codebook["random_codes"], 0);
    let goals: Vec<u64> = codebook["goal_cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    assert_eq!(goals, (0..64).collect::<Vec<u64>>());
    // psm inspect reads the codebook from the train.json beside the artifact.
    let (code, json) = inspect_json(&run.join("basis.psm"));
    assert_eq!(code, Some(0));
    assert_eq!(json["codebook"], report["codebook"]);
    let text = stdout(&psm(&["inspect", run.join("basis.psm").to_str().unwrap()]));
    assert!(
        text.contains(
            "codebook      goals, 64 codes (64 goal-reaching, 0 random, 0 adversarial), seed 0"
        ),
        "{text}"
    );
}

fn open8() -> GridWorld {
    GridWorld::new(GridMap::builtin("open8").unwrap(), 0.0).unwrap()
}

/// `--learner closed-form` fits the goal codes' exact measures on the data's empirical model:
/// the report names it, has no TD loss, and the basis fits held-out policies better than `b`.
#[test]
fn train_with_the_closed_form_learner_reports_it_and_fits_the_codes() {
    let dir = TempDir::new("train-closed");
    let (data, run) = (dir.0.join("walks.json"), dir.0.join("run"));
    psm_ok(&argv(
        "collect --mode walks --length 6000 --seed 1 --out {}",
        &[&data],
    ));
    let line = "train --dataset {} --k 16 --codebook goals --learner closed-form --out {}";
    let out = psm_ok(&argv(line, &[&data, &run]));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("closed-form fit"), "{stdout}");
    let bytes = std::fs::read(run.join("basis.psm")).unwrap();
    assert_eq!(Artifact::decode(&bytes).unwrap().k(), 16);
    let report = json_file(&run.join("train.json"));
    assert_eq!(report["learner"], "closed_form");
    assert_eq!(report["codebook"]["size"], 64);
    assert_eq!(report["loss"], serde_json::json!([]));
    assert_eq!(f(&report["advantage_weight"]), 30.0);
    let fit = &report["held_out"];
    assert!(
        f(&fit["relative_error"]) < f(&fit["b_only_relative_error"]),
        "{fit}"
    );
    // The plain fit is another basis, and the weight must be positive.
    let plain = dir.0.join("plain");
    psm_ok(&argv(
        &format!("{line} --advantage-weight 1"),
        &[&data, &plain],
    ));
    assert_eq!(
        f(&json_file(&plain.join("train.json"))["advantage_weight"]),
        1.0
    );
    assert_ne!(std::fs::read(plain.join("basis.psm")).unwrap(), bytes);
    let zero = psm(&argv(
        &format!("{line} --advantage-weight 0"),
        &[&data, &plain],
    ));
    assert_eq!(zero.status.code(), Some(1), "a usage error");
    assert!(stderr(&zero).contains("positive and finite"));
}

#[test]
fn train_writes_the_artifact_and_a_report_with_the_loss_curve_and_held_out_fit() {
    let dir = TempDir::new("train");
    let (data, run) = (dir.0.join("walks.json"), dir.0.join("run"));
    psm_ok(&argv(
        "collect --mode walks --length 6000 --seed 1 --out {}",
        &[&data],
    ));
    // TD on random policies: the held-out fit below is to random policies too.
    let line = "train --dataset {} --codebook random --learner td --k 8 --steps 30 --codes 64 --seed 2 --out {}";
    let out = psm_ok(&argv(line, &[&data, &run]));
    let bytes = std::fs::read(run.join("basis.psm")).unwrap();
    let artifact = Artifact::decode(&bytes).unwrap();
    assert_eq!(
        (artifact.env(), artifact.n_states(), artifact.k()),
        (&b"open8"[..], 64, 8)
    );
    let report = json_file(&run.join("train.json"));
    assert_eq!(report["learner"], "td");
    for (key, value) in [
        ("k", 8),
        ("steps", 30),
        ("seed", 2),
        ("n_codes", 64),
        ("dataset_transitions", 6000),
        ("artifact_bytes", bytes.len()),
    ] {
        assert_eq!(report[key], value, "{key}");
    }
    let codebook = &report["codebook"];
    assert_eq!(
        (
            &codebook["kind"],
            &codebook["random_codes"],
            &codebook["seed"]
        ),
        (&"random".into(), &64.into(), &2.into())
    );
    assert_eq!(codebook["goal_cells"], serde_json::json!([]));
    // The TD loss of every tenth step and the last. It is the residual against bootstrapped
    // targets that grow as the measures are learned, so it need not fall; the fit to held-out
    // policies is what shows learning.
    let loss: Vec<(u64, f64)> = report["loss"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["step"].as_u64().unwrap(), f(&p["loss"])))
        .collect();
    let steps: Vec<u64> = loss.iter().map(|p| p.0).collect();
    assert_eq!(steps, [0, 10, 20, 29]);
    assert!(
        loss.iter().all(|p| p.1.is_finite() && p.1 > 0.0),
        "{loss:?}"
    );
    assert_eq!(f(&report["final_loss"]), loss[3].1);
    let fit = &report["held_out"];
    assert_eq!(fit["codes"], 16);
    let (err, b_only) = (f(&fit["relative_error"]), f(&fit["b_only_relative_error"]));
    assert!(0.0 < err && err < 0.97 * b_only, "{fit}");
    let text = stdout(&out);
    assert!(
        text.contains("TD loss") && text.contains("held-out fit"),
        "{text}"
    );

    // Without --dataset it trains on the enumerated dataset: the artifact `psm export` writes.
    let (a, b) = (dir.0.join("a"), dir.0.join("b"));
    psm_ok(&argv("train --k 8 --steps 5 --held-out 0 --out {}", &[&a]));
    psm_ok(&argv("export --k 8 --steps 5 --out {}", &[&b]));
    let (a, b) = (
        std::fs::read(a.join("basis.psm")),
        std::fs::read(b.join("basis.psm")),
    );
    assert!(a.unwrap() == b.unwrap());
    let line = "train --dataset {} --env maze --out {}";
    psm_fails(&argv(line, &[&data, &run]), &["--env maze", "'open8'"]);
    // Usage errors are clap's: the first line names the flags, then the usage.
    let out = psm(&argv(
        "train --dataset {} --slip 0.1 --out {}",
        &[&data, &run],
    ));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let first = err.lines().next().unwrap_or_default();
    assert!(
        first.contains("--dataset") && first.contains("--slip"),
        "{err}"
    );
}

#[test]
fn eval_scores_the_artifact_with_intervals_that_contain_the_mean() {
    let dir = TempDir::new("eval");
    let (art, results) = (artifact(), dir.0.join("results.json"));
    let line = "eval {} --goals 2 --weighted 1 --hazards 1 --resamples 400 --seed 4 --out {}";
    let table = stdout(&psm_ok(&argv(line, &[art, &results])));
    assert!(
        table.contains("psm_device") && table.contains("95% bootstrap CI"),
        "{table}"
    );
    let report = json_file(&results);
    assert_eq!(report["env"], "open8");
    assert_eq!((&report["k"], &report["seed"]), (&8.into(), &4.into()));
    let methods = report["methods"].as_array().unwrap();
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["psm_device", "psm_exact", "oracle"]);
    let tasks = report["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 4);
    for method in methods {
        let name = method["name"].as_str().unwrap();
        for what in ["normalized_return", "success_rate"] {
            let i = &method["all"][what];
            let (low, mean, high) = (f(&i["low"]), f(&i["mean"]), f(&i["high"]));
            assert!((-1e-9..=1.0 + 1e-9).contains(&mean), "{method}");
            assert!(low <= mean && mean <= high, "{method}");
            // The mean is the mean of the per-task scores.
            let scores = tasks.iter().map(|t| f(&t["scores"][name][what]));
            assert!((scores.sum::<f64>() / 4.0 - mean).abs() < 1e-12, "{method}");
        }
    }
    assert!((f(&methods[2]["all"]["normalized_return"]["mean"]) - 1.0).abs() < 1e-9);
    assert!(
        f(&methods[0]["all"]["normalized_return"]["mean"]) > 0.5,
        "{}",
        methods[0]
    );
    assert_eq!(methods[0]["by_kind"]["goal"]["tasks"], 2);
    let solver = &report["solver"];
    assert!(f(&solver["max_relative_gap"]) < 0.02, "{solver}");
    assert!(f(&solver["max_violation"]) < 1e-4, "{solver}");
    assert!(f(&solver["max_excess"]) <= 0.0, "{solver}");
    // Each task's spec is a --task for the same world, and `psm solve` agrees with the record.
    let spec = tasks[0]["spec"].as_str().unwrap();
    let solved = json_of(&psm_ok(&[
        "solve",
        art.to_str().unwrap(),
        "--task",
        spec,
        "--json",
    ]));
    assert_eq!(solved["passes"], tasks[0]["solver"]["passes"]);
    let objective = tasks[0]["solver"]["objective"].as_f64().map(|x| x as f32);
    assert_eq!(solved["objective"].as_f64().map(|x| x as f32), objective);
}

#[test]
fn solve_draws_arrows_that_point_at_the_goal() {
    let art = artifact();
    let text = stdout(&psm_ok(&argv("solve {} --task goal=3,4", &[art])));
    let grid: Vec<Vec<char>> = text
        .lines()
        .skip_while(|l| !l.starts_with("greedy policy"))
        .skip(1)
        .map(|l| l.chars().collect())
        .collect();
    assert_eq!(grid.len(), 8, "{text}");
    assert!(grid.iter().all(|row| row.len() == 8), "{text}");
    assert_eq!(grid[3][4], 'G', "{text}");
    for (r, c, arrow) in [
        (2, 4, '↓'),
        (4, 4, '↑'),
        (3, 3, '→'),
        (3, 5, '←'),
        (3, 0, '→'),
        (7, 4, '↑'),
    ] {
        assert_eq!(grid[r][c], arrow, "cell ({r}, {c}) in\n{text}");
    }
    assert!(
        text.contains("passes") && text.contains("certified bound"),
        "{text}"
    );

    let line = "solve {} --task goal=3,4:0.5;goal=7,1:1.0;hazard=2,2:-1 --json";
    let json = json_of(&psm_ok(&argv(line, &[art])));
    assert_eq!(json["w"].as_array().unwrap().len(), 8);
    assert_eq!(json["actions"].as_array().unwrap().len(), 64);
    assert_eq!(json["kind"], "goal_with_hazards");
    assert_eq!(json["rewards"][2]["cell"], serde_json::json!([2, 2]));
    assert_eq!(json["rewards"][2]["reward"], -1.0);
    assert_eq!(
        json["policy"][2].as_str().unwrap().chars().nth(2),
        Some('X')
    );
    // Next to the heavier goal at (7, 1), the policy steps onto it.
    assert_eq!(json["actions"][7 * 8 + 2], "left");
    assert_eq!(json["actions"][6 * 8 + 1], "down");
    assert!(json["passes"].as_u64().unwrap() > 0, "{json}");
    // The certified bound is tight, so it holds up to f32 rounding (and the 1e-5 tolerance of
    // the rows the returned `w` may violate): within a relative 1e-5.
    let (bound, objective) = (f(&json["objective_bound"]), f(&json["objective"]));
    assert!(bound >= objective * (1.0 - 1e-5), "{json}");
    assert!(bound <= objective * (1.0 + 1e-3), "{json}");

    let bad = "solve {} --task goal=3,4;goal=3,9";
    psm_fails(&argv(bad, &[art]), &["--task", "'goal=3,9'", "outside"]);
    let bad = "solve {} --task gaol=1,1";
    psm_fails(&argv(bad, &[art]), &["'gaol=1,1'", "unknown kind"]);
    let missing = art.with_file_name("missing.psm");
    let bad = "solve {} --task goal=1,1";
    psm_fails(&argv(bad, &[&missing]), &["cannot read", "missing.psm"]);
}

#[test]
fn sim_reaches_the_goal_within_twice_the_optimal_steps() {
    let art = artifact();
    let line = "sim {} --task goal=6,5 --start 0,1 --json";
    let json = json_of(&psm_ok(&argv(line, &[art])));
    let optimal = json["optimal_steps"].as_u64().unwrap();
    assert_eq!(optimal, 10);
    let episode = &json["episodes"][0];
    assert_eq!(episode["reached"], true, "{json}");
    let steps = episode["steps"].as_u64().unwrap();
    assert!(steps <= 2 * optimal, "{steps} steps, optimal {optimal}");
    let path = episode["path"].as_array().unwrap();
    assert_eq!(path.len() as u64, steps + 1);
    assert_eq!(path[0], serde_json::json!([0, 1]));
    assert_eq!(path[path.len() - 1], serde_json::json!([6, 5]));
    // Every move goes to a neighbour or stays.
    let coordinate = |cell: &Value, i: usize| cell[i].as_u64().unwrap();
    for pair in path.windows(2) {
        let d: u64 = (0..2)
            .map(|i| coordinate(&pair[0], i).abs_diff(coordinate(&pair[1], i)))
            .sum();
        assert!(d <= 1, "{pair:?}");
    }
    let passes = json["max_passes_per_tick"].as_u64().unwrap();
    assert!(passes > 0 && passes <= 50, "{json}");
    let (ticks, solve_passes) = (&json["solve_ticks"], &json["solve_passes"]);
    assert_eq!(
        ticks.as_u64().unwrap(),
        solve_passes.as_u64().unwrap().div_ceil(50)
    );

    let text = stdout(&psm_ok(&argv("sim {} --task goal=6,5 --start 0,1", &[art])));
    assert!(text.contains("reached a goal in"), "{text}");
    let picture: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("episode 1 ("))
        .skip(1)
        .take(8)
        .collect();
    assert_eq!(picture[0].chars().nth(1), Some('S'), "{text}");
    assert_eq!(picture[6].chars().nth(5), Some('G'), "{text}");

    // With slip: seeded episodes, the same seed gives the same paths.
    let line = "sim {} --task goal=6,5 --start 0,1 --slip 0.3 --episodes 4 --seed 9 --json";
    let slippery = argv(line, &[art]);
    let a = json_of(&psm_ok(&slippery));
    assert_eq!(a["episodes"].as_array().unwrap().len(), 4);
    assert_eq!(a, json_of(&psm_ok(&slippery)));
    let bad = "sim {} --task goal=6,5 --start 8,0";
    psm_fails(&argv(bad, &[art]), &["--start 8,0", "not a free cell"]);
    let bad = "sim {} --task hazard=6,5 --start 0,0";
    psm_fails(&argv(bad, &[art]), &["--task", "no goal"]);
}

#[test]
fn config_files_set_flags_that_the_command_line_overrides() {
    let dir = TempDir::new("config");
    let (config, data, run) = (
        dir.0.join("run.toml"),
        dir.0.join("d.json"),
        dir.0.join("run"),
    );
    let text = "# a workflow\nseed = 5\nenv = \"open8\"\nk = 16\n\n[collect]\nmode = \"walks\"\nlength = 300\n";
    std::fs::write(&config, text).unwrap();
    psm_ok(&argv("collect --config {} --out {}", &[&config, &data]));
    let d = Dataset::load(&data).unwrap();
    assert_eq!(d.transitions.len(), 300);
    assert!(
        matches!(d.source, DatasetSource::RandomWalk { seed: 5, .. }),
        "{:?}",
        d.source
    );
    let line = "collect --length 200 --config {} --seed 6 --out {}";
    psm_ok(&argv(line, &[&config, &data]));
    let d = Dataset::load(&data).unwrap();
    assert_eq!(d.transitions.len(), 200);
    assert!(
        matches!(d.source, DatasetSource::RandomWalk { seed: 6, .. }),
        "{:?}",
        d.source
    );
    // A top-level key that collect lacks (`k`) is skipped there; train takes it.
    let line = "train --config {} --dataset {} --steps 5 --codes 16 --held-out 0 --out {}";
    psm_ok(&argv(line, &[&config, &data, &run]));
    let report = json_file(&run.join("train.json"));
    assert_eq!((&report["k"], &report["seed"]), (&16.into(), &5.into()));

    for (name, text, needles) in [
        (
            "bad-key.toml",
            "seed = 1\nlenght = 3\n",
            &["line 2", "`lenght`"][..],
        ),
        (
            "bad-value.toml",
            "[collect]\nslip = 1.5\n",
            &["line 2", "`slip`", "1.5"],
        ),
        (
            "bad-section.toml",
            "[solve]\nsteps = 3\n",
            &["line 2", "`steps`", "[solve]"],
        ),
        ("bad-toml.toml", "k = \n", &["line 1", "TOML"]),
        (
            "both.toml",
            "env = \"maze\"\nmap = \"m.txt\"\n",
            &["`env` and `map`"],
        ),
    ] {
        let file = dir.0.join(name);
        std::fs::write(&file, text).unwrap();
        let line = "collect --config {} --out {}";
        psm_fails(
            &argv(line, &[&file, &data]),
            &[&[name][..], needles].concat(),
        );
    }
    let missing = dir.0.join("missing.toml");
    let line = "collect --config {} --out {}";
    psm_fails(
        &argv(line, &[&missing, &data]),
        &["missing.toml", "cannot read"],
    );
}

#[test]
fn demo_runs_the_pipeline_and_writes_its_report() {
    let dir = TempDir::new("demo");
    let report = dir.0.join("r.json");
    let line = "demo --env open8 --k 8 --steps 20 --seed 3 --report {}";
    let out = psm_ok(&argv(line, &[&report]));
    let table = stdout(&out);
    assert!(table.contains("psm_device"), "{table}");
    let json: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(json["env"], "open8");
    assert_eq!(
        (json["k"].as_u64(), json["seed"].as_u64()),
        (Some(8), Some(3))
    );
    assert!((json["oracle"]["normalized_return"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    for method in ["psm_device", "psm_host", "uniform_sr_greedy"] {
        let r = json[method]["normalized_return"].as_f64().unwrap();
        assert!((0.0..=1.0 + 1e-9).contains(&r), "{method}: {r}");
    }
    assert!(json["psm_device"]["goal"]["success_rate"].as_f64().unwrap() >= 0.9);
    assert!(json["solver_gap"].as_f64().unwrap() <= 0.02);
}

#[test]
fn demo_runs_the_point_mass_in_continuous_physics_and_reports_the_same_fields() {
    let dir = TempDir::new("demo-pointmass");
    let report = dir.0.join("r.json");
    let line = "demo --env pointmass --k 8 --steps 20 --seed 1 --report {}";
    let out = psm_ok(&argv(line, &[&report]));
    assert!(stdout(&out).contains("controller loop"), "{}", stdout(&out));
    let json: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(
        (json["env"].as_str(), json["n_states"].as_u64()),
        (Some("pointmass"), Some(30))
    );
    assert!((json["reference"]["normalized_return"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    for method in ["psm_device", "psm_host", "uniform_sr_greedy"] {
        let r = json[method]["normalized_return"].as_f64().unwrap();
        let s = json[method]["success_rate"].as_f64().unwrap();
        assert!(
            r.is_finite() && (0.0..=1.0).contains(&s),
            "{method}: {r} {s}"
        );
    }
    assert!(json["controller"]["episodes"].as_u64().unwrap() > 0);
    psm_fails(
        &[
            "collect", "--env", "pendulum", "--mode", "walks", "--out", "x.json",
        ],
        &["pendulum", "continuous plant", "--mode explore"],
    );
    psm_fails(
        &["eval", "--worlds", "pointmass", "--quick", "--out", "x"],
        &["--quick", "pointmass"],
    );
}

/// `psm export --flash-budget` on a small room: a budget between the measured sizes at k = 16
/// buys k = 16 with binary16 rows, the artifact is exactly the size it was chosen by; a budget
/// under the smallest size fails and names it; an explicit --k conflicts with a budget.
#[test]
fn export_with_a_flash_budget_picks_the_best_setting_that_fits() {
    use psm_train::artifact::export::{encoded_len, RowEncoding};
    use psm_train::artifact::frontier;
    use psm_train::world::grid::N_ACTIONS;
    let dir = TempDir::new("flash-budget");
    let map_path = dir.0.join("room.txt");
    let room = ".....\n.....\n..#..\n.....\n.....\n";
    std::fs::write(&map_path, room).unwrap();
    let map = GridMap::load(&map_path).unwrap();
    let size = |k, encoding| encoded_len(&map, N_ACTIONS, k, encoding).unwrap();
    let (k16_f16, k16_f32) = (size(16, RowEncoding::F16), size(16, RowEncoding::F32));
    let budget = (k16_f16 + k16_f32) / 2;
    let out_dir = dir.0.join("out");
    let line = format!("export --map {{}} --flash-budget {budget} --out {{}}");
    let out = psm_ok(&argv(&line, &[&map_path, &out_dir]));
    let said = stdout(&out);
    let chosen = format!("flash budget {budget} B: chose k = 16, f16 ({k16_f16} B on room;");
    assert!(said.contains(&chosen), "{said}");
    assert!(
        said.contains("returns were measured on fourrooms"),
        "{said}"
    );
    let bytes = std::fs::read(out_dir.join("basis.psm")).unwrap();
    assert_eq!(bytes.len(), k16_f16);
    assert!(bytes.len() <= budget);
    let artifact = Artifact::decode(&bytes).unwrap();
    assert_eq!(artifact.k(), 16);
    assert!(matches!(
        artifact.quant(),
        psm_core::QuantScheme::Int8PerRowF16 { .. }
    ));
    // The smallest setting is k = 8 with binary16 rows; one byte less fits nothing.
    let smallest = size(8, RowEncoding::F16);
    let measured = frontier::sized(&frontier::embedded().unwrap(), &map, N_ACTIONS).unwrap();
    assert_eq!(measured.iter().map(|s| s.bytes).min(), Some(smallest));
    let too_small = (smallest - 1).to_string();
    psm_fails(
        &argv(
            &format!("export --map {{}} --flash-budget {too_small} --out {{}}"),
            &[&map_path, &out_dir],
        ),
        &[
            &format!("--flash-budget {too_small}: no measured setting fits on room"),
            &format!("the smallest artifact is {smallest} B (k = 8, f16)"),
        ],
    );
    let out = psm(&argv(
        "export --map {} --flash-budget 100000 --k 8 --out {}",
        &[&map_path, &out_dir],
    ));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("cannot be used with"),
        "{}",
        stderr(&out)
    );
}

/// `psm plot --frontier` draws the frontier figure from the committed measurements.
#[test]
fn plot_draws_the_frontier_from_measured_results() {
    let dir = TempDir::new("plot-frontier");
    let measured = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/eval/frontier");
    let out = psm_ok(&argv("plot --frontier {} --out {}", &[&measured, &dir.0]));
    let path = dir.0.join("frontier.png");
    assert!(stdout(&out).contains("frontier.png"));
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    psm_fails(
        &argv("plot --frontier {} --out {}", &[&dir.0, &dir.0]),
        &["holds no results.json"],
    );
}

#[test]
fn plot_draws_the_readme_figures_from_real_runs() {
    let dir = TempDir::new("plot");
    let out_dir = dir.0.join("figures");
    let line = "plot --env open8 --k 8 --k-values 8,16 --seeds 0,1 --steps 20 --out {}";
    let out = psm_ok(&argv(line, &[&out_dir]));
    for name in [
        "value_map.png",
        "eval.png",
        "quant_error.png",
        "k_ablation.png",
    ] {
        let bytes = std::fs::read(out_dir.join(name)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        assert!(stdout(&out).contains(name), "{name}");
    }
    // The default closed form has no TD loss to draw.
    assert!(!out_dir.join("loss.png").exists());
    let figures: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("figures.json")).unwrap())
            .unwrap();
    // Two seeds for each of the two dimensions.
    assert_eq!(figures["reports"].as_array().unwrap().len(), 4);
    let device = figures["reports"][0]["psm_device"]["normalized_return"]
        .as_f64()
        .unwrap();
    assert!((0.0..=1.0 + 1e-9).contains(&device), "{device}");
}

#[test]
fn help_documents_exit_codes_config_and_the_task_syntax() {
    for sub in [
        "demo", "collect", "train", "export", "eval", "solve", "sim", "plot", "inspect",
    ] {
        let out = psm(&[sub, "--help"]);
        assert_eq!(out.status.code(), Some(0), "{sub}");
        let text = stdout(&out);
        assert!(
            text.contains("Exit codes:") && text.contains("--config"),
            "{sub}: {text}"
        );
    }
    let text = stdout(&psm(&["solve", "--help"]));
    assert!(
        text.contains("Task SPEC") && text.contains("hazard=R,C"),
        "{text}"
    );
    assert_eq!(
        psm(&["train", "--k", "7", "--out", "x"]).status.code(),
        Some(1)
    );
}

#[test]
fn eval_quick_runs_every_method_and_checks_psm_against_uniform_sr() {
    let dir = TempDir::new("eval-quick");
    let out = psm_ok(&argv("eval --quick --out {}", &[&dir.0]));
    let err = stderr(&out);
    assert!(err.contains("quick check passed"), "{err}");
    let results = json_file(&dir.0.join("results.json"));
    let methods = &results["methods"];
    for name in [
        "psm",
        "gpi",
        "fb",
        "laplacian_sf",
        "hilp",
        "uniform_sr_greedy",
        "model_based",
    ] {
        let r = &methods[name]["fourrooms"];
        for metric in ["normalized_return", "success_rate"] {
            let (mean, low, high) = (
                f(&r[metric]["mean"]),
                f(&r[metric]["low"]),
                f(&r[metric]["high"]),
            );
            assert!(low <= mean && mean <= high, "{name} {metric}: {r}");
            assert!(
                (-1.0..=1.0 + 1e-9).contains(&mean),
                "{name} {metric}: {mean}"
            );
        }
        assert_eq!(r["per_seed"].as_array().unwrap().len(), 5, "{name}");
        assert!(results["tuning"]["fourrooms"][name]["candidates"].is_array());
    }
    assert_eq!(
        results["config"]["seeds"],
        serde_json::json!([0, 1, 2, 3, 4])
    );
    // Planning on the empirical model of 10,000 random-walk steps (every pair covered) is the
    // oracle; PSM is close to it and clearly above the random policy.
    let nr = |m: &str| f(&methods[m]["fourrooms"]["normalized_return"]["mean"]);
    assert!(nr("model_based") > 0.99, "{}", nr("model_based"));
    assert!(nr("psm") > 0.8, "{}", nr("psm"));
    assert!(nr("psm") >= f(&methods["uniform_sr_greedy"]["fourrooms"]["normalized_return"]["low"]));
    let cmp = &results["comparisons"]["uniform_sr_greedy"]["fourrooms"]["normalized_return"];
    assert_eq!(cmp["n"], 5);
    // Five pairs: the exact sign-flip test's p-values are multiples of 1/32, at least 2/32.
    let p = f(&cmp["p_value"]) * 32.0;
    assert!(p >= 2.0 && p.fract() == 0.0, "{cmp}");
    let csv = std::fs::read_to_string(dir.0.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 7 * 3, "{csv}");
    assert!(csv.starts_with("method,condition,world,slip,metric,mean,low,high,seeds\npsm,fourrooms,fourrooms,0,normalized_return,"));
    let md = std::fs::read_to_string(dir.0.join("results.md")).unwrap();
    assert!(
        md.contains("| psm | ") && md.contains("psm eval --quick"),
        "{md}"
    );
    // One row per method and condition in the by-kind table: a number for each of the 4 kinds.
    let by_kind = md
        .lines()
        .find(|l| l.starts_with("| fourrooms | psm | "))
        .unwrap_or_else(|| panic!("{md}"));
    let cells: Vec<f64> = by_kind
        .split('|')
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    assert_eq!(cells.len(), 4, "{by_kind}");
    assert!(
        md.contains("**Q error against Q* on the greedy actions**"),
        "{md}"
    );
    // Every test task's record (6 goals and one task of each other kind, 5 seeds): the same
    // means as the report, and planning on the covered data never below Q*.
    let tasks = json_file(&dir.0.join("tasks.json"));
    let records = tasks["conditions"]["fourrooms"].as_array().unwrap();
    assert_eq!(records.len(), 5 * 9);
    let mean = records
        .iter()
        .map(|r| f(&r["methods"]["psm"]["normalized_return"]))
        .sum::<f64>()
        / records.len() as f64;
    assert!((mean - nr("psm")).abs() < 1e-9, "{mean}");
    for r in records {
        assert_eq!(r["methods"].as_object().unwrap().len(), 7, "{r}");
        assert_eq!(r["methods"]["model_based"]["worse_cells"], 0, "{r}");
    }
    for png in [
        "comparison_return",
        "comparison_success",
        "values_psm",
        "values_fb",
    ] {
        let bytes = std::fs::read(dir.0.join(format!("{png}.png"))).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
}

#[test]
fn eval_with_only_map_files_studies_those_maps_and_the_codebook_kind_ablation() {
    let dir = TempDir::new("eval-map");
    let map = dir.0.join("ell.txt");
    std::fs::write(&map, "#######\n#.....#\n#.###.#\n#.#...#\n#######\n").unwrap();
    let out = dir.0.join("study");
    psm_ok(&argv(
        "eval --map {} --slips 0 --seeds 2 --tuning-seeds 1 --methods uniform_sr_greedy,model_based \
         --ablations codebook_kind --ablation-codebooks random,goals --ablation-k 8 \
         --ablation-seeds 2 --goals 4 --weighted 1 --hazards 1 --dense 1 --out {}",
        &[&map, &out],
    ));
    let results = json_file(&out.join("results.json"));
    assert_eq!(results["config"]["worlds"], serde_json::json!(["ell"]));
    let rows = results["ablations"]["codebook_kind"].as_array().unwrap();
    let values: Vec<&str> = rows.iter().map(|r| r["value"].as_str().unwrap()).collect();
    assert_eq!(
        values,
        ["random f64", "random int8", "goals f64", "goals int8"]
    );
    for r in rows {
        assert_eq!(r["condition"], "ell");
        assert_eq!(r["x"], 8.0);
        assert_eq!(r["per_seed"].as_array().unwrap().len(), 2);
        let mean = f(&r["normalized_return"]["mean"]);
        assert!(mean > 0.5 && mean <= 1.0 + 1e-9, "{r}");
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| goals: int8 − f64 |"), "{md}");
    assert!(out.join("ablation_codebook_kind_ell.png").exists());
}
