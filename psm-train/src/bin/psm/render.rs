//! Text pictures on a grid map: a greedy policy as arrows, or the path of an episode, with the
//! task's goal and hazard cells marked.

use psm_train::eval::tasks::Task;
use psm_train::world::grid::ACTION_ARROWS;
use psm_train::world::maps::GridMap;

/// What the characters of [`policy`] mean.
pub const POLICY_LEGEND: &str = "· stay, ↑ ↓ ← → move, # wall, G goal, X hazard";

/// What the characters of [`path`] mean.
pub const PATH_LEGEND: &str =
    "S start, ↑ ↓ ← → the move made from a visited cell (· none), . not visited, # wall, G goal, X hazard";

/// The mark of a task cell: `G` for a positive reward, `X` for a negative one.
fn task_mark(task: &Task, s: usize) -> Option<char> {
    task.rewards
        .iter()
        .find(|&&(cell, _)| cell == s)
        .map(|&(_, r)| if r > 0.0 { 'G' } else { 'X' })
}

/// The greedy `actions` (one per state) as arrows on `map`, with the task's cells marked.
pub fn policy(map: &GridMap, actions: &[usize], task: &Task) -> String {
    map.render(|s| {
        task_mark(task, s).unwrap_or_else(|| {
            actions
                .get(s)
                .and_then(|&a| ACTION_ARROWS.get(a))
                .copied()
                .unwrap_or('?')
        })
    })
}

/// The direction of the move from state `from` to state `to` on `map` (`·` for none or a jump).
fn move_arrow(map: &GridMap, from: usize, to: usize) -> char {
    let ((r0, c0), (r1, c1)) = (map.cells[from], map.cells[to]);
    let action = match (r1 as isize - r0 as isize, c1 as isize - c0 as isize) {
        (-1, 0) => 1,
        (1, 0) => 2,
        (0, -1) => 3,
        (0, 1) => 4,
        _ => 0,
    };
    ACTION_ARROWS[action]
}

/// The visited states `path` (start first) on `map`: the start as `S`, every other visited
/// cell as the last move made from it, and the task's cells marked.
pub fn path(map: &GridMap, path: &[usize], task: &Task) -> String {
    let mut marks = vec!['.'; map.n_states()];
    for pair in path.windows(2) {
        marks[pair[0]] = move_arrow(map, pair[0], pair[1]);
    }
    if let Some(&last) = path.last() {
        if marks[last] == '.' {
            marks[last] = ACTION_ARROWS[0];
        }
    }
    map.render(|s| {
        task_mark(task, s).unwrap_or(if path.first() == Some(&s) {
            'S'
        } else {
            marks[s]
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use psm_train::eval::tasks::TaskKind;

    #[test]
    fn draws_arrows_marks_and_paths() {
        let map = GridMap::parse("t", "...\n.#.\n...").unwrap();
        let at = |r, c| map.state_at(r, c).unwrap();
        let task = Task {
            kind: TaskKind::GoalWithHazards,
            rewards: vec![(at(0, 2), 1.0), (at(2, 0), -1.0)],
        };
        let actions = [4, 4, 0, 1, 1, 0, 1, 3];
        assert_eq!(policy(&map, &actions, &task), "→→G\n↑#↑\nX↑←\n");
        let walk = [at(2, 2), at(1, 2), at(1, 2), at(0, 2)];
        assert_eq!(path(&map, &walk, &task), "..G\n.#↑\nX.S\n");
        let stuck = [at(2, 1), at(2, 2)];
        assert_eq!(path(&map, &stuck, &task), "..G\n.#.\nXS·\n");
    }
}
