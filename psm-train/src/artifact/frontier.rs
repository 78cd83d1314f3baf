//! Bytes against return: the measured settings of `docs/eval/frontier/` (one `psm eval` run per
//! `k` and encoding), their exact artifact sizes on a map, the frontier they form and the
//! setting `psm export --flash-budget` picks from it.

use super::export::{encoded_len, ExportError, RowEncoding};
use crate::eval::stats::Interval;
use crate::plot::frontier::{FrontierChart, FrontierPoint, FrontierSeries};
use crate::world::grid::N_ACTIONS;
use crate::world::maps::GridMap;
use serde_json::Value;
use std::fmt;
use std::path::Path;

/// The committed measurements (`docs/eval/frontier/*/results.json`), embedded at build time so
/// that an installed `psm` chooses without the repository: `(directory name, file text)`.
pub const EMBEDDED: [(&str, &str); 6] = [
    (
        "k8-f16",
        include_str!("../../../docs/eval/frontier/k8-f16/results.json"),
    ),
    (
        "k8-f32",
        include_str!("../../../docs/eval/frontier/k8-f32/results.json"),
    ),
    (
        "k16-f16",
        include_str!("../../../docs/eval/frontier/k16-f16/results.json"),
    ),
    (
        "k16-f32",
        include_str!("../../../docs/eval/frontier/k16-f32/results.json"),
    ),
    (
        "k32-f16",
        include_str!("../../../docs/eval/frontier/k32-f16/results.json"),
    ),
    (
        "k32-f32",
        include_str!("../../../docs/eval/frontier/k32-f32/results.json"),
    ),
];

/// One measured setting: PSM's normalized return at one `k` and encoding on one condition.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    /// Basis dimension.
    pub k: usize,
    /// How the rows' scales and offsets were stored.
    pub encoding: RowEncoding,
    /// The world the return was measured on.
    pub world: String,
    /// Evaluation seeds of the measurement.
    pub seeds: usize,
    /// PSM's normalized return, mean over seeds with its 95% interval.
    pub normalized_return: Interval,
}

/// Why the measurements could not be read.
#[derive(Debug)]
pub struct FrontierError(String);

impl fmt::Display for FrontierError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FrontierError {}

impl From<ExportError> for FrontierError {
    fn from(e: ExportError) -> Self {
        FrontierError(e.to_string())
    }
}

/// Reads one `psm eval` `results.json` of a single condition with PSM among its methods;
/// `source` names it in errors.
pub fn parse(json: &str, source: &str) -> Result<Measured, FrontierError> {
    let fail = |what: &str| FrontierError(format!("{source}: {what}"));
    let value: Value = serde_json::from_str(json).map_err(|e| fail(&e.to_string()))?;
    let config = &value["config"];
    let k = config["k"].as_u64().ok_or_else(|| fail("no config.k"))? as usize;
    let encoding: RowEncoding =
        serde_json::from_value(config["encoding"].clone()).map_err(|_| {
            fail("no config.encoding (a results.json from before psm eval recorded it)")
        })?;
    let seeds = config["seeds"]
        .as_array()
        .ok_or_else(|| fail("no config.seeds"))?
        .len();
    let conditions = value["order"]["conditions"]
        .as_array()
        .ok_or_else(|| fail("no order.conditions"))?;
    let [condition] = conditions.as_slice() else {
        return Err(fail("the frontier needs one condition per results.json"));
    };
    let key = condition
        .as_str()
        .ok_or_else(|| fail("a condition is not a string"))?;
    let world = value["conditions"][key]["world"]
        .as_str()
        .ok_or_else(|| fail("the condition names no world"))?
        .to_string();
    let normalized_return: Interval =
        serde_json::from_value(value["methods"]["psm"][key]["normalized_return"].clone())
            .map_err(|_| fail("no normalized return of psm"))?;
    Ok(Measured {
        k,
        encoding,
        world,
        seeds,
        normalized_return,
    })
}

/// The embedded measurements ([`EMBEDDED`]).
pub fn embedded() -> Result<Vec<Measured>, FrontierError> {
    EMBEDDED
        .iter()
        .map(|(name, json)| parse(json, &format!("docs/eval/frontier/{name}/results.json")))
        .collect()
}

/// The measurements of `dir`: every `results.json` in it or one directory below (as in
/// `docs/eval/frontier/`), in path order.
pub fn read_dir(dir: &Path) -> Result<Vec<Measured>, FrontierError> {
    let unreadable =
        |e: std::io::Error| FrontierError(format!("cannot read {}: {e}", dir.display()));
    let mut files = vec![dir.join("results.json")];
    for entry in std::fs::read_dir(dir).map_err(unreadable)? {
        files.push(entry.map_err(unreadable)?.path().join("results.json"));
    }
    files.retain(|f| f.is_file());
    files.sort();
    if files.is_empty() {
        return Err(FrontierError(format!(
            "{} holds no results.json (nor do its subdirectories)",
            dir.display()
        )));
    }
    files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f)
                .map_err(|e| FrontierError(format!("cannot read {}: {e}", f.display())))?;
            parse(&text, &f.display().to_string())
        })
        .collect()
}

/// A measured setting with the exact size of its artifact on some map.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    /// The measurement.
    pub measured: Measured,
    /// Bytes of the artifact [`super::export::export`] writes at this `k` and encoding.
    pub bytes: usize,
}

/// Every measured setting with its artifact size for `map` and `n_actions` actions.
pub fn sized(
    measured: &[Measured],
    map: &GridMap,
    n_actions: usize,
) -> Result<Vec<Setting>, FrontierError> {
    measured
        .iter()
        .map(|m| {
            Ok(Setting {
                bytes: encoded_len(map, n_actions, m.k, m.encoding)?,
                measured: m.clone(),
            })
        })
        .collect()
}

/// Indices of the frontier of `settings`, smallest first: each has a better measured return
/// than every setting of its size or smaller, so it is the best return for a budget from its
/// size up to the next one's. Of settings with the same return the smaller is on it.
pub fn frontier(settings: &[Setting]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..settings.len()).collect();
    let mean = |i: usize| settings[i].measured.normalized_return.mean;
    order.sort_by(|&a, &b| {
        settings[a]
            .bytes
            .cmp(&settings[b].bytes)
            .then(mean(b).total_cmp(&mean(a)))
    });
    let mut best = f64::NEG_INFINITY;
    order.retain(|&i| {
        let keep = mean(i) > best;
        best = best.max(mean(i));
        keep
    });
    order
}

/// The setting with the best measured return whose artifact fits in `budget` bytes (the
/// smaller on equal returns), or, when none fits, `Err` with the smallest setting.
pub fn choose(settings: &[Setting], budget: usize) -> Result<&Setting, Option<&Setting>> {
    let on = frontier(settings);
    on.iter()
        .rev()
        .map(|&i| &settings[i])
        .find(|s| s.bytes <= budget)
        .ok_or_else(|| on.first().map(|&i| &settings[i]))
}

/// The measurements sized on the world they were measured on (a built-in map, all the same).
pub fn sized_on_their_world(measured: &[Measured]) -> Result<Vec<Setting>, FrontierError> {
    let Some(first) = measured.first() else {
        return Err(FrontierError("no measured setting".into()));
    };
    if let Some(other) = measured.iter().find(|m| m.world != first.world) {
        return Err(FrontierError(format!(
            "the settings were measured on different worlds ({} and {})",
            first.world, other.world
        )));
    }
    let map = GridMap::builtin(&first.world).map_err(|e| FrontierError(e.to_string()))?;
    sized(measured, &map, N_ACTIONS)
}

/// The frontier figure of `settings`: one series per encoding with its points labelled by
/// `k`, and the frontier through them.
pub fn chart(settings: &[Setting]) -> FrontierChart {
    let mut series: Vec<FrontierSeries> = Vec::new();
    for encoding in RowEncoding::ALL {
        let points: Vec<FrontierPoint> = settings
            .iter()
            .filter(|s| s.measured.encoding == encoding)
            .map(|s| FrontierPoint {
                bytes: s.bytes as f64,
                label: format!("k = {}", s.measured.k),
                value: s.measured.normalized_return,
            })
            .collect();
        if !points.is_empty() {
            series.push(FrontierSeries {
                name: format!(
                    "{} scale and offset",
                    if encoding == RowEncoding::F16 {
                        "binary16"
                    } else {
                        "f32"
                    }
                ),
                points,
            });
        }
    }
    let seeds = settings.first().map_or(0, |s| s.measured.seeds);
    let world = settings.first().map_or("", |s| s.measured.world.as_str());
    FrontierChart {
        title: format!("{world}: normalized return against artifact size ({seeds} seeds, 95% CI)"),
        y_label: "normalized return".into(),
        series,
        frontier: frontier(settings)
            .into_iter()
            .map(|i| {
                (
                    settings[i].bytes as f64,
                    settings[i].measured.normalized_return.mean,
                )
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured(k: usize, encoding: RowEncoding, mean: f64) -> Measured {
        Measured {
            k,
            encoding,
            world: "fourrooms".into(),
            seeds: 5,
            normalized_return: Interval {
                mean,
                low: mean - 0.01,
                high: mean + 0.01,
            },
        }
    }

    fn setting(bytes: usize, k: usize, encoding: RowEncoding, mean: f64) -> Setting {
        Setting {
            measured: measured(k, encoding, mean),
            bytes,
        }
    }

    fn pick(settings: &[Setting], budget: usize) -> Result<(usize, RowEncoding), usize> {
        choose(settings, budget)
            .map(|s| (s.measured.k, s.measured.encoding))
            .map_err(|s| s.map_or(0, |s| s.bytes))
    }

    #[test]
    fn the_best_return_that_fits_is_chosen() {
        use RowEncoding::{F16, F32};
        let settings = [
            setting(300, 8, F16, 0.955),
            setting(400, 8, F32, 0.956),
            setting(500, 16, F16, 0.963),
            setting(600, 16, F32, 0.962),
            setting(900, 32, F16, 0.968),
        ];
        assert_eq!(pick(&settings, 300), Ok((8, F16)));
        assert_eq!(pick(&settings, 450), Ok((8, F32)));
        // 16/f32 fits 650 but returns less than 16/f16.
        assert_eq!(pick(&settings, 650), Ok((16, F16)));
        assert_eq!(pick(&settings, 10_000), Ok((32, F16)));
        assert_eq!(frontier(&settings), [0, 1, 2, 4]);
        // Nothing fits: the error is the smallest setting.
        assert_eq!(pick(&settings, 299), Err(300));
        assert_eq!(pick(&[], 1000), Err(0));
    }

    #[test]
    fn of_equal_returns_the_smaller_artifact_is_chosen() {
        use RowEncoding::{F16, F32};
        let settings = [
            setting(400, 8, F32, 0.96),
            setting(300, 8, F16, 0.96),
            setting(300, 16, F16, 0.95),
        ];
        assert_eq!(pick(&settings, 1000), Ok((8, F16)));
        assert_eq!(frontier(&settings), [1]);
    }

    #[test]
    fn sizes_are_those_of_the_map_being_exported() {
        let settings = [
            measured(8, RowEncoding::F16, 0.955),
            measured(32, RowEncoding::F32, 0.968),
        ];
        let fourrooms = GridMap::builtin("fourrooms").unwrap();
        let open8 = GridMap::builtin("open8").unwrap();
        let on = |map: &GridMap| -> Vec<usize> {
            sized(&settings, map, N_ACTIONS)
                .unwrap()
                .iter()
                .map(|s| s.bytes)
                .collect()
        };
        assert_eq!(on(&fourrooms), [279_978, 933_963]);
        let small = on(&open8);
        assert_eq!(
            small,
            [
                encoded_len(&open8, N_ACTIONS, 8, RowEncoding::F16).unwrap(),
                encoded_len(&open8, N_ACTIONS, 32, RowEncoding::F32).unwrap()
            ]
        );
        // open8 has 64 cells, fourrooms 68: (64/68)² of the rows.
        assert!(small[1] < 933_963 && small[1] > 800_000, "{small:?}");
        // A budget between fourrooms' two sizes buys k = 32 on open8.
        let sized = sized(&settings, &open8, N_ACTIONS).unwrap();
        assert_eq!(choose(&sized, 900_000).unwrap().measured.k, 32);
    }

    #[test]
    fn the_committed_measurements_parse() {
        let all = embedded().unwrap();
        assert_eq!(all.len(), 6);
        for m in &all {
            assert_eq!((m.world.as_str(), m.seeds), ("fourrooms", 5));
            assert!(m.normalized_return.low <= m.normalized_return.mean);
        }
        let ks: Vec<_> = all.iter().map(|m| (m.k, m.encoding.name())).collect();
        assert_eq!(
            ks,
            [
                (8, "f16"),
                (8, "f32"),
                (16, "f16"),
                (16, "f32"),
                (32, "f16"),
                (32, "f32")
            ]
        );
        let err = parse("{\"config\": {\"k\": 8}}", "x.json").unwrap_err();
        assert!(
            err.to_string().starts_with("x.json: no config.encoding"),
            "{err}"
        );
    }
}
