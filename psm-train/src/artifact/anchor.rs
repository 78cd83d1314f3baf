//! The anchor `w_f` an artifact ships: the centre of the largest ball inside the device's
//! feasible set `{w : Φw + b ≥ 0, ‖w‖ ≤ R}` (its Chebyshev centre), found with `clarabel`.
//!
//! The device solver starts every cold solve at the anchor and cuts its steps back at the
//! first row they cross. At `w = 0` (the uniform policy's measure) the rows of cells the uniform
//! policy hardly reaches are almost tight: on `maze` with slip 0.2 and goal codes, 1 385 rows
//! lie within `1e-5·R` of `w = 0`, and every step from there was cut back to nothing. At the
//! centre no row is closer than the ball's radius `ρ` (there, `7.2e-3·R`). The centre depends
//! on the basis alone, never on a task: the device stays zero-shot.

use crate::infer::exact::w_columns;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus,
};
use faer::Mat;

/// The Chebyshev centre of `{w : Φw + b ≥ 0, ‖w‖ ≤ radius}` and its radius `ρ`, the distance
/// from the centre to the nearest row's hyperplane or to the sphere.
#[derive(Clone, Debug, PartialEq)]
pub struct Centre {
    /// The centre.
    pub w: Vec<f64>,
    /// The radius `ρ` of the largest ball around `w` inside the set.
    pub rho: f64,
}

/// Rows in the first round of constraint generation: the nearest to `w = 0`.
const FIRST_ROWS: usize = 2048;

/// Rounds of constraint generation before the centre is given up.
const MAX_ROUNDS: usize = 20;

/// Relative shortfall of a row's distance below `ρ` at which it joins the next round.
const SHORTFALL: f64 = 1e-6;

/// The Chebyshev centre of the rows `phi`, `b` in the ball of `radius`, or `None` when clarabel
/// does not solve the problem or the set has no interior (the caller then keeps `w = 0`).
///
/// It maximizes `ρ` subject to `φᵢᵀw + bᵢ ≥ ρ‖φᵢ‖` for every row and `‖w‖ + ρ ≤ radius`; rows
/// of norm zero constrain nothing. Few rows hold the centre, so it generates constraints: it
/// solves on the rows nearest to `w = 0`, then adds the rows closer to the centre than `ρ`,
/// until none is (as [`crate::infer::exact::WeightProblem::solve_exact`] does for a task).
pub fn chebyshev_centre(phi: &Mat<f64>, b: &[f64], radius: f64) -> Option<Centre> {
    let k = phi.ncols();
    let norms: Vec<f64> = (0..phi.nrows())
        .map(|i| (0..k).map(|j| phi[(i, j)].powi(2)).sum::<f64>().sqrt())
        .collect();
    let mut near: Vec<(f64, usize)> = (0..phi.nrows())
        .filter(|&i| norms[i] > 0.0)
        .map(|i| (b[i] / norms[i], i))
        .collect();
    near.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut in_set = vec![false; phi.nrows()];
    let mut set: Vec<usize> = near.iter().take(FIRST_ROWS).map(|&(_, i)| i).collect();
    for &i in &set {
        in_set[i] = true;
    }
    for _ in 0..MAX_ROUNDS {
        let centre = solve_rows(phi, b, &norms, &set, radius)?;
        let wv = Mat::from_fn(k, 1, |j, _| centre.w[j]);
        let values = phi * &wv;
        let limit = centre.rho * (1.0 - SHORTFALL);
        let closer: Vec<usize> = near
            .iter()
            .map(|&(_, i)| i)
            .filter(|&i| !in_set[i] && values[(i, 0)] + b[i] < limit * norms[i])
            .collect();
        if closer.is_empty() {
            return Some(centre);
        }
        for i in closer {
            in_set[i] = true;
            set.push(i);
        }
    }
    None
}

/// The Chebyshev centre for the rows `set` only.
fn solve_rows(
    phi: &Mat<f64>,
    b: &[f64],
    norms: &[f64],
    set: &[usize],
    radius: f64,
) -> Option<Centre> {
    let (n, k) = (set.len(), phi.ncols());
    // Variables x = (w, ρ); constraints A x + s = h with s in the cones:
    // rows: s = Φw − ‖φ‖ρ + b ≥ 0; then s = ρ ≥ 0; then s = (R − ρ, w) in the second-order cone.
    let (mut colptr, mut rowval, mut nzval) = w_columns(phi, set, n + 2);
    for (r, &i) in set.iter().enumerate() {
        rowval.push(r);
        nzval.push(norms[i]);
    }
    rowval.extend([n, n + 1]);
    nzval.extend([-1.0, 1.0]);
    colptr.push(rowval.len());
    let a = CscMatrix::new(n + 2 + k, k + 1, colptr, rowval, nzval);
    let mut h: Vec<f64> = set.iter().map(|&i| b[i]).collect();
    h.extend([0.0, radius]);
    h.extend(std::iter::repeat_n(0.0, k));
    let p = CscMatrix::zeros((k + 1, k + 1));
    let mut q = vec![0.0; k + 1];
    q[k] = -1.0;
    let cones = [NonnegativeConeT(n + 1), SecondOrderConeT(k + 1)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(std::env::var_os("PSM_CLARABEL_VERBOSE").is_some())
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(&p, &q, &a, &h, &cones, settings).ok()?;
    solver.solve();
    let x = &solver.solution.x;
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved if x[k] > 0.0 => Some(Centre {
            w: x[..k].to_vec(),
            rho: x[k],
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centre_of_a_square_in_a_large_ball_is_its_middle() {
        // 0 ≤ w₀ ≤ 2 and 1 ≤ w₁ ≤ 3 as rows φᵀw + b ≥ 0: the centre is (1, 2) with ρ = 1.
        let phi = Mat::from_fn(4, 2, |i, j| match (i, j) {
            (0, 0) | (2, 1) => 1.0,
            (1, 0) | (3, 1) => -1.0,
            _ => 0.0,
        });
        let b = [0.0, 2.0, -1.0, 3.0];
        let centre = chebyshev_centre(&phi, &b, 10.0).unwrap();
        assert!((centre.rho - 1.0).abs() < 1e-6, "{}", centre.rho);
        assert!((centre.w[0] - 1.0).abs() < 1e-5 && (centre.w[1] - 2.0).abs() < 1e-5);
    }

    #[test]
    fn the_sphere_limits_the_centre_like_a_row() {
        // One half-plane w₀ ≥ −1 (with a copy scaled by 3, the same hyperplane) in the ball of
        // radius 1: the largest ball inside has ρ = 1, at the origin.
        let phi = Mat::from_fn(2, 2, |i, j| if j == 0 { 1.0 + 2.0 * i as f64 } else { 0.0 });
        let centre = chebyshev_centre(&phi, &[1.0, 3.0], 1.0).unwrap();
        assert!((centre.rho - 1.0).abs() < 1e-6, "{}", centre.rho);
        // Tightened to w₀ ≥ −0.5: ρ = 0.75 at w₀ = 0.25.
        let centre = chebyshev_centre(&phi, &[0.5, 1.5], 1.0).unwrap();
        assert!((centre.rho - 0.75).abs() < 1e-6, "{}", centre.rho);
        assert!((centre.w[0] - 0.25).abs() < 1e-5, "{:?}", centre.w);
    }

    #[test]
    fn generated_constraints_give_the_centre_of_all_rows() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (rows, k) = (6000, 6);
        let phi = Mat::from_fn(rows, k, |_, _| rng.random_range(-1.0f64..1.0));
        let b: Vec<f64> = (0..rows).map(|_| rng.random_range(0.5..2.0)).collect();
        let norms: Vec<f64> = (0..rows)
            .map(|i| (0..k).map(|j| phi[(i, j)].powi(2)).sum::<f64>().sqrt())
            .collect();
        let all: Vec<usize> = (0..rows).collect();
        let reference = solve_rows(&phi, &b, &norms, &all, 3.0).unwrap();
        let centre = chebyshev_centre(&phi, &b, 3.0).unwrap();
        assert!(reference.rho > 0.1, "{}", reference.rho);
        assert!((centre.rho - reference.rho).abs() < 1e-6 * reference.rho);
        // No row is nearer to the centre than ρ, and neither is the sphere.
        for i in 0..rows {
            let value: f64 = (0..k).map(|j| phi[(i, j)] * centre.w[j]).sum::<f64>() + b[i];
            assert!(value >= centre.rho * norms[i] * (1.0 - 1e-5), "row {i}");
        }
        let norm = centre.w.iter().map(|w| w * w).sum::<f64>().sqrt();
        assert!(norm + centre.rho <= 3.0 * (1.0 + 1e-6), "{norm}");
    }

    #[test]
    fn an_empty_interior_has_no_centre() {
        // w₀ ≥ 1 and w₀ ≤ −1: infeasible.
        let phi = Mat::from_fn(2, 1, |i, _| if i == 0 { 1.0 } else { -1.0 });
        assert_eq!(chebyshev_centre(&phi, &[-1.0, -1.0], 5.0), None);
    }
}
