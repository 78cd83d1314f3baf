//! The README's figure set, produced from real runs of the pipeline: heatmap, loss curves,
//! evaluation bars, `k` ablation and quantization errors.

use super::bars::{eval_bars, EvalBars, MethodBars};
use super::heatmap::{value_heatmap, ValueMap};
use super::histogram::{error_histogram, relative_row_errors, ErrorHistogram};
use super::k_ablation::{k_ablation, KAblation, KCurve};
use super::loss::{loss_curves, LossCurves, LossSeries};
use super::{input, PlotError};
use crate::eval::demo::{self, DemoConfig, DemoReport, MethodScores};
use crate::eval::oracle::policy_evaluation;
use crate::eval::stats::{bootstrap, BOOTSTRAP_SEED, CONFIDENCE, RESAMPLES};
use crate::eval::tasks::{generate, SuiteSize, TaskKind};
use crate::infer::device;
use crate::learn::training::Learner;
use crate::world::grid::{GridWorld, N_ACTIONS};
use crate::world::model::Policy;
use psm_core::{Artifact, SolverConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What [`readme_figures`] runs; the defaults make 12 pipeline runs (87 s on `fourrooms` with
/// the closed form, 48 s with TD, on the project's 2-core machine).
#[derive(Clone, Debug)]
pub struct FigureConfig {
    /// Settings of every run; its seed and `k` are replaced by those below.
    pub demo: DemoConfig,
    /// Seeds of the runs; the 95% intervals of the bars and the ablation are over these seeds.
    pub seeds: Vec<u64>,
    /// Basis dimensions of the `k` ablation (each in `device::SUPPORTED_K`); `demo.td.k` is
    /// always run, and the ablation figure is skipped when fewer than two dimensions remain.
    pub k_values: Vec<usize>,
}

impl Default for FigureConfig {
    fn default() -> Self {
        FigureConfig {
            demo: DemoConfig::default(),
            seeds: vec![0, 1, 2],
            k_values: vec![8, 16, 32, 64],
        }
    }
}

/// The data behind the README figures and the files written.
#[derive(Clone, Debug, Serialize)]
pub struct FigureSet {
    /// The PNG files, in the order value map, loss, evaluation, quantization error, ablation.
    pub files: Vec<PathBuf>,
    /// The training-loss curves (first seed, one per `k`), when the learner is TD.
    pub losses: Option<LossCurves>,
    /// The evaluation bars at `demo.td.k`.
    pub bars: EvalBars,
    /// The `k` ablation of the normalized return, if at least two dimensions were run.
    pub ablation: Option<KAblation>,
    /// Relative row errors of the int8 `φ` (first seed, `demo.td.k`).
    pub quantization: ErrorHistogram,
    /// The demo reports of every run.
    pub reports: Vec<DemoReport>,
}

const METHODS: [&str; 3] = ["psm_device", "psm_host", "uniform_sr_greedy"];
const METRICS: [&str; 5] = [
    "return",
    "success",
    "success (goal)",
    "success (weighted)",
    "success (hazards)",
];

fn method_scores(report: &DemoReport) -> [MethodScores; 3] {
    [report.psm_device, report.psm_host, report.uniform_sr_greedy]
}

fn metric_values(s: &MethodScores) -> [f64; 5] {
    [
        s.normalized_return,
        s.success_rate,
        s.goal.success_rate,
        s.weighted_goals.success_rate,
        s.goal_with_hazards.success_rate,
    ]
}

/// Trains and evaluates `world` for every seed and `k` of `config` and writes the README's
/// figures into `out_dir`: `value_map.png` (the device policy's exact value on a goal task),
/// `loss.png` (TD only), `eval.png`, `quant_error.png` and, with two or more `k`,
/// `k_ablation.png`.
pub fn readme_figures(
    out_dir: &Path,
    world: &GridWorld,
    config: &FigureConfig,
    mut log: impl FnMut(&str),
) -> Result<FigureSet, PlotError> {
    if config.seeds.is_empty() {
        return Err(input("no seed to run"));
    }
    let main_k = config.demo.td.k;
    let mut ks: Vec<usize> = config.k_values.clone();
    ks.push(main_k);
    ks.sort_unstable();
    ks.dedup();
    if let Some(k) = ks.iter().find(|k| !device::SUPPORTED_K.contains(k)) {
        return Err(input(format!(
            "k = {k} is not one of the device solver's {:?}",
            device::SUPPORTED_K
        )));
    }
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::Write {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let pipeline = |e: Box<dyn std::error::Error>| PlotError::Pipeline(e.to_string());
    let (ns, na) = (world.n_states(), N_ACTIONS);
    let mut reports = Vec::new();
    let mut losses = Vec::new();
    let mut main_trained = None;
    for &k in &ks {
        for (si, &seed) in config.seeds.iter().enumerate() {
            let mut demo_config = config.demo.clone();
            demo_config.seed = seed;
            demo_config.td.k = k;
            log(&format!("run: {} k={k} seed {seed}", world.map.name));
            let trained = demo::train(world, &demo_config, &mut log).map_err(pipeline)?;
            let report =
                demo::evaluate(world, &trained, &demo_config, &mut log).map_err(pipeline)?;
            reports.push(report);
            if si == 0 {
                losses.push(LossSeries {
                    name: format!("k = {k}"),
                    points: trained
                        .report
                        .loss
                        .iter()
                        .map(|p| (p.step, p.loss))
                        .collect(),
                });
                if k == main_k {
                    main_trained = Some((trained, demo_config));
                }
            }
        }
    }
    let (trained, demo_config) =
        main_trained.ok_or_else(|| PlotError::Pipeline("the main run is missing".into()))?;
    let mut files = Vec::new();

    // Value map: the device policy on the first goal task, evaluated exactly on the true model.
    let artifact = Artifact::decode(&trained.artifact)
        .map_err(|e| PlotError::Pipeline(format!("artifact: {e}")))?;
    let tasks = generate(world, demo_config.suite, demo_config.seed);
    let task = tasks
        .iter()
        .find(|t| t.kind == TaskKind::Goal)
        .cloned()
        .or_else(|| {
            let one = SuiteSize {
                goals: 1,
                weighted: 0,
                hazards: 0,
            };
            generate(world, one, demo_config.seed).pop()
        })
        .ok_or_else(|| input("the map has no cell for a goal"))?;
    let solved = device::solve(&artifact, &task.device_reward(), &SolverConfig::DEFAULT)
        .map_err(|e| PlotError::Pipeline(format!("device solve: {e:?}")))?;
    let policy = Policy::deterministic(&solved.actions, na);
    let values = policy_evaluation(
        &world.model(),
        &policy,
        &task.dense(ns),
        trained.basis.gamma,
    );
    let goals = task.goals();
    let hazards: Vec<usize> = task
        .rewards
        .iter()
        .filter(|r| r.1 < 0.0)
        .map(|r| r.0)
        .collect();
    let title = format!(
        "{}: value of the device policy (k = {main_k}, int8), exact evaluation",
        world.map.name
    );
    let path = out_dir.join("value_map.png");
    value_heatmap(
        &path,
        &ValueMap {
            title: &title,
            map: &world.map,
            values: &values,
            actions: &solved.actions,
            goals: &goals,
            hazards: &hazards,
        },
    )?;
    files.push(path);

    // The closed form has no loss curve: the figure is drawn for TD only.
    let losses = (config.demo.learner == Learner::Td).then(|| LossCurves {
        title: format!(
            "{}: TD loss (seed {}, weighted minibatch loss)",
            world.map.name, config.seeds[0]
        ),
        series: losses,
    });
    if let Some(losses) = &losses {
        let path = out_dir.join("loss.png");
        loss_curves(&path, losses)?;
        files.push(path);
    }

    // Bars at the main k, intervals over seeds.
    let at_k = |k: usize| reports.iter().filter(move |r| r.k == k);
    let interval = |k: usize, method: usize, metric: usize| {
        let samples: Vec<f64> = at_k(k)
            .map(|r| metric_values(&method_scores(r)[method])[metric])
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
        bootstrap(&samples, RESAMPLES, CONFIDENCE, &mut rng)
    };
    let seeds = match config.seeds.len() {
        1 => "1 seed".to_string(),
        n => format!("{n} seeds"),
    };
    // A suite without some task kind has no score for it: such metrics are left out.
    let suite = demo_config.suite;
    let per_kind = [1, 1, suite.goals, suite.weighted, suite.hazards];
    let shown: Vec<usize> = (0..METRICS.len())
        .filter(|&j| per_kind[j] > 0)
        .filter(|&j| (0..METHODS.len()).all(|mi| interval(main_k, mi, j).is_finite()))
        .collect();
    let bars = EvalBars {
        title: format!(
            "{}: {} tasks × {seeds}, k = {main_k} (95% CI over seeds)",
            world.map.name,
            demo_config.suite.goals + demo_config.suite.weighted + demo_config.suite.hazards
        ),
        y_label: "normalized return / success rate".into(),
        metrics: shown.iter().map(|&j| METRICS[j].to_string()).collect(),
        methods: METHODS
            .iter()
            .enumerate()
            .map(|(mi, name)| MethodBars {
                method: name.to_string(),
                values: shown.iter().map(|&j| interval(main_k, mi, j)).collect(),
            })
            .collect(),
    };
    let path = out_dir.join("eval.png");
    eval_bars(&path, &bars)?;
    files.push(path);

    let deq = crate::artifact::export::dequantize(&artifact);
    let quantization = ErrorHistogram {
        title: format!(
            "{}: int8 φ, max row error / max row entry (k = {main_k})",
            world.map.name
        ),
        x_label: "relative row error".into(),
        values: relative_row_errors(&trained.basis.phi, &deq.phi),
        bins: 40,
        log10: false,
        bound: Some(1.0 / 254.0),
    };
    let path = out_dir.join("quant_error.png");
    error_histogram(&path, &quantization)?;
    files.push(path);

    let ablation = (ks.len() >= 2).then(|| KAblation {
        title: format!(
            "{}: normalized return vs k ({seeds}, 95% CI over seeds)",
            world.map.name
        ),
        y_label: "normalized return".into(),
        curves: METHODS
            .iter()
            .enumerate()
            .map(|(mi, name)| KCurve {
                method: name.to_string(),
                points: ks.iter().map(|&k| (k, interval(k, mi, 0))).collect(),
            })
            .collect(),
    });
    if let Some(a) = &ablation {
        let path = out_dir.join("k_ablation.png");
        k_ablation(&path, a)?;
        files.push(path);
    }
    Ok(FigureSet {
        files,
        losses,
        bars,
        ablation,
        quantization,
        reports,
    })
}
