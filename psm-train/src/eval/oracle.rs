//! Exact planning on a tabular model: value iteration, policy evaluation, successor measures,
//! normalized returns and goal-hitting probabilities. This is the yardstick everything else is
//! measured against.
//!
//! Conventions (`docs/DESIGN.md` §1): the reward `r` is over states and collected on arrival, returns are
//! normalized by `1 - γ`: `Q(s,a) = Σ_{s'} P(s'|s,a) [(1-γ) r(s') + γ V(s')]`. All vectors are
//! row-major: `Q[s * nA + a]`, `m[(s * nA + a) * nS + s+]`.
//!
//! The functions panic on dimension mismatches and on `γ ∉ [0, 1)`: those are programming errors,
//! callers validate user input before planning.

use faer::linalg::solvers::{PartialPivLu, Solve};
use faer::Mat;

use crate::world::model::{Policy, TabularModel};

/// Iteration cap of [`value_iteration`].
pub const MAX_VALUE_ITERATIONS: usize = 1_000_000;

/// Tolerance used by [`normalized_return`] for the optimal values.
const OPTIMAL_TOL: f64 = 1e-12;

fn check_gamma(gamma: f64) {
    assert!(
        gamma.is_finite() && (0.0..1.0).contains(&gamma),
        "discount must be in [0, 1), got {gamma}"
    );
}

fn check_reward(model: &TabularModel, reward: &[f64]) {
    assert_eq!(reward.len(), model.n_states, "reward length");
}

/// The LU factorization of `I - γ P^π` together with `P^π` (row-major `nS × nS`).
pub(crate) fn resolvent(
    model: &TabularModel,
    policy: &Policy,
    gamma: f64,
) -> (Vec<f64>, PartialPivLu<f64>) {
    check_gamma(gamma);
    let ns = model.n_states;
    let p_pi = model.state_transition(policy);
    let m = Mat::from_fn(ns, ns, |i, j| {
        let id = if i == j { 1.0 } else { 0.0 };
        id - gamma * p_pi[i * ns + j]
    });
    (p_pi, m.partial_piv_lu())
}

/// Optimal `(Q*, V*)` by value iteration, stopping when the sup-norm change of `V` is below `tol`
/// (or after [`MAX_VALUE_ITERATIONS`] sweeps). `Q` is `nS × nA`, `V` has length `nS`.
///
/// # Panics
/// If `reward.len() != n_states` or `γ ∉ [0, 1)`.
pub fn value_iteration(
    model: &TabularModel,
    reward: &[f64],
    gamma: f64,
    tol: f64,
) -> (Vec<f64>, Vec<f64>) {
    check_gamma(gamma);
    check_reward(model, reward);
    let (ns, na) = (model.n_states, model.n_actions);
    // Sparse rows: the grid models are very sparse.
    let rows: Vec<Vec<(usize, f64)>> = (0..ns * na)
        .map(|row| {
            model.p[row * ns..(row + 1) * ns]
                .iter()
                .enumerate()
                .filter(|e| *e.1 != 0.0)
                .map(|(s2, &p)| (s2, p))
                .collect()
        })
        .collect();
    sparse_value_iteration(&rows, na, reward, gamma, tol)
}

/// Value iteration on sparse rows: `rows[s * n_actions + a]` lists the `(s', P(s'|s,a))` of each
/// `(s, a)`; otherwise as [`value_iteration`], which it serves (models too large to be dense,
/// such as the fine reference discretization of a continuous plant, call it directly).
///
/// # Panics
/// If a row names a state `>= reward.len()`.
pub fn sparse_value_iteration(
    rows: &[Vec<(usize, f64)>],
    n_actions: usize,
    reward: &[f64],
    gamma: f64,
    tol: f64,
) -> (Vec<f64>, Vec<f64>) {
    let (ns, na) = (reward.len(), n_actions);
    let mut q = vec![0.0; ns * na];
    let mut v = vec![0.0; ns];
    let mut target = vec![0.0; ns];
    for _ in 0..MAX_VALUE_ITERATIONS {
        for s2 in 0..ns {
            target[s2] = (1.0 - gamma) * reward[s2] + gamma * v[s2];
        }
        for (qi, row) in q.iter_mut().zip(rows) {
            *qi = row.iter().map(|&(s2, p)| p * target[s2]).sum();
        }
        let mut change: f64 = 0.0;
        for s in 0..ns {
            let best = q[s * na..(s + 1) * na]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            change = change.max((best - v[s]).abs());
            v[s] = best;
        }
        if change < tol {
            break;
        }
    }
    (q, v)
}

/// `V^π` by a dense LU solve of `(I - γ P^π) V = (1-γ) P^π r`.
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn policy_evaluation(
    model: &TabularModel,
    policy: &Policy,
    reward: &[f64],
    gamma: f64,
) -> Vec<f64> {
    check_reward(model, reward);
    let ns = model.n_states;
    let (p_pi, lu) = resolvent(model, policy, gamma);
    let mut rhs = Mat::from_fn(ns, 1, |i, _| {
        (1.0 - gamma)
            * p_pi[i * ns..(i + 1) * ns]
                .iter()
                .zip(reward)
                .map(|(p, r)| p * r)
                .sum::<f64>()
    });
    lu.solve_in_place(&mut rhs);
    (0..ns).map(|i| rhs[(i, 0)]).collect()
}

/// `Q^π(s,a) = Σ_{s'} P(s'|s,a) [(1-γ) r(s') + γ V^π(s')]`, laid out `nS × nA`.
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn q_values(model: &TabularModel, policy: &Policy, reward: &[f64], gamma: f64) -> Vec<f64> {
    let v = policy_evaluation(model, policy, reward, gamma);
    let ns = model.n_states;
    let target: Vec<f64> = (0..ns)
        .map(|s| (1.0 - gamma) * reward[s] + gamma * v[s])
        .collect();
    model
        .p
        .chunks_exact(ns)
        .map(|row| row.iter().zip(&target).map(|(p, t)| p * t).sum())
        .collect()
}

/// The state successor measure `m^π = (1-γ) P (I - γ P^π)^{-1}`, laid out
/// `[(s * nA + a) * nS + s+]`; each row sums to 1 and `Q^π = m r`.
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn successor_measure(model: &TabularModel, policy: &Policy, gamma: f64) -> Vec<f64> {
    let (ns, na) = (model.n_states, model.n_actions);
    let n_rows = ns * na;
    let (_, lu) = resolvent(model, policy, gamma);
    // mᵀ = (1-γ) (I - γP^π)^{-T} Pᵀ: one transposed solve with nS·nA right-hand sides.
    let mut y = Mat::from_fn(ns, n_rows, |s2, row| (1.0 - gamma) * model.p[row * ns + s2]);
    lu.solve_transpose_in_place(&mut y);
    let mut m = vec![0.0; n_rows * ns];
    for row in 0..n_rows {
        for s2 in 0..ns {
            m[row * ns + s2] = y[(s2, row)];
        }
    }
    m
}

/// The discounted occupancy of acting from uniform start states,
/// `(1-γ)/nS · 1ᵀ(I - γP^π)^{-1}`: the share of a discounted episode spent acting in each state
/// (it sums to 1).
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn occupancy(model: &TabularModel, policy: &Policy, gamma: f64) -> Vec<f64> {
    let ns = model.n_states;
    let (_, lu) = resolvent(model, policy, gamma);
    let mut d = Mat::from_fn(ns, 1, |_, _| (1.0 - gamma) / ns as f64);
    lu.solve_transpose_in_place(&mut d);
    (0..ns).map(|s| d[(s, 0)]).collect()
}

/// `(mean V^π − mean V^rand) / (mean V* − mean V^rand)`, with `V^rand` the uniform policy's values and
/// `V*` the exact values of the greedy policy of value iteration (tolerance 1e-12). Returns 1.0 when
/// the denominator is below 1e-12 (every policy is then optimal, e.g. for a constant reward).
///
/// # Panics
/// If dimensions mismatch or `γ ∉ [0, 1)`.
pub fn normalized_return(model: &TabularModel, policy: &Policy, reward: &[f64], gamma: f64) -> f64 {
    let (ns, na) = (model.n_states, model.n_actions);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (q_star, _) = value_iteration(model, reward, gamma, OPTIMAL_TOL);
    let optimal = Policy::greedy(&q_star, ns, na);
    let v_star = mean(&policy_evaluation(model, &optimal, reward, gamma));
    let v_rand = mean(&policy_evaluation(
        model,
        &Policy::uniform(ns, na),
        reward,
        gamma,
    ));
    let v_pi = mean(&policy_evaluation(model, policy, reward, gamma));
    let denom = v_star - v_rand;
    if denom.abs() < 1e-12 {
        return 1.0;
    }
    (v_pi - v_rand) / denom
}

/// For every start state `s`, the exact probability that the chain under `π` visits a goal within
/// `horizons[s]` steps (time 0 counts, so a goal start gives 1), by dynamic programming.
/// Goal ids `>= n_states` are ignored.
///
/// # Panics
/// If `horizons.len() != n_states` or the policy's dimensions differ from the model's.
pub fn success_probability(
    model: &TabularModel,
    policy: &Policy,
    goals: &[usize],
    horizons: &[usize],
) -> Vec<f64> {
    let ns = model.n_states;
    assert_eq!(horizons.len(), ns, "horizons length");
    let p_pi = model.state_transition(policy);
    let mut is_goal = vec![false; ns];
    for &g in goals {
        if g < ns {
            is_goal[g] = true;
        }
    }
    // h[s] = Pr(hit within k steps | s_0 = s), for k = 0, 1, ...
    let mut h: Vec<f64> = is_goal.iter().map(|&g| f64::from(u8::from(g))).collect();
    let mut out = vec![0.0; ns];
    let max_h = horizons.iter().copied().max().unwrap_or(0);
    for k in 0..=max_h {
        for s in 0..ns {
            if horizons[s] == k {
                out[s] = h[s];
            }
        }
        if k == max_h {
            break;
        }
        let next: Vec<f64> = (0..ns)
            .map(|s| {
                if is_goal[s] {
                    1.0
                } else {
                    p_pi[s * ns..(s + 1) * ns]
                        .iter()
                        .zip(&h)
                        .map(|(p, x)| p * x)
                        .sum()
                }
            })
            .collect();
        h = next;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{GridMap, GridWorld, N_ACTIONS};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn world(name: &str, slip: f64) -> GridWorld {
        GridWorld::new(GridMap::builtin(name).unwrap(), slip).unwrap()
    }

    fn goal_reward(ns: usize, goal: usize) -> Vec<f64> {
        let mut r = vec![0.0; ns];
        r[goal] = 1.0;
        r
    }

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    fn random_policy(rng: &mut ChaCha8Rng, ns: usize, na: usize) -> Policy {
        let mut probs = vec![0.0; ns * na];
        for row in probs.chunks_exact_mut(na) {
            for x in row.iter_mut() {
                *x = -(1.0 - rng.random::<f64>()).ln();
            }
            let sum: f64 = row.iter().sum();
            row.iter_mut().for_each(|x| *x /= sum);
        }
        Policy {
            n_states: ns,
            n_actions: na,
            probs,
        }
    }

    #[test]
    fn value_iteration_matches_shortest_paths() {
        let w = world("maze", 0.0);
        let m = w.model();
        let goal = w.map.state_at(11, 11).unwrap();
        let gamma = 0.95;
        let (_, v) = value_iteration(&m, &goal_reward(m.n_states, goal), gamma, 1e-13);
        let dist = w.distances_to(&[goal]);
        let mut worst: f64 = 0.0;
        for s in 0..m.n_states {
            let d = dist[s].unwrap() as i32;
            worst = worst.max((v[s] - gamma.powi((d - 1).max(0))).abs());
        }
        assert!(worst < 1e-10, "max error {worst}");
        // Farthest state is far: the value is small but positive.
        assert!(v.iter().copied().fold(1.0, f64::min) < 0.3);
    }

    #[test]
    fn evaluation_of_greedy_policy_is_optimal() {
        let w = world("fourrooms", 0.2);
        let m = w.model();
        let r = goal_reward(m.n_states, w.map.state_at(9, 9).unwrap());
        let gamma = 0.95;
        let (q_star, v_star) = value_iteration(&m, &r, gamma, 1e-13);
        let pi = Policy::greedy(&q_star, m.n_states, N_ACTIONS);
        let v = policy_evaluation(&m, &pi, &r, gamma);
        let q = q_values(&m, &pi, &r, gamma);
        assert!(max_diff(&v, &v_star) < 1e-10, "{}", max_diff(&v, &v_star));
        assert!(max_diff(&q, &q_star) < 1e-10, "{}", max_diff(&q, &q_star));
        // Uniform policy is much worse on average.
        let v_rand = policy_evaluation(&m, &Policy::uniform(m.n_states, N_ACTIONS), &r, gamma);
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        assert!(mean(&v_rand) < 0.5 * mean(&v));
    }

    #[test]
    fn successor_measure_rows_and_values() {
        let w = world("fourrooms", 0.2);
        let m = w.model();
        let (ns, na) = (m.n_states, m.n_actions);
        let gamma = 0.95;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let pi = random_policy(&mut rng, ns, na);
        let sm = successor_measure(&m, &pi, gamma);
        let mut worst_sum: f64 = 0.0;
        for row in sm.chunks_exact(ns) {
            worst_sum = worst_sum.max((row.iter().sum::<f64>() - 1.0).abs());
            assert!(row.iter().all(|&x| x > -1e-14));
        }
        assert!(worst_sum < 1e-12, "{worst_sum}");
        let r: Vec<f64> = (0..ns).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
        let q_m: Vec<f64> = sm
            .chunks_exact(ns)
            .map(|row| row.iter().zip(&r).map(|(a, b)| a * b).sum())
            .collect();
        let q = q_values(&m, &pi, &r, gamma);
        assert!(max_diff(&q_m, &q) < 1e-10, "{}", max_diff(&q_m, &q));
        // The first-step term: m ≥ (1-γ) P.
        assert!(sm
            .iter()
            .zip(&m.p)
            .all(|(x, p)| *x >= (1.0 - gamma) * p - 1e-14));
    }

    #[test]
    fn occupancy_is_where_the_mean_value_is_earned() {
        let w = world("fourrooms", 0.2);
        let m = w.model();
        let (ns, na) = (m.n_states, m.n_actions);
        let gamma = 0.95;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pi = random_policy(&mut rng, ns, na);
        let d = occupancy(&m, &pi, gamma);
        assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(d.iter().all(|&x| x >= (1.0 - gamma) / ns as f64 - 1e-15));
        // The mean over starts of V^π is the occupancy-weighted reward of the next arrival.
        let r: Vec<f64> = (0..ns).map(|_| rng.random::<f64>()).collect();
        let p_pi = m.state_transition(&pi);
        let earned: f64 = (0..ns)
            .map(|s| {
                d[s] * p_pi[s * ns..(s + 1) * ns]
                    .iter()
                    .zip(&r)
                    .map(|(p, r)| p * r)
                    .sum::<f64>()
            })
            .sum();
        let v = policy_evaluation(&m, &pi, &r, gamma);
        let mean = v.iter().sum::<f64>() / ns as f64;
        assert!((earned - mean).abs() < 1e-12, "{earned} {mean}");
        // Staying put without slip: every start keeps its own state.
        let m0 = world("fourrooms", 0.0).model();
        let stay = occupancy(&m0, &Policy::deterministic(&vec![0; ns], na), gamma);
        assert!(stay.iter().all(|&x| (x - 1.0 / ns as f64).abs() < 1e-14));
    }

    #[test]
    fn normalized_return_endpoints() {
        let w = world("fourrooms", 0.1);
        let m = w.model();
        let (ns, na) = (m.n_states, m.n_actions);
        let r = goal_reward(ns, w.map.state_at(1, 9).unwrap());
        let gamma = 0.9;
        let (q_star, _) = value_iteration(&m, &r, gamma, 1e-12);
        let opt = Policy::greedy(&q_star, ns, na);
        let unif = Policy::uniform(ns, na);
        assert!((normalized_return(&m, &opt, &r, gamma) - 1.0).abs() < 1e-9);
        assert!(normalized_return(&m, &unif, &r, gamma).abs() < 1e-12);
        // Always staying is worse than random here.
        let stay = Policy::deterministic(&vec![0; ns], na);
        let nr = normalized_return(&m, &stay, &r, gamma);
        assert!(nr < 0.0, "{nr}");
        // Mixture of optimal and uniform: strictly in between.
        let mix = Policy {
            n_states: ns,
            n_actions: na,
            probs: opt
                .probs
                .iter()
                .zip(&unif.probs)
                .map(|(a, b)| 0.5 * (a + b))
                .collect(),
        };
        let nm = normalized_return(&m, &mix, &r, gamma);
        assert!(nm > 0.1 && nm < 0.9, "{nm}");
        // Constant reward: every policy optimal.
        assert_eq!(normalized_return(&m, &stay, &vec![1.0; ns], gamma), 1.0);
    }

    #[test]
    fn success_probability_exact() {
        // Two cells: from 0 only "right" (prob 1/5 under uniform) reaches 1.
        let w = GridWorld::new(GridMap::parse("pair", "..").unwrap(), 0.0).unwrap();
        let m = w.model();
        let unif = Policy::uniform(2, N_ACTIONS);
        let p = success_probability(&m, &unif, &[1], &[3, 0]);
        assert!((p[0] - (1.0 - 0.8f64.powi(3))).abs() < 1e-15, "{}", p[0]);
        assert_eq!(p[1], 1.0);
        assert_eq!(
            success_probability(&m, &unif, &[1], &[0, 0]),
            vec![0.0, 1.0]
        );

        // Deterministic optimal policy in the maze: success iff horizon >= distance.
        let w = world("maze", 0.0);
        let m = w.model();
        let goal = w.map.state_at(1, 1).unwrap();
        let (q, _) = value_iteration(&m, &goal_reward(m.n_states, goal), 0.95, 1e-12);
        let pi = Policy::greedy(&q, m.n_states, N_ACTIONS);
        let dist: Vec<usize> = w.distances_to(&[goal]).iter().map(|d| d.unwrap()).collect();
        let exact = success_probability(&m, &pi, &[goal], &dist);
        assert!(exact.iter().all(|&x| x == 1.0));
        let short: Vec<usize> = dist.iter().map(|d| d.saturating_sub(1)).collect();
        let p = success_probability(&m, &pi, &[goal], &short);
        let hits = p.iter().filter(|&&x| x == 1.0).count();
        assert_eq!(hits, 1); // only the goal itself
        assert!(p.iter().all(|&x| x == 0.0 || x == 1.0));
        assert!(*dist.iter().max().unwrap() > 20);
    }
}
