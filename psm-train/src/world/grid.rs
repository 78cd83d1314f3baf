//! The grid world: five actions on a [`GridMap`], blocked moves stay put, optional slip.

use std::collections::VecDeque;
use std::fmt;

use super::maps::GridMap;
use crate::world::model::TabularModel;

/// Number of actions: stay, up, down, left, right.
pub const N_ACTIONS: usize = 5;

/// Human-readable action names, indexed by action id.
pub const ACTION_NAMES: [&str; N_ACTIONS] = ["stay", "up", "down", "left", "right"];

/// One-character arrows for drawing policies, indexed by action id.
pub const ACTION_ARROWS: [char; N_ACTIONS] = ['·', '↑', '↓', '←', '→'];

/// Row and column offsets of each action (up is row − 1): the device plant's, one definition.
const OFFSETS: [(i32, i32); N_ACTIONS] = firmware_sim::MOVES;

/// An invalid grid-world parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum WorldError {
    /// The slip probability is not a finite number in `[0, 1]`.
    InvalidSlip(f64),
}

impl fmt::Display for WorldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WorldError::InvalidSlip(s) => {
                write!(
                    f,
                    "slip probability must be a finite number in [0, 1], got {s}"
                )
            }
        }
    }
}

impl std::error::Error for WorldError {}

/// A grid world: with probability `1 - slip` the chosen action is executed, otherwise a uniformly
/// random one (possibly the chosen one again).
#[derive(Debug, Clone, PartialEq)]
pub struct GridWorld {
    /// The layout; its free cells are the states.
    pub map: GridMap,
    /// Probability that a uniformly random action replaces the chosen one.
    pub slip: f64,
}

impl GridWorld {
    /// Builds a world, checking that `slip` is finite and in `[0, 1]`.
    pub fn new(map: GridMap, slip: f64) -> Result<GridWorld, WorldError> {
        if !slip.is_finite() || !(0.0..=1.0).contains(&slip) {
            return Err(WorldError::InvalidSlip(slip));
        }
        Ok(GridWorld { map, slip })
    }

    /// Number of states (free cells).
    pub fn n_states(&self) -> usize {
        self.map.n_states()
    }

    /// The deterministic effect of action `a` in state `s`; a move into a wall or off the grid stays.
    ///
    /// # Panics
    /// If `s >= n_states()` or `a >= N_ACTIONS`.
    pub fn next_state(&self, s: usize, a: usize) -> usize {
        let (r, c) = self.map.cells[s];
        let (dr, dc) = OFFSETS[a];
        let target = match (
            r.checked_add_signed(dr as isize),
            c.checked_add_signed(dc as isize),
        ) {
            (Some(nr), Some(nc)) => self.map.state_at(nr, nc),
            _ => None,
        };
        target.unwrap_or(s)
    }

    /// The distribution of the next state after `a` in `s`: `(state, probability)` pairs sorted by
    /// state, duplicates merged, zero-probability entries dropped, summing to 1.
    ///
    /// # Panics
    /// If `s >= n_states()` or `a >= N_ACTIONS`.
    pub fn transition(&self, s: usize, a: usize) -> Vec<(usize, f64)> {
        let mut out: Vec<(usize, f64)> = Vec::with_capacity(N_ACTIONS + 1);
        out.push((self.next_state(s, a), 1.0 - self.slip));
        let each = self.slip / N_ACTIONS as f64;
        for b in 0..N_ACTIONS {
            out.push((self.next_state(s, b), each));
        }
        out.sort_by_key(|&(s2, _)| s2);
        let mut merged: Vec<(usize, f64)> = Vec::with_capacity(out.len());
        for (s2, p) in out {
            match merged.last_mut() {
                Some(last) if last.0 == s2 => last.1 += p,
                _ => merged.push((s2, p)),
            }
        }
        merged.retain(|&(_, p)| p > 0.0);
        merged
    }

    /// The dense tabular model of this world.
    pub fn model(&self) -> TabularModel {
        let ns = self.n_states();
        let mut p = vec![0.0; ns * N_ACTIONS * ns];
        for s in 0..ns {
            for a in 0..N_ACTIONS {
                let row = (s * N_ACTIONS + a) * ns;
                for (s2, q) in self.transition(s, a) {
                    p[row + s2] += q;
                }
            }
        }
        TabularModel {
            n_states: ns,
            n_actions: N_ACTIONS,
            p,
        }
    }

    /// Shortest number of deterministic moves from every state to the nearest goal (`None` if no goal
    /// is reachable, e.g. when `goals` is empty); goal ids `>= n_states()` are ignored.
    pub fn distances_to(&self, goals: &[usize]) -> Vec<Option<usize>> {
        let ns = self.n_states();
        let mut dist = vec![None; ns];
        let mut queue = VecDeque::new();
        for &g in goals {
            if g < ns && dist[g].is_none() {
                dist[g] = Some(0);
                queue.push_back(g);
            }
        }
        // Grid moves are symmetric (a blocked move is a self-loop), so BFS forwards from the goals
        // gives distances to the goals.
        while let Some(s) = queue.pop_front() {
            let d = dist[s].unwrap_or(0);
            for a in 1..N_ACTIONS {
                let s2 = self.next_state(s, a);
                if dist[s2].is_none() {
                    dist[s2] = Some(d + 1);
                    queue.push_back(s2);
                }
            }
        }
        dist
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(name: &str, slip: f64) -> GridWorld {
        GridWorld::new(GridMap::builtin(name).unwrap(), slip).unwrap()
    }

    #[test]
    fn slip_is_validated() {
        let map = GridMap::builtin("open8").unwrap();
        for bad in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert!(GridWorld::new(map.clone(), bad).is_err());
        }
        assert!(GridWorld::new(map.clone(), 0.0).is_ok());
        assert!(GridWorld::new(map, 1.0).is_ok());
        assert!(WorldError::InvalidSlip(2.0).to_string().contains("got 2"));
    }

    #[test]
    fn moves_and_blocking() {
        let w = world("open8", 0.0);
        let s = w.map.state_at(3, 4).unwrap();
        assert_eq!(w.next_state(s, 0), s);
        assert_eq!(w.map.cells[w.next_state(s, 1)], (2, 4));
        assert_eq!(w.map.cells[w.next_state(s, 2)], (4, 4));
        assert_eq!(w.map.cells[w.next_state(s, 3)], (3, 3));
        assert_eq!(w.map.cells[w.next_state(s, 4)], (3, 5));
        // Border: moves off the grid are blocked.
        let corner = w.map.state_at(0, 0).unwrap();
        assert_eq!(w.next_state(corner, 1), corner);
        assert_eq!(w.next_state(corner, 3), corner);
        // Walls block.
        let f = world("fourrooms", 0.0);
        let s = f.map.state_at(1, 4).unwrap();
        assert_eq!(f.next_state(s, 4), s); // (1,5) is a wall
        assert_eq!(f.next_state(s, 1), s); // (0,4) is a wall
    }

    #[test]
    fn transition_with_slip() {
        let w = world("fourrooms", 0.2);
        // (1,1): up and left blocked, so stay/up/left all lead to (1,1).
        let s = w.map.state_at(1, 1).unwrap();
        let t = w.transition(s, 4);
        let right = w.map.state_at(1, 2).unwrap();
        let down = w.map.state_at(2, 1).unwrap();
        assert_eq!(t.len(), 3);
        let get = |x: usize| t.iter().find(|e| e.0 == x).map(|e| e.1).unwrap();
        assert!((get(s) - 0.12).abs() < 1e-15);
        assert!((get(right) - 0.84).abs() < 1e-15);
        assert!((get(down) - 0.04).abs() < 1e-15);
        assert!(t.windows(2).all(|p| p[0].0 < p[1].0));
        let m = w.model();
        for row in 0..m.n_states * m.n_actions {
            let sum: f64 = m.p[row * m.n_states..(row + 1) * m.n_states].iter().sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
        assert!((m.prob(s, 4, right) - 0.84).abs() < 1e-15);
        // No slip: a single entry.
        assert_eq!(world("fourrooms", 0.0).transition(s, 4), vec![(right, 1.0)]);
    }

    #[test]
    fn bfs_distances() {
        let w = world("fourrooms", 0.0);
        let g = w.map.state_at(1, 1).unwrap();
        let d = w.distances_to(&[g]);
        assert_eq!(d[g], Some(0));
        assert_eq!(d[w.map.state_at(9, 9).unwrap()], Some(16));
        assert_eq!(d[w.map.state_at(1, 9).unwrap()], Some(10));
        assert!(d.iter().all(Option::is_some));
        let two = w.distances_to(&[g, w.map.state_at(9, 9).unwrap()]);
        assert_eq!(two[w.map.state_at(8, 8).unwrap()], Some(2));
        assert!(w.distances_to(&[]).iter().all(Option::is_none));
    }
}
