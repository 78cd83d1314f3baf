//! Training loss curves: one or more loss series over training steps on a log scale.

use super::common::*;
use super::{input, PlotError};
use plotters::element::PathElement;
use plotters::series::LineSeries;
use plotters::style::Color;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Input of [`loss_curves`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossCurves {
    /// Caption of the chart.
    pub title: String,
    /// The curves, one colour each.
    pub series: Vec<LossSeries>,
}

/// One named training-loss curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossSeries {
    /// Legend entry.
    pub name: String,
    /// `(step, loss)` points; non-finite losses are skipped.
    pub points: Vec<(usize, f64)>,
}

/// Draws training-loss curves against the step, on a log axis when every loss is positive and
/// they span more than a factor of 10.
pub fn loss_curves(path: &Path, data: &LossCurves) -> Result<(), PlotError> {
    let series: Vec<(&str, Vec<(f64, f64)>)> = data
        .series
        .iter()
        .map(|s| {
            let points = s
                .points
                .iter()
                .filter(|p| p.1.is_finite())
                .map(|&(x, y)| (x as f64, y))
                .collect();
            (s.name.as_str(), points)
        })
        .collect();
    let all = || series.iter().flat_map(|s| s.1.iter());
    if all().next().is_none() {
        return Err(input("no finite loss point to draw"));
    }
    let (min, max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.1), b.max(p.1))
    });
    let max_step = all().map(|p| p.0).fold(0.0, f64::max).max(1.0);
    let log = min > 0.0 && max / min > 10.0;
    let y = if log {
        AxisSpec::decades(min.log10(), max.log10())
    } else {
        let pad = ((max - min) * 0.05).max(max.abs() * 0.05).max(1e-12);
        AxisSpec::linear(min.min(0.0).min(min - pad), max + pad)
    };
    let x = AxisSpec::linear(0.0, max_step);
    let shown = |l: f64| if log { l.log10() } else { l };
    let corner = legend_corner(all().map(|p| (p.0, shown(p.1))), &x.range, &y.range);
    render(path, CHART_SIZE, |root| {
        let mut chart = chart(root, &data.title, (&x, "step"), (&y, "loss"), true)?;
        for (i, (name, points)) in series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts = points.iter().map(|&(s, l)| (s, shown(l)));
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3))
                });
        }
        legend(&mut chart, corner)
    })
}
