//! Quantization error histograms: the relative error of every basis row after int8 export,
//! with an optional proven bound drawn as a line.

use super::common::*;
use super::{input, PlotError};
use faer::Mat;
use plotters::chart::SeriesLabelPosition;
use plotters::element::{PathElement, Rectangle};
use plotters::style::Color;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Input of [`error_histogram`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorHistogram {
    /// Caption of the chart.
    pub title: String,
    /// Label of the error axis.
    pub x_label: String,
    /// The errors; non-finite values are skipped.
    pub values: Vec<f64>,
    /// Number of equal-width bins.
    pub bins: usize,
    /// Bin `log10` of the values (zeros are then counted in the caption, not binned).
    pub log10: bool,
    /// A value drawn as a vertical line, e.g. a proven error bound.
    pub bound: Option<f64>,
}

/// Draws a histogram of error values, optionally of their `log10`, with an optional bound line.
pub fn error_histogram(path: &Path, data: &ErrorHistogram) -> Result<(), PlotError> {
    if data.bins == 0 {
        return Err(input("a histogram needs at least one bin"));
    }
    let finite: Vec<f64> = data
        .values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let (values, zeros): (Vec<f64>, usize) = if data.log10 {
        let positive: Vec<f64> = finite
            .iter()
            .filter(|v| **v > 0.0)
            .map(|v| v.log10())
            .collect();
        let zeros = finite.len() - positive.len();
        (positive, zeros)
    } else {
        (finite, 0)
    };
    if values.is_empty() {
        return Err(input(
            "no finite (and, for a log axis, positive) value to bin",
        ));
    }
    let bound = data
        .bound
        .filter(|b| b.is_finite() && (!data.log10 || *b > 0.0))
        .map(|b| if data.log10 { b.log10() } else { b });
    let mut min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let mut max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if let Some(b) = bound {
        min = min.min(b);
        max = max.max(b);
    }
    if max - min < 1e-12 {
        min -= 0.5;
        max += 0.5;
    }
    let x = if data.log10 {
        AxisSpec::decades(min, max)
    } else {
        let pad = 0.02 * (max - min);
        AxisSpec::linear(min - pad, max + pad)
    };
    let (x0, x1) = (x.range.start, x.range.end);
    let bin_w = (x1 - x0) / data.bins as f64;
    let mut counts = vec![0usize; data.bins];
    for v in &values {
        let i = (((v - x0) / bin_w) as usize).min(data.bins - 1);
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1) as f64;
    let y = AxisSpec::linear(0.0, top * 1.15);
    let title = if zeros > 0 {
        format!("{} ({zeros} exact zeros not shown)", data.title)
    } else {
        data.title.clone()
    };
    render(path, CHART_SIZE, |root| {
        let mut chart = chart(root, &title, (&x, &data.x_label), (&y, "count"), true)?;
        let color = PALETTE[0];
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|c| *c.1 > 0)
                    .map(|(i, &c)| {
                        let edge = |i: usize| x0 + i as f64 * bin_w;
                        Rectangle::new([(edge(i), 0.0), (edge(i + 1), c as f64)], color.filled())
                    }),
            )?
            .label(format!("{} values", values.len()))
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled()));
        if let Some(b) = bound {
            let red = PALETTE[3];
            chart
                .draw_series([PathElement::new(
                    vec![(b, 0.0), (b, top * 1.15)],
                    red.stroke_width(2),
                )])?
                .label(format!("bound {:.3e}", data.bound.unwrap_or(b)))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], red.stroke_width(3))
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    })
}

/// Per row, the largest absolute difference between `approx` and `exact` relative to the row's
/// largest `|exact|` entry; rows that are zero in `exact` are skipped.
pub fn relative_row_errors(exact: &Mat<f64>, approx: &Mat<f64>) -> Vec<f64> {
    assert_eq!(
        (exact.nrows(), exact.ncols()),
        (approx.nrows(), approx.ncols()),
        "matrix shapes differ"
    );
    (0..exact.nrows())
        .filter_map(|i| {
            let scale = (0..exact.ncols())
                .map(|j| exact[(i, j)].abs())
                .fold(0.0, f64::max);
            let err = (0..exact.ncols())
                .map(|j| (approx[(i, j)] - exact[(i, j)]).abs())
                .fold(0.0, f64::max);
            (scale > 0.0).then_some(err / scale)
        })
        .collect()
}
