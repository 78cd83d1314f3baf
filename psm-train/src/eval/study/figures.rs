//! The study's PNGs: method comparison with confidence intervals, the `k` ablation curve and a
//! value heatmap with greedy arrows for one test task per method.

use super::report::{AblationResult, Results};
use super::{StudyConfig, StudyRuns};
use crate::eval::oracle::policy_evaluation;
use crate::plot::bars::{self, EvalBars, MethodBars};
use crate::plot::heatmap::{self, ValueMap};
use crate::plot::k_ablation::{self, KAblation, KCurve};
use crate::plot::PlotError;
use crate::world::grid::GridWorld;
use crate::world::model::Policy;
use std::path::{Path, PathBuf};

/// Writes the figures into `dir` and returns their paths.
pub fn write(
    dir: &Path,
    config: &StudyConfig,
    runs: &StudyRuns,
    results: &Results,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut files = Vec::new();
    for (metric, label, file) in [
        (
            "normalized_return",
            "normalized return",
            "comparison_return.png",
        ),
        ("success_rate", "goal success", "comparison_success.png"),
    ] {
        let bars = EvalBars {
            title: format!(
                "{label}: mean over {} seeds, 95% bootstrap CI",
                results.config.seeds.len()
            ),
            y_label: label.to_string(),
            metrics: results.order.conditions.clone(),
            methods: results
                .order
                .methods
                .iter()
                .map(|m| MethodBars {
                    method: m.clone(),
                    values: results
                        .order
                        .conditions
                        .iter()
                        .map(|k| {
                            let r = &results.methods[m].conditions[k];
                            if metric == "normalized_return" {
                                r.metrics.normalized_return
                            } else {
                                r.metrics.success_rate
                            }
                        })
                        .collect(),
                })
                .collect(),
        };
        let path = dir.join(file);
        bars::eval_bars(&path, &bars)?;
        files.push(path);
    }
    if let Some(rows) = results.ablation("k") {
        let curves = k_curves(rows, |r| r.method.name().to_string());
        let path = dir.join("ablation_k.png");
        k_ablation::k_ablation(
            &path,
            &KAblation {
                title: format!(
                    "{}: normalized return vs k ({} seeds)",
                    results.config.worlds.first().map_or("", |w| w.as_str()),
                    results.config.ablation_seeds
                ),
                y_label: "normalized return".into(),
                curves,
            },
        )?;
        files.push(path);
    }
    if let Some(rows) = results.ablation("codebook_kind") {
        for condition in &results.order.conditions {
            let mine = rows.iter().filter(|r| &r.condition == condition);
            let curves = k_curves(mine, |r| r.value.clone());
            if curves.is_empty() {
                continue;
            }
            let path = dir.join(format!("ablation_codebook_kind_{condition}.png"));
            k_ablation::k_ablation(
                &path,
                &KAblation {
                    title: format!(
                        "{condition}: codebook kind × encoding vs k ({} seeds)",
                        results.config.ablation_seeds
                    ),
                    y_label: "normalized return".into(),
                    curves,
                },
            )?;
            files.push(path);
        }
    }
    // Value heatmaps: the first test task of seed 0 in the first condition, every method.
    if let (Some(cond), Some(seed)) = (
        runs.conditions.first(),
        runs.seeds.first().and_then(|s| s.first()),
    ) {
        if let Some(task) = seed.tasks.first() {
            let map = &config.worlds[cond.world].map;
            let world = GridWorld::new(map.clone(), cond.slip)
                .map_err(|e| PlotError::Input(e.to_string()))?;
            let model = world.model();
            let reward = task.dense(model.n_states);
            let goals = task.goals();
            let hazards: Vec<usize> = task
                .rewards
                .iter()
                .filter(|r| r.1 < 0.0)
                .map(|r| r.0)
                .collect();
            for run in &seed.runs {
                let policy = Policy::deterministic(&run.first_task_actions, model.n_actions);
                let values = policy_evaluation(&model, &policy, &reward, config.gamma);
                let title = format!(
                    "{} on {} (seed 0): V of its greedy policy",
                    run.method.name(),
                    cond.key
                );
                let path = dir.join(format!("values_{}.png", run.method.name()));
                heatmap::value_heatmap(
                    &path,
                    &ValueMap {
                        title: &title,
                        map,
                        values: &values,
                        actions: &run.first_task_actions,
                        goals: &goals,
                        hazards: &hazards,
                    },
                )?;
                files.push(path);
            }
        }
    }
    Ok(files)
}

/// Normalized return against `k` of the ablation rows that have one, a curve per `name`.
fn k_curves<'a>(
    rows: impl IntoIterator<Item = &'a AblationResult>,
    name: impl Fn(&AblationResult) -> String,
) -> Vec<KCurve> {
    let mut curves: Vec<KCurve> = Vec::new();
    for r in rows {
        let Some(x) = r.x else { continue };
        let point = (x as usize, r.normalized_return);
        let name = name(r);
        match curves.iter_mut().find(|c| c.method == name) {
            Some(c) => c.points.push(point),
            None => curves.push(KCurve {
                method: name,
                points: vec![point],
            }),
        }
    }
    curves
}
