//! The value heatmap: one value per cell of a map in viridis, walls, goal and hazard cells
//! marked, and the greedy action of every cell as an arrow.

use super::common::*;
use super::{input, PlotError};
use crate::world::grid::N_ACTIONS;
use crate::world::maps::GridMap;
use plotters::element::{Circle, PathElement, Polygon, Rectangle, Text};
use plotters::style::text_anchor::{HPos, VPos};
use plotters::style::{Color, RGBColor, ShapeStyle, BLACK, WHITE};
use std::path::Path;

/// Input of [`value_heatmap`]: one value and one greedy action per state of `map`.
#[derive(Clone, Copy, Debug)]
pub struct ValueMap<'a> {
    /// Caption above the map.
    pub title: &'a str,
    /// The layout; state `s` is the free cell `map.cells[s]`.
    pub map: &'a GridMap,
    /// One value per state.
    pub values: &'a [f64],
    /// One greedy action per state (ids as in `ACTION_NAMES`), or empty to draw no arrows.
    pub actions: &'a [usize],
    /// States outlined as goals.
    pub goals: &'a [usize],
    /// States outlined as hazards.
    pub hazards: &'a [usize],
}

pub(super) const WALL: RGBColor = RGBColor(45, 45, 45);
pub(super) const GRID_LINE: RGBColor = RGBColor(215, 215, 215);
pub(super) const GOAL: RGBColor = RGBColor(255, 90, 0);
pub(super) const HAZARD: RGBColor = RGBColor(230, 0, 230);
/// Viridis at nine evenly spaced points, interpolated linearly in between.
pub(super) const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (71, 44, 122),
    (59, 81, 139),
    (44, 113, 142),
    (33, 144, 141),
    (39, 173, 129),
    (92, 200, 99),
    (170, 220, 50),
    (253, 231, 37),
];

/// The viridis colour of `t` in `[0, 1]`.
pub(super) fn viridis(t: f64) -> RGBColor {
    let x = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let lerp = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

pub(super) fn luminance(c: &RGBColor) -> f64 {
    0.299 * c.0 as f64 + 0.587 * c.1 as f64 + 0.114 * c.2 as f64
}

/// Pixel layout of a heatmap: the grid's origin, the cell size and the canvas size.
#[derive(Clone, Copy, Debug)]
pub(super) struct GridLayout {
    pub(super) cell: i32,
    x0: i32,
    y0: i32,
    pub(super) width: u32,
    pub(super) height: u32,
}

impl GridLayout {
    pub(super) fn of(map: &GridMap) -> GridLayout {
        let cell = (560 / map.width.max(map.height).max(1) as i32).clamp(12, 64);
        let (x0, y0) = (24, 56);
        let grid_w = cell * map.width as i32;
        let grid_h = cell * map.height as i32;
        let width = (x0 + grid_w + 130).max(460) as u32;
        let height = (y0 + grid_h + 56) as u32;
        GridLayout {
            cell,
            x0,
            y0,
            width,
            height,
        }
    }

    /// Upper-left corner of the cell at `(row, col)`.
    pub(super) fn corner(&self, row: usize, col: usize) -> (i32, i32) {
        (
            self.x0 + col as i32 * self.cell,
            self.y0 + row as i32 * self.cell,
        )
    }

    /// Thickness of the goal and hazard frames.
    pub(super) fn frame(&self) -> i32 {
        (self.cell / 9).max(2)
    }
}

pub(super) fn check_states(what: &str, states: &[usize], n: usize) -> Result<(), PlotError> {
    match states.iter().find(|&&s| s >= n) {
        Some(s) => Err(input(format!("{what} state {s} is not below {n}"))),
        None => Ok(()),
    }
}

pub(super) fn frame(
    area: &Area<'_>,
    (x, y): (i32, i32),
    size: i32,
    t: i32,
    color: RGBColor,
) -> Result<(), PlotError> {
    let style = color.filled();
    for rect in [
        [(x, y), (x + size, y + t)],
        [(x, y + size - t), (x + size, y + size)],
        [(x, y), (x + t, y + size)],
        [(x + size - t, y), (x + size, y + size)],
    ] {
        area.draw(&Rectangle::new(rect, style))?;
    }
    Ok(())
}

pub(super) fn arrow(
    area: &Area<'_>,
    (cx, cy): (i32, i32),
    cell: i32,
    action: usize,
    color: RGBColor,
) -> Result<(), PlotError> {
    let style = ShapeStyle::from(&color).filled();
    let (dx, dy): (f64, f64) = match action {
        1 => (0.0, -1.0),
        2 => (0.0, 1.0),
        3 => (-1.0, 0.0),
        4 => (1.0, 0.0),
        _ => {
            area.draw(&Circle::new((cx, cy), (cell / 9).max(2), style))?;
            return Ok(());
        }
    };
    let c = cell as f64;
    let (half, head, shaft, wing) = (0.34 * c, 0.24 * c, (0.045 * c).max(1.0), 0.16 * c);
    let at = |along: f64, across: f64| {
        (
            (cx as f64 + dx * along - dy * across).round() as i32,
            (cy as f64 + dy * along + dx * across).round() as i32,
        )
    };
    let neck = half - head;
    area.draw(&Polygon::new(
        vec![
            at(-half, -shaft),
            at(neck, -shaft),
            at(neck, shaft),
            at(-half, shaft),
        ],
        style,
    ))?;
    area.draw(&Polygon::new(
        vec![at(half, 0.0), at(neck, -wing), at(neck, wing)],
        style,
    ))?;
    Ok(())
}

/// Draws the map with each free cell coloured by its value (viridis, colour bar on the right),
/// walls dark, goals and hazards framed, and the greedy action of every cell as an arrow
/// (a dot for "stay").
pub fn value_heatmap(path: &Path, data: &ValueMap<'_>) -> Result<(), PlotError> {
    let map = data.map;
    let ns = map.n_states();
    if data.values.len() != ns {
        return Err(input(format!(
            "{} values for the {ns} free cells of map {}",
            data.values.len(),
            map.name
        )));
    }
    if !data.actions.is_empty() && data.actions.len() != ns {
        return Err(input(format!(
            "{} actions for the {ns} free cells of map {}",
            data.actions.len(),
            map.name
        )));
    }
    if let Some(a) = data.actions.iter().find(|&&a| a >= N_ACTIONS) {
        return Err(input(format!("action {a} is not below {N_ACTIONS}")));
    }
    if data.values.iter().any(|v| !v.is_finite()) {
        return Err(input("a cell value is not finite"));
    }
    check_states("goal", data.goals, ns)?;
    check_states("hazard", data.hazards, ns)?;
    let layout = GridLayout::of(map);
    let lo = data.values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = data
        .values
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if ns == 0 {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5, lo + 0.5)
    } else {
        (lo, hi)
    };
    let color_of = |v: f64| viridis((v - lo) / (hi - lo));
    render(path, (layout.width, layout.height), |root| {
        let cell = layout.cell;
        root.draw(&Text::new(
            data.title.to_string(),
            (layout.x0, 16),
            text(20.0, &BLACK, HPos::Left, VPos::Top),
        ))?;
        let (gx1, gy1) = layout.corner(map.height, map.width);
        root.draw(&Rectangle::new(
            [(layout.x0, layout.y0), (gx1, gy1)],
            GRID_LINE.filled(),
        ))?;
        let mut state = 0;
        for r in 0..map.height {
            for c in 0..map.width {
                let (x, y) = layout.corner(r, c);
                if map.walls[r * map.width + c] {
                    root.draw(&Rectangle::new(
                        [(x, y), (x + cell, y + cell)],
                        WALL.filled(),
                    ))?;
                    continue;
                }
                let color = color_of(data.values[state]);
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell - 1, y + cell - 1)],
                    color.filled(),
                ))?;
                if let Some(&a) = data.actions.get(state) {
                    let ink = if luminance(&color) > 140.0 {
                        BLACK
                    } else {
                        WHITE
                    };
                    arrow(root, (x + cell / 2, y + cell / 2), cell, a, ink)?;
                }
                state += 1;
            }
        }
        for (states, color) in [(data.hazards, HAZARD), (data.goals, GOAL)] {
            for &s in states {
                let (r, c) = map.cells[s];
                frame(root, layout.corner(r, c), cell - 1, layout.frame(), color)?;
            }
        }
        // Colour bar.
        let bx = gx1 + 24;
        let bar_h = gy1 - layout.y0;
        for py in 0..bar_h {
            let t = 1.0 - py as f64 / (bar_h - 1).max(1) as f64;
            root.draw(&Rectangle::new(
                [(bx, layout.y0 + py), (bx + 18, layout.y0 + py + 1)],
                viridis(t).filled(),
            ))?;
        }
        let (ticks, step) = nice_ticks(lo, hi, 4);
        for t in ticks {
            let py = layout.y0 + ((hi - t) / (hi - lo) * (bar_h - 1) as f64).round() as i32;
            root.draw(&PathElement::new(vec![(bx + 18, py), (bx + 23, py)], BLACK))?;
            root.draw(&Text::new(
                fmt_tick(t, step),
                (bx + 27, py),
                text(13.0, &BLACK, HPos::Left, VPos::Center),
            ))?;
        }
        // Legend below the grid.
        let ly = gy1 + 18;
        let mut lx = layout.x0;
        for (name, color) in [("goal", GOAL), ("hazard", HAZARD), ("wall", WALL)] {
            if (name == "goal" && data.goals.is_empty())
                || (name == "hazard" && data.hazards.is_empty())
            {
                continue;
            }
            root.draw(&Rectangle::new(
                [(lx, ly), (lx + 16, ly + 16)],
                color.filled(),
            ))?;
            root.draw(&Text::new(
                name.to_string(),
                (lx + 22, ly + 8),
                text(14.0, &BLACK, HPos::Left, VPos::Center),
            ))?;
            lx += 90;
        }
        if !data.actions.is_empty() {
            root.draw(&Text::new(
                "arrows: greedy action (dot: stay)".to_string(),
                (lx, ly + 8),
                text(14.0, &BLACK, HPos::Left, VPos::Center),
            ))?;
        }
        Ok(())
    })
}
