//! Task specs on the command line: a sparse reward over map cells written as text, e.g.
//! `goal=3,4` or `goal=3,4:0.5;goal=7,1:1.0;hazard=2,2:-1`.

use crate::eval::tasks::{Task, TaskKind};
use crate::world::maps::GridMap;
use psm_core::{MAX_ABS_REWARD, MAX_SPARSE_REWARDS};
use std::fmt;

/// The spec syntax, as `--help` shows it.
pub const SYNTAX: &str = "\
Task SPEC: entries separated by ';', each KIND=ROW,COL or KIND=ROW,COL:REWARD, where ROW and COL
are 0-based (row 0 is the top line of the map) and name a free cell:
  goal=R,C[:REWARD]    a goal cell, reward > 0 (default 1)
  hazard=R,C[:REWARD]  a hazard cell, reward < 0 (default -1)
Every other cell has reward 0; a cell appears at most once. Examples:
  --task 'goal=3,4'
  --task 'goal=3,4:0.5;goal=7,1:1.0;hazard=2,2:-1'";

/// A spec token that does not parse or does not fit the map.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TaskSpecError {
    /// The offending token (the whole spec when it is empty).
    pub token: String,
    /// What is wrong with it.
    pub reason: String,
}

impl fmt::Display for TaskSpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "task spec token '{}': {}", self.token, self.reason)
    }
}

impl std::error::Error for TaskSpecError {}

/// Parses `spec` into a task on `map`: the `(cell, reward)` pairs in the order written, and its
/// kind (goal with hazards if any reward is negative, weighted goals if several are positive).
pub fn parse(spec: &str, map: &GridMap) -> Result<Task, TaskSpecError> {
    let mut rewards: Vec<(usize, f64)> = Vec::new();
    for token in spec.split(';').map(str::trim).filter(|t| !t.is_empty()) {
        let fail = |reason: String| TaskSpecError {
            token: token.to_string(),
            reason,
        };
        let (kind, rest) = token
            .split_once('=')
            .ok_or_else(|| fail("expected KIND=ROW,COL[:REWARD], e.g. goal=3,4".into()))?;
        let (goal, default) = match kind.trim() {
            "goal" => (true, 1.0),
            "hazard" => (false, -1.0),
            other => return Err(fail(format!("unknown kind '{other}' (use goal or hazard)"))),
        };
        let (cell, reward) = match rest.split_once(':') {
            Some((cell, reward)) => {
                let value: f64 = reward
                    .trim()
                    .parse()
                    .map_err(|_| fail(format!("reward '{}' is not a number", reward.trim())))?;
                (cell, value)
            }
            None => (rest, default),
        };
        let (row, col) = cell
            .split_once(',')
            .ok_or_else(|| fail(format!("cell '{cell}' is not ROW,COL")))?;
        let coordinate = |text: &str, what: &str| {
            text.trim().parse::<usize>().map_err(|_| {
                fail(format!(
                    "{what} '{}' is not a nonnegative integer",
                    text.trim()
                ))
            })
        };
        let (row, col) = (coordinate(row, "row")?, coordinate(col, "column")?);
        if !reward.is_finite() || reward.abs() > f64::from(MAX_ABS_REWARD) {
            return Err(fail(format!(
                "reward {reward} is not a finite number of magnitude at most {MAX_ABS_REWARD}"
            )));
        }
        if goal && reward <= 0.0 {
            return Err(fail(format!(
                "a goal's reward must be positive, got {reward}"
            )));
        }
        if !goal && reward >= 0.0 {
            return Err(fail(format!(
                "a hazard's reward must be negative, got {reward}"
            )));
        }
        if row >= map.height || col >= map.width {
            return Err(fail(format!(
                "cell ({row}, {col}) is outside the {} × {} map '{}' (rows 0..{}, columns 0..{})",
                map.height,
                map.width,
                map.name,
                map.height - 1,
                map.width - 1
            )));
        }
        let state = map.state_at(row, col).ok_or_else(|| {
            fail(format!(
                "cell ({row}, {col}) is a wall of map '{}'",
                map.name
            ))
        })?;
        if rewards.iter().any(|&(s, _)| s == state) {
            return Err(fail(format!("cell ({row}, {col}) appears twice")));
        }
        if rewards.len() == MAX_SPARSE_REWARDS {
            return Err(fail(format!(
                "a task has at most {MAX_SPARSE_REWARDS} entries"
            )));
        }
        rewards.push((state, reward));
    }
    if rewards.is_empty() {
        return Err(TaskSpecError {
            token: spec.to_string(),
            reason: "the spec is empty; write e.g. goal=3,4".into(),
        });
    }
    let goals = rewards.iter().filter(|r| r.1 > 0.0).count();
    let kind = if rewards.iter().any(|r| r.1 < 0.0) {
        TaskKind::GoalWithHazards
    } else if goals > 1 {
        TaskKind::WeightedGoals
    } else {
        TaskKind::Goal
    };
    Ok(Task { kind, rewards })
}

/// The spec of `task` on `map` (the inverse of [`parse`]), with every reward written out.
pub fn format(task: &Task, map: &GridMap) -> String {
    let entries: Vec<String> = task
        .rewards
        .iter()
        .map(|&(s, r)| {
            let (row, col) = map.cells[s];
            let kind = if r > 0.0 { "goal" } else { "hazard" };
            format!("{kind}={row},{col}:{r}")
        })
        .collect();
    entries.join(";")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::tasks::{generate, SuiteSize};
    use crate::world::GridWorld;

    fn fourrooms() -> GridMap {
        GridMap::builtin("fourrooms").unwrap()
    }

    #[test]
    fn parses_goals_and_hazards_with_defaults() {
        let map = fourrooms();
        let at = |r, c| map.state_at(r, c).unwrap();
        let t = parse("goal=3,4", &map).unwrap();
        assert_eq!((t.kind, t.rewards), (TaskKind::Goal, vec![(at(3, 4), 1.0)]));
        let t = parse(" goal=3,4:0.5; goal = 7,1:1.0 ;hazard=2,2:-1;", &map).unwrap();
        assert_eq!(t.kind, TaskKind::GoalWithHazards);
        assert_eq!(
            t.rewards,
            vec![(at(3, 4), 0.5), (at(7, 1), 1.0), (at(2, 2), -1.0)]
        );
        let t = parse("goal=1,1:2;goal=9,9:1e-1", &map).unwrap();
        assert_eq!(t.kind, TaskKind::WeightedGoals);
        assert_eq!(
            parse("hazard=1,1", &map).unwrap().rewards,
            vec![(at(1, 1), -1.0)]
        );
    }

    #[test]
    fn errors_name_the_token() {
        let map = fourrooms();
        let error = |spec: &str| parse(spec, &map).unwrap_err();
        for (spec, token, why) in [
            ("goal=3,4;goal=0,0", "goal=0,0", "wall"),
            ("goal=3,4;goal=11,1", "goal=11,1", "outside the 11 × 11 map"),
            ("goal=3;hazard=2,2", "goal=3", "not ROW,COL"),
            ("treasure=1,1", "treasure=1,1", "unknown kind 'treasure'"),
            ("goal=1,x", "goal=1,x", "column 'x'"),
            ("goal=-1,2", "goal=-1,2", "row '-1'"),
            ("goal=1,1:abc", "goal=1,1:abc", "reward 'abc'"),
            ("goal=1,1:-1", "goal=1,1:-1", "must be positive"),
            ("hazard=1,1:0.5", "hazard=1,1:0.5", "must be negative"),
            ("goal=1,1:1e9", "goal=1,1:1e9", "magnitude"),
            ("goal=1,1:nan", "goal=1,1:nan", "finite"),
            ("goal=1,1;hazard=1,1", "hazard=1,1", "twice"),
            ("goal 1,1", "goal 1,1", "expected KIND=ROW,COL"),
            (" ; ", " ; ", "empty"),
        ] {
            let e = error(spec);
            assert_eq!(e.token, token, "{spec}: {e}");
            assert!(e.reason.contains(why), "{spec}: {e}");
            assert!(e
                .to_string()
                .starts_with(&format!("task spec token '{token}': ")));
        }
    }

    #[test]
    fn format_is_the_inverse_of_parse() {
        let world = GridWorld::new(fourrooms(), 0.0).unwrap();
        let size = SuiteSize {
            goals: 3,
            weighted: 3,
            hazards: 3,
        };
        for task in generate(&world, size, 7) {
            let back = parse(&format(&task, &world.map), &world.map).unwrap();
            assert_eq!(back, task);
        }
    }
}
