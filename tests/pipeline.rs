//! Host ↔ artifact ↔ core: the device solver against the exact reference, and the demo's
//! acceptance figures on `fourrooms`.

use psm_core::{Artifact, SolveStatus, SolverConfig};
use psm_integration::{fourrooms, fourrooms_slip};
use psm_train::artifact::export::dequantize;
use psm_train::eval::demo;
use psm_train::eval::tasks::{generate, SuiteSize};
use psm_train::infer::device;
use psm_train::infer::exact::{WeightProblem, ROW_TOLERANCE};

#[test]
fn device_solver_matches_the_exact_reference_on_20_random_tasks() {
    let fx = fourrooms();
    let artifact = Artifact::decode(&fx.trained.artifact).unwrap();
    let basis = dequantize(&artifact);
    let size = SuiteSize {
        goals: 8,
        weighted: 6,
        hazards: 6,
    };
    let tasks = generate(&fx.world, size, 12345);
    let allowed = device::allowed_violations(&artifact, &SolverConfig::DEFAULT);
    let (mut max_gap, mut max_excess, mut max_bound_gap) = (0.0f64, f64::NEG_INFINITY, 0.0f64);
    let (mut max_passes, mut total_passes) = (0, 0);
    for (i, task) in tasks.iter().enumerate() {
        let problem = WeightProblem::new(
            &basis,
            &task.dense(basis.n_states),
            artifact.radius() as f64,
        );
        let exact = problem.solve_exact().unwrap();
        assert!(problem.max_violation(&exact.w) <= ROW_TOLERANCE);
        if i == 0 {
            // Constraint generation finds the optimum of clarabel on every row at once.
            let all_rows = problem.solve_exact_all_rows().unwrap();
            let gap = problem.relative_gap(&all_rows, &exact.w);
            eprintln!(
                "constraint generation: {} of {} rows, relative gap {gap:.1e} to all rows",
                exact.rows_used, all_rows.rows_used
            );
            assert!(gap <= 1e-7, "constraint generation gap {gap}");
            // It needs a fraction of the rows (measured on the default goal basis: 6 920 of
            // 23 120, where the random TD basis needed under a tenth).
            assert!(exact.rows_used * 2 < all_rows.rows_used);
        }
        let solved =
            device::solve(&artifact, &task.device_reward(), &SolverConfig::DEFAULT).unwrap();
        let w: Vec<f64> = solved.w.iter().map(|&x| x as f64).collect();
        max_gap = max_gap.max(problem.relative_gap(&exact, &w));
        // Recomputed in f64 on the dequantized rows, not taken from the device's report.
        max_excess = max_excess.max(problem.max_excess(&w, &allowed));
        assert_eq!(solved.status, SolveStatus::Converged, "task {i}");
        // The default goal basis is degenerate (repeated rows): up to 80 passes here (94
        // before the passes' moving point, 107 before the longer restricted solves), where the
        // random TD basis stayed within the earlier bound of 60; the budget is 199.
        assert!(solved.passes <= 180, "task {i}: {} passes", solved.passes);
        max_passes = max_passes.max(solved.passes);
        total_passes += solved.passes;
        // The device's dual bound is a valid upper bound on the exact optimum (up to f32
        // rounding), and the solve stops once it is within the gap tolerance.
        let optimum = problem.linear_objective(&exact.w);
        let bound = solved.objective_bound as f64;
        assert!(
            bound >= optimum * (1.0 - 1e-5),
            "bound {bound} below the optimum {optimum}"
        );
        max_bound_gap = max_bound_gap.max((bound - solved.objective as f64) / optimum);
    }
    let mean_passes = f64::from(total_passes) / tasks.len() as f64;
    eprintln!(
        "fourrooms k=32, 20 tasks: max relative gap {max_gap:.3e} (certified bound {max_bound_gap:.3e}), violation beyond tolerance {max_excess:.2e}, {mean_passes:.1} passes on average, at most {max_passes}"
    );
    let tol = SolverConfig::DEFAULT.gap_tol as f64;
    assert!(
        max_bound_gap <= tol * 1.01,
        "certified gap bound {max_bound_gap}"
    );
    assert!(max_gap <= tol, "max gap {max_gap}");
    // Separation passes move their point back along the segment once the working set is
    // full, which spares the f32 reading of most violated rows (50.6 passes on average; 69.8
    // before, 81.5 when a restricted solve ran longer only after a pass that cut nothing).
    assert!(mean_passes <= 55.0, "{mean_passes} passes on average");
    assert!(max_excess <= 0.0, "violation beyond tolerance {max_excess}");
}

#[test]
fn fourrooms_device_policies_reach_goals() {
    let fx = fourrooms();
    let report = demo::evaluate(&fx.world, &fx.trained, &fx.config, |_| {}).unwrap();
    eprintln!("{}", demo::table(&report));
    assert!(
        report.psm_device.goal.success_rate >= 0.95,
        "{:?}",
        report.psm_device
    );
    assert!(report.solver_gap <= 0.01, "gap {}", report.solver_gap);
    assert!((report.oracle.normalized_return - 1.0).abs() < 1e-9);
    // The closed loop on the plant agrees with the exact success probability at slip 0.
    let c = report.controller;
    let loop_rate = c.reached as f64 / c.episodes as f64;
    // Within less than one episode (the exact value is a sum of per-start probabilities).
    assert!(
        (loop_rate - report.psm_device.success_rate).abs() < 1.0 / c.episodes as f64,
        "{loop_rate} vs {}",
        report.psm_device.success_rate
    );
    let json = serde_json::to_value(&report).unwrap();
    for key in ["env", "slip", "k", "seed", "artifact_bytes", "solver_gap"] {
        assert!(json.get(key).is_some(), "report lacks {key}");
    }
    for method in ["psm_device", "psm_host", "uniform_sr_greedy", "oracle"] {
        assert!(json[method]["normalized_return"].is_f64(), "{method}");
        assert!(json[method]["success_rate"].is_f64(), "{method}");
    }
}

#[test]
fn int8_artifact_loses_at_most_two_points_of_return_with_slip() {
    let fx = fourrooms_slip();
    let report = demo::evaluate(&fx.world, &fx.trained, &fx.config, |_| {}).unwrap();
    eprintln!("{}", demo::table(&report));
    let loss = report.psm_host.normalized_return - report.psm_device.normalized_return;
    assert!(
        loss <= 0.02,
        "host {} vs device {}",
        report.psm_host.normalized_return,
        report.psm_device.normalized_return
    );
    assert!(report.solver_gap <= 0.01, "gap {}", report.solver_gap);
}

#[test]
fn the_exported_anchor_is_farther_inside_every_row_than_zero() {
    let fx = fourrooms();
    let artifact = Artifact::decode(&fx.trained.artifact).unwrap();
    let anchor: Vec<f32> = artifact.w_feasible().collect();
    let zero = vec![0.0f32; anchor.len()];
    // The distance from `w` to the nearest row's hyperplane, relative to the radius.
    let margin = |w: &[f32]| {
        artifact
            .rows()
            .filter(|row| row.norm_squared() > 0.0)
            .map(|row| row.value(w) / row.norm_squared().sqrt())
            .fold(f32::INFINITY, f32::min)
            / artifact.radius()
    };
    let norm = anchor.iter().map(|w| w * w).sum::<f32>().sqrt();
    let (at_anchor, at_zero) = (margin(&anchor), margin(&zero));
    eprintln!("anchor norm {norm:.3}, margins: anchor {at_anchor:.2e}, zero {at_zero:.2e}");
    // The centre maximizes the nearest distance, so it beats `w = 0`: on this default goal
    // basis 1.6e-2 against 2.3e-4 of the radius (on the random TD basis, 2.7e-2 against 1.5e-2).
    assert!(norm > 0.0 && norm < artifact.radius());
    assert!(at_zero >= 0.0);
    assert!(at_anchor > 10.0 * at_zero, "{at_anchor} vs {at_zero}");
}
