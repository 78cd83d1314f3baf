//! The device side on the host: `psm solve` (the core's solver and greedy policy) and `psm sim`
//! (the controller loop on the simulated plant).

use super::{artifact_world_map, decode, parse_slip, read_artifact, ConfigArg, Failure};
use crate::render;
use psm_core::{Artifact, SolverConfig};
use psm_train::eval::harness::{artifact_gamma, kind_name, status_name};
use psm_train::eval::scoring::{horizons, optimal_policy};
use psm_train::eval::task_spec;
use psm_train::eval::tasks::Task;
use psm_train::infer::device::{self, EpisodePlan};
use psm_train::world::grid::{GridWorld, ACTION_NAMES};
use psm_train::world::maps::GridMap;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

/// `psm solve`.
#[derive(clap::Args)]
pub struct SolveArgs {
    /// The artifact (a basis.psm written by `psm train` or `psm export`).
    artifact: PathBuf,
    /// The task, e.g. 'goal=3,4' (syntax below).
    #[arg(long, value_name = "SPEC")]
    task: String,
    /// A map file to check the artifact's world against (by default the artifact's own cell
    /// table is the map).
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// Print one JSON object (weights, actions, solver figures) instead of the text summary.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    config: ConfigArg,
}

/// `psm sim`.
#[derive(clap::Args)]
pub struct SimArgs {
    /// The artifact (a basis.psm written by `psm train` or `psm export`).
    artifact: PathBuf,
    /// The task, e.g. 'goal=3,4' (syntax below); it needs at least one goal.
    #[arg(long, value_name = "SPEC")]
    task: String,
    /// The start cell as ROW,COL (0-based, row 0 at the top).
    #[arg(long, value_name = "R,C", value_parser = parse_cell)]
    start: (usize, usize),
    /// Slip probability of the plant: an action is replaced by a uniformly random one.
    #[arg(long, default_value_t = 0.0, value_parser = parse_slip)]
    slip: f64,
    /// Episodes to run from the start cell (the path of the first is drawn).
    #[arg(long, value_name = "N", default_value_t = 1)]
    episodes: usize,
    /// Most ticks per episode [default: 4 × the optimal path length, at least the number of
    /// cells].
    #[arg(long, value_name = "N")]
    max_steps: Option<usize>,
    /// Seed of the plant's slip noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A map file to check the artifact's world against (by default the artifact's own cell
    /// table is the map).
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// Print one JSON object (every episode's path) instead of the text summary.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    config: ConfigArg,
}

/// `--start`: `ROW,COL`.
fn parse_cell(text: &str) -> Result<(usize, usize), String> {
    let parsed = text
        .split_once(',')
        .and_then(|(r, c)| Some((r.trim().parse().ok()?, c.trim().parse().ok()?)));
    parsed.ok_or_else(|| {
        format!("expected ROW,COL with nonnegative integers, e.g. 0,0; got '{text}'")
    })
}

/// The task of `--task` on `map`, its error naming the flag.
fn task_on(spec: &str, map: &GridMap) -> Result<Task, Failure> {
    task_spec::parse(spec, map).map_err(|e| format!("--task: {e}").into())
}

/// `(row, col)` of state `s` as JSON.
fn cell_json(map: &GridMap, s: usize) -> serde_json::Value {
    let (row, col) = map.cells[s];
    json!([row, col])
}

fn rewards_json(map: &GridMap, task: &Task) -> serde_json::Value {
    task.rewards
        .iter()
        .map(|&(s, r)| json!({"cell": cell_json(map, s), "state": s, "reward": r}))
        .collect()
}

fn world_line(artifact: &Artifact<'_>, map: &GridMap) -> String {
    format!(
        "{} ({} × {}, {} cells), k = {}",
        map.name,
        map.height,
        map.width,
        map.n_states(),
        artifact.k()
    )
}

/// Runs `psm solve`: one device solve, its figures and the greedy policy on the map.
pub fn solve(args: SolveArgs) -> Result<ExitCode, Failure> {
    let bytes = read_artifact(&args.artifact)?;
    let artifact = decode(&bytes, &args.artifact)?;
    let map = artifact_world_map(&artifact, args.map.as_deref())?;
    let task = task_on(&args.task, &map)?;
    let solved = device::solve(&artifact, &task.device_reward(), &SolverConfig::DEFAULT)
        .map_err(|e| format!("the device solver rejected the task: {e}"))?;
    let gap_bound = (solved.objective > 0.0)
        .then(|| ((solved.objective_bound - solved.objective) / solved.objective).max(0.0));
    let picture = render::policy(&map, &solved.actions, &task);
    if args.json {
        let report = json!({
            "artifact": args.artifact.display().to_string(),
            "env": map.name,
            "width": map.width,
            "height": map.height,
            "n_states": map.n_states(),
            "k": artifact.k(),
            "task": task_spec::format(&task, &map),
            "kind": kind_name(task.kind),
            "rewards": rewards_json(&map, &task),
            "passes": solved.passes,
            "status": status_name(solved.status),
            "objective": solved.objective,
            "objective_bound": solved.objective_bound,
            "relative_gap_bound": gap_bound,
            "max_violation": solved.max_violation,
            "w": solved.w,
            "actions": solved.actions.iter().map(|&a| ACTION_NAMES[a]).collect::<Vec<_>>(),
            "cells": (0..map.n_states()).map(|s| cell_json(&map, s)).collect::<Vec<_>>(),
            "policy": picture.lines().collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{}; task {} ({})",
        world_line(&artifact, &map),
        task_spec::format(&task, &map),
        kind_name(task.kind)
    );
    let bound = gap_bound.map_or("none (objective ≤ 0)".to_string(), |g| format!("{g:.2e}"));
    println!(
        "solver: {} after {} passes; objective cᵀw {:.4e}, certified bound {:.4e} \
         (relative gap ≤ {bound}), max violation {:.1e}",
        status_name(solved.status),
        solved.passes,
        solved.objective,
        solved.objective_bound,
        solved.max_violation
    );
    println!("greedy policy ({}):", render::POLICY_LEGEND);
    print!("{picture}");
    Ok(ExitCode::SUCCESS)
}

/// Runs `psm sim`: the controller loop from the start cell, its path and outcome.
pub fn sim(args: SimArgs) -> Result<ExitCode, Failure> {
    let bytes = read_artifact(&args.artifact)?;
    let artifact = decode(&bytes, &args.artifact)?;
    let map = artifact_world_map(&artifact, args.map.as_deref())?;
    let task = task_on(&args.task, &map)?;
    let goals = task.goals();
    if goals.is_empty() {
        return Err("--task has no goal cell, so no episode can reach one".into());
    }
    let (row, col) = args.start;
    let start = map.state_at(row, col).ok_or_else(|| {
        format!(
            "--start {row},{col} is not a free cell of the {} × {} map '{}'",
            map.height, map.width, map.name
        )
    })?;
    if args.episodes == 0 {
        return Err("--episodes must be at least 1".into());
    }
    let world = GridWorld::new(map, args.slip)?;
    let gamma = artifact_gamma(&artifact);
    let optimal = optimal_policy(&world.model(), &task, gamma);
    let optimal_steps = horizons(&world, &optimal, &task)[start] / 2;
    let max_steps = args
        .max_steps
        .unwrap_or((4 * optimal_steps).max(world.n_states()));
    let plan = EpisodePlan {
        start,
        max_steps,
        episodes: args.episodes,
        seed: args.seed,
    };
    let traces = device::trace(&artifact, &world, &task.device_reward(), &goals, &plan)
        .map_err(|e| format!("the device controller rejected the task: {e}"))?;
    let map = &world.map;
    let reached: Vec<_> = traces.episodes.iter().filter(|e| e.reached).collect();
    if args.json {
        let episodes: Vec<_> = traces
            .episodes
            .iter()
            .map(|e| {
                json!({
                    "reached": e.reached,
                    "steps": e.steps,
                    "path": e.path.iter().map(|&s| cell_json(map, s)).collect::<Vec<_>>(),
                })
            })
            .collect();
        let report = json!({
            "artifact": args.artifact.display().to_string(),
            "env": map.name,
            "slip": world.slip,
            "seed": args.seed,
            "task": task_spec::format(&task, map),
            "rewards": rewards_json(map, &task),
            "start": [row, col],
            "optimal_steps": optimal_steps,
            "max_steps": max_steps,
            "solve_ticks": traces.solve_ticks,
            "solve_passes": traces.solve_passes,
            "max_passes_per_tick": traces.max_passes_per_tick,
            "reached": reached.len(),
            "episodes": episodes,
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{}, slip {}; task {}; start ({row}, {col})",
        world_line(&artifact, map),
        world.slip,
        task_spec::format(&task, map)
    );
    println!(
        "solve: {} ticks of at most {} passes ({} passes) while the robot holds still; \
         at most {} passes in one tick",
        traces.solve_ticks,
        device::PASSES_PER_TICK,
        traces.solve_passes,
        traces.max_passes_per_tick
    );
    let first = &traces.episodes[0];
    println!("episode 1 ({}):", render::PATH_LEGEND);
    print!("{}", render::path(map, &first.path, &task));
    let outcome = if first.reached {
        format!("reached a goal in {} steps", first.steps)
    } else {
        format!("did not reach a goal within {max_steps} steps")
    };
    println!("episode 1 {outcome}; the optimal path takes {optimal_steps}");
    if traces.episodes.len() > 1 {
        let steps: usize = reached.iter().map(|e| e.steps).sum();
        let ratio = if reached.is_empty() || optimal_steps == 0 {
            "n/a".to_string()
        } else {
            format!(
                "{:.3}",
                steps as f64 / (reached.len() * optimal_steps) as f64
            )
        };
        println!(
            "{} episodes: {} reached a goal, mean steps / optimal over those {ratio}",
            traces.episodes.len(),
            reached.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
