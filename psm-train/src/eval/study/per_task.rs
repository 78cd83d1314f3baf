//! Per-task records of a study (`DIR/tasks.json` for the grid worlds, `DIR/continuous_tasks.json`
//! for the plants): every task of every evaluation seed with each method's normalized return and
//! success, and how far its greedy actions fall below the best under a model (the true model's
//! `Q*` on a grid; on a plant value iteration on the seed's own empirical model, model-based
//! planning's Q), so that a loss can be traced to the cells that decide it.

use super::report::Order;
use super::StudyRuns;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// A task counts as lost to model-based planning when a method's normalized return on it is
/// this far below planning's.
pub const LAGGING: f64 = 0.1;

/// Two actions whose values under the model differ by no more than this are tied (value
/// iteration's rounding is far below it; the plants' near-ties that decide tasks far above).
pub const TIE: f64 = 1e-9;

/// A method's greedy actions against the best under a model, on one task.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ModelRegret {
    /// Cells whose greedy action is worse, under the model, than that cell's best action.
    pub worse_cells: usize,
    /// The largest shortfall `max_a Q̂(s, a) − Q̂(s, π(s))` over the cells, in the task's reward
    /// units (`Q̂` is `(1−γ)`-normalized like every Q of the study).
    pub largest_gap: f64,
    /// The share of the acting spent in those cells: of the rollouts' ticks on a plant, of the
    /// discounted state occupancy from uniform starts on a grid.
    pub worse_share: f64,
}

impl ModelRegret {
    /// The regret of acting by `actions[s]` under the model's `q_model` (laid out
    /// `[s * n_actions + a]`), with `time[s]` the acting spent in cell `s` (ticks, or an
    /// occupancy); a cell counts only where its action is worse by more than [`TIE`].
    pub fn of(q_model: &[f64], actions: &[usize], n_actions: usize, time: &[f64]) -> ModelRegret {
        let mut regret = ModelRegret::default();
        let mut worse_time = 0.0;
        let cells = q_model.chunks_exact(n_actions).zip(actions).zip(time);
        for ((row, &a), &t) in cells {
            let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let gap = best - row[a];
            if gap > TIE {
                regret.worse_cells += 1;
                regret.largest_gap = regret.largest_gap.max(gap);
                worse_time += t;
            }
        }
        let total: f64 = time.iter().sum();
        if total > 0.0 {
            regret.worse_share = worse_time / total;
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

/// One task of one evaluation seed, with every method's outcome on it; `R` is one reward term
/// (a cell and its value on a grid, a region and its value on a plant).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskRecord<R> {
    /// The evaluation seed.
    pub seed: u64,
    /// The task's index among the seed's tasks.
    pub task: usize,
    /// The task's kind, by its report name.
    pub kind: &'static str,
    /// The task's reward terms.
    pub rewards: Vec<R>,
    /// The largest value of any cell under the model: the scale of the gaps.
    pub model_value_max: f64,
    /// Per method (by report name), its outcome.
    pub methods: BTreeMap<String, TaskOutcome>,
}

/// Every condition's task records, in seed and task order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskReport<R> {
    /// The command line that asked for the study.
    pub command: String,
    /// Per condition (a plant, or a world at a slip), its records.
    pub conditions: BTreeMap<String, Vec<TaskRecord<R>>>,
}

/// The grid study's task records (`tasks.json`): reward terms are cells.
pub type GridTaskReport = TaskReport<(usize, f64)>;

impl GridTaskReport {
    /// The grid study's records: every test task of every evaluation seed and condition, each
    /// method's scores on it and its greedy actions against `Q*`.
    pub fn of_study(runs: &StudyRuns, command: String) -> GridTaskReport {
        let mut report = TaskReport::new(command);
        for (condition, seeds) in runs.conditions.iter().zip(&runs.seeds) {
            let mut records = Vec::new();
            for seed in seeds {
                for (i, task) in seed.tasks.iter().enumerate() {
                    let methods = seed
                        .runs
                        .iter()
                        .map(|run| {
                            let score = run.scores[i];
                            let outcome = TaskOutcome {
                                normalized_return: score.normalized_return,
                                success_rate: score.success_rate,
                                regret: run.regrets[i],
                            };
                            (run.method.name().to_string(), outcome)
                        })
                        .collect();
                    records.push(TaskRecord {
                        seed: seed.seed,
                        task: i,
                        kind: task.kind.name(),
                        rewards: task.rewards.clone(),
                        model_value_max: seed.value_max[i],
                        methods,
                    });
                }
            }
            report.conditions.insert(condition.key.clone(), records);
        }
        report
    }
}

impl<R> TaskReport<R> {
    /// An empty report of `command`.
    pub fn new(command: String) -> TaskReport<R> {
        TaskReport {
            command,
            conditions: BTreeMap::new(),
        }
    }

    /// Markdown: per condition in `order`, the tasks on which PSM is more than [`LAGGING`]
    /// below model-based planning, with the return there of every method in `order` and PSM's
    /// regret under the model.
    pub fn markdown(&self, order: &Order) -> String {
        let (psm, planner) = ("psm", "model_based");
        let methods = &order.methods;
        let mut out = String::new();
        for condition in &order.conditions {
            let Some(records) = self.conditions.get(condition) else {
                continue;
            };
            let both: Vec<(&TaskRecord<R>, f64, f64)> = records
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
                "### {condition}: tasks where PSM is more than {LAGGING} below model-based \
                 planning ({} of {})\n",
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
                "{header} PSM's worse cells | their share of acting | largest gap | largest value |\n\
                 {rule}---|---|---|---|"
            );
            for (r, _, _) in lagging {
                let mut row = format!("| {} | {} | {} |", r.seed, r.task, r.kind);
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
                    regret.worse_cells, regret.worse_share, regret.largest_gap, r.model_value_max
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
    use crate::methods::Method;

    fn outcome(normalized_return: f64, worse_cells: usize, largest_gap: f64) -> TaskOutcome {
        TaskOutcome {
            normalized_return,
            success_rate: 1.0,
            regret: ModelRegret {
                worse_cells,
                largest_gap,
                worse_share: 0.25,
            },
        }
    }

    #[test]
    fn regret_counts_only_strictly_worse_actions() {
        // Three cells, two actions: best, a tie (to within rounding), and a shortfall of 0.25;
        // the rollouts spent 6, 2 and 2 ticks in them.
        let q = [1.0, 0.5, 0.3, 0.3 + 1e-12, 0.0, 0.25];
        let visits = [6.0, 2.0, 2.0];
        assert_eq!(
            ModelRegret::of(&q, &[0, 1, 0], 2, &visits),
            ModelRegret {
                worse_cells: 1,
                largest_gap: 0.25,
                worse_share: 0.2,
            }
        );
        assert_eq!(
            ModelRegret::of(&q, &[0, 0, 1], 2, &visits),
            ModelRegret::default()
        );
        let r = ModelRegret::of(&q, &[1, 1, 0], 2, &visits);
        assert_eq!((r.worse_cells, r.largest_gap, r.worse_share), (2, 0.5, 0.8));
        // A tie is a tie either way; a gap just above the tolerance is not.
        assert_eq!(ModelRegret::of(&q, &[0, 0, 0], 2, &visits).worse_cells, 1);
        let q_gap = [1.0, 0.5, 0.3, 0.3 + 2.0 * TIE, 0.0, 0.25];
        assert_eq!(
            ModelRegret::of(&q_gap, &[0, 0, 1], 2, &visits).worse_cells,
            1
        );
        // Without rollouts there is no share.
        assert_eq!(
            ModelRegret::of(&q, &[1, 1, 0], 2, &[0.0; 3]).worse_share,
            0.0
        );
    }

    #[test]
    fn the_table_lists_the_tasks_psm_loses_to_planning() {
        let record = |task, psm, planner| TaskRecord {
            seed: 3,
            task,
            kind: "hold_angle",
            rewards: Vec::<(usize, f64)>::new(),
            model_value_max: 0.58,
            methods: [
                ("psm".to_string(), outcome(psm, 7, 0.0031)),
                ("model_based".to_string(), outcome(planner, 0, 0.0)),
            ]
            .into(),
        };
        let report = TaskReport {
            command: "test".into(),
            conditions: [
                (
                    "pendulum".to_string(),
                    vec![record(0, 0.95, 0.96), record(1, 0.52, 0.94)],
                ),
                ("a_plant".to_string(), vec![record(5, 0.5, 1.0)]),
            ]
            .into(),
        };
        let order = Order::new(
            vec!["pendulum".into(), "a_plant".into()],
            &[Method::Psm, Method::Gpi, Method::ModelBased],
        );
        let md = report.markdown(&order);
        assert!(md.contains("(1 of 2)") && md.contains("(1 of 1)"), "{md}");
        // The study's order of conditions, not the map's.
        assert!(md.find("### pendulum") < md.find("### a_plant"), "{md}");
        assert!(
            md.contains("| 3 | 1 | hold_angle | 0.520 | – | 0.940 | 7 | 0.250 | 0.0031 | 0.580 |")
        );
        assert!(!md.contains("| 3 | 0 |"), "{md}");
        let json = serde_json::to_value(&report).unwrap();
        let psm = &json["conditions"]["pendulum"][1]["methods"]["psm"];
        assert_eq!(psm["worse_cells"], 7);
        assert_eq!(psm["normalized_return"], 0.52);
        // Without model-based planning in the study there is nothing to compare with.
        let mut alone = report.clone();
        for records in alone.conditions.values_mut() {
            for r in records {
                r.methods.remove("model_based");
            }
        }
        assert!(alone.markdown(&order).is_empty());
    }
}
