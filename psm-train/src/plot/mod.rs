//! PNG pictures: value heatmaps with greedy arrows, training loss curves, evaluation bars with
//! confidence intervals, the `k` ablation curve, quantization error histograms and the bytes
//! against return frontier.
//!
//! Every function takes plain data, draws with `plotters` into an RGB buffer and writes one PNG
//! with the `png` crate. Text uses DejaVu Sans compiled into the binary (the `dejavu` crate),
//! registered with `plotters`' `ab_glyph` renderer: no system font is looked up, so the pictures
//! are the same on every machine.
//!
//! One module per chart: [`heatmap`] (values and greedy arrows on a map), [`loss`] (training
//! loss curves), [`bars`] (evaluation bars with confidence intervals), [`k_ablation`] (the `k`
//! ablation curve), [`histogram`] (quantization errors) and [`frontier`] (artifact bytes
//! against return); [`common`] holds the drawing code
//! they share, and [`readme::readme_figures`] produces the README's figure set from real runs
//! of the pipeline. The error type is defined here; intervals are the evaluation's
//! [`Interval`].

pub mod bars;
pub mod common;
pub mod frontier;
pub mod heatmap;
pub mod histogram;
pub mod k_ablation;
pub mod loss;
pub mod readme;

pub use crate::eval::stats::Interval;
use plotters::drawing::DrawingAreaErrorKind;
use std::fmt;
use std::io;
use std::path::PathBuf;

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
    /// A pipeline stage that feeds [`readme::readme_figures`] failed.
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

#[cfg(test)]
mod tests {
    use super::*;
    use super::{
        bars::*, common::*, frontier::*, heatmap::*, histogram::*, k_ablation::*, loss::*,
        readme::*,
    };
    use crate::eval::demo::DemoConfig;
    use crate::eval::tasks::SuiteSize;
    use crate::world::grid::{GridWorld, N_ACTIONS};
    use crate::world::maps::GridMap;
    use faer::Mat;
    use plotters::style::RGBColor;
    use std::io;
    use std::path::{Path, PathBuf};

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

    /// Pixels of exactly `color`.
    fn count(rgb: &[u8], color: RGBColor) -> usize {
        rgb.chunks_exact(3)
            .filter(|p| (p[0], p[1], p[2]) == (color.0, color.1, color.2))
            .count()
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
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let (first, second) = (count(&rgb, PALETTE[0]), count(&rgb, PALETTE[1]));
        assert!(first > 200 && second > 200, "{first} {second}");
        // Without the second series its colour is gone.
        let one = LossCurves {
            series: data.series[..1].to_vec(),
            ..data.clone()
        };
        loss_curves(&path, &one).unwrap();
        let (_, _, rgb) = decode(&path);
        assert!(count(&rgb, PALETTE[0]) > 200);
        assert_eq!(count(&rgb, PALETTE[1]), 0);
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
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let (first, second) = (count(&rgb, PALETTE[0]), count(&rgb, PALETTE[1]));
        // Bars start at 0, so their areas follow the means (2.48 against 2.33 in all).
        assert!(second > 5000 && first > second, "{first} {second}");
        // Halving one mean of the second method takes about a sixth of its area away.
        let mut lower = data.clone();
        lower.methods[1].values[0] = iv(0.44, 0.03);
        eval_bars(&path, &lower).unwrap();
        let (_, _, rgb) = decode(&path);
        let shrunk = count(&rgb, PALETTE[1]) as f64 / second as f64;
        assert!((0.7..0.9).contains(&shrunk), "{shrunk}");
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
            curves: vec![curve("psm_device", 0.5), curve("psm_host", 0.86)],
        };
        let path = out("k_ablation.png");
        k_ablation(&path, &data).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let (first, second) = (count(&rgb, PALETTE[0]), count(&rgb, PALETTE[1]));
        assert!(first > 200 && second > 200, "{first} {second}");
        let one = KAblation {
            curves: data.curves[..1].to_vec(),
            ..data.clone()
        };
        k_ablation(&path, &one).unwrap();
        let (_, _, rgb) = decode(&path);
        assert_eq!(count(&rgb, PALETTE[1]), 0);
    }

    /// The leftmost column holding `color`, if any.
    fn leftmost(rgb: &[u8], width: u32, color: RGBColor) -> Option<u32> {
        rgb.chunks_exact(3)
            .enumerate()
            .filter(|(_, p)| (p[0], p[1], p[2]) == (color.0, color.1, color.2))
            .map(|(i, _)| i as u32 % width)
            .min()
    }

    #[test]
    fn frontier_writes_a_chart() {
        let series = |name: &str, extra: f64, means: [f64; 3]| FrontierSeries {
            name: name.into(),
            points: [(8, 12.0), (16, 20.0), (32, 36.0)]
                .iter()
                .zip(means)
                .map(|(&(k, row), mean)| FrontierPoint {
                    bytes: 23_000.0 * (row + extra),
                    label: format!("k = {k}"),
                    value: iv(mean, 0.003),
                })
                .collect(),
        };
        let f16 = series("f16", 0.0, [0.955, 0.963, 0.968]);
        let data = FrontierChart {
            title: "frontier".into(),
            y_label: "normalized return".into(),
            frontier: f16.points.iter().map(|p| (p.bytes, p.value.mean)).collect(),
            series: vec![f16, series("f32", 4.0, [0.9555, 0.9625, 0.9683])],
        };
        let path = out("frontier.png");
        frontier(&path, &data).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        let (first, second) = (count(&rgb, PALETTE[0]), count(&rgb, PALETTE[1]));
        assert!(first > 200 && second > 200, "{first} {second}");
        let stairs = count(&rgb, FRONTIER);
        assert!(stairs > 500, "{stairs}");
        // The staircase starts at the smallest setting: with the smallest one off the frontier
        // it starts further right, and without a frontier it is gone.
        let start = leftmost(&rgb, w, FRONTIER).unwrap();
        let later = FrontierChart {
            frontier: data.frontier[1..].to_vec(),
            ..data.clone()
        };
        frontier(&path, &later).unwrap();
        let (_, _, rgb) = decode(&path);
        let moved = leftmost(&rgb, w, FRONTIER).unwrap();
        assert!(moved > start + 50, "{start} {moved}");
        let none = FrontierChart {
            frontier: vec![],
            series: data.series[..1].to_vec(),
            ..data.clone()
        };
        frontier(&path, &none).unwrap();
        let (_, _, rgb) = decode(&path);
        assert_eq!(count(&rgb, FRONTIER), 0);
        assert_eq!(count(&rgb, PALETTE[1]), 0);
        assert!(count(&rgb, PALETTE[0]) > 200);
        let mut bad = data.clone();
        bad.series[1].points[0].bytes = f64::NAN;
        assert!(matches!(frontier(&path, &bad), Err(PlotError::Input(_))));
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
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), CHART_SIZE);
        // The bars, and the bound's line in the fourth colour.
        let (bars, bound) = (count(&rgb, PALETTE[0]), count(&rgb, PALETTE[3]));
        assert!(bars > 2000 && bound > 100, "{bars} {bound}");
        let linear = ErrorHistogram {
            log10: false,
            bound: None,
            ..data
        };
        error_histogram(&path, &linear).unwrap();
        let (_, _, rgb) = decode(&path);
        assert!(count(&rgb, PALETTE[0]) > 2000);
        assert_eq!(count(&rgb, PALETTE[3]), 0);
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
        // TD on random codes, whose loss curves make `loss.png` (`psm plot`'s test in
        // `tests/cli.rs` runs the default closed form, which has none).
        let mut demo = DemoConfig {
            codebook: crate::data::codebook::CodebookKind::Random,
            learner: crate::learn::training::Learner::Td,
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
        assert_eq!(set.losses.as_ref().map(|l| l.series.len()), Some(2));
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
