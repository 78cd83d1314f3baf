//! What every chart shares: the embedded font, the chart size and palette, tick axes with
//! readable labels, the chart frame and legend, error bars, and rendering into a PNG file.

use super::{Interval, PlotError};
use plotters::backend::BitMapBackend;
use plotters::chart::{ChartBuilder, ChartContext, SeriesLabelPosition};
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::Shift;
use plotters::drawing::{DrawingArea, IntoDrawingArea};
use plotters::element::PathElement;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{
    register_font, Color, FontStyle, IntoFont, RGBColor, TextStyle, BLACK, WHITE,
};
use std::io;
use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

pub(super) const FONT: &str = "sans-serif";
pub(super) const CHART_SIZE: (u32, u32) = (900, 520);

/// Tableau 10, the series colours.
pub(super) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
pub(super) type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;
pub(super) type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<TickAxis, TickAxis>>;

pub(super) fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

pub(super) fn text(size: f64, color: &RGBColor, h: HPos, v: VPos) -> TextStyle<'static> {
    (FONT, size).into_font().color(color).pos(Pos::new(h, v))
}

/// Draws with `draw` on a white `size` canvas and writes it to `path` as an RGB PNG.
pub(super) fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    ensure_font()?;
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    let fail = |source: io::Error| PlotError::Write {
        path: path.to_path_buf(),
        source,
    };
    let encoding = |e: png::EncodingError| match e {
        png::EncodingError::IoError(e) => e,
        other => io::Error::other(other),
    };
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| fail(encoding(e)))?;
    writer
        .write_image_data(&rgb)
        .map_err(|e| fail(encoding(e)))?;
    writer.finish().map_err(|e| fail(encoding(e)))?;
    std::fs::write(path, bytes).map_err(fail)
}

/// A short decimal rendering of `v` for ticks spaced `step` apart.
pub(super) fn fmt_tick(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let step = step.abs();
    let decimals = (0..12)
        .find(|&d| {
            let scaled = step * 10f64.powi(d);
            (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
        })
        .unwrap_or(12) as usize;
    if v.abs() >= 1e5 || (v.abs() < 1e-3 && decimals > 5) {
        format!("{v:.1e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// `10` with the exponent `e` as Unicode superscript digits.
pub(super) fn pow10_label(e: i32) -> String {
    const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::from("10");
    if e < 0 {
        s.push('⁻');
    }
    for d in e.unsigned_abs().to_string().bytes() {
        s.push(SUP[(d - b'0') as usize]);
    }
    s
}

/// About `target` round tick positions covering `[lo, hi]`, and their spacing.
pub(super) fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).abs().max(f64::MIN_POSITIVE);
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    ((first..=last).map(|i| i as f64 * step).collect(), step)
}

/// One chart axis: its value range, labelled ticks and light grid lines.
pub(super) struct AxisSpec {
    pub(super) range: Range<f64>,
    pub(super) ticks: Vec<(f64, String)>,
    pub(super) light: Vec<f64>,
}

impl AxisSpec {
    /// A linear axis over `[lo, hi]` with round ticks.
    pub(super) fn linear(lo: f64, hi: f64) -> AxisSpec {
        let (ticks, step) = nice_ticks(lo, hi, 6);
        let light = nice_ticks(lo, hi, 12).0;
        AxisSpec {
            range: lo..hi,
            ticks: ticks.iter().map(|&t| (t, fmt_tick(t, step))).collect(),
            light,
        }
    }

    /// An axis over `log10` values `[lo, hi]`, widened to whole decades, labelled `10ⁿ`.
    pub(super) fn decades(lo: f64, hi: f64) -> AxisSpec {
        let (first, last) = (
            lo.floor() as i32,
            (hi.ceil() as i32).max(lo.floor() as i32 + 1),
        );
        let every = ((last - first) as usize).div_ceil(8).max(1);
        let ticks = (first..=last)
            .step_by(every)
            .map(|e| (e as f64, pow10_label(e)))
            .collect();
        let light = (first..last)
            .flat_map(|e| (2..10).map(move |m| e as f64 + (m as f64).log10()))
            .collect();
        AxisSpec {
            range: first as f64..last as f64,
            ticks,
            light,
        }
    }

    fn coord(&self) -> TickAxis {
        TickAxis {
            range: self.range.clone(),
            bold: self.ticks.iter().map(|t| t.0).collect(),
            light: self.light.clone(),
        }
    }

    pub(super) fn label(&self, v: f64) -> String {
        self.ticks
            .iter()
            .min_by(|a, b| (a.0 - v).abs().total_cmp(&(b.0 - v).abs()))
            .map(|t| t.1.clone())
            .unwrap_or_default()
    }
}

/// A linear `f64` coordinate whose grid lines are exactly the given positions.
pub(super) struct TickAxis {
    range: Range<f64>,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl Ranged for TickAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let span = self.range.end - self.range.start;
        let t = if span == 0.0 {
            0.5
        } else {
            (value - self.range.start) / span
        };
        (limit.0 as f64 + t * (limit.1 - limit.0) as f64).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.light.clone()
        } else {
            self.bold.clone()
        }
    }

    fn range(&self) -> Range<f64> {
        self.range.clone()
    }
}

/// A captioned chart over `x` × `y` with its mesh and axis descriptions drawn.
pub(super) fn chart<'a, 'b>(
    root: &'a Area<'b>,
    title: &str,
    (x, x_desc): (&AxisSpec, &str),
    (y, y_desc): (&AxisSpec, &str),
    x_mesh: bool,
) -> Result<Chart<'a, 'b>, PlotError> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(x.coord(), y.coord())?;
    let xf = |v: &f64| x.label(*v);
    let yf = |v: &f64| y.label(*v);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(205, 205, 205));
    if !x_mesh {
        mesh.disable_x_mesh();
    }
    mesh.draw()?;
    Ok(chart)
}

pub(super) fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .draw()?;
    Ok(())
}

/// The right-hand corner where a legend hides no curve end: the upper one unless some curve
/// runs through the upper half of the right 40% of the chart.
pub(super) fn legend_corner(
    points: impl Iterator<Item = (f64, f64)>,
    x: &Range<f64>,
    y: &Range<f64>,
) -> SeriesLabelPosition {
    let x_cut = x.start + 0.6 * (x.end - x.start);
    let y_mid = y.start + 0.5 * (y.end - y.start);
    if points.filter(|p| p.0 >= x_cut).any(|p| p.1 > y_mid) {
        SeriesLabelPosition::LowerRight
    } else {
        SeriesLabelPosition::UpperRight
    }
}

pub(super) fn error_bar(
    chart: &mut Chart<'_, '_>,
    x: f64,
    half_cap: f64,
    iv: &Interval,
) -> Result<(), PlotError> {
    let style = BLACK.stroke_width(1);
    chart.draw_series([
        PathElement::new(vec![(x, iv.low), (x, iv.high)], style),
        PathElement::new(vec![(x - half_cap, iv.low), (x + half_cap, iv.low)], style),
        PathElement::new(
            vec![(x - half_cap, iv.high), (x + half_cap, iv.high)],
            style,
        ),
    ])?;
    Ok(())
}
