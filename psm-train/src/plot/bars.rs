//! Evaluation bars: one group per metric, one bar per method, with 95% confidence intervals.

use super::common::*;
use super::{input, Interval, PlotError};
use plotters::chart::SeriesLabelPosition;
use plotters::element::{Rectangle, Text};
use plotters::style::text_anchor::{HPos, VPos};
use plotters::style::{Color, BLACK};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Input of [`eval_bars`]: methods × metrics, each an estimate with its interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalBars {
    /// Caption of the chart.
    pub title: String,
    /// Label of the value axis.
    pub y_label: String,
    /// Names of the metrics (groups along the x axis).
    pub metrics: Vec<String>,
    /// One bar per method in every group.
    pub methods: Vec<MethodBars>,
}

/// One method's estimates, in the order of [`EvalBars::metrics`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodBars {
    /// Legend entry.
    pub method: String,
    /// One interval per metric.
    pub values: Vec<Interval>,
}

/// Approximate height of the plot area of a [`CHART_SIZE`] chart, in pixels.
pub(super) const PLOT_HEIGHT_PX: f64 = 420.0;

/// Approximate height of one legend entry, in pixels.
pub(super) const LEGEND_ROW_PX: f64 = 20.0;

/// Draws grouped bars: one group per metric, one bar per method, each with its 95% interval as
/// an error bar and its mean printed above.
pub fn eval_bars(path: &Path, data: &EvalBars) -> Result<(), PlotError> {
    let (nm, nb) = (data.metrics.len(), data.methods.len());
    if nm == 0 || nb == 0 {
        return Err(input(
            "evaluation bars need at least one metric and one method",
        ));
    }
    for m in &data.methods {
        if m.values.len() != nm {
            return Err(input(format!(
                "method {} has {} values for {nm} metrics",
                m.method,
                m.values.len()
            )));
        }
        if m.values.iter().any(|v| !v.is_finite()) {
            return Err(input(format!("method {} has a non-finite value", m.method)));
        }
    }
    let values = || data.methods.iter().flat_map(|m| m.values.iter());
    let lo = values().map(|v| v.low.min(v.mean)).fold(0.0, f64::min);
    let hi = values().map(|v| v.high.max(v.mean)).fold(0.0, f64::max);
    let span = (hi - lo).max(1e-9);
    // Headroom above the tallest bar and its label for the legend in the upper right corner:
    // it takes about `LEGEND_ROW_PX` per method of the plot area's `PLOT_HEIGHT_PX`.
    let legend_share = ((nb as f64 + 1.0) * LEGEND_ROW_PX / PLOT_HEIGHT_PX).min(0.6);
    let top = hi + 0.08 * span;
    let y = AxisSpec::linear(lo, (top - legend_share * lo) / (1.0 - legend_share));
    let x = AxisSpec {
        range: 0.0..nm as f64,
        ticks: (0..nm)
            .map(|i| (i as f64 + 0.5, data.metrics[i].clone()))
            .collect(),
        light: vec![],
    };
    let width = 0.8 / nb as f64;
    render(path, CHART_SIZE, |root| {
        let mut chart = chart(root, &data.title, (&x, ""), (&y, &data.y_label), false)?;
        for (j, method) in data.methods.iter().enumerate() {
            let color = PALETTE[j % PALETTE.len()];
            let left = |i: usize| i as f64 + 0.1 + j as f64 * width;
            chart
                .draw_series(method.values.iter().enumerate().map(|(i, v)| {
                    Rectangle::new(
                        [
                            (left(i) + 0.05 * width, 0.0),
                            (left(i) + 0.95 * width, v.mean),
                        ],
                        color.filled(),
                    )
                }))?
                .label(method.method.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled())
                });
            for (i, v) in method.values.iter().enumerate() {
                let cx = left(i) + 0.5 * width;
                error_bar(&mut chart, cx, 0.2 * width, v)?;
                chart.draw_series([Text::new(
                    format!("{:.3}", v.mean),
                    (cx, v.high.max(v.mean) + 0.02 * span),
                    text(12.0, &BLACK, HPos::Center, VPos::Bottom),
                )])?;
            }
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}
