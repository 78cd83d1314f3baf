//! PNG pictures: value heatmaps with greedy arrows, training loss curves, evaluation bars with
//! confidence intervals, the `k` ablation curve and quantization error histograms.
//!
//! Every function takes plain data, draws with `plotters` into an RGB buffer and writes one PNG
//! with the `png` crate. Text uses DejaVu Sans compiled into the binary (the `dejavu` crate),
//! registered with `plotters`' `ab_glyph` renderer: no system font is looked up, so the pictures
//! are the same on every machine. [`readme_figures`] produces the README's figure set from real
//! runs of the pipeline.

use crate::eval::demo::{self, DemoConfig, DemoReport, MethodScores};
use crate::eval::oracle::policy_evaluation;
use crate::eval::tasks::{generate, SuiteSize, TaskKind};
use crate::infer::device;
use crate::world::grid::{GridWorld, N_ACTIONS};
use crate::world::maps::GridMap;
use crate::world::model::Policy;
use faer::Mat;
use plotters::backend::BitMapBackend;
use plotters::chart::{ChartBuilder, ChartContext, SeriesLabelPosition};
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::Shift;
use plotters::drawing::{DrawingArea, DrawingAreaErrorKind, IntoDrawingArea};
use plotters::element::{Circle, PathElement, Polygon, Rectangle, Text};
use plotters::series::LineSeries;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{
    register_font, Color, FontStyle, IntoFont, RGBColor, ShapeStyle, TextStyle, BLACK, WHITE,
};
use psm_core::{Artifact, SolverConfig};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Why a picture could not be made.
#[derive(Debug)]
pub enum PlotError {
    /// The data cannot be drawn; the message names the input at fault.
    Input(String),
    /// The embedded font was rejected by the text renderer.
    Font,
    /// `plotters` failed while drawing.
    Draw(String),
    /// The PNG file could not be written.
    Write {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        source: io::Error,
    },
    /// A pipeline stage that feeds [`readme_figures`] failed.
    Pipeline(String),
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlotError::Input(what) => write!(f, "cannot plot: {what}"),
            PlotError::Font => write!(f, "the embedded DejaVu Sans font did not load"),
            PlotError::Draw(e) => write!(f, "drawing failed: {e}"),
            PlotError::Write { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
            PlotError::Pipeline(e) => write!(f, "producing the figure data failed: {e}"),
        }
    }
}

impl std::error::Error for PlotError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            PlotError::Write { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for PlotError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        PlotError::Draw(e.to_string())
    }
}

fn input(what: impl Into<String>) -> PlotError {
    PlotError::Input(what.into())
}

/// A mean with the bounds of its 95% confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The point estimate.
    pub mean: f64,
    /// Lower bound of the interval.
    pub low: f64,
    /// Upper bound of the interval.
    pub high: f64,
}

impl Interval {
    /// The sample mean with a Student-t 95% interval; a single sample gives a zero-width interval.
    pub fn from_samples(samples: &[f64]) -> Interval {
        let n = samples.len();
        if n == 0 {
            return Interval {
                mean: f64::NAN,
                low: f64::NAN,
                high: f64::NAN,
            };
        }
        let mean = samples.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Interval {
                mean,
                low: mean,
                high: mean,
            };
        }
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let half = t975(n - 1) * (var / n as f64).sqrt();
        Interval {
            mean,
            low: mean - half,
            high: mean + half,
        }
    }

    fn is_finite(&self) -> bool {
        self.mean.is_finite() && self.low.is_finite() && self.high.is_finite()
    }
}

/// The 97.5% quantile of Student's t distribution with `df` degrees of freedom.
fn t975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        31..=60 => 2.0,
        _ => 1.96,
    }
}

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

const FONT: &str = "sans-serif";
const CHART_SIZE: (u32, u32) = (900, 520);

/// Approximate height of the plot area of a [`CHART_SIZE`] chart, in pixels.
const PLOT_HEIGHT_PX: f64 = 420.0;

/// Approximate height of one legend entry, in pixels.
const LEGEND_ROW_PX: f64 = 20.0;

const WALL: RGBColor = RGBColor(45, 45, 45);
const GRID_LINE: RGBColor = RGBColor(215, 215, 215);
const GOAL: RGBColor = RGBColor(255, 90, 0);
const HAZARD: RGBColor = RGBColor(230, 0, 230);
/// Tableau 10, the series colours.
const PALETTE: [RGBColor; 10] = [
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
/// Viridis at nine evenly spaced points, interpolated linearly in between.
const VIRIDIS: [(u8, u8, u8); 9] = [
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

type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;
type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<TickAxis, TickAxis>>;

fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

fn text(size: f64, color: &RGBColor, h: HPos, v: VPos) -> TextStyle<'static> {
    (FONT, size).into_font().color(color).pos(Pos::new(h, v))
}

/// Draws with `draw` on a white `size` canvas and writes it to `path` as an RGB PNG.
fn render(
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

/// The viridis colour of `t` in `[0, 1]`.
fn viridis(t: f64) -> RGBColor {
    let x = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let lerp = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

fn luminance(c: &RGBColor) -> f64 {
    0.299 * c.0 as f64 + 0.587 * c.1 as f64 + 0.114 * c.2 as f64
}

/// A short decimal rendering of `v` for ticks spaced `step` apart.
fn fmt_tick(v: f64, step: f64) -> String {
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
fn pow10_label(e: i32) -> String {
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
fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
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
struct AxisSpec {
    range: Range<f64>,
    ticks: Vec<(f64, String)>,
    light: Vec<f64>,
}

impl AxisSpec {
    /// A linear axis over `[lo, hi]` with round ticks.
    fn linear(lo: f64, hi: f64) -> AxisSpec {
        let (ticks, step) = nice_ticks(lo, hi, 6);
        let light = nice_ticks(lo, hi, 12).0;
        AxisSpec {
            range: lo..hi,
            ticks: ticks.iter().map(|&t| (t, fmt_tick(t, step))).collect(),
            light,
        }
    }

    /// An axis over `log10` values `[lo, hi]`, widened to whole decades, labelled `10ⁿ`.
    fn decades(lo: f64, hi: f64) -> AxisSpec {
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

    fn label(&self, v: f64) -> String {
        self.ticks
            .iter()
            .min_by(|a, b| (a.0 - v).abs().total_cmp(&(b.0 - v).abs()))
            .map(|t| t.1.clone())
            .unwrap_or_default()
    }
}

/// A linear `f64` coordinate whose grid lines are exactly the given positions.
struct TickAxis {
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
fn chart<'a, 'b>(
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

fn legend<'a, 'b: 'a>(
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

/// Pixel layout of a heatmap: the grid's origin, the cell size and the canvas size.
#[derive(Clone, Copy, Debug)]
struct GridLayout {
    cell: i32,
    x0: i32,
    y0: i32,
    width: u32,
    height: u32,
}

impl GridLayout {
    fn of(map: &GridMap) -> GridLayout {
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
    fn corner(&self, row: usize, col: usize) -> (i32, i32) {
        (
            self.x0 + col as i32 * self.cell,
            self.y0 + row as i32 * self.cell,
        )
    }

    /// Thickness of the goal and hazard frames.
    fn frame(&self) -> i32 {
        (self.cell / 9).max(2)
    }
}

fn check_states(what: &str, states: &[usize], n: usize) -> Result<(), PlotError> {
    match states.iter().find(|&&s| s >= n) {
        Some(s) => Err(input(format!("{what} state {s} is not below {n}"))),
        None => Ok(()),
    }
}

fn frame(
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

fn arrow(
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

/// The right-hand corner where a legend hides no curve end: the upper one unless some curve
/// runs through the upper half of the right 40% of the chart.
fn legend_corner(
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

fn error_bar(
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

/// What [`readme_figures`] runs; the defaults make 12 pipeline runs (767 s on `fourrooms` on the
/// project's 2-core machine).
#[derive(Clone, Debug)]
pub struct FigureConfig {
    /// Settings of every run; its seed and `k` are replaced by those below.
    pub demo: DemoConfig,
    /// Seeds of the runs; the 95% intervals of the bars and the ablation are over these seeds.
    pub seeds: Vec<u64>,
    /// Basis dimensions of the `k` ablation (each in `device::SUPPORTED_K`); `demo.td.k` is
    /// always run, and the ablation figure is skipped when fewer than two dimensions remain.
    pub k_values: Vec<usize>,
}

impl Default for FigureConfig {
    fn default() -> Self {
        FigureConfig {
            demo: DemoConfig::default(),
            seeds: vec![0, 1, 2],
            k_values: vec![8, 16, 32, 64],
        }
    }
}

/// The data behind the README figures and the files written.
#[derive(Clone, Debug, Serialize)]
pub struct FigureSet {
    /// The PNG files, in the order value map, loss, evaluation, quantization error, ablation.
    pub files: Vec<PathBuf>,
    /// The training-loss curves (first seed, one per `k`).
    pub losses: LossCurves,
    /// The evaluation bars at `demo.td.k`.
    pub bars: EvalBars,
    /// The `k` ablation of the normalized return, if at least two dimensions were run.
    pub ablation: Option<KAblation>,
    /// Relative row errors of the int8 `φ` (first seed, `demo.td.k`).
    pub quantization: ErrorHistogram,
    /// The demo reports of every run.
    pub reports: Vec<DemoReport>,
}

const METHODS: [&str; 3] = ["psm_device", "psm_host", "uniform_sr_greedy"];
const METRICS: [&str; 5] = [
    "return",
    "success",
    "success (goal)",
    "success (weighted)",
    "success (hazards)",
];

fn method_scores(report: &DemoReport) -> [MethodScores; 3] {
    [report.psm_device, report.psm_host, report.uniform_sr_greedy]
}

fn metric_values(s: &MethodScores) -> [f64; 5] {
    [
        s.normalized_return,
        s.success_rate,
        s.goal.success_rate,
        s.weighted_goals.success_rate,
        s.goal_with_hazards.success_rate,
    ]
}

/// Trains and evaluates `world` for every seed and `k` of `config` and writes the README's
/// figures into `out_dir`: `value_map.png` (the device policy's exact value on a goal task),
/// `loss.png`, `eval.png`, `quant_error.png` and, with two or more `k`, `k_ablation.png`.
pub fn readme_figures(
    out_dir: &Path,
    world: &GridWorld,
    config: &FigureConfig,
    mut log: impl FnMut(&str),
) -> Result<FigureSet, PlotError> {
    if config.seeds.is_empty() {
        return Err(input("no seed to run"));
    }
    let main_k = config.demo.td.k;
    let mut ks: Vec<usize> = config.k_values.clone();
    ks.push(main_k);
    ks.sort_unstable();
    ks.dedup();
    if let Some(k) = ks.iter().find(|k| !device::SUPPORTED_K.contains(k)) {
        return Err(input(format!(
            "k = {k} is not one of the device solver's {:?}",
            device::SUPPORTED_K
        )));
    }
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::Write {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let pipeline = |e: Box<dyn std::error::Error>| PlotError::Pipeline(e.to_string());
    let (ns, na) = (world.n_states(), N_ACTIONS);
    let mut reports = Vec::new();
    let mut losses = Vec::new();
    let mut main_trained = None;
    for &k in &ks {
        for (si, &seed) in config.seeds.iter().enumerate() {
            let mut demo_config = config.demo.clone();
            demo_config.seed = seed;
            demo_config.td.k = k;
            log(&format!("run: {} k={k} seed {seed}", world.map.name));
            let trained = demo::train(world, &demo_config, &mut log).map_err(pipeline)?;
            let report =
                demo::evaluate(world, &trained, &demo_config, &mut log).map_err(pipeline)?;
            reports.push(report);
            if si == 0 {
                losses.push(LossSeries {
                    name: format!("k = {k}"),
                    points: trained.loss_curve.clone(),
                });
                if k == main_k {
                    main_trained = Some((trained, demo_config));
                }
            }
        }
    }
    let (trained, demo_config) =
        main_trained.ok_or_else(|| PlotError::Pipeline("the main run is missing".into()))?;
    let mut files = Vec::new();

    // Value map: the device policy on the first goal task, evaluated exactly on the true model.
    let artifact = Artifact::decode(&trained.artifact)
        .map_err(|e| PlotError::Pipeline(format!("artifact: {e}")))?;
    let tasks = generate(world, demo_config.suite, demo_config.seed);
    let task = tasks
        .iter()
        .find(|t| t.kind == TaskKind::Goal)
        .cloned()
        .or_else(|| {
            let one = SuiteSize {
                goals: 1,
                weighted: 0,
                hazards: 0,
            };
            generate(world, one, demo_config.seed).pop()
        })
        .ok_or_else(|| input("the map has no cell for a goal"))?;
    let solved = device::solve(&artifact, &task.device_reward(), &SolverConfig::DEFAULT)
        .map_err(|e| PlotError::Pipeline(format!("device solve: {e:?}")))?;
    let policy = Policy::deterministic(&solved.actions, na);
    let values = policy_evaluation(
        &world.model(),
        &policy,
        &task.dense(ns),
        trained.basis.gamma,
    );
    let goals = task.goals();
    let hazards: Vec<usize> = task
        .rewards
        .iter()
        .filter(|r| r.1 < 0.0)
        .map(|r| r.0)
        .collect();
    let title = format!(
        "{}: value of the device policy (k = {main_k}, int8), exact evaluation",
        world.map.name
    );
    let path = out_dir.join("value_map.png");
    value_heatmap(
        &path,
        &ValueMap {
            title: &title,
            map: &world.map,
            values: &values,
            actions: &solved.actions,
            goals: &goals,
            hazards: &hazards,
        },
    )?;
    files.push(path);

    let losses = LossCurves {
        title: format!(
            "{}: TD loss (seed {}, weighted minibatch loss)",
            world.map.name, config.seeds[0]
        ),
        series: losses,
    };
    let path = out_dir.join("loss.png");
    loss_curves(&path, &losses)?;
    files.push(path);

    // Bars at the main k, intervals over seeds.
    let at_k = |k: usize| reports.iter().filter(move |r| r.k == k);
    let interval = |k: usize, method: usize, metric: usize| {
        let samples: Vec<f64> = at_k(k)
            .map(|r| metric_values(&method_scores(r)[method])[metric])
            .collect();
        Interval::from_samples(&samples)
    };
    let seeds = match config.seeds.len() {
        1 => "1 seed".to_string(),
        n => format!("{n} seeds"),
    };
    // A suite without some task kind has no score for it: such metrics are left out.
    let suite = demo_config.suite;
    let per_kind = [1, 1, suite.goals, suite.weighted, suite.hazards];
    let shown: Vec<usize> = (0..METRICS.len())
        .filter(|&j| per_kind[j] > 0)
        .filter(|&j| (0..METHODS.len()).all(|mi| interval(main_k, mi, j).is_finite()))
        .collect();
    let bars = EvalBars {
        title: format!(
            "{}: {} tasks × {seeds}, k = {main_k} (95% CI over seeds)",
            world.map.name,
            demo_config.suite.goals + demo_config.suite.weighted + demo_config.suite.hazards
        ),
        y_label: "normalized return / success rate".into(),
        metrics: shown.iter().map(|&j| METRICS[j].to_string()).collect(),
        methods: METHODS
            .iter()
            .enumerate()
            .map(|(mi, name)| MethodBars {
                method: name.to_string(),
                values: shown.iter().map(|&j| interval(main_k, mi, j)).collect(),
            })
            .collect(),
    };
    let path = out_dir.join("eval.png");
    eval_bars(&path, &bars)?;
    files.push(path);

    let deq = crate::artifact::export::dequantize(&artifact);
    let quantization = ErrorHistogram {
        title: format!(
            "{}: int8 φ, max row error / max row entry (k = {main_k})",
            world.map.name
        ),
        x_label: "relative row error".into(),
        values: relative_row_errors(&trained.basis.phi, &deq.phi),
        bins: 40,
        log10: false,
        bound: Some(1.0 / 254.0),
    };
    let path = out_dir.join("quant_error.png");
    error_histogram(&path, &quantization)?;
    files.push(path);

    let ablation = (ks.len() >= 2).then(|| KAblation {
        title: format!(
            "{}: normalized return vs k ({seeds}, 95% CI over seeds)",
            world.map.name
        ),
        y_label: "normalized return".into(),
        curves: METHODS
            .iter()
            .enumerate()
            .map(|(mi, name)| KCurve {
                method: name.to_string(),
                points: ks.iter().map(|&k| (k, interval(k, mi, 0))).collect(),
            })
            .collect(),
    });
    if let Some(a) = &ablation {
        let path = out_dir.join("k_ablation.png");
        k_ablation(&path, a)?;
        files.push(path);
    }
    Ok(FigureSet {
        files,
        losses,
        bars,
        ablation,
        quantization,
        reports,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";

    fn out(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("psm-plot-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// Checks the signature and decodes the file: `(width, height, RGB bytes)`.
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            &bytes[..8],
            PNG_SIGNATURE,
            "{} is not a PNG",
            path.display()
        );
        let mut reader = png::Decoder::new(io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut rgb).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        rgb.truncate(info.buffer_size());
        (info.width, info.height, rgb)
    }

    fn pixel(rgb: &[u8], width: u32, (x, y): (i32, i32)) -> RGBColor {
        let i = (y as usize * width as usize + x as usize) * 3;
        RGBColor(rgb[i], rgb[i + 1], rgb[i + 2])
    }

    fn iv(mean: f64, half: f64) -> Interval {
        Interval {
            mean,
            low: mean - half,
            high: mean + half,
        }
    }

    #[test]
    fn heatmap_draws_walls_goals_and_has_the_layout_size() {
        let map = GridMap::builtin("fourrooms").unwrap();
        let ns = map.n_states();
        let values: Vec<f64> = (0..ns).map(|s| s as f64 / ns as f64).collect();
        let actions: Vec<usize> = (0..ns).map(|s| s % N_ACTIONS).collect();
        let (goal, hazard, floor) = (ns - 1, 3, 10);
        let path = out("heatmap.png");
        let data = ValueMap {
            title: "fourrooms test",
            map: &map,
            values: &values,
            actions: &actions,
            goals: &[goal],
            hazards: &[hazard],
        };
        value_heatmap(&path, &data).unwrap();
        let layout = GridLayout::of(&map);
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (layout.width, layout.height));
        // (0, 0) is a wall in fourrooms: its centre has the wall colour.
        assert!(map.walls[0]);
        let (x, y) = layout.corner(0, 0);
        let centre = (x + layout.cell / 2, y + layout.cell / 2);
        assert_eq!(pixel(&rgb, w, centre), WALL);
        // The same spot on the left edge, inside the frame of the goal and of a plain floor cell.
        let edge = |s: usize| {
            let (r, c) = map.cells[s];
            let (x, y) = layout.corner(r, c);
            pixel(&rgb, w, (x + layout.frame() / 2, y + layout.cell / 2))
        };
        assert_eq!(edge(goal), GOAL);
        assert_eq!(edge(hazard), HAZARD);
        assert_ne!(edge(floor), GOAL);
        assert_eq!(edge(floor), viridis(values[floor]));
    }

    #[test]
    fn heatmap_rejects_mismatched_inputs() {
        let map = GridMap::builtin("open8").unwrap();
        let values = vec![0.0; map.n_states() - 1];
        let data = ValueMap {
            title: "",
            map: &map,
            values: &values,
            actions: &[],
            goals: &[],
            hazards: &[],
        };
        let err = value_heatmap(&out("never.png"), &data).unwrap_err();
        assert!(matches!(err, PlotError::Input(_)), "{err}");
        let values = vec![0.0; map.n_states()];
        let data = ValueMap {
            values: &values,
            goals: &[map.n_states()],
            ..data
        };
        assert!(matches!(
            value_heatmap(&out("never.png"), &data),
            Err(PlotError::Input(_))
        ));
    }

    #[test]
    fn loss_curves_write_a_chart() {
        let decay = |rate: f64| {
            (0..200)
                .step_by(10)
                .map(|s| (s, (-rate * s as f64).exp()))
                .collect()
        };
        let data = LossCurves {
            title: "TD loss".into(),
            series: vec![
                LossSeries {
                    name: "k = 16".into(),
                    points: decay(0.03),
                },
                LossSeries {
                    name: "k = 32".into(),
                    points: decay(0.05),
                },
            ],
        };
        let path = out("loss.png");
        loss_curves(&path, &data).unwrap();
        let (w, h, _) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let empty = LossCurves {
            title: String::new(),
            series: vec![],
        };
        assert!(matches!(
            loss_curves(&path, &empty),
            Err(PlotError::Input(_))
        ));
    }

    #[test]
    fn eval_bars_write_a_chart() {
        let data = EvalBars {
            title: "eval".into(),
            y_label: "score".into(),
            metrics: vec!["return".into(), "success".into(), "hazards".into()],
            methods: vec![
                MethodBars {
                    method: "psm_device".into(),
                    values: vec![iv(0.9, 0.02), iv(0.92, 0.01), iv(0.66, 0.05)],
                },
                MethodBars {
                    method: "uniform_sr_greedy".into(),
                    values: vec![iv(0.88, 0.03), iv(0.9, 0.02), iv(0.55, 0.06)],
                },
            ],
        };
        let path = out("eval.png");
        eval_bars(&path, &data).unwrap();
        let (w, h, _) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let mut bad = data.clone();
        bad.methods[1].values.pop();
        assert!(matches!(eval_bars(&path, &bad), Err(PlotError::Input(_))));
    }

    #[test]
    fn k_ablation_writes_a_chart() {
        let curve = |name: &str, base: f64| KCurve {
            method: name.into(),
            points: [64, 8, 16, 32]
                .iter()
                .map(|&k| (k, iv(base + 0.01 * (k as f64).log2(), 0.02)))
                .collect(),
        };
        let data = KAblation {
            title: "k ablation".into(),
            y_label: "normalized return".into(),
            curves: vec![curve("psm_device", 0.85), curve("psm_host", 0.86)],
        };
        let path = out("k_ablation.png");
        k_ablation(&path, &data).unwrap();
        let (w, h, _) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
    }

    #[test]
    fn error_histogram_writes_a_chart() {
        let values: Vec<f64> = (0..500)
            .map(|i| {
                if i % 50 == 0 {
                    0.0
                } else {
                    1e-4 * (1.0 + (i % 37) as f64)
                }
            })
            .collect();
        let data = ErrorHistogram {
            title: "quantization".into(),
            x_label: "relative row error".into(),
            values,
            bins: 30,
            log10: true,
            bound: Some(1.0 / 254.0),
        };
        let path = out("hist.png");
        error_histogram(&path, &data).unwrap();
        let (w, h, _) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let linear = ErrorHistogram {
            log10: false,
            ..data
        };
        error_histogram(&path, &linear).unwrap();
    }

    #[test]
    fn unwritable_paths_are_reported() {
        let data = ErrorHistogram {
            title: String::new(),
            x_label: String::new(),
            values: vec![1.0, 2.0],
            bins: 2,
            log10: false,
            bound: None,
        };
        let path = out("missing-dir").join("x").join("hist.png");
        match error_histogram(&path, &data) {
            Err(PlotError::Write { path: p, .. }) => assert_eq!(p, path),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn intervals_use_student_t() {
        let i = Interval::from_samples(&[1.0, 2.0, 3.0]);
        assert_eq!(i.mean, 2.0);
        assert!((i.high - i.mean - 4.303 / 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(Interval::from_samples(&[0.5]), iv(0.5, 0.0));
        assert!(Interval::from_samples(&[]).mean.is_nan());
    }

    #[test]
    fn row_errors_are_relative_to_the_row_maximum() {
        let exact = Mat::from_fn(3, 2, |i, j| [[1.0, -2.0], [0.0, 0.0], [1e-8, 0.0]][i][j]);
        let approx = Mat::from_fn(3, 2, |i, j| [[1.0, -1.9], [0.0, 0.0], [0.0, 0.0]][i][j]);
        let e = relative_row_errors(&exact, &approx);
        assert_eq!(e.len(), 2);
        assert!((e[0] - 0.05).abs() < 1e-12);
        assert_eq!(e[1], 1.0);
    }

    #[test]
    fn readme_figures_run_the_pipeline_on_a_small_map() {
        let map = GridMap::parse("tiny", "...\n.#.\n...\n").unwrap();
        let world = GridWorld::new(map, 0.0).unwrap();
        let mut demo = DemoConfig {
            n_codes: 16,
            suite: SuiteSize {
                goals: 1,
                weighted: 0,
                hazards: 1,
            },
            ..DemoConfig::default()
        };
        demo.td.k = 8;
        demo.td.steps = 20;
        demo.td.batch_codes = 8;
        let config = FigureConfig {
            demo,
            seeds: vec![0],
            k_values: vec![16],
        };
        let dir = out("figures");
        let set = readme_figures(&dir, &world, &config, |_| {}).unwrap();
        let names: Vec<_> = set
            .files
            .iter()
            .map(|f| f.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "value_map.png",
                "loss.png",
                "eval.png",
                "quant_error.png",
                "k_ablation.png"
            ]
        );
        for f in &set.files {
            decode(f);
        }
        assert_eq!(set.reports.len(), 2);
        // No weighted task in the suite: that metric is left out of the bars.
        assert_eq!(set.bars.metrics.len(), 4);
        assert_eq!(set.losses.series.len(), 2);
        assert!(set
            .quantization
            .values
            .iter()
            .all(|&e| e <= 1.0 / 254.0 * 1.01));
        let ablation = set.ablation.unwrap();
        assert_eq!(ablation.curves[0].points.len(), 2);
    }

    #[test]
    fn tick_helpers() {
        assert_eq!(pow10_label(-3), "10⁻³");
        assert_eq!(pow10_label(12), "10¹²");
        let (ticks, step) = nice_ticks(0.0, 1.0, 5);
        assert_eq!(step, 0.2);
        assert_eq!(ticks.len(), 6);
        assert_eq!(fmt_tick(0.4, step), "0.4");
        assert_eq!(fmt_tick(0.75, 0.25), "0.75");
        assert_eq!(fmt_tick(0.5, 0.25), "0.50");
        assert_eq!(fmt_tick(150.0, 50.0), "150");
        let d = AxisSpec::decades(-6.3, -1.2);
        assert_eq!(d.range, -7.0..-1.0);
        assert_eq!(d.label(-4.0), "10⁻⁴");
    }
}
