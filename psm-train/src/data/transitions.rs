//! Logged transitions of a continuous plant and the cells they are cut into (`psm train
//! --transitions FILE --cells SPEC.toml`, `psm collect --env pointmass --transitions FILE`).
//!
//! A transitions file holds one row per control tick: the observation, the action taken (an
//! integer `0..actions`) and the next observation. As CSV its first line names the columns,
//! the observation's (`x, y, …`), `action`, then the same names prefixed `next_`, in any order;
//! every other line is one row of numbers. As `.npy` it is a 2-D float64 array `[N, 2n + 1]`
//! whose columns are the spec's dimensions in the spec's order, `action`, then the next
//! observation in the same order.
//!
//! The cell spec ([`CellSpec`]) is a TOML file with `actions = N`, an optional `name` (the
//! environment name the artifact carries; default: the transitions file's stem) and one
//! `[[dimension]]` table per observation column: `column`, `min`, `max`, `bins` and optional
//! `wrap = true` (angles). Each dimension is cut into `bins` equal bins over `[min, max)`; a
//! value outside is clamped into the first or last bin, as the plants of `firmware-sim` do,
//! unless the dimension wraps, when it is taken modulo `max − min` first. The cells are the
//! cartesian product in the spec's order (the last dimension varies fastest), laid out as a
//! virtual grid whose rows are the first half of the dimensions and whose columns are the
//! rest; the artifact's cells are the grid positions the file visits, in row-major order, so a
//! cell the data never reaches is left out like a wall of a map.
//!
//! Every row is checked before anything is built: a bad file or spec is a
//! [`TransitionsError`] naming the file, the 1-based line (CSV and TOML) or row (`.npy`) and
//! the column.

use crate::data::dataset::{Dataset, DatasetSource, Transition};
use crate::data::npy::{self, NpyError};
use crate::world::continuous::layout_of;
use crate::world::maps::GridMap;
use firmware_sim::sim::plant::bins::Bins;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use toml::de::{DeTable, DeValue};

/// The column of the action in a transitions file.
pub const ACTION: &str = "action";

/// The prefix of the next observation's columns.
pub const NEXT: &str = "next_";

/// The most grid positions (the product of all `bins`) a spec may describe.
pub const MAX_GRID_CELLS: usize = 1 << 24;

/// Where in a file a problem is: a 1-based line of a text file or row of a `.npy` array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Place {
    /// A 1-based line of a CSV or TOML file.
    Line(usize),
    /// A 1-based row of a `.npy` array.
    Row(usize),
}

impl fmt::Display for Place {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Place::Line(n) => write!(f, "line {n}"),
            Place::Row(n) => write!(f, "row {n}"),
        }
    }
}

/// Why a transitions file or a cell spec was refused.
#[derive(Debug)]
pub enum TransitionsError {
    /// The file could not be read or written.
    Io {
        /// The file.
        file: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The cell spec is not valid TOML or not a valid spec.
    Spec {
        /// The spec file.
        file: PathBuf,
        /// The 1-based line at fault, when there is one.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// The transitions file is empty (a CSV file without even a header line).
    Empty {
        /// The file.
        file: PathBuf,
    },
    /// The transitions file has a header (or a `.npy` shape) but no row.
    NoRows {
        /// The file.
        file: PathBuf,
    },
    /// The file's extension is neither `.csv` nor `.npy`.
    UnknownFormat {
        /// The file.
        file: PathBuf,
    },
    /// A column the spec (or the format) requires is absent from the header.
    MissingColumn {
        /// The file.
        file: PathBuf,
        /// The header's line.
        line: usize,
        /// The column.
        column: String,
    },
    /// A header column is named twice, or is an observation the spec has no dimension for.
    BadColumn {
        /// The file.
        file: PathBuf,
        /// The header's line.
        line: usize,
        /// The column.
        column: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A row has another number of fields than the header.
    FieldCount {
        /// The file.
        file: PathBuf,
        /// Where the row is.
        at: Place,
        /// Fields found.
        found: usize,
        /// Fields of the header.
        expected: usize,
    },
    /// A field is not a finite number, or the action not an integer in range.
    BadValue {
        /// The file.
        file: PathBuf,
        /// Where the row is.
        at: Place,
        /// The column.
        column: String,
        /// What is wrong with the value.
        reason: String,
    },
    /// The `.npy` file cannot be decoded as float64 or has the wrong shape.
    Npy {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl fmt::Display for TransitionsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TransitionsError::Io { file, source } => write!(f, "{}: {source}", file.display()),
            TransitionsError::Spec {
                file,
                line: Some(line),
                message,
            } => write!(f, "cell spec {}, line {line}: {message}", file.display()),
            TransitionsError::Spec {
                file,
                line: None,
                message,
            } => write!(f, "cell spec {}: {message}", file.display()),
            TransitionsError::Empty { file } => {
                write!(
                    f,
                    "{}: the file is empty, without a header line",
                    file.display()
                )
            }
            TransitionsError::NoRows { file } => {
                write!(
                    f,
                    "{}: the file has no transitions, only a header",
                    file.display()
                )
            }
            TransitionsError::UnknownFormat { file } => write!(
                f,
                "{}: transitions are read from and written to .csv or .npy files",
                file.display()
            ),
            TransitionsError::MissingColumn { file, line, column } => write!(
                f,
                "{}, line {line}: the header has no column `{column}`",
                file.display()
            ),
            TransitionsError::BadColumn {
                file,
                line,
                column,
                reason,
            } => write!(
                f,
                "{}, line {line}, column `{column}`: {reason}",
                file.display()
            ),
            TransitionsError::FieldCount {
                file,
                at,
                found,
                expected,
            } => write!(
                f,
                "{}, {at}: {found} fields, but the header has {expected}",
                file.display()
            ),
            TransitionsError::BadValue {
                file,
                at,
                column,
                reason,
            } => write!(f, "{}, {at}, column `{column}`: {reason}", file.display()),
            TransitionsError::Npy { file, message } => write!(f, "{}: {message}", file.display()),
        }
    }
}

impl std::error::Error for TransitionsError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            TransitionsError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// One observation column of a cell spec and how it is cut into bins.
#[derive(Clone, Debug, PartialEq)]
pub struct Dimension {
    /// The column's name in the transitions file.
    pub column: String,
    /// Lower end of the first bin.
    pub min: f64,
    /// Upper end of the last bin.
    pub max: f64,
    /// Number of equal bins over `[min, max)`.
    pub bins: u16,
    /// Whether values are taken modulo `max − min` (an angle) rather than clamped.
    pub wrap: bool,
}

impl Dimension {
    /// The bin of `value`: clamped into `0..bins`, or first wrapped into `[min, max)`.
    pub fn bin(&self, value: f64) -> u16 {
        let bins = Bins::new(self.min, self.max, self.bins);
        if self.wrap {
            bins.index(self.min + (value - self.min).rem_euclid(self.max - self.min))
        } else {
            bins.index(value)
        }
    }
}

/// A cell spec: the plant's actions and the dimensions its observations are cut along.
#[derive(Clone, Debug, PartialEq)]
pub struct CellSpec {
    /// The file the spec was read from, which errors about it name.
    pub file: PathBuf,
    /// The environment name the artifact carries (`None`: the transitions file's stem).
    pub name: Option<String>,
    /// Number of actions; a row's action is an integer in `0..actions`.
    pub actions: usize,
    /// The dimensions, in the order of the cell product.
    pub dimensions: Vec<Dimension>,
}

/// The 1-based line of byte offset `at` in `text`.
pub fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Parses a TOML document, or says why not: the 1-based line (when known) and one sentence.
pub fn parse_toml(text: &str) -> Result<toml::Spanned<DeTable<'_>>, (Option<usize>, String)> {
    DeTable::parse(text).map_err(|e| {
        (
            e.span().map(|s| line_of(text, s.start)),
            format!("not valid TOML: {}", e.message().trim_end()),
        )
    })
}

/// A TOML number (integer or float) as `f64`.
fn number(value: &DeValue<'_>) -> Option<f64> {
    match value {
        DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
            .ok()
            .map(|n| n as f64),
        DeValue::Float(x) => x.as_str().replace('_', "").parse().ok(),
        _ => None,
    }
}

/// A TOML integer as `i128`.
fn integer(value: &DeValue<'_>) -> Option<i128> {
    match value {
        DeValue::Integer(i) => i128::from_str_radix(i.as_str(), i.radix()).ok(),
        _ => None,
    }
}

impl CellSpec {
    /// Reads and validates a cell spec file (format in the module docs).
    pub fn load(path: &Path) -> Result<CellSpec, TransitionsError> {
        let text = std::fs::read_to_string(path).map_err(|source| TransitionsError::Io {
            file: path.to_path_buf(),
            source,
        })?;
        CellSpec::parse(path, &text)
    }

    /// Parses and validates the text of a cell spec; errors name `path`.
    pub fn parse(path: &Path, text: &str) -> Result<CellSpec, TransitionsError> {
        let error = |line: Option<usize>, message: String| TransitionsError::Spec {
            file: path.to_path_buf(),
            line,
            message,
        };
        let table = parse_toml(text).map_err(|(line, message)| error(line, message))?;
        let (mut name, mut actions, mut dimensions) = (None, None, Vec::new());
        for (key, value) in table.get_ref().iter() {
            let line = Some(line_of(text, key.span().start));
            match (key.get_ref().as_ref(), value.get_ref()) {
                ("name", DeValue::String(s)) if !s.is_empty() => name = Some(s.to_string()),
                ("name", _) => return Err(error(line, "`name` must be a non-empty string".into())),
                ("actions", v) => match integer(v) {
                    Some(n @ 1..=255) => actions = Some(n as usize),
                    _ => {
                        return Err(error(
                            line,
                            "`actions` must be an integer from 1 to 255".into(),
                        ))
                    }
                },
                ("dimension", DeValue::Array(tables)) => {
                    for table in tables.iter() {
                        let at = line_of(text, table.span().start);
                        let Some(table) = table.get_ref().as_table() else {
                            return Err(error(
                                Some(at),
                                "write each dimension as a [[dimension]] table".into(),
                            ));
                        };
                        let dimension = Self::dimension(path, text, at, table)?;
                        if dimensions.iter().any(|d: &Dimension| d.column == dimension.column) {
                            return Err(error(
                                Some(at),
                                format!("a second [[dimension]] for column `{}`", dimension.column),
                            ));
                        }
                        dimensions.push(dimension);
                    }
                }
                ("dimension", _) => {
                    return Err(error(
                        line,
                        "write each dimension as a [[dimension]] table".into(),
                    ))
                }
                (other, _) => {
                    return Err(error(
                        line,
                        format!(
                            "unknown key `{other}`; a spec has `name`, `actions` and [[dimension]] tables"
                        ),
                    ))
                }
            }
        }
        let Some(actions) = actions else {
            return Err(error(None, "the spec has no `actions = N`".into()));
        };
        if dimensions.is_empty() {
            return Err(error(None, "the spec has no [[dimension]] table".into()));
        }
        let spec = CellSpec {
            file: path.to_path_buf(),
            name,
            actions,
            dimensions,
        };
        let (rows, cols) = spec.grid();
        if spec.n_grid_cells() > MAX_GRID_CELLS
            || rows > usize::from(u16::MAX)
            || cols > usize::from(u16::MAX)
        {
            return Err(error(
                None,
                format!(
                    "the bins make a grid of {rows} × {cols} positions; at most {MAX_GRID_CELLS} \
                     and 65535 along each side"
                ),
            ));
        }
        Ok(spec)
    }

    /// One `[[dimension]]` table, which starts on line `at` of `text`.
    fn dimension(
        path: &Path,
        text: &str,
        at: usize,
        table: &DeTable<'_>,
    ) -> Result<Dimension, TransitionsError> {
        let error = |line: usize, message: String| TransitionsError::Spec {
            file: path.to_path_buf(),
            line: Some(line),
            message,
        };
        let (mut column, mut min, mut max, mut bins, mut wrap) = (None, None, None, None, false);
        for (key, value) in table.iter() {
            let line = line_of(text, key.span().start);
            let value = value.get_ref();
            let key = key.get_ref().as_ref();
            let bad = |what: &str| error(line, format!("`{key}` must be {what}"));
            match key {
                "column" => {
                    let name = value.as_str().unwrap_or_default();
                    if name.is_empty() || name == ACTION || name.starts_with(NEXT) {
                        return Err(bad("a column name other than `action`, not starting with `next_`"));
                    }
                    column = Some(name.to_string());
                }
                "min" => min = Some(number(value).filter(|x| x.is_finite()).ok_or_else(|| bad("a finite number"))?),
                "max" => max = Some(number(value).filter(|x| x.is_finite()).ok_or_else(|| bad("a finite number"))?),
                "bins" => match integer(value) {
                    Some(n @ 1..=65535) => bins = Some(n as u16),
                    _ => return Err(bad("an integer from 1 to 65535")),
                },
                "wrap" => wrap = value.as_bool().ok_or_else(|| bad("true or false"))?,
                other => {
                    return Err(error(
                        line,
                        format!(
                            "unknown key `{other}`; a dimension has `column`, `min`, `max`, `bins` and `wrap`"
                        ),
                    ))
                }
            }
        }
        let missing = |key: &str| error(at, format!("this [[dimension]] has no `{key}`"));
        let column = column.ok_or_else(|| missing("column"))?;
        let (min, max) = (
            min.ok_or_else(|| missing("min"))?,
            max.ok_or_else(|| missing("max"))?,
        );
        let bins = bins.ok_or_else(|| missing("bins"))?;
        if min >= max {
            return Err(error(
                at,
                format!("dimension `{column}`: min {min} is not below max {max}"),
            ));
        }
        Ok(Dimension {
            column,
            min,
            max,
            bins,
            wrap,
        })
    }

    /// Grid positions: the product of all `bins`.
    pub fn n_grid_cells(&self) -> usize {
        self.dimensions
            .iter()
            .map(|d| usize::from(d.bins))
            .product()
    }

    /// `(rows, columns)` of the virtual grid: the first half of the dimensions (rounded down)
    /// make the rows, the others the columns.
    pub fn grid(&self) -> (usize, usize) {
        let split = self.dimensions.len() / 2;
        let size = |dims: &[Dimension]| dims.iter().map(|d| usize::from(d.bins)).product();
        (
            size(&self.dimensions[..split]),
            size(&self.dimensions[split..]),
        )
    }

    /// The row-major grid position of an observation given in the spec's order.
    pub fn grid_cell(&self, observation: &[f64]) -> usize {
        self.dimensions
            .iter()
            .zip(observation)
            .fold(0, |k, (d, &x)| {
                k * usize::from(d.bins) + usize::from(d.bin(x))
            })
    }
}

/// One logged tick: the observation, the action and the next observation, each observation in
/// the order of the file's (or the spec's) columns.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The observation before the tick.
    pub observation: Vec<f64>,
    /// The action taken.
    pub action: u8,
    /// The observation after the tick.
    pub next: Vec<f64>,
}

/// Which format a transitions file is, from its extension.
enum Format {
    Csv,
    Npy,
}

fn format_of(path: &Path) -> Result<Format, TransitionsError> {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("csv") => Ok(Format::Csv),
        Some(e) if e.eq_ignore_ascii_case("npy") => Ok(Format::Npy),
        _ => Err(TransitionsError::UnknownFormat {
            file: path.to_path_buf(),
        }),
    }
}

/// Checks that `path` names a `.csv` or `.npy` file, before anything is written to it.
pub fn check_format(path: &Path) -> Result<(), TransitionsError> {
    format_of(path).map(|_| ())
}

/// Writes `rows` whose observations have the columns `columns` to `path`, as CSV or `.npy` by
/// its extension; CSV values are written in Rust's shortest round-trip form, which reads back
/// bit for bit.
pub fn write(path: &Path, columns: &[&str], rows: &[Row]) -> Result<(), TransitionsError> {
    let io = |source| TransitionsError::Io {
        file: path.to_path_buf(),
        source,
    };
    match format_of(path)? {
        Format::Csv => {
            let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
            let next: Vec<String> = columns.iter().map(|c| format!("{NEXT}{c}")).collect();
            writeln!(out, "{},{ACTION},{}", columns.join(","), next.join(",")).map_err(io)?;
            for row in rows {
                let field = |x: &f64| format!("{x:?}");
                let obs: Vec<String> = row.observation.iter().map(field).collect();
                let next: Vec<String> = row.next.iter().map(field).collect();
                writeln!(out, "{},{},{}", obs.join(","), row.action, next.join(",")).map_err(io)?;
            }
            out.flush().map_err(io)
        }
        Format::Npy => {
            let data: Vec<f64> = rows
                .iter()
                .flat_map(|r| {
                    r.observation
                        .iter()
                        .copied()
                        .chain([f64::from(r.action)])
                        .chain(r.next.iter().copied())
                })
                .collect();
            npy::write(path, &[rows.len(), 2 * columns.len() + 1], &data).map_err(io)
        }
    }
}

/// Reads the rows of a transitions file, with observations in the order of `spec`'s dimensions,
/// checking every column and value (see [`TransitionsError`]).
pub fn read(path: &Path, spec: &CellSpec) -> Result<Vec<Row>, TransitionsError> {
    let format = format_of(path)?;
    let bytes = std::fs::read(path).map_err(|source| TransitionsError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    match format {
        Format::Csv => read_csv(path, &String::from_utf8_lossy(&bytes), spec),
        Format::Npy => read_npy(path, &bytes, spec),
    }
}

/// The action in `value`, or why it is not one of `actions`.
fn action_of(value: f64, actions: usize) -> Result<u8, String> {
    if value.fract() != 0.0 || !value.is_finite() {
        return Err(format!(
            "the action {value} is not an integer in 0..{actions}"
        ));
    }
    if value < 0.0 || value >= actions as f64 {
        return Err(format!(
            "the action {value} is out of range: the spec has {actions} actions (0..{actions})"
        ));
    }
    Ok(value as u8)
}

fn read_csv(path: &Path, text: &str, spec: &CellSpec) -> Result<Vec<Row>, TransitionsError> {
    let file = || path.to_path_buf();
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((header_line, header)) = lines.next() else {
        return Err(TransitionsError::Empty { file: file() });
    };
    let names: Vec<&str> = header
        .split(',')
        .map(|f| {
            let f = f.trim();
            f.strip_prefix('"')
                .and_then(|f| f.strip_suffix('"'))
                .unwrap_or(f)
        })
        .collect();
    let bad_column = |column: &str, reason: String| TransitionsError::BadColumn {
        file: file(),
        line: header_line,
        column: column.to_string(),
        reason,
    };
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            return Err(bad_column(
                name,
                "the header names this column twice".into(),
            ));
        }
        let observation = name.strip_prefix(NEXT).unwrap_or(name);
        if *name != ACTION && !spec.dimensions.iter().any(|d| d.column == observation) {
            return Err(bad_column(
                name,
                format!(
                    "cell spec {} has no [[dimension]] with column = \"{observation}\" \
                     (the header must name the spec's columns, `action` and the `next_` columns)",
                    spec.file.display()
                ),
            ));
        }
    }
    let position = |column: &str| {
        names
            .iter()
            .position(|n| *n == column)
            .ok_or_else(|| TransitionsError::MissingColumn {
                file: file(),
                line: header_line,
                column: column.to_string(),
            })
    };
    let action_at = position(ACTION)?;
    let mut observation_at = Vec::new();
    let mut next_at = Vec::new();
    for d in &spec.dimensions {
        observation_at.push(position(&d.column)?);
        next_at.push(position(&format!("{NEXT}{}", d.column))?);
    }
    let mut rows = Vec::new();
    for (line, text) in lines {
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(TransitionsError::FieldCount {
                file: file(),
                at: Place::Line(line),
                found: fields.len(),
                expected: names.len(),
            });
        }
        let bad = |at: usize, reason: String| TransitionsError::BadValue {
            file: file(),
            at: Place::Line(line),
            column: names[at].to_string(),
            reason,
        };
        let value = |at: usize| -> Result<f64, TransitionsError> {
            let x: f64 = fields[at]
                .parse()
                .map_err(|_| bad(at, format!("`{}` is not a number", fields[at])))?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(bad(at, format!("{x} is not a finite number")))
            }
        };
        let values = |at: &[usize]| at.iter().map(|&i| value(i)).collect::<Result<Vec<_>, _>>();
        let observation = values(&observation_at)?;
        let action = fields[action_at]
            .parse::<i64>()
            .map_err(|_| {
                bad(
                    action_at,
                    format!("`{}` is not an integer action", fields[action_at]),
                )
            })
            .and_then(|a| action_of(a as f64, spec.actions).map_err(|m| bad(action_at, m)))?;
        let next = values(&next_at)?;
        rows.push(Row {
            observation,
            action,
            next,
        });
    }
    if rows.is_empty() {
        return Err(TransitionsError::NoRows { file: file() });
    }
    Ok(rows)
}

fn read_npy(path: &Path, bytes: &[u8], spec: &CellSpec) -> Result<Vec<Row>, TransitionsError> {
    let npy_error = |message: String| TransitionsError::Npy {
        file: path.to_path_buf(),
        message,
    };
    let (shape, data) = npy::decode::<f64>(bytes).map_err(|e: NpyError| {
        npy_error(format!("not a float64 .npy array of transitions: {e}"))
    })?;
    let n = spec.dimensions.len();
    let width = 2 * n + 1;
    if shape.len() != 2 || shape[1] != width {
        return Err(npy_error(format!(
            "the array has shape {shape:?}, but the spec's {n} dimensions need [N, {width}] \
             (observation, action, next observation)"
        )));
    }
    if shape[0] == 0 {
        return Err(TransitionsError::NoRows {
            file: path.to_path_buf(),
        });
    }
    let column = |j: usize| match j {
        _ if j < n => spec.dimensions[j].column.clone(),
        _ if j == n => ACTION.to_string(),
        _ => format!("{NEXT}{}", spec.dimensions[j - n - 1].column),
    };
    let mut rows = Vec::with_capacity(shape[0]);
    for (r, row) in data.chunks_exact(width).enumerate() {
        let bad = |j: usize, reason: String| TransitionsError::BadValue {
            file: path.to_path_buf(),
            at: Place::Row(r + 1),
            column: column(j),
            reason,
        };
        if let Some(j) = row.iter().position(|x| !x.is_finite()) {
            return Err(bad(j, format!("{} is not a finite number", row[j])));
        }
        let action = action_of(row[n], spec.actions).map_err(|m| bad(n, m))?;
        rows.push(Row {
            observation: row[..n].to_vec(),
            action,
            next: row[n + 1..].to_vec(),
        });
    }
    Ok(rows)
}

/// The cell-level dataset of `rows` (weight 1 each, in file order) and the map of the cells
/// they visit, for the environment `name`.
pub fn to_dataset(rows: &[Row], spec: &CellSpec, name: &str, file: &Path) -> (Dataset, GridMap) {
    let (grid_rows, grid_cols) = spec.grid();
    let mut visited = vec![false; grid_rows * grid_cols];
    let cells: Vec<(usize, usize)> = rows
        .iter()
        .map(|r| (spec.grid_cell(&r.observation), spec.grid_cell(&r.next)))
        .collect();
    for &(k, k2) in &cells {
        visited[k] = true;
        visited[k2] = true;
    }
    let map = layout_of(name, grid_rows, grid_cols, |r, c| {
        visited[r * grid_cols + c]
    });
    let mut index = vec![0u32; visited.len()];
    for (s, &(r, c)) in map.cells.iter().enumerate() {
        index[r * grid_cols + c] = s as u32;
    }
    let transitions = rows
        .iter()
        .zip(&cells)
        .map(|(row, &(k, k2))| Transition {
            s: index[k],
            a: row.action,
            s_next: index[k2],
            weight: 1.0,
        })
        .collect();
    let dataset = Dataset {
        env: name.to_string(),
        n_states: map.n_states(),
        n_actions: spec.actions,
        source: DatasetSource::Logged {
            file: file.display().to_string(),
        },
        transitions,
    };
    (dataset, map)
}

/// Reads the spec and the transitions file and returns the cell-level dataset and its map
/// (see [`to_dataset`]); the environment is the spec's `name` or the file's stem.
pub fn import(file: &Path, spec_file: &Path) -> Result<(Dataset, GridMap), TransitionsError> {
    let spec = CellSpec::load(spec_file)?;
    let rows = read(file, &spec)?;
    let name = spec.name.clone().unwrap_or_else(|| {
        file.file_stem().map_or_else(
            || "logged".to_string(),
            |s| s.to_string_lossy().into_owned(),
        )
    });
    Ok(to_dataset(&rows, &spec, &name, file))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SPEC: &str = "\
name = \"plant\"
actions = 3

[[dimension]]
column = \"y\"
min = 0
max = 2
bins = 2

[[dimension]]
column = \"angle\"
min = -4.0
max = 4.0
bins = 4
wrap = true
";

    fn spec() -> CellSpec {
        CellSpec::parse(Path::new("spec.toml"), SPEC).unwrap()
    }

    /// The spec error of `text`: its line and message.
    fn spec_error(text: &str) -> (Option<usize>, String) {
        match CellSpec::parse(Path::new("s.toml"), text).unwrap_err() {
            TransitionsError::Spec { line, message, .. } => (line, message),
            e => panic!("not a spec error: {e}"),
        }
    }

    fn csv(text: &str) -> Result<Vec<Row>, TransitionsError> {
        read_csv(Path::new("rows.csv"), text, &spec())
    }

    /// The place and column of a bad value in `text`.
    fn bad_value(text: &str) -> (Place, String, String) {
        match csv(text).unwrap_err() {
            TransitionsError::BadValue {
                at, column, reason, ..
            } => (at, column, reason),
            e => panic!("not a bad value: {e}"),
        }
    }

    const HEADER: &str = "y,angle,action,next_y,next_angle\n";

    #[test]
    fn a_spec_parses_into_its_grid() {
        let s = spec();
        assert_eq!(s.name.as_deref(), Some("plant"));
        assert_eq!(s.actions, 3);
        assert_eq!(s.dimensions.len(), 2);
        assert!(s.dimensions[1].wrap && !s.dimensions[0].wrap);
        assert_eq!((s.grid(), s.n_grid_cells()), ((2, 4), 8));
        assert_eq!(s.grid_cell(&[1.5, -3.0]), 4);
        // Clamped below and above; wrapped by the span 8.
        assert_eq!(s.grid_cell(&[-7.0, 3.5]), 3);
        assert_eq!(s.grid_cell(&[9.0, 3.5 + 8.0]), 7);
        assert_eq!(s.grid_cell(&[9.0, 3.5 - 16.0]), 7);
        assert_eq!(s.dimensions[1].bin(4.0), 0);
    }

    #[test]
    fn bad_specs_name_their_line() {
        let dim = |body: &str| format!("actions = 2\n\n[[dimension]]\n{body}");
        let cases = [
            (dim("column = \"x\"\nmin = 0\nmax = 1\n"), Some(3), "no `bins`"),
            (dim("column = \"x\"\nmin = 1\nmax = 1\nbins = 2\n"), Some(3), "not below max"),
            (dim("column = \"x\"\nmin = 0\nmax = 1\nbins = 0\n"), Some(7), "`bins` must be"),
            (dim("column = \"x\"\nmin = nan\nmax = 1\nbins = 2\n"), Some(5), "`min` must be a finite"),
            (dim("column = \"x\"\nmin = 0\nmax = 1\nbins = 2\nwarp = true\n"), Some(8), "unknown key `warp`"),
            (dim("column = \"action\"\nmin = 0\nmax = 1\nbins = 2\n"), Some(4), "`column` must be"),
            (dim("column = \"next_x\"\nmin = 0\nmax = 1\nbins = 2\n"), Some(4), "`column` must be"),
            (
                dim("column = \"x\"\nmin = 0\nmax = 1\nbins = 2\n\n[[dimension]]\ncolumn = \"x\"\nmin = 0\nmax = 1\nbins = 2\n"),
                Some(9),
                "a second [[dimension]] for column `x`",
            ),
            ("actions = 0\n".to_string(), Some(1), "`actions` must be"),
            ("actions = 2\nbins = 3\n".to_string(), Some(2), "unknown key `bins`"),
            ("actions = 2\n[[dimension]\n".to_string(), Some(2), "not valid TOML"),
            ("actions = 2\n".to_string(), None, "no [[dimension]]"),
            (
                "[[dimension]]\ncolumn = \"x\"\nmin = 0\nmax = 1\nbins = 2\n".to_string(),
                None,
                "no `actions",
            ),
            (
                dim("column = \"x\"\nmin = 0\nmax = 1\nbins = 65535\n[[dimension]]\ncolumn = \"y\"\nmin = 0\nmax = 1\nbins = 65535\n"),
                None,
                "grid of 65535 × 65535",
            ),
        ];
        for (text, line, needle) in cases {
            let (at, message) = spec_error(&text);
            assert_eq!(at, line, "{text}: {message}");
            assert!(message.contains(needle), "{text}: {message} lacks {needle}");
        }
    }

    #[test]
    fn csv_rows_read_in_the_spec_order_whatever_the_column_order() {
        let text = "action, next_angle ,angle,y,next_y\n\n2,0.5,-1e-3,1,1.25\n0,1,2,3,4\n\n";
        let rows = csv(text).unwrap();
        assert_eq!(
            rows,
            [
                Row {
                    observation: vec![1.0, -1e-3],
                    action: 2,
                    next: vec![1.25, 0.5]
                },
                Row {
                    observation: vec![3.0, 2.0],
                    action: 0,
                    next: vec![4.0, 1.0]
                }
            ]
        );
        let quoted =
            "\u{feff}\"y\",\"angle\",\"action\",\"next_y\",\"next_angle\"\r\n1,2,0,3,4\r\n";
        assert_eq!(csv(quoted).unwrap().len(), 1);
    }

    #[test]
    fn bad_csv_names_the_line_and_the_column() {
        let at = |line| Place::Line(line);
        for (text, place, column, needle) in [
            (
                format!("{HEADER}0,0,0,0,0\n1,NaN,0,0,0\n"),
                at(3),
                "angle",
                "NaN is not a finite",
            ),
            (
                format!("{HEADER}0,0,0,0,inf\n"),
                at(2),
                "next_angle",
                "inf is not a finite",
            ),
            (
                format!("{HEADER}0,0,0,0,0\n\n0,0,3,0,0\n"),
                at(4),
                "action",
                "out of range",
            ),
            (
                format!("{HEADER}0,0,-1,0,0\n"),
                at(2),
                "action",
                "out of range",
            ),
            (
                format!("{HEADER}0,0,1.5,0,0\n"),
                at(2),
                "action",
                "not an integer",
            ),
            (
                format!("{HEADER}0,zero,1,0,0\n"),
                at(2),
                "angle",
                "`zero` is not a number",
            ),
            (
                format!("{HEADER}0,,1,0,0\n"),
                at(2),
                "angle",
                "`` is not a number",
            ),
        ] {
            let (p, c, reason) = bad_value(&text);
            assert_eq!((p, c.as_str()), (place, column), "{text}");
            assert!(reason.contains(needle), "{reason} lacks {needle}");
        }
        let e = csv(&format!("{HEADER}0,0,0,0,0\n0,0,0,0\n")).unwrap_err();
        assert!(
            matches!(
                e,
                TransitionsError::FieldCount {
                    at: Place::Line(3),
                    found: 4,
                    expected: 5,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            "rows.csv, line 3: 4 fields, but the header has 5"
        );
    }

    #[test]
    fn a_header_that_does_not_match_the_spec_is_refused_at_line_1() {
        let missing = |text: &str| match csv(text).unwrap_err() {
            TransitionsError::MissingColumn { line, column, .. } => (line, column),
            e => panic!("{e}"),
        };
        assert_eq!(missing("y,angle,next_y,next_angle\n"), (1, "action".into()));
        assert_eq!(
            missing("\ny,action,next_y,next_angle\n"),
            (2, "angle".into())
        );
        assert_eq!(
            missing("y,angle,action,next_y\n0,0,0,0\n"),
            (1, "next_angle".into())
        );
        let bad = |text: &str| match csv(text).unwrap_err() {
            TransitionsError::BadColumn {
                line,
                column,
                reason,
                ..
            } => (line, column, reason),
            e => panic!("{e}"),
        };
        let (line, column, reason) = bad("y,angle,action,next_y,next_angle,z\n");
        assert_eq!((line, column.as_str()), (1, "z"));
        assert!(
            reason.contains("no [[dimension]] with column = \"z\""),
            "{reason}"
        );
        let (line, column, _) = bad("y,angle,action,next_y,next_angle,next_z\n");
        assert_eq!((line, column.as_str()), (1, "next_z"));
        let (line, column, reason) = bad("y,y,angle,action,next_y,next_angle\n");
        assert_eq!((line, column.as_str()), (1, "y"));
        assert!(reason.contains("twice"), "{reason}");
        let e = csv("y,angle,action,next_y\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "rows.csv, line 1: the header has no column `next_angle`"
        );
    }

    #[test]
    fn an_empty_file_or_one_without_rows_is_refused() {
        for text in ["", "\n \n", "\u{feff}"] {
            let e = csv(text).unwrap_err();
            assert!(matches!(e, TransitionsError::Empty { .. }), "{e}");
            assert_eq!(
                e.to_string(),
                "rows.csv: the file is empty, without a header line"
            );
        }
        let e = csv(HEADER).unwrap_err();
        assert!(matches!(e, TransitionsError::NoRows { .. }), "{e}");
    }

    #[test]
    fn npy_rows_are_checked_by_row_and_spec_column() {
        let npy = |shape: &[usize], data: &[f64]| {
            read_npy(
                Path::new("rows.npy"),
                &npy::encode(shape, data).unwrap(),
                &spec(),
            )
        };
        let rows = npy(&[2, 5], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0, 8.0, 9.0]).unwrap();
        assert_eq!(rows[1].observation, [5.0, 6.0]);
        assert_eq!(
            (rows[1].action, rows[1].next.as_slice()),
            (0, &[8.0, 9.0][..])
        );
        let bad = |data: &[f64]| match npy(&[2, 5], data).unwrap_err() {
            TransitionsError::BadValue { at, column, .. } => (at, column),
            e => panic!("{e}"),
        };
        let ok = [0.0; 5];
        let row = |r: [f64; 5]| [ok, r].concat();
        assert_eq!(
            bad(&row([0.0, 0.0, 0.0, f64::NAN, 0.0])),
            (Place::Row(2), "next_y".into())
        );
        assert_eq!(
            bad(&row([0.0, 0.0, 3.0, 0.0, 0.0])),
            (Place::Row(2), "action".into())
        );
        assert_eq!(
            bad(&row([0.0, 0.0, 0.5, 0.0, 0.0])),
            (Place::Row(2), "action".into())
        );
        assert!(matches!(
            npy(&[1, 4], &[0.0; 4]),
            Err(TransitionsError::Npy { .. })
        ));
        assert!(matches!(
            npy(&[5], &[0.0; 5]),
            Err(TransitionsError::Npy { .. })
        ));
        assert!(matches!(
            npy(&[0, 5], &[]),
            Err(TransitionsError::NoRows { .. })
        ));
        let ints = npy::encode::<i64>(&[1, 5], &[0; 5]).unwrap();
        let e = read_npy(Path::new("rows.npy"), &ints, &spec()).unwrap_err();
        assert!(e.to_string().starts_with("rows.npy: not a float64"), "{e}");
    }

    #[test]
    fn the_dataset_keeps_the_visited_cells_in_row_major_order() {
        let text = format!("{HEADER}1.5,3.9,2,0.2,-3.9\n0.2,-3.9,1,0.2,-3.9\n");
        let rows = csv(&text).unwrap();
        let (dataset, map) = to_dataset(&rows, &spec(), "plant", Path::new("rows.csv"));
        // Grid cells 7 = (1, 3) and 0 = (0, 0) are visited; in row-major order 0 is state 0.
        assert_eq!(map.cells, [(0, 0), (1, 3)]);
        assert_eq!((map.width, map.height, map.name.as_str()), (4, 2, "plant"));
        assert_eq!((dataset.n_states, dataset.n_actions), (2, 3));
        let t: Vec<(u32, u8, u32)> = dataset
            .transitions
            .iter()
            .map(|t| (t.s, t.a, t.s_next))
            .collect();
        assert_eq!(t, [(1, 2, 0), (0, 1, 0)]);
        dataset.validate().unwrap();
        assert_eq!(
            dataset.source,
            DatasetSource::Logged {
                file: "rows.csv".into()
            }
        );
    }

    #[test]
    fn write_reads_back_bit_for_bit_in_both_formats() {
        let dir = std::env::temp_dir().join(format!("psm-transitions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let rows = vec![
            Row {
                observation: vec![0.1 + 0.2, -1e-300],
                action: 2,
                next: vec![f64::MAX, 5e-324],
            },
            Row {
                observation: vec![-0.0, 1.0 / 3.0],
                action: 0,
                next: vec![2.5, -7.0],
            },
        ];
        let bits = |rows: &[Row]| -> Vec<u64> {
            rows.iter()
                .flat_map(|r| r.observation.iter().chain(&r.next).map(|x| x.to_bits()))
                .collect()
        };
        for name in ["rows.csv", "rows.npy"] {
            let path = dir.join(name);
            write(&path, &["y", "angle"], &rows).unwrap();
            let back = read(&path, &spec()).unwrap();
            assert_eq!(bits(&back), bits(&rows), "{name}");
            assert_eq!(back[0].action, 2);
        }
        assert!(matches!(
            write(&dir.join("rows.txt"), &["y", "angle"], &rows),
            Err(TransitionsError::UnknownFormat { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    proptest! {
        #[test]
        fn every_value_has_a_cell_and_wrapping_is_periodic(
            y in -1e6f64..1e6,
            // Multiples of 1/1024 within ±2^20: adding a multiple of the span 8 is exact.
            a in -(1i64 << 30)..(1i64 << 30),
            turns in -1000i64..1000,
        ) {
            let s = spec();
            let angle = a as f64 / 1024.0;
            let cell = s.grid_cell(&[y, angle]);
            prop_assert!(cell < s.n_grid_cells());
            prop_assert_eq!(cell, s.grid_cell(&[y, angle + 8.0 * turns as f64]));
            let d = &s.dimensions[1];
            let inside = angle.clamp(d.min, d.max - 1e-9);
            prop_assert!(d.bin(inside) < d.bins);
            prop_assert!(s.dimensions[0].bin(y) < 2);
        }
    }
}
