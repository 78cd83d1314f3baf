//! The device solver (`psm-core`) against clarabel on every row, per world and per `k`.
//!
//! Cases: `open8`, `fourrooms` and `maze` at `k = 32`, and `fourrooms` at `k = 16` and `64`.
//! Setup of each, untimed: the world's enumerated dataset, the device tests' training (random codes,
//! TD, seed 0) at that `k` (or, for the `default` cases, `psm train`'s: goal codes in closed form),
//! its int8 artifact, 20 tasks (seed 0) and the exact optimum of each on the
//! dequantized artifact (clarabel by constraint generation, tolerances 1e-9). It prints
//! psm-core's relative gap to the optimum, its certified gap, its passes and multiply-adds per
//! solve over the 20 tasks. Timed by criterion: three of the tasks (a goal, weighted goals, a
//! goal with hazards), solved by psm-core (certified relative gap 1e-3) and by clarabel with
//! every row (relative duality gap 1e-3, feasibility 1e-3, absolute gap 1e-6 so that the
//! relative one decides). It ends with a table of the ratio of their median times, each
//! measured in the same run. `fourrooms` at `k = 128` and the default bases of `fourrooms` and
//! `maze` at `k = 32` are reported untimed (gap and passes).
//!
//! `cargo bench -p psm-train --bench solver`

use criterion::Criterion;
use psm_core::{Artifact, Reward, Solver, SolverConfig};
use psm_train::artifact::export::dequantize;
use psm_train::data::codebook::CodebookKind;
use psm_train::data::dataset::Dataset;
use psm_train::eval::tasks::{generate, SuiteSize};
use psm_train::infer::exact::{Tolerances, WeightProblem};
use psm_train::learn::td::TdConfig;
use psm_train::learn::training::{self, Learner, TrainConfig};
use psm_train::world::grid::GridWorld;
use psm_train::world::maps::GridMap;
use std::cell::RefCell;
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Clarabel's tolerances in the timed comparison.
const CLARABEL: Tolerances = Tolerances {
    gap_abs: 1e-6,
    gap_rel: 1e-3,
    feasibility: 1e-3,
};

/// The timed tasks, by index in the suite: a goal, weighted goals, a goal with hazards.
const TIMED: [usize; 3] = [0, 10, 15];

/// One case's measurements, for the closing table.
struct Row {
    case: String,
    rows: usize,
    mean_passes: f64,
    max_gap: f64,
    ours_ms: f64,
    theirs_ms: f64,
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Which training a case's basis comes from.
#[derive(Clone, Copy, PartialEq)]
enum Fit {
    /// The device tests' reference: random codes fitted by TD.
    Reference,
    /// What `psm train` ships: goal codes fitted in closed form.
    Default,
}

/// Trains the world's basis at `K`, checks psm-core against the exact optimum on 20 tasks and,
/// when `timed`, times both solvers on the three timed tasks.
fn case<const K: usize>(c: &mut Criterion, world_name: &str, fit: Fit, timed: bool) -> Row {
    let world = GridWorld::new(GridMap::builtin(world_name).unwrap(), 0.0).unwrap();
    let dataset = Dataset::enumerate(&world);
    let defaults = TrainConfig::default();
    let at_k = TrainConfig {
        held_out_codes: 0,
        td: TdConfig {
            k: K,
            ..defaults.td
        },
        ..defaults
    };
    let config = match fit {
        // The device tests' basis: random codes fitted by TD (the Footprint's reference).
        Fit::Reference => TrainConfig {
            codebook: CodebookKind::Random,
            learner: Learner::Td,
            ..at_k
        },
        Fit::Default => at_k,
    };
    let trained = training::train(&dataset, &world.map, &config, |_, _| {}).unwrap();
    let artifact = Artifact::decode(&trained.artifact).unwrap();
    let basis = dequantize(&artifact);
    let rows = artifact.n_rows();
    let name = match fit {
        Fit::Reference => format!("{world_name} k={K}"),
        Fit::Default => format!("{world_name} k={K}, default basis"),
    };
    let same = trained.artifact == firmware_sim::reference::ARTIFACT;
    println!(
        "{name}: {rows} rows, artifact {} bytes{}",
        trained.artifact.len(),
        if same {
            " (the device tests' basis.psm)"
        } else {
            ""
        }
    );
    let radius = artifact.radius() as f64;
    let suite = SuiteSize {
        goals: 10,
        weighted: 5,
        hazards: 5,
    };
    let tasks = generate(&world, suite, 0);
    let rewards: Vec<Vec<(u16, f32)>> = tasks.iter().map(|t| t.device_reward()).collect();
    let dense: Vec<Vec<f64>> = tasks.iter().map(|t| t.dense(basis.n_states)).collect();
    let problems: Vec<WeightProblem<'_>> = dense
        .iter()
        .map(|r| WeightProblem::new(&basis, r, radius))
        .collect();
    let solver = SolverConfig::DEFAULT;

    let (mut max_gap, mut sum_gap, mut max_cert) = (0.0f64, 0.0f64, 0.0f64);
    let (mut sum_passes, mut max_passes) = (0.0f64, 0.0f64);
    for (problem, reward) in problems.iter().zip(&rewards) {
        let exact = problem.solve_exact().unwrap();
        let s = Solver::<K>::new()
            .solve(&artifact, &Reward::Sparse(reward), &solver)
            .unwrap();
        let w: Vec<f64> = s.w.iter().map(|&x| f64::from(x)).collect();
        let gap = problem.relative_gap(&exact, &w);
        let passes = s.row_ops as f64 / rows as f64;
        max_gap = max_gap.max(gap);
        sum_gap += gap;
        max_cert = max_cert.max(f64::from(s.relative_gap_bound()));
        sum_passes += passes;
        max_passes = max_passes.max(passes);
    }
    let n = tasks.len() as f64;
    println!(
        "{name}, psm-core over {} tasks: relative gap max {max_gap:.2e} mean {:.2e} (certified \
         max {max_cert:.2e}); passes per solve mean {:.1} max {max_passes:.1}; multiply-adds \
         per solve (passes · rows · k) mean {:.3e}",
        tasks.len(),
        sum_gap / n,
        sum_passes / n,
        sum_passes / n * (rows * K) as f64
    );
    let mut row = Row {
        case: name.clone(),
        rows,
        mean_passes: sum_passes / n,
        max_gap,
        ours_ms: f64::NAN,
        theirs_ms: f64::NAN,
    };
    if !timed {
        return row;
    }
    for &i in &TIMED {
        let exact = problems[i].solve_exact().unwrap();
        let loose = problems[i].solve_all_rows_to(&CLARABEL).unwrap();
        println!(
            "{name}, clarabel on all rows, task {i}: relative gap {:.2e}, {} iterations",
            problems[i].relative_gap(&exact, &loose.w),
            loose.iterations
        );
    }

    let ours = RefCell::new(Vec::new());
    let theirs = RefCell::new(Vec::new());
    let mut group = c.benchmark_group(format!("{name}, 3 tasks"));
    group.bench_function("psm-core, certified gap 1e-3", |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                for &i in &TIMED {
                    let reward = Reward::Sparse(&rewards[i]);
                    black_box(
                        Solver::<K>::new()
                            .solve(&artifact, &reward, &solver)
                            .unwrap(),
                    );
                }
            }
            let elapsed = start.elapsed();
            ours.borrow_mut().push(elapsed.as_secs_f64() / iters as f64);
            elapsed
        })
    });
    group.bench_function("clarabel, every row, gap 1e-3", |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                for &i in &TIMED {
                    black_box(problems[i].solve_all_rows_to(&CLARABEL).unwrap());
                }
            }
            let elapsed = start.elapsed();
            theirs
                .borrow_mut()
                .push(elapsed.as_secs_f64() / iters as f64);
            elapsed
        })
    });
    group.finish();
    row.ours_ms = median(ours.into_inner()) * 1e3;
    row.theirs_ms = median(theirs.into_inner()) * 1e3;
    row
}

fn main() {
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(100))
        .measurement_time(Duration::from_secs(1))
        .configure_from_args();
    let rows = [
        case::<32>(&mut c, "open8", Fit::Reference, true),
        case::<32>(&mut c, "fourrooms", Fit::Reference, true),
        case::<32>(&mut c, "maze", Fit::Reference, true),
        case::<16>(&mut c, "fourrooms", Fit::Reference, true),
        case::<64>(&mut c, "fourrooms", Fit::Reference, true),
        case::<128>(&mut c, "fourrooms", Fit::Reference, false),
        case::<32>(&mut c, "fourrooms", Fit::Default, false),
        case::<32>(&mut c, "maze", Fit::Default, false),
    ];
    c.final_summary();
    println!("\n| case | rows | passes per solve | max gap to the optimum | psm-core, 3 tasks | clarabel, 3 tasks | ratio |");
    println!("|---|---|---|---|---|---|---|");
    for r in &rows {
        let times = if r.ours_ms.is_nan() {
            "untimed | untimed | – |".to_string()
        } else {
            format!(
                "{:.1} ms | {:.0} ms | {:.1}x |",
                r.ours_ms,
                r.theirs_ms,
                r.theirs_ms / r.ours_ms
            )
        };
        println!(
            "| {} | {} | {:.1} | {:.1e} | {times}",
            r.case, r.rows, r.mean_passes, r.max_gap
        );
    }
}
