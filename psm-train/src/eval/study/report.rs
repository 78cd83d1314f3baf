//! The study's report: per method and condition, means over seeds with 95% bootstrap
//! intervals, paired tests of PSM against every baseline, the tuning record, the ablations,
//! and their renderings as `results.json`, `results.csv` and a Markdown table.

use super::scoring::TaskScore;
use super::{Ablation, StudyConfig, StudyRuns, Tuning};
use crate::artifact::export::RowEncoding;
use crate::data::codebook::CodebookKind;
use crate::eval::stats::{
    bootstrap, paired_test, Interval, PairedComparison, BOOTSTRAP_SEED, CONFIDENCE,
};
use crate::eval::tasks::{SplitSize, TaskKind};
use crate::learn::training::Learner;
use crate::methods::{Method, MethodConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// The metrics of one method in one condition (or one task kind of it), means over seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Normalized return.
    pub normalized_return: Interval,
    /// Goal success within the horizon.
    pub success_rate: Interval,
    /// Mean absolute Q error on the greedy actions (absent on the continuous plants).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q_error: Option<Interval>,
}

impl Metrics {
    /// The metrics present, by their report names, in report order.
    pub fn named(&self) -> Vec<(&'static str, Interval)> {
        let mut out = vec![
            ("normalized_return", self.normalized_return),
            ("success_rate", self.success_rate),
        ];
        out.extend(self.q_error.map(|q| ("q_error", q)));
        out
    }
}

/// One method in one condition (a grid world with its slip, or a continuous plant).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodResult {
    /// The metrics over all test tasks.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Per-seed means over the test tasks, in seed order.
    pub per_seed: Vec<TaskScore>,
    /// The same metrics per task kind.
    pub by_kind: BTreeMap<String, Metrics>,
    /// The configuration used (chosen by the tuning).
    pub config: MethodConfig,
}

/// A method's rows of `results.json`: a description and its results per condition.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodEntry {
    /// What the method is.
    pub description: String,
    /// Results by condition key (`fourrooms`, `fourrooms_slip0.2`, …).
    #[serde(flatten)]
    pub conditions: BTreeMap<String, MethodResult>,
}

/// PSM against one baseline in one condition, paired by seed (`psm − baseline`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// On normalized return.
    pub normalized_return: PairedComparison,
    /// On goal success.
    pub success_rate: PairedComparison,
    /// On normalized return per task kind, each seed's mean over that kind's tasks paired.
    pub by_kind: BTreeMap<String, PairedComparison>,
}

/// Per-seed values of one metric per task kind (a kind only where some seed has its tasks).
pub type KindSeeds = BTreeMap<String, Vec<f64>>;

/// The paired test of `psm` against `other` on every task kind both have, drawing the
/// permutations from `rng` (its own stream, so the overall tests keep theirs).
pub fn kind_comparisons(
    psm: &KindSeeds,
    other: &KindSeeds,
    resamples: usize,
    rng: &mut ChaCha8Rng,
) -> BTreeMap<String, PairedComparison> {
    psm.iter()
        .filter_map(|(kind, a)| {
            let b = other.get(kind).filter(|b| b.len() == a.len())?;
            Some((kind.clone(), paired_test(a, b, resamples, CONFIDENCE, rng)))
        })
        .collect()
}

/// What a condition was run on.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConditionInfo {
    /// The world's name.
    pub world: String,
    /// The slip.
    pub slip: f64,
    /// Number of cells.
    pub n_states: usize,
    /// Mean dataset transitions per seed.
    pub transitions: f64,
    /// Mean `(s, a)` coverage of the datasets.
    pub coverage: f64,
    /// Test tasks per seed.
    pub test_tasks: usize,
}

/// One ablation variant summarized.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AblationResult {
    /// Key of the condition it ran in.
    pub condition: String,
    /// The variant's value.
    pub value: String,
    /// Its numeric value, if any.
    pub x: Option<f64>,
    /// The method.
    pub method: Method,
    /// Normalized return over the ablation seeds.
    pub normalized_return: Interval,
    /// Goal success over the ablation seeds.
    pub success_rate: Interval,
    /// Per-seed means.
    pub per_seed: Vec<TaskScore>,
}

/// The settings the report was produced with.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfigRecord {
    /// Worlds.
    pub worlds: Vec<String>,
    /// Slips.
    pub slips: Vec<f64>,
    /// Evaluation seeds.
    pub seeds: Vec<u64>,
    /// Tuning seeds.
    pub tuning_seeds: Vec<u64>,
    /// Representation size.
    pub k: usize,
    /// The codebook of PSM and GPI.
    pub codebook: CodebookKind,
    /// How PSM and GPI fit their basis.
    pub learner: Learner,
    /// How PSM's artifact stores each row's scale and offset.
    pub encoding: RowEncoding,
    /// Discount.
    pub gamma: f64,
    /// Dataset of each seed.
    pub dataset: super::DatasetSpec,
    /// Validation and test tasks.
    pub split: SplitSize,
    /// Bootstrap resamples.
    pub resamples: usize,
    /// Interval coverage.
    pub confidence: f64,
    /// Candidates per method with hyperparameters.
    pub tuning_budget: usize,
    /// Ablation seeds.
    pub ablation_seeds: usize,
}

/// A study's results: with the default parameters the grid study's `results.json`, as
/// [`ContinuousResults`](super::continuous::ContinuousResults) the continuous study's
/// `continuous.json` with each plant a condition, so that a method's results have one shape.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Results<Config = ConfigRecord, Condition = ConditionInfo> {
    /// The command line that produced the file.
    pub command: String,
    /// Wall-clock seconds of the run.
    pub elapsed_seconds: f64,
    /// The settings.
    pub config: Config,
    /// Conditions by key.
    pub conditions: BTreeMap<String, Condition>,
    /// Methods by name, then conditions by key.
    pub methods: BTreeMap<String, MethodEntry>,
    /// PSM against each baseline, by baseline name then condition key.
    pub comparisons: BTreeMap<String, BTreeMap<String, Comparison>>,
    /// The tuning record, by condition key then method name.
    pub tuning: BTreeMap<String, BTreeMap<String, Tuning>>,
    /// Ablations by name; `None` (and absent from the JSON) in a study without ablations,
    /// the continuous one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ablations: Option<BTreeMap<String, Vec<AblationResult>>>,
    /// Condition keys and method names in report order.
    pub order: Order,
}

impl<Config, Condition> Results<Config, Condition> {
    /// Adds `result` as `method`'s in the condition `key`, with the method's description if it
    /// is the method's first.
    pub fn insert_result(&mut self, method: Method, key: &str, result: MethodResult) {
        self.methods
            .entry(method.name().to_string())
            .or_insert_with(|| MethodEntry {
                description: method.description().to_string(),
                conditions: BTreeMap::new(),
            })
            .conditions
            .insert(key.to_string(), result);
    }

    /// Adds the comparison of PSM with `baseline` in the condition `key`.
    pub fn insert_comparison(&mut self, baseline: Method, key: &str, comparison: Comparison) {
        self.comparisons
            .entry(baseline.name().to_string())
            .or_default()
            .insert(key.to_string(), comparison);
    }

    /// The rows of the ablation `name`, if the study ran it.
    pub fn ablation(&self, name: &str) -> Option<&[AblationResult]> {
        self.ablations.as_ref()?.get(name).map(Vec::as_slice)
    }
}

/// Report order of conditions and methods (JSON maps are sorted by key).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Order {
    /// Condition keys.
    pub conditions: Vec<String>,
    /// Method names.
    pub methods: Vec<String>,
}

impl Order {
    /// The order of `conditions` and of `methods` by name.
    pub fn new(conditions: Vec<String>, methods: &[Method]) -> Order {
        Order {
            conditions,
            methods: methods.iter().map(|m| m.name().to_string()).collect(),
        }
    }
}

fn metric(scores: &[TaskScore], f: fn(&TaskScore) -> f64) -> Vec<f64> {
    scores.iter().map(f).collect()
}

fn nr(s: &TaskScore) -> f64 {
    s.normalized_return
}

fn sr(s: &TaskScore) -> f64 {
    s.success_rate
}

fn qe(s: &TaskScore) -> f64 {
    s.q_error.unwrap_or(f64::NAN)
}

/// Summarizes the runs of `config` into the report.
pub fn summarize(config: &StudyConfig, runs: &StudyRuns, command: &str, elapsed: f64) -> Results {
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let resamples = config.resamples.max(1);
    let mut ci = |v: &[f64]| bootstrap(v, resamples, CONFIDENCE, &mut rng);
    let mut results = Results {
        command: command.to_string(),
        elapsed_seconds: elapsed,
        config: ConfigRecord {
            worlds: config.worlds.iter().map(|w| w.name.clone()).collect(),
            slips: config.slips.clone(),
            seeds: (0..config.seeds as u64).collect(),
            tuning_seeds: (0..config.tuning_seeds as u64)
                .map(|t| super::TUNING_SEED_BASE + t)
                .collect(),
            k: config.k,
            codebook: config.codebook,
            learner: config.learner,
            encoding: config.encoding,
            gamma: config.gamma,
            dataset: config.dataset,
            split: config.split,
            resamples,
            confidence: CONFIDENCE,
            tuning_budget: crate::methods::TUNING_BUDGET,
            ablation_seeds: config.ablations.seeds,
        },
        conditions: BTreeMap::new(),
        methods: BTreeMap::new(),
        comparisons: BTreeMap::new(),
        tuning: BTreeMap::new(),
        ablations: None,
        order: Order::new(
            runs.conditions.iter().map(|c| c.key.clone()).collect(),
            &config.methods,
        ),
    };
    let mut per_seed_of: BTreeMap<(usize, Method), Vec<TaskScore>> = BTreeMap::new();
    let mut kinds_of: BTreeMap<(usize, Method), KindSeeds> = BTreeMap::new();
    for (c, cond) in runs.conditions.iter().enumerate() {
        let seeds = &runs.seeds[c];
        let n_seeds = seeds.len().max(1) as f64;
        results.conditions.insert(
            cond.key.clone(),
            ConditionInfo {
                world: config.worlds[cond.world].name.clone(),
                slip: cond.slip,
                n_states: config.worlds[cond.world].map.n_states(),
                transitions: seeds.iter().map(|s| s.transitions as f64).sum::<f64>() / n_seeds,
                coverage: seeds.iter().map(|s| s.coverage).sum::<f64>() / n_seeds,
                test_tasks: seeds.first().map_or(0, |s| s.tasks.len()),
            },
        );
        let mut tuned = BTreeMap::new();
        for (m, method) in config.methods.iter().enumerate() {
            tuned.insert(method.name().to_string(), runs.tuning[c][m].clone());
            let per_seed: Vec<TaskScore> = seeds
                .iter()
                .map(|s| TaskScore::mean(s.runs[m].scores.iter().copied()))
                .collect();
            let mut by_kind = BTreeMap::new();
            let mut kind_seeds = KindSeeds::new();
            for kind in TaskKind::ALL {
                let of_kind: Vec<TaskScore> = seeds
                    .iter()
                    .map(|s| {
                        TaskScore::mean(
                            s.tasks
                                .iter()
                                .zip(&s.runs[m].scores)
                                .filter(|(t, _)| t.kind == kind)
                                .map(|(_, sc)| *sc),
                        )
                    })
                    .filter(|s| s.normalized_return.is_finite())
                    .collect();
                if !of_kind.is_empty() {
                    kind_seeds.insert(kind.name().to_string(), metric(&of_kind, nr));
                    by_kind.insert(
                        kind.name().to_string(),
                        Metrics {
                            normalized_return: ci(&metric(&of_kind, nr)),
                            success_rate: ci(&metric(&of_kind, sr)),
                            q_error: Some(ci(&metric(&of_kind, qe))),
                        },
                    );
                }
            }
            let result = MethodResult {
                metrics: Metrics {
                    normalized_return: ci(&metric(&per_seed, nr)),
                    success_rate: ci(&metric(&per_seed, sr)),
                    q_error: Some(ci(&metric(&per_seed, qe))),
                },
                per_seed: per_seed.clone(),
                by_kind,
                config: runs.tuning[c][m].chosen_config().clone(),
            };
            results.insert_result(*method, &cond.key, result);
            per_seed_of.insert((c, *method), per_seed);
            kinds_of.insert((c, *method), kind_seeds);
        }
        results.tuning.insert(cond.key.clone(), tuned);
    }
    if config.methods.contains(&Method::Psm) {
        let mut kind_rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED ^ 0x4B1D);
        for (c, cond) in runs.conditions.iter().enumerate() {
            let psm = &per_seed_of[&(c, Method::Psm)];
            for &baseline in config.methods.iter().filter(|&&m| m != Method::Psm) {
                let other = &per_seed_of[&(c, baseline)];
                let comparison = Comparison {
                    normalized_return: paired_test(
                        &metric(psm, nr),
                        &metric(other, nr),
                        resamples,
                        CONFIDENCE,
                        &mut rng,
                    ),
                    success_rate: paired_test(
                        &metric(psm, sr),
                        &metric(other, sr),
                        resamples,
                        CONFIDENCE,
                        &mut rng,
                    ),
                    by_kind: kind_comparisons(
                        &kinds_of[&(c, Method::Psm)],
                        &kinds_of[&(c, baseline)],
                        resamples,
                        &mut kind_rng,
                    ),
                };
                results.insert_comparison(baseline, &cond.key, comparison);
            }
        }
    }
    let mut ablations: BTreeMap<String, Vec<AblationResult>> = BTreeMap::new();
    for run in &runs.ablations {
        let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED ^ 0xAB1A);
        let mut ci = |v: &[f64]| bootstrap(v, resamples, CONFIDENCE, &mut rng);
        ablations
            .entry(run.ablation.name().to_string())
            .or_default()
            .push(AblationResult {
                condition: run.condition.clone(),
                value: run.value.clone(),
                x: run.x,
                method: run.method,
                normalized_return: ci(&metric(&run.per_seed, nr)),
                success_rate: ci(&metric(&run.per_seed, sr)),
                per_seed: run.per_seed.clone(),
            });
    }
    results.ablations = Some(ablations);
    results
}

/// `results.csv`: one row per method, condition and metric, in report order.
pub fn csv(results: &Results) -> String {
    let mut out = String::from("method,condition,world,slip,metric,mean,low,high,seeds\n");
    for method in &results.order.methods {
        for key in &results.order.conditions {
            let (Some(r), Some(info)) = (
                results
                    .methods
                    .get(method)
                    .and_then(|m| m.conditions.get(key)),
                results.conditions.get(key),
            ) else {
                continue;
            };
            for (name, e) in r.metrics.named() {
                let _ = writeln!(
                    out,
                    "{method},{key},{},{},{name},{:.6},{:.6},{:.6},{}",
                    info.world,
                    info.slip,
                    e.mean,
                    e.low,
                    e.high,
                    r.per_seed.len()
                );
            }
        }
    }
    out
}

/// The Markdown tables of the report: normalized return and success per method and condition,
/// the paired tests, and a plain list of where PSM does not win.
pub fn markdown(results: &Results) -> String {
    let mut out = String::new();
    let conds = &results.order.conditions;
    let c = &results.config;
    let first = conds.first().and_then(|k| results.conditions.get(k));
    let _ = writeln!(
        out,
        "`{}` — {} seeds, k = {}, {} per seed, {}/{} validation/test tasks, tuning budget {} \
         configurations on {} tuning seed(s); mean over seeds [95% bootstrap CI].\n",
        results.command,
        c.seeds.len(),
        c.k,
        match c.dataset {
            super::DatasetSpec::Enumerated => "the enumerated dataset".to_string(),
            d => format!("{} transitions", d.label()),
        },
        validation_tasks(&c.split, first.map_or(0, |i| i.n_states)),
        first.map_or(0, |i| i.test_tasks),
        c.tuning_budget,
        c.tuning_seeds.len(),
    );
    for (title, pick) in [
        (
            "Normalized return",
            nr_of as fn(&MethodResult) -> Option<Interval>,
        ),
        ("Goal success", sr_of),
        ("Q error against Q* on the greedy actions", qe_of),
    ] {
        let _ = writeln!(out, "**{title}**\n");
        let _ = writeln!(out, "| method | {} |", conds.join(" | "));
        let _ = writeln!(out, "|---|{}", "---|".repeat(conds.len()));
        for method in &results.order.methods {
            let row: Vec<String> = conds
                .iter()
                .map(|k| {
                    results
                        .methods
                        .get(method)
                        .and_then(|m| m.conditions.get(k))
                        .and_then(pick)
                        .map_or("–".into(), |i| i.to_string())
                })
                .collect();
            let _ = writeln!(out, "| {method} | {} |", row.join(" | "));
        }
        out.push('\n');
    }
    let kinds: Vec<&str> = TaskKind::ALL.iter().map(|k| k.name()).collect();
    let _ = writeln!(
        out,
        "**Normalized return by task kind** (mean over seeds)\n"
    );
    let _ = writeln!(out, "| condition | method | {} |", kinds.join(" | "));
    let _ = writeln!(out, "|---|---|{}", "---|".repeat(kinds.len()));
    for key in conds {
        for method in &results.order.methods {
            let Some(r) = results
                .methods
                .get(method)
                .and_then(|m| m.conditions.get(key))
            else {
                continue;
            };
            let row: Vec<String> = kinds
                .iter()
                .map(|k| {
                    r.by_kind
                        .get(*k)
                        .map_or("–".into(), |m| format!("{:.3}", m.normalized_return.mean))
                })
                .collect();
            let _ = writeln!(out, "| {key} | {method} | {} |", row.join(" | "));
        }
    }
    out.push('\n');
    if results.comparisons.is_empty() {
        // No PSM, or PSM alone: nothing to compare or claim.
        return out;
    }
    let _ = writeln!(
        out,
        "**PSM − baseline, normalized return** (paired by seed; sign-flip permutation p-value)\n"
    );
    let _ = writeln!(out, "| baseline | {} |", conds.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(conds.len()));
    for method in results.order.methods.iter().filter(|m| *m != "psm") {
        let row: Vec<String> = conds
            .iter()
            .map(|k| {
                results
                    .comparisons
                    .get(method)
                    .and_then(|m| m.get(k))
                    .map_or("–".into(), |cmp| {
                        let d = cmp.normalized_return.difference;
                        format!(
                            "{:+.3} [{:+.3}, {:+.3}], p = {:.3}",
                            d.mean, d.low, d.high, cmp.normalized_return.p_value
                        )
                    })
            })
            .collect();
        let _ = writeln!(out, "| {method} | {} |", row.join(" | "));
    }
    out.push('\n');
    out += &kind_comparison_markdown(results);
    let losses = not_won(results);
    if losses.is_empty() {
        let _ = writeln!(
            out,
            "PSM's normalized return is significantly above every baseline (p < 0.05) in every condition."
        );
    } else {
        let _ = writeln!(out, "Where PSM does not win (normalized return):\n");
        for line in losses {
            let _ = writeln!(out, "- {line}");
        }
    }
    out
}

/// The per-kind paired tests of PSM against every baseline as a Markdown table (baseline and
/// kind by row, condition by column), or nothing without them.
pub fn kind_comparison_markdown<C, I>(results: &Results<C, I>) -> String {
    let conds = &results.order.conditions;
    let mut rows = Vec::new();
    for method in results.order.methods.iter().filter(|m| *m != "psm") {
        let Some(of) = results.comparisons.get(method) else {
            continue;
        };
        let kinds: Vec<&String> = {
            let mut k: Vec<&String> = of.values().flat_map(|c| c.by_kind.keys()).collect();
            k.sort();
            k.dedup();
            k
        };
        for kind in kinds {
            let cells: Vec<String> = conds
                .iter()
                .map(|c| {
                    of.get(c)
                        .and_then(|cmp| cmp.by_kind.get(kind))
                        .map_or("–".into(), |t| {
                            format!("{:+.3}, p = {:.3}", t.difference.mean, t.p_value)
                        })
                })
                .collect();
            rows.push(format!("| {method} | {kind} | {} |", cells.join(" | ")));
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut out = String::from(
        "**PSM − baseline by task kind, normalized return** (paired by seed: each seed's mean \
         over the kind's tasks; sign-flip permutation p-value)\n\n",
    );
    let _ = writeln!(out, "| baseline | kind | {} |", conds.join(" | "));
    let _ = writeln!(out, "|---|---|{}", "---|".repeat(conds.len()));
    for row in rows {
        let _ = writeln!(out, "{row}");
    }
    out.push('\n');
    out
}

fn nr_of(r: &MethodResult) -> Option<Interval> {
    Some(r.metrics.normalized_return)
}

fn sr_of(r: &MethodResult) -> Option<Interval> {
    Some(r.metrics.success_rate)
}

fn qe_of(r: &MethodResult) -> Option<Interval> {
    r.metrics.q_error
}

/// Validation tasks per seed of a split on a world of `n_states` cells.
pub fn validation_tasks(split: &SplitSize, n_states: usize) -> usize {
    let goals = if split.goals == 0 {
        n_states
    } else {
        split.goals.min(n_states)
    };
    let val_goals = ((goals as f64 * split.validation_share).round() as usize).min(goals);
    val_goals + split.weighted + split.hazards + split.dense
}

/// One sentence per (baseline, condition) where PSM's mean is not above the baseline's with
/// p < 0.05.
pub fn not_won(results: &Results) -> Vec<String> {
    let mut out = Vec::new();
    for method in results.order.methods.iter().filter(|m| *m != "psm") {
        for key in &results.order.conditions {
            let Some(cmp) = results.comparisons.get(method).and_then(|m| m.get(key)) else {
                continue;
            };
            let t = &cmp.normalized_return;
            if t.difference.mean <= 0.0 {
                out.push(format!(
                    "{key}: {method} is ahead by {:.3} (p = {:.3})",
                    -t.difference.mean, t.p_value
                ));
            } else if t.p_value >= 0.05 {
                out.push(format!(
                    "{key}: PSM is ahead of {method} by {:.3}, not significant (p = {:.3})",
                    t.difference.mean, t.p_value
                ));
            }
        }
    }
    out
}

/// The ablation tables in Markdown.
pub fn ablation_markdown(results: &Results) -> String {
    let mut out = String::new();
    for ablation in Ablation::ALL {
        let Some(rows) = results.ablation(ablation.name()) else {
            continue;
        };
        if ablation == Ablation::Kind {
            out += &kind_markdown(results, rows);
            continue;
        }
        let _ = writeln!(
            out,
            "**Ablation: {}** ({} seeds, {})\n",
            ablation.name(),
            results.config.ablation_seeds,
            results.config.worlds.first().map_or("", |w| w.as_str())
        );
        let _ = writeln!(out, "| value | method | normalized return | goal success |");
        let _ = writeln!(out, "|---|---|---|---|");
        for r in rows {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} |",
                r.value,
                r.method.name(),
                r.normalized_return,
                r.success_rate
            );
        }
        out.push('\n');
    }
    out
}

/// The kind ablation: one table per condition, a row per codebook kind and encoding and a
/// column per `k`, with each kind's loss of the int8 encoding against f64 (paired: the same
/// basis on the same seeds).
fn kind_markdown(results: &Results, rows: &[AblationResult]) -> String {
    let mut out = String::new();
    let mut ks: Vec<f64> = rows.iter().filter_map(|r| r.x).collect();
    ks.sort_by(f64::total_cmp);
    ks.dedup();
    let mut values: Vec<&str> = Vec::new();
    for r in rows {
        if !values.contains(&r.value.as_str()) {
            values.push(&r.value);
        }
    }
    let find = |condition: &str, value: &str, k: f64| {
        rows.iter()
            .find(|r| r.condition == condition && r.value == value && r.x == Some(k))
    };
    let header: String = ks.iter().map(|k| format!(" k = {k} |")).collect();
    let rule: String = ks.iter().map(|_| "---|").collect();
    for condition in &results.order.conditions {
        if !rows.iter().any(|r| &r.condition == condition) {
            continue;
        }
        let _ = writeln!(
            out,
            "**Ablation: codebook kind × k × encoding, {condition}** ({} seeds; normalized \
             return [95% CI]; f64: the learned basis solved exactly on the host; int8: the \
             shipped artifact on the device solver)\n",
            results.config.ablation_seeds
        );
        let _ = writeln!(out, "| codebook, encoding |{header}");
        let _ = writeln!(out, "|---|{rule}");
        for value in &values {
            let cells: String = ks
                .iter()
                .map(|&k| match find(condition, value, k) {
                    Some(r) => format!(" {} |", r.normalized_return),
                    None => " |".into(),
                })
                .collect();
            let _ = writeln!(out, "| {value} |{cells}");
        }
        for kind in values.iter().filter_map(|v| v.strip_suffix(" int8")) {
            let cells: String = ks
                .iter()
                .map(|&k| {
                    let exact = find(condition, &format!("{kind} f64"), k);
                    match (exact, find(condition, &format!("{kind} int8"), k)) {
                        (Some(a), Some(b)) => format!(
                            " {:+.3} |",
                            b.normalized_return.mean - a.normalized_return.mean
                        ),
                        _ => " |".into(),
                    }
                })
                .collect();
            let _ = writeln!(out, "| {kind}: int8 − f64 |{cells}");
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_paired_by_seed_and_only_where_both_have_them() {
        let seeds = |xs: &[(&str, &[f64])]| -> KindSeeds {
            xs.iter()
                .map(|(k, v)| (k.to_string(), v.to_vec()))
                .collect()
        };
        // Hazards: PSM ahead on every one of 6 seeds, by 0.1 to 0.6 (2.0 in all); dense: a tie.
        let psm = seeds(&[
            ("goal_with_hazards", &[0.9, 0.8, 0.9, 0.7, 0.95, 0.85]),
            ("dense", &[0.9, 0.8, 0.9, 0.8, 0.9, 0.8]),
            ("weighted_goals", &[1.0; 6]),
        ]);
        let other = seeds(&[
            ("goal_with_hazards", &[0.5, 0.6, 0.3, 0.6, 0.6, 0.5]),
            ("dense", &[0.8, 0.9, 0.8, 0.9, 0.8, 0.9]),
            ("weighted_goals", &[1.0; 5]),
        ]);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let by_kind = kind_comparisons(&psm, &other, 1000, &mut rng);
        // Seeds that do not pair (5 against 6) are not compared.
        let kinds: Vec<&str> = by_kind.keys().map(String::as_str).collect();
        assert_eq!(kinds, ["dense", "goal_with_hazards"]);
        let hazards = &by_kind["goal_with_hazards"];
        assert_eq!((hazards.n, hazards.wins, hazards.losses), (6, 6, 0));
        assert!((hazards.difference.mean - 2.0 / 6.0).abs() < 1e-12);
        // Six pairs all of one sign: the exact sign-flip test gives 2/64.
        assert!((hazards.p_value - 2.0 / 64.0).abs() < 1e-12, "{hazards:?}");
        let dense = &by_kind["dense"];
        assert!(dense.difference.mean.abs() < 1e-12 && dense.p_value > 0.9);
    }
}
