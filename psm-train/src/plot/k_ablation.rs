//! The `k` ablation curve: a metric against the basis dimension `k`, one line per method,
//! with 95% confidence intervals.

use super::common::*;
use super::{input, Interval, PlotError};
use plotters::element::{Circle, PathElement, Polygon};
use plotters::series::LineSeries;
use plotters::style::Color;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Input of [`k_ablation`]: a metric against the basis dimension `k`, one curve per method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KAblation {
    /// Caption of the chart.
    pub title: String,
    /// Label of the value axis.
    pub y_label: String,
    /// The curves.
    pub curves: Vec<KCurve>,
}

/// One method's metric at several `k`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KCurve {
    /// Legend entry.
    pub method: String,
    /// `(k, estimate)` points, in any order.
    pub points: Vec<(usize, Interval)>,
}

/// Draws a metric against `k` on a `log2` axis: per method the means joined by a line, with
/// the 95% intervals as a shaded band and error bars.
pub fn k_ablation(path: &Path, data: &KAblation) -> Result<(), PlotError> {
    let mut curves = Vec::with_capacity(data.curves.len());
    for c in &data.curves {
        if let Some(p) = c.points.iter().find(|p| p.0 == 0 || !p.1.is_finite()) {
            return Err(input(format!(
                "method {} has an invalid point at k = {}",
                c.method, p.0
            )));
        }
        let mut points: Vec<(f64, Interval)> = c
            .points
            .iter()
            .map(|&(k, v)| ((k as f64).log2(), v))
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        curves.push((c.method.as_str(), points));
    }
    let all = || curves.iter().flat_map(|c| c.1.iter());
    if all().next().is_none() {
        return Err(input("no point to draw in the k ablation"));
    }
    let kmin = all().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let kmax = all().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let lo = all()
        .map(|p| p.1.low.min(p.1.mean))
        .fold(f64::INFINITY, f64::min);
    let hi = all()
        .map(|p| p.1.high.max(p.1.mean))
        .fold(f64::NEG_INFINITY, f64::max);
    let pad = ((hi - lo) * 0.08).max(1e-3);
    let y = AxisSpec::linear(lo - pad, hi + 2.5 * pad);
    let mut ks: Vec<f64> = all().map(|p| p.0).collect();
    ks.sort_by(f64::total_cmp);
    ks.dedup();
    let x = AxisSpec {
        range: kmin - 0.4..kmax + 0.4,
        ticks: ks
            .iter()
            .map(|&e| (e, format!("{}", 2f64.powf(e).round())))
            .collect(),
        light: vec![],
    };
    let corner = legend_corner(all().map(|p| (p.0, p.1.mean)), &x.range, &y.range);
    render(path, CHART_SIZE, |root| {
        let mut chart = chart(
            root,
            &data.title,
            (&x, "k (log₂ scale)"),
            (&y, &data.y_label),
            true,
        )?;
        for (i, (name, points)) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            if points.len() > 1 {
                let band: Vec<(f64, f64)> = points
                    .iter()
                    .map(|p| (p.0, p.1.low))
                    .chain(points.iter().rev().map(|p| (p.0, p.1.high)))
                    .collect();
                chart.draw_series([Polygon::new(band, color.mix(0.18).filled())])?;
            }
            for p in points {
                error_bar(&mut chart, p.0, 0.04, &p.1)?;
            }
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.0, p.1.mean)),
                    color.stroke_width(2),
                ))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3))
                });
            chart.draw_series(
                points
                    .iter()
                    .map(|p| Circle::new((p.0, p.1.mean), 4, color.filled())),
            )?;
        }
        legend(&mut chart, corner)
    })
}
