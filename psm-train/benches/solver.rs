//! The device solver (`psm-core`) against clarabel on every row, on `fourrooms` with `k = 32`.
//!
//! Setup, untimed: the enumerated `fourrooms` dataset, the default `TrainConfig` (seed 0), its
//! int8 artifact, the demo's 20 tasks (seed 0) and the exact optimum of each on the dequantized
//! artifact (clarabel by constraint generation, tolerances 1e-9). It prints psm-core's relative
//! gap to the optimum, its certified gap, its passes and multiply-adds per solve over the 20
//! tasks. Timed by criterion: three of the tasks (a goal, weighted goals, a goal with hazards),
//! solved by psm-core (certified relative gap 1e-3) and by clarabel with every row (relative
//! duality gap 1e-3, feasibility 1e-3, absolute gap 1e-6 so that the relative one decides); it
//! prints the ratio of their median times, measured in the same run.
//!
//! `cargo bench -p psm-train --bench solver`

use criterion::Criterion;
use psm_core::{Artifact, Reward, Solver, SolverConfig};
use psm_train::dataset::Dataset;
use psm_train::env::grid::GridWorld;
use psm_train::env::maps::GridMap;
use psm_train::export::dequantize;
use psm_train::inference::{Tolerances, WeightProblem};
use psm_train::tasks::{generate, SuiteSize};
use psm_train::training::{self, TrainConfig};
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

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() {
    let world = GridWorld::new(GridMap::builtin("fourrooms").unwrap(), 0.0).unwrap();
    let dataset = Dataset::enumerate(&world);
    let config = TrainConfig {
        held_out_codes: 0,
        ..TrainConfig::default()
    };
    let trained = training::train(&dataset, &world.map, &config, |_, _| {}).unwrap();
    let artifact = Artifact::decode(&trained.artifact).unwrap();
    let basis = dequantize(&artifact);
    let (rows, k) = (artifact.n_rows(), artifact.k());
    println!(
        "fourrooms, k = {k}: {rows} rows, artifact {} bytes (the device tests' basis.psm: {})",
        trained.artifact.len(),
        if trained.artifact == firmware_sim::reference::ARTIFACT {
            "identical"
        } else {
            "different"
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
        let s = Solver::<32>::new()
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
        "psm-core over {} tasks: relative gap max {max_gap:.2e} mean {:.2e} (certified max \
         {max_cert:.2e}); passes per solve mean {:.1} max {max_passes:.1}; multiply-adds per \
         solve (passes · rows · k) mean {:.3e}",
        tasks.len(),
        sum_gap / n,
        sum_passes / n,
        sum_passes / n * rows as f64 * k as f64
    );
    for &i in &TIMED {
        let exact = problems[i].solve_exact().unwrap();
        let loose = problems[i].solve_all_rows_to(&CLARABEL).unwrap();
        println!(
            "clarabel on all rows, task {i}: relative gap {:.2e}, {} iterations",
            problems[i].relative_gap(&exact, &loose.w),
            loose.iterations
        );
    }

    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(100))
        .measurement_time(Duration::from_secs(1))
        .configure_from_args();
    let ours = RefCell::new(Vec::new());
    let theirs = RefCell::new(Vec::new());
    let mut group = c.benchmark_group("fourrooms k=32, 3 tasks");
    group.bench_function("psm-core, certified gap 1e-3", |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                for &i in &TIMED {
                    let reward = Reward::Sparse(&rewards[i]);
                    black_box(
                        Solver::<32>::new()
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
    c.final_summary();
    let (ours, theirs) = (median(ours.into_inner()), median(theirs.into_inner()));
    println!(
        "median time for the 3 tasks: psm-core {:.1} ms, clarabel {:.0} ms: psm-core is {:.1}x faster",
        ours * 1e3,
        theirs * 1e3,
        theirs / ours
    );
}
