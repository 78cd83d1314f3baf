//! The solver's unit tests.
extern crate std;
use super::*;
use crate::artifact::tests::{box_artifact, Owned};
use crate::policy::{greedy_action, q_value};
use std::vec::Vec;

const WORKSPACE_32: usize = 6048 + 64 * (32 * 4 + 8);

#[test]
fn workspace_is_a_few_vectors_of_k_and_the_working_set() {
    // Seven [f32; K] vectors, the K × K Newton matrix, the pass's [i16; K], 2K working-set
    // entries of 12 bytes with their rows in f32 (4K + 8 bytes each) and a few scalars.
    assert_eq!(Solver::<32>::WORKSPACE_BYTES, WORKSPACE_32);
    const { assert!(Solver::<32>::WORKSPACE_BYTES <= 15 * 1024) };
    assert_eq!(Solver::<32>::WORKING_SET, 64);
    // It grows with K only; nothing grows with the number of rows.
    assert_eq!(
        Solver::<64>::WORKSPACE_BYTES - Solver::<32>::WORKSPACE_BYTES,
        32 * (7 * 4 + 2 + 2 * 12 + 2 * 8) + (64 * 64 - 32 * 32) * 4 * 3
    );
}

#[test]
fn finds_the_vertex_of_a_box() {
    let bytes = box_artifact().encode();
    let art = Artifact::decode(&bytes).unwrap();
    let mut solver = Solver::<2>::new();
    // c = φ̄(0) + 0.5 φ̄(1) = (1, 0.5): the optimum is the corner (1, 1), objective 1.5.
    let reward = [(0u16, 1.0f32), (1, 0.5)];
    let solution = solver
        .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
        .unwrap();
    assert_eq!(solution.status, SolveStatus::Converged, "{solution:?}");
    assert!((solution.objective - 1.5).abs() < 1.5e-3, "{solution:?}");
    // The dual bound certifies the optimum from above, within the gap tolerance.
    assert!(
        solution.objective_bound >= 1.5 * (1.0 - 1e-6),
        "{solution:?}"
    );
    assert!(
        solution.relative_gap_bound() <= SolverConfig::DEFAULT.gap_tol,
        "{solution:?}"
    );
    assert!(solution.max_excess <= 0.0, "{solution:?}");
    assert!(
        solution.passes <= SolverConfig::DEFAULT.max_passes,
        "{solution:?}"
    );
    // At the corner both rows of (0, 0) are active: Q(0, 0) = Σ r·(φᵀw + b) vanishes.
    let q = q_value(&art, &solution.w, &Reward::Sparse(&reward), 0, 0).unwrap();
    assert!(q.abs() < 2e-3, "{q}");
    assert_eq!(
        greedy_action(&art, &solution.w, &Reward::Sparse(&reward), 1),
        Some(0)
    );
}

#[test]
fn the_ball_binds_when_it_is_inside_the_box() {
    let owned = box_artifact();
    let mut parts = owned.parts();
    parts.radius = 0.5;
    let mut bytes = std::vec![0u8; parts.max_encoded_len()];
    let n = parts.encode_into(&mut bytes).unwrap();
    let art = Artifact::decode(&bytes[..n]).unwrap();
    let reward = [(0u16, 1.0f32), (1, 0.5)];
    let solution = Solver::<2>::new()
        .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
        .unwrap();
    // The optimum is R·c/‖c‖, objective R‖c‖ = 0.5·√1.25.
    let optimum = 0.5 * libm::sqrtf(1.25);
    assert_eq!(solution.status, SolveStatus::Converged, "{solution:?}");
    assert!(solution.objective <= optimum * (1.0 + 1e-5), "{solution:?}");
    assert!(solution.objective >= optimum * (1.0 - 1e-3), "{solution:?}");
    assert!(
        solution.objective_bound >= optimum * (1.0 - 1e-6),
        "{solution:?}"
    );
    assert!(norm(&solution.w) <= 0.5 * (1.0 + 1e-6), "{solution:?}");
}

#[test]
fn tiny_offsets_buy_no_objective() {
    // Row 0 of the box becomes w₁·1e-4 ≤ 1e-5 (a cell whose measure is tiny in every
    // direction), so the optimum of c = (1, 0) is w₁ = 0.1. An absolute tolerance of 5e-6
    // would let w₁ reach 0.15; the tolerance relative to the row lets it pass 0.1 by at
    // most 2.4e-9 / 1e-4.
    let mut owned = box_artifact();
    owned.scales[..4].copy_from_slice(&(1.0e-4f32 / 127.0).to_le_bytes());
    owned.b[..4].copy_from_slice(&1.0e-5f32.to_le_bytes());
    let mut parts = owned.parts();
    parts.radius = 1.0;
    let mut bytes = std::vec![0u8; parts.max_encoded_len()];
    let n = parts.encode_into(&mut bytes).unwrap();
    let art = Artifact::decode(&bytes[..n]).unwrap();
    let config = SolverConfig::DEFAULT;
    let row = art.row(0).unwrap();
    let allowed = config.allowed_violation(&art, &row);
    // ε·b + τ·127·scale·√2·R = 1e-9 + 1.41e-9.
    assert!((allowed - 2.414e-9).abs() < 1e-11, "{allowed}");
    let s = Solver::<2>::new()
        .solve(&art, &Reward::Sparse(&[(0, 1.0)]), &config)
        .unwrap();
    assert_eq!(s.status, SolveStatus::Converged, "{s:?}");
    assert!(s.max_excess <= 0.0, "{s:?}");
    assert!(s.objective <= 0.1 + allowed / 1.0e-4, "{s:?}");
    assert!(s.objective >= 0.1 * (1.0 - 1e-3), "{s:?}");
    assert!(s.objective_bound >= 0.1 * (1.0 - 1e-6), "{s:?}");
}

/// A random basis of `n` states, 2 actions and `k = 4` with `b > 0`: `w = 0` is feasible.
fn random_artifact(n: u16, seed: u64) -> Owned {
    random_artifact_k(n, 4, seed)
}

/// [`random_artifact`] with `k` coefficients a row.
fn random_artifact_k(n: u16, k: usize, seed: u64) -> Owned {
    let mut next = crate::artifact::tests::xorshift64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let rows = n as usize * 2 * n as usize;
    let q: Vec<i8> = (0..rows * k).map(|_| (next() % 255) as i8).collect();
    let b: Vec<f32> = (0..rows)
        .map(|_| 0.05 + (next() % 1000) as f32 / 1000.0)
        .collect();
    let phibar: Vec<f32> = (0..n as usize * k)
        .map(|_| (next() % 2001) as f32 / 1000.0 - 1.0)
        .collect();
    Owned::new(n, 2, k as u16, &q, &b, &phibar)
}

/// The working set's `f32` copy of a row gives the artifact row's value and update bit for bit,
/// and so does the pass's valuation of a row at two points, so neither changes any solve.
#[test]
fn held_rows_and_paired_values_round_as_the_artifact_rows() {
    fn check<const K: usize>(bytes: &[u8], seed: u64) {
        let art = Artifact::decode(bytes).unwrap();
        let mut x = [0.0f32; K];
        for (j, x) in x.iter_mut().enumerate() {
            *x = (j as f32 * 0.37 + seed as f32).sin() * 3.1;
        }
        let y = x.map(|v| 0.5 - v * v);
        for row in art.rows() {
            let (vx, vy) = row.values(&x, &y);
            assert_eq!(
                (vx.to_bits(), vy.to_bits()),
                (row.value(&x).to_bits(), row.value(&y).to_bits())
            );
            let held = working_set::HeldRow::<K>::of(&row);
            assert_eq!(held.value(&x).to_bits(), row.value(&x).to_bits());
            let (mut a, mut b) = (x, x);
            held.add_scaled_to(-0.7, &mut a);
            row.add_scaled_to(-0.7, &mut b);
            assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
        }
    }
    for seed in 0..4 {
        check::<4>(&random_artifact(6, seed).encode(), seed);
        check::<6>(&random_artifact_k(6, 6, seed).encode(), seed);
    }
}

#[test]
fn random_problems_are_certified_within_the_gap() {
    for seed in 0..8 {
        let bytes = random_artifact(12, seed).encode();
        let art = Artifact::decode(&bytes).unwrap();
        let reward = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
        let s = Solver::<4>::new()
            .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
            .unwrap();
        assert_eq!(s.status, SolveStatus::Converged, "seed {seed}: {s:?}");
        assert!(s.relative_gap_bound() <= 1e-3, "seed {seed}: {s:?}");
        assert!(s.max_excess <= 0.0, "seed {seed}: {s:?}");
        assert!(s.passes <= 60, "seed {seed}: {s:?}");
    }
}

/// The fixed-point filter changes no decision: the solves are those of an all-`f32` pass,
/// bit for bit, also where rows have negative offsets (which the filter leaves to `f32`).
#[test]
fn the_fixed_point_pass_decides_as_the_f32_pass() {
    for seed in 0..8 {
        let mut owned = random_artifact(12, seed);
        if seed % 2 == 1 {
            // Every seventh row gets a slightly negative offset.
            for chunk in owned.b.chunks_exact_mut(4).step_by(7) {
                chunk.copy_from_slice(&(-1.0e-3f32).to_le_bytes());
            }
        }
        let bytes = owned.encode();
        let art = Artifact::decode(&bytes).unwrap();
        let rewards = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
        let reward = Reward::Sparse(&rewards);
        let mut fixed = Solver::<4>::new();
        let mut float = Solver::<4>::new();
        float.fixed_point = false;
        let a = fixed.solve(&art, &reward, &SolverConfig::DEFAULT).unwrap();
        let b = float.solve(&art, &reward, &SolverConfig::DEFAULT).unwrap();
        // The same solve. The f32 pass reads every row in f32; the fixed-point one passes over
        // the rows satisfied at its point, which once the set is full moves back along the
        // segment (`narrow`) and spares violated rows too: fewer row operations on every seed.
        let work = |s: Solution<4>| Solution {
            passes: 0,
            row_ops: 0,
            ..s
        };
        assert_eq!(work(a), work(b), "seed {seed}");
        assert!(a.row_ops < b.row_ops, "seed {seed}: {a:?} {b:?}");
        assert!(a.passes > 2, "seed {seed}: {a:?}");
    }
}

/// Successor measures repeat rows (every `(s, a)` leading to the same cell of a
/// deterministic world has the same row). A basis whose blocks are six copies of four
/// blocks solves as the basis with the copies made slack: the working set keeps one copy.
#[test]
fn repeated_rows_take_one_place_in_the_working_set() {
    let (n, na, k) = (12usize, 2usize, 4usize);
    let block = |s: usize, a: usize| (s * na + a) * n;
    for seed in 0..6 {
        let mut copies = random_artifact(n as u16, seed);
        let mut slack = copies.clone();
        for s in 0..n {
            for a in 0..na {
                let (to, from) = (block(s, a), block(s % 4, 0));
                if to == from {
                    continue;
                }
                for i in 0..n {
                    let (t, f) = (to + i, from + i);
                    copies.phi.copy_within(f * k..(f + 1) * k, t * k);
                    copies.b.copy_within(f * 4..(f + 1) * 4, t * 4);
                    slack.b[t * 4..(t + 1) * 4].copy_from_slice(&1.0e3f32.to_le_bytes());
                }
            }
        }
        let rewards = [(0u16, 1.0f32), (5, 0.5), (7, -1.0)];
        let reward = Reward::Sparse(&rewards);
        let solve = |owned: &Owned| {
            let bytes = owned.encode();
            let art = Artifact::decode(&bytes).unwrap();
            Solver::<4>::new()
                .solve(&art, &reward, &SolverConfig::DEFAULT)
                .unwrap()
        };
        let (a, b) = (solve(&copies), solve(&slack));
        assert_eq!(a.status, SolveStatus::Converged, "seed {seed}: {a:?}");
        assert!(a.max_excess <= 0.0, "seed {seed}: {a:?}");
        let scale = a.objective.abs().max(b.objective.abs()).max(1e-6);
        assert!(
            (a.objective - b.objective).abs() <= 2e-3 * scale,
            "seed {seed}: {a:?} {b:?}"
        );
        assert!(a.passes <= b.passes + 10, "seed {seed}: {a:?} {b:?}");
    }
}

#[test]
fn a_small_budget_still_returns_a_feasible_point() {
    let bytes = random_artifact(12, 3).encode();
    let art = Artifact::decode(&bytes).unwrap();
    let reward = [(0u16, 1.0f32), (5, 0.5)];
    let config = SolverConfig {
        max_passes: 4,
        ..SolverConfig::DEFAULT
    };
    let s = Solver::<4>::new()
        .solve(&art, &Reward::Sparse(&reward), &config)
        .unwrap();
    assert!(s.passes <= 6, "{s:?}");
    assert!(s.max_excess <= 0.0, "{s:?}");
    assert!(s.objective >= 0.0, "{s:?}");
}

#[test]
fn stepping_in_slices_gives_the_same_answer_as_solving() {
    let bytes = random_artifact(12, 5).encode();
    let art = Artifact::decode(&bytes).unwrap();
    let reward = [(0u16, 1.0f32), (1, -0.3)];
    let whole = Solver::<4>::new()
        .solve(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
        .unwrap();
    let mut solver = Solver::<4>::new();
    solver
        .start(&art, &Reward::Sparse(&reward), &SolverConfig::DEFAULT)
        .unwrap();
    let mut ticks = 0;
    let mut last = 0;
    let sliced = loop {
        ticks += 1;
        let before = solver.row_ops;
        let progress = solver.step(&art, 1);
        // One pass of row operations per call, at most.
        assert!(solver.row_ops - before <= art.n_rows() as u64);
        match progress {
            Progress::Done(s) => break s,
            Progress::Running { passes } => {
                assert!(passes - last <= 1, "{last} → {passes}");
                last = passes;
            }
        }
    };
    assert_eq!(whole, sliced);
    assert!(
        ticks >= whole.passes,
        "{ticks} ticks, {} passes",
        whole.passes
    );
}

#[test]
fn rejects_bad_input_with_typed_errors() {
    let bytes = box_artifact().encode();
    let art = Artifact::decode(&bytes).unwrap();
    let mut wrong_k = Solver::<3>::new();
    assert_eq!(
        wrong_k.start(&art, &Reward::Sparse(&[(0, 1.0)]), &SolverConfig::DEFAULT),
        Err(SolveError::DimensionMismatch {
            artifact_k: 2,
            solver_k: 3
        })
    );
    let mut solver = Solver::<2>::new();
    assert_eq!(
        solver.start(&art, &Reward::Sparse(&[(5, 1.0)]), &SolverConfig::DEFAULT),
        Err(SolveError::Reward(crate::RewardError::CellOutOfRange {
            cell: 5
        }))
    );
    let bad = SolverConfig {
        penalty: f32::NAN,
        ..SolverConfig::DEFAULT
    };
    assert_eq!(
        solver.start(&art, &Reward::Sparse(&[(0, 1.0)]), &bad),
        Err(SolveError::BadConfig)
    );
    let zero = solver
        .solve(&art, &Reward::Dense(&[0.0, 0.0]), &SolverConfig::DEFAULT)
        .unwrap();
    assert_eq!(zero.status, SolveStatus::Trivial);
    assert_eq!(zero.w, [0.0, 0.0]);
}

proptest::proptest! {
    /// The rounding margin of a separation point moved back to `p = o + t(y − o)` (`narrow`):
    /// a row whose exact value at `p` clears minus half its tolerance by the margin crosses the
    /// segment at or beyond `t` as the scan computes the crossing in `f32`, so passing over it
    /// changes neither the cut nor the working set. The offsets put each row's value at `p`
    /// just above that bar (without the margin, a crossing lands before `t` on some draws).
    #[test]
    fn a_row_clearing_the_margin_at_the_moved_point_crosses_beyond_it(
        q in proptest::collection::vec(proptest::num::u8::ANY, 32 * 8),
        o in proptest::collection::vec(-2.0f32..2.0, 8),
        y in proptest::collection::vec(-2.0f32..2.0, 8),
        t in 0.05f32..0.95,
        scale_exp in proptest::collection::vec(-6.0f32..-1.0, 32),
        above in proptest::collection::vec(0.0f64..1.0e-3, 32),
    ) {
        let (o, y): ([f32; 8], [f32; 8]) = (o.try_into().unwrap(), y.try_into().unwrap());
        let mut p = o;
        for ((p, y), o) in p.iter_mut().zip(&y).zip(&o) {
            *p = o + t * (y - o);
        }
        let (floor, rel) = (0.01f32, 1.0e-4f32);
        let spread: f32 = y.iter().chain(&o).map(|x| x.abs()).sum();
        let (per_scale, per_offset) =
            pass::narrow_margin::<8>(spread, (pass::HALF * floor, pass::HALF * rel));
        for (i, (&e, &above)) in scale_exp.iter().zip(&above).enumerate() {
            let q = &q[i * 8..(i + 1) * 8];
            let scale = libm::powf(10.0, e);
            let exact = |x: &[f32; 8], b: f32| -> f64 {
                let products = q.iter().zip(x).map(|(&q, &x)| f64::from(q as i8) * f64::from(x));
                f64::from(scale) * products.sum::<f64>() + f64::from(b)
            };
            // As the scan computes half the row's tolerance.
            let half_tol = |b: f32| pass::HALF * (rel * b.max(0.0) + floor * scale);
            let margin = |b: f32| f64::from(per_scale * scale + per_offset * b);
            let bar = |b: f32| margin(b) - f64::from(half_tol(b));
            // The offset that puts the value at p at the bar, plus a little.
            let mut b = 0.0f32;
            for _ in 0..3 {
                b = (f64::from(b) - exact(&p, b) + bar(b) + above * f64::from(scale)) as f32;
            }
            if b <= 0.0 || b.is_nan() || exact(&p, b) < bar(b) {
                continue;
            }
            let row = crate::artifact::Row { q, scale, b };
            let (v, vf) = row.values(&y, &o);
            let tol = half_tol(b);
            if v < -tol {
                let den = vf - v;
                let cut = if den > 0.0 { ((vf + tol) / den).clamp(0.0, 1.0) } else { 0.0 };
                proptest::prop_assert!(cut >= t, "row {i}: cut {cut} before {t}");
            }
        }
    }
}
