//! Per-task records of the continuous study (`DIR/continuous_tasks.json`): every task of every
//! evaluation seed with each method's normalized return and success, and how far its greedy
//! actions fall below the best under the seed's own data (value iteration on the empirical
//! model, model-based planning's Q), so that a loss can be traced to the cells that decide it.

use crate::eval::continuous_tasks::{ContinuousKind, Region};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// A task counts as lost to model-based planning when a method's normalized return on it is
/// this far below planning's.
pub const LAGGING: f64 = 0.1;

/// A method's greedy actions against the best under the data's model, on one task.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ModelRegret {
    /// Cells whose greedy action is worse, under the data's model, than that cell's best action.
    pub worse_cells: usize,
    /// The largest shortfall `max_a Q̂(s, a) − Q̂(s, π(s))` over the cells, in the task's reward
    /// units (`Q̂` is `(1−γ)`-normalized like every Q of the study).
    pub largest_gap: f64,
    /// The share of the rollouts' ticks spent acting in those cells.
    pub worse_ticks: f64,
}

impl ModelRegret {
    /// The regret of acting by `actions[s]` under the data model's `q_model` (laid out
    /// `[s * n_actions + a]`), with `visits[s]` the rollouts' ticks in cell `s`; a cell counts
    /// only where its action is strictly worse.
    pub fn of(
        q_model: &[f64],
        actions: &[usize],
        n_actions: usize,
        visits: &[usize],
    ) -> ModelRegret {
        let mut regret = ModelRegret::default();
        let mut worse_visits = 0;
        let cells = q_model.chunks_exact(n_actions).zip(actions).zip(visits);
        for ((row, &a), &v) in cells {
            let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let gap = best - row[a];
            if gap > 0.0 {
                regret.worse_cells += 1;
                regret.largest_gap = regret.largest_gap.max(gap);
                worse_visits += v;
            }
        }
        let ticks: usize = visits.iter().sum();
        if ticks > 0 {
            regret.worse_ticks = worse_visits as f64 / ticks as f64;
        }
        regret
    }
}

/// One method on one task.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TaskOutcome {
    /// `(R − R_random)/(R_reference − R_random)` of the mean return over the task's starts.
    pub normalized_return: f64,
    /// Fraction of the starts whose episode succeeded.
    pub success_rate: f64,
    /// Its greedy actions against the data model's best.
    #[serde(flatten)]
    pub regret: ModelRegret,
}

/// One task of one evaluation seed, with every method's outcome on it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskRecord {
    /// The evaluation seed.
    pub seed: u64,
    /// The task's index among the seed's tasks.
    pub task: usize,
    /// The task's kind.
    pub kind: ContinuousKind,
    /// The task's reward regions and their values.
    pub rewards: Vec<(Region, f64)>,
    /// The largest value of any cell under the data's model: the scale of the gaps.
    pub model_value_max: f64,
    /// Per method (by report name), its outcome.
    pub methods: BTreeMap<String, TaskOutcome>,
}

/// Every plant's task records, in seed and task order.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TaskReport {
    /// The command line that asked for the study.
    pub command: String,
    /// Per plant, its records.
    pub plants: BTreeMap<String, Vec<TaskRecord>>,
}

impl TaskReport {
    /// Markdown: per plant, the tasks on which PSM is more than [`LAGGING`] below model-based
    /// planning, with every method's return there and PSM's regret under the data's model.
    pub fn markdown(&self, methods: &[String]) -> String {
        let (psm, planner) = ("psm", "model_based");
        let mut out = String::new();
        for (plant, records) in &self.plants {
            let both: Vec<(&TaskRecord, f64, f64)> = records
                .iter()
                .filter_map(|r| {
                    let p = r.methods.get(psm)?.normalized_return;
                    Some((r, p, r.methods.get(planner)?.normalized_return))
                })
                .collect();
            if both.is_empty() {
                continue;
            }
            let lagging: Vec<_> = both.iter().filter(|(_, p, m)| p + LAGGING < *m).collect();
            let _ = writeln!(
                out,
                "### {plant}: tasks where PSM is more than {LAGGING} below model-based planning \
                 ({} of {})\n",
                lagging.len(),
                both.len()
            );
            if lagging.is_empty() {
                continue;
            }
            let mut header = "| seed | task | kind |".to_string();
            let mut rule = "|---|---|---|".to_string();
            for m in methods {
                let _ = write!(header, " {m} |");
                rule += "---|";
            }
            let _ = writeln!(
                out,
                "{header} PSM's worse cells | their share of ticks | largest gap | largest value |\n\
                 {rule}---|---|---|---|"
            );
            for (r, _, _) in lagging {
                let mut row = format!("| {} | {} | {} |", r.seed, r.task, r.kind.name());
                for m in methods {
                    match r.methods.get(m) {
                        Some(o) => {
                            let _ = write!(row, " {:.3} |", o.normalized_return);
                        }
                        None => row += " – |",
                    }
                }
                let regret = r.methods[psm].regret;
                let _ = writeln!(
                    out,
                    "{row} {} | {:.3} | {:.4} | {:.3} |",
                    regret.worse_cells, regret.worse_ticks, regret.largest_gap, r.model_value_max
                );
            }
            out += "\n";
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(normalized_return: f64, worse_cells: usize, largest_gap: f64) -> TaskOutcome {
        TaskOutcome {
            normalized_return,
            success_rate: 1.0,
            regret: ModelRegret {
                worse_cells,
                largest_gap,
                worse_ticks: 0.25,
            },
        }
    }

    #[test]
    fn regret_counts_only_strictly_worse_actions() {
        // Three cells, two actions: best, a tie, and a shortfall of 0.25; the rollouts spent
        // 6, 2 and 2 ticks in them.
        let q = [1.0, 0.5, 0.3, 0.3, 0.0, 0.25];
        let visits = [6, 2, 2];
        assert_eq!(
            ModelRegret::of(&q, &[0, 1, 0], 2, &visits),
            ModelRegret {
                worse_cells: 1,
                largest_gap: 0.25,
                worse_ticks: 0.2,
            }
        );
        assert_eq!(
            ModelRegret::of(&q, &[0, 0, 1], 2, &visits),
            ModelRegret::default()
        );
        let r = ModelRegret::of(&q, &[1, 1, 0], 2, &visits);
        assert_eq!((r.worse_cells, r.largest_gap, r.worse_ticks), (2, 0.5, 0.8));
        // Without rollouts there is no share.
        assert_eq!(ModelRegret::of(&q, &[1, 1, 0], 2, &[0; 3]).worse_ticks, 0.0);
    }

    #[test]
    fn the_table_lists_the_tasks_psm_loses_to_planning() {
        let record = |task, psm, planner| TaskRecord {
            seed: 3,
            task,
            kind: ContinuousKind::HoldAngle,
            rewards: vec![],
            model_value_max: 0.58,
            methods: [
                ("psm".to_string(), outcome(psm, 7, 0.0031)),
                ("model_based".to_string(), outcome(planner, 0, 0.0)),
            ]
            .into(),
        };
        let report = TaskReport {
            command: "test".into(),
            plants: [(
                "pendulum".to_string(),
                vec![record(0, 0.95, 0.96), record(1, 0.52, 0.94)],
            )]
            .into(),
        };
        let methods = ["psm".to_string(), "gpi".into(), "model_based".into()];
        let md = report.markdown(&methods);
        assert!(md.contains("(1 of 2)"), "{md}");
        assert!(
            md.contains("| 3 | 1 | hold_angle | 0.520 | – | 0.940 | 7 | 0.250 | 0.0031 | 0.580 |")
        );
        assert!(!md.contains("| 3 | 0 |"), "{md}");
        let json = serde_json::to_value(&report).unwrap();
        let psm = &json["plants"]["pendulum"][1]["methods"]["psm"];
        assert_eq!(psm["worse_cells"], 7);
        assert_eq!(psm["normalized_return"], 0.52);
        // Without model-based planning in the study there is nothing to compare with.
        let mut alone = report.clone();
        for r in alone.plants.get_mut("pendulum").unwrap() {
            r.methods.remove("model_based");
        }
        assert!(alone.markdown(&methods).is_empty());
    }
}
