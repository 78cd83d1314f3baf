//! Bytes against return: one series of measured settings per encoding (artifact kilobytes on
//! x, the metric with its 95% interval on y, each point labelled), and the frontier, the best
//! return a flash budget buys, as a staircase.

use super::common::*;
use super::{input, Interval, PlotError};
use plotters::element::{Circle, PathElement, Text};
use plotters::series::LineSeries;
use plotters::style::text_anchor::{HPos, VPos};
use plotters::style::{Color, BLACK};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Input of [`frontier`]: series of measured settings and the frontier through them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierChart {
    /// Caption of the chart.
    pub title: String,
    /// Label of the value axis.
    pub y_label: String,
    /// One series per encoding.
    pub series: Vec<FrontierSeries>,
    /// The frontier's settings as `(bytes, mean)`, smallest first, each better than the ones
    /// before it (drawn as the staircase of the best return for a budget).
    pub frontier: Vec<(f64, f64)>,
}

/// One encoding's measured settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierSeries {
    /// Legend entry.
    pub name: String,
    /// The settings, in any order.
    pub points: Vec<FrontierPoint>,
}

/// One measured setting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierPoint {
    /// Bytes of the artifact.
    pub bytes: f64,
    /// Text written next to the point (e.g. `k = 16`).
    pub label: String,
    /// The measured metric.
    pub value: Interval,
}

/// The staircase's colour (the series take the palette from its start).
pub(super) const FRONTIER: plotters::style::RGBColor = PALETTE[3];

/// Draws the series (points joined by a line, error bars, labels) on a kilobyte axis and the
/// frontier as a staircase that runs on to the right edge.
pub fn frontier(path: &Path, data: &FrontierChart) -> Result<(), PlotError> {
    for s in &data.series {
        if let Some(p) = s
            .points
            .iter()
            .find(|p| !(p.bytes.is_finite() && p.bytes > 0.0 && p.value.is_finite()))
        {
            return Err(input(format!(
                "series {} has an invalid point {}",
                s.name, p.label
            )));
        }
    }
    if data
        .frontier
        .iter()
        .any(|p| !(p.0.is_finite() && p.1.is_finite()))
    {
        return Err(input("the frontier has a non-finite point"));
    }
    let kb = |bytes: f64| bytes / 1000.0;
    let all = || data.series.iter().flat_map(|s| s.points.iter());
    if all().next().is_none() {
        return Err(input("no point to draw on the frontier chart"));
    }
    let xmin = all().map(|p| kb(p.bytes)).fold(f64::INFINITY, f64::min);
    let xmax = all().map(|p| kb(p.bytes)).fold(f64::NEG_INFINITY, f64::max);
    let lo = all()
        .map(|p| p.value.low.min(p.value.mean))
        .fold(f64::INFINITY, f64::min);
    let hi = all()
        .map(|p| p.value.high.max(p.value.mean))
        .fold(f64::NEG_INFINITY, f64::max);
    let xpad = ((xmax - xmin) * 0.08).max(1.0);
    let ypad = ((hi - lo) * 0.08).max(1e-3);
    let x = AxisSpec::linear((xmin - xpad).max(0.0), xmax + xpad);
    let y = AxisSpec::linear(lo - ypad, hi + 2.5 * ypad);
    let corner = legend_corner(
        all().map(|p| (kb(p.bytes), p.value.mean)),
        &x.range,
        &y.range,
    );
    let mut stairs = Vec::with_capacity(2 * data.frontier.len());
    for (i, &(bytes, mean)) in data.frontier.iter().enumerate() {
        if i > 0 {
            stairs.push((kb(bytes), data.frontier[i - 1].1));
        }
        stairs.push((kb(bytes), mean));
    }
    if let Some(&(_, last)) = data.frontier.last() {
        stairs.push((x.range.end, last));
    }
    render(path, CHART_SIZE, |root| {
        let mut chart = chart(
            root,
            &data.title,
            (&x, "artifact size (kB)"),
            (&y, &data.y_label),
            true,
        )?;
        if !stairs.is_empty() {
            chart
                .draw_series([PathElement::new(stairs.clone(), FRONTIER.stroke_width(2))])?
                .label("frontier: best return for a budget")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], FRONTIER.stroke_width(3))
                });
        }
        let half_cap = 0.006 * (x.range.end - x.range.start);
        for (i, s) in data.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let mut points: Vec<(f64, &FrontierPoint)> =
                s.points.iter().map(|p| (kb(p.bytes), p)).collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (px, p) in &points {
                error_bar(&mut chart, *px, half_cap, &p.value)?;
            }
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|(px, p)| (*px, p.value.mean)),
                    color.stroke_width(1),
                ))?
                .label(s.name.as_str())
                .legend(move |(x, y)| Circle::new((x + 11, y), 5, color.filled()));
            chart.draw_series(
                points
                    .iter()
                    .map(|(px, p)| Circle::new((*px, p.value.mean), 5, color.filled())),
            )?;
            chart.draw_series(points.iter().map(|(px, p)| {
                Text::new(
                    p.label.clone(),
                    (*px + half_cap, p.value.high.max(p.value.mean)),
                    text(13.0, &BLACK, HPos::Left, VPos::Bottom),
                )
            }))?;
        }
        legend(&mut chart, corner)
    })
}
