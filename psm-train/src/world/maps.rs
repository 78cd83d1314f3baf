//! Text grid maps: parsing, validation, the built-in layouts and rendering.
//!
//! Format: one row per line, `#` is a wall and `.` a floor cell. Trailing whitespace (including a
//! `\r`) is trimmed from every line and blank lines at the end of the file are ignored. Every row must
//! have the same number of columns, there must be at least one free cell, and every free cell must be
//! reachable from the first one (row-major order) by unit moves. Free cells on the border are allowed;
//! moves off the grid are blocked like walls.

use std::collections::VecDeque;
use std::fmt;
use std::path::{Path, PathBuf};

/// Names of the maps compiled into the crate, accepted by [`GridMap::builtin`].
pub const BUILTIN_MAPS: &[&str] = &["open8", "fourrooms", "maze"];

const OPEN8: &str = include_str!("../../maps/open8.txt");
const FOURROOMS: &str = include_str!("../../maps/fourrooms.txt");
const MAZE: &str = include_str!("../../maps/maze.txt");

/// What went wrong while reading or validating a map (see [`MapError`]).
#[derive(Debug)]
pub enum MapErrorKind {
    /// The map file could not be read.
    Io {
        /// The file that was being read.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The text contains no rows at all.
    Empty,
    /// A blank line appears before the last row (blank lines are only allowed at the end).
    BlankLine {
        /// 1-based line number.
        line: usize,
    },
    /// A row has a different number of columns than the first row.
    Ragged {
        /// 1-based line number.
        line: usize,
        /// Columns found on that line.
        columns: usize,
        /// Columns of the first row.
        expected: usize,
    },
    /// A character other than `#` or `.`.
    UnknownChar {
        /// 1-based line number.
        line: usize,
        /// 1-based column (in characters).
        column: usize,
        /// The offending character.
        ch: char,
    },
    /// The map has no free cell.
    NoFreeCell,
    /// Some free cell cannot be reached from the first free cell.
    Unreachable {
        /// 1-based line number of the first unreachable cell (row-major order).
        line: usize,
        /// 1-based column of that cell.
        column: usize,
    },
    /// [`GridMap::builtin`] was asked for a name that is not in [`BUILTIN_MAPS`].
    UnknownBuiltin,
}

/// A map that failed to load or validate, with the map's name and the reason.
#[derive(Debug)]
pub struct MapError {
    /// Name of the map (file stem or built-in name).
    pub map: String,
    /// The reason.
    pub kind: MapErrorKind,
}

impl MapError {
    fn new(map: &str, kind: MapErrorKind) -> Self {
        MapError {
            map: map.to_string(),
            kind,
        }
    }

    /// The 1-based line the error refers to, if it refers to one.
    pub fn line(&self) -> Option<usize> {
        match self.kind {
            MapErrorKind::BlankLine { line }
            | MapErrorKind::Ragged { line, .. }
            | MapErrorKind::UnknownChar { line, .. }
            | MapErrorKind::Unreachable { line, .. } => Some(line),
            _ => None,
        }
    }
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let m = &self.map;
        match &self.kind {
            MapErrorKind::Io { path, source } => {
                write!(f, "map '{m}': cannot read '{}': {source}", path.display())
            }
            MapErrorKind::Empty => write!(f, "map '{m}': the map is empty"),
            MapErrorKind::BlankLine { line } => write!(
                f,
                "map '{m}', line {line}: blank line inside the map (only trailing blank lines are allowed)"
            ),
            MapErrorKind::Ragged {
                line,
                columns,
                expected,
            } => write!(
                f,
                "map '{m}', line {line}: row has {columns} columns, expected {expected}"
            ),
            MapErrorKind::UnknownChar { line, column, ch } => write!(
                f,
                "map '{m}', line {line}: unknown character {ch:?} at column {column} (use '#' or '.')"
            ),
            MapErrorKind::NoFreeCell => write!(f, "map '{m}': the map has no free cell"),
            MapErrorKind::Unreachable { line, column } => write!(
                f,
                "map '{m}', line {line}: free cell at column {column} is unreachable from the first free cell"
            ),
            MapErrorKind::UnknownBuiltin => write!(
                f,
                "unknown built-in map '{m}' (available: {})",
                BUILTIN_MAPS.join(", ")
            ),
        }
    }
}

impl std::error::Error for MapError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            MapErrorKind::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// A validated grid map: walls and the free cells, which are numbered row-major to give state ids.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GridMap {
    /// Name of the map (file stem or built-in name).
    pub name: String,
    /// Number of columns.
    pub width: usize,
    /// Number of rows.
    pub height: usize,
    /// `walls[row * width + col]` is true for a wall, row-major.
    pub walls: Vec<bool>,
    /// `(row, col)` of the free cells in row-major order; the index is the state id.
    pub cells: Vec<(usize, usize)>,
}

impl GridMap {
    /// Parses and validates a map from its text (format in the module docs).
    pub fn parse(name: &str, text: &str) -> Result<GridMap, MapError> {
        let err = |kind| Err(MapError::new(name, kind));
        let mut lines: Vec<&str> = text.lines().map(str::trim_end).collect();
        while lines.last().is_some_and(|l| l.is_empty()) {
            lines.pop();
        }
        if lines.is_empty() {
            return err(MapErrorKind::Empty);
        }
        let width = lines[0].chars().count();
        let mut walls = Vec::with_capacity(width * lines.len());
        for (i, line) in lines.iter().enumerate() {
            let line_no = i + 1;
            let columns = line.chars().count();
            if columns == 0 {
                return err(MapErrorKind::BlankLine { line: line_no });
            }
            if columns != width {
                return err(MapErrorKind::Ragged {
                    line: line_no,
                    columns,
                    expected: width,
                });
            }
            for (j, ch) in line.chars().enumerate() {
                match ch {
                    '#' => walls.push(true),
                    '.' => walls.push(false),
                    _ => {
                        return err(MapErrorKind::UnknownChar {
                            line: line_no,
                            column: j + 1,
                            ch,
                        })
                    }
                }
            }
        }
        let height = lines.len();
        let cells: Vec<(usize, usize)> = (0..height * width)
            .filter(|&k| !walls[k])
            .map(|k| (k / width, k % width))
            .collect();
        let Some(&first) = cells.first() else {
            return err(MapErrorKind::NoFreeCell);
        };
        // Flood fill from the first free cell.
        let mut reached = vec![false; height * width];
        let mut queue = VecDeque::from([first]);
        reached[first.0 * width + first.1] = true;
        while let Some((r, c)) = queue.pop_front() {
            for (nr, nc) in neighbours(r, c, height, width) {
                let k = nr * width + nc;
                if !walls[k] && !reached[k] {
                    reached[k] = true;
                    queue.push_back((nr, nc));
                }
            }
        }
        if let Some(&(r, c)) = cells.iter().find(|&&(r, c)| !reached[r * width + c]) {
            return err(MapErrorKind::Unreachable {
                line: r + 1,
                column: c + 1,
            });
        }
        Ok(GridMap {
            name: name.to_string(),
            width,
            height,
            walls,
            cells,
        })
    }

    /// Reads and parses a map file; the map's name is the file stem.
    pub fn load(path: &Path) -> Result<GridMap, MapError> {
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        let text = std::fs::read_to_string(path).map_err(|source| {
            MapError::new(
                &name,
                MapErrorKind::Io {
                    path: path.to_path_buf(),
                    source,
                },
            )
        })?;
        GridMap::parse(&name, &text)
    }

    /// One of the maps compiled into the crate, by name (see [`BUILTIN_MAPS`]).
    pub fn builtin(name: &str) -> Result<GridMap, MapError> {
        let text = match name {
            "open8" => OPEN8,
            "fourrooms" => FOURROOMS,
            "maze" => MAZE,
            _ => return Err(MapError::new(name, MapErrorKind::UnknownBuiltin)),
        };
        GridMap::parse(name, text)
    }

    /// Number of free cells, i.e. of states.
    pub fn n_states(&self) -> usize {
        self.cells.len()
    }

    /// The state id of the free cell at `(row, col)`, or `None` for a wall or a position off the grid.
    pub fn state_at(&self, row: usize, col: usize) -> Option<usize> {
        if row >= self.height || col >= self.width || self.walls[row * self.width + col] {
            return None;
        }
        self.cells.binary_search(&(row, col)).ok()
    }

    /// Draws the map, walls as `#` and each free cell as `overlay(state)`; every row ends with `\n`.
    pub fn render(&self, overlay: impl Fn(usize) -> char) -> String {
        let mut out = String::with_capacity((self.width + 1) * self.height);
        let mut state = 0;
        for r in 0..self.height {
            for c in 0..self.width {
                if self.walls[r * self.width + c] {
                    out.push('#');
                } else {
                    out.push(overlay(state));
                    state += 1;
                }
            }
            out.push('\n');
        }
        out
    }
}

/// In-grid 4-neighbours of `(r, c)`.
fn neighbours(
    r: usize,
    c: usize,
    height: usize,
    width: usize,
) -> impl Iterator<Item = (usize, usize)> {
    let up = r.checked_sub(1).map(|nr| (nr, c));
    let down = (r + 1 < height).then_some((r + 1, c));
    let left = c.checked_sub(1).map(|nc| (r, nc));
    let right = (c + 1 < width).then_some((r, c + 1));
    [up, down, left, right].into_iter().flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse_with_expected_sizes() {
        let open8 = GridMap::builtin("open8").unwrap();
        assert_eq!((open8.height, open8.width, open8.n_states()), (8, 8, 64));
        assert!(open8.walls.iter().all(|&w| !w));
        let four = GridMap::builtin("fourrooms").unwrap();
        assert_eq!((four.height, four.width, four.n_states()), (11, 11, 68));
        let maze = GridMap::builtin("maze").unwrap();
        assert_eq!((maze.height, maze.width, maze.n_states()), (13, 13, 73));
        for name in BUILTIN_MAPS {
            assert_eq!(GridMap::builtin(name).unwrap().name, *name);
        }
    }

    /// Dead ends (cells with one free neighbour) and independent loops of a connected map.
    fn dead_ends_and_loops(map: &GridMap) -> (usize, usize) {
        let free = |r: usize, c: usize| map.state_at(r, c).is_some();
        let mut dead_ends = 0;
        let mut edges = 0;
        for &(r, c) in &map.cells {
            let deg = neighbours(r, c, map.height, map.width)
                .filter(|&(nr, nc)| free(nr, nc))
                .count();
            if deg == 1 {
                dead_ends += 1;
            }
            edges += deg;
        }
        // Cyclomatic number of a connected graph: independent loops.
        (dead_ends, edges / 2 + 1 - map.n_states())
    }

    #[test]
    fn maze_has_dead_ends_and_loops() {
        let maze = GridMap::builtin("maze").unwrap();
        let free = |r: usize, c: usize| maze.state_at(r, c).is_some();
        assert_eq!(dead_ends_and_loops(&maze), (7, 2));
        // No 2x2 open block: the loops are corridors, not rooms.
        for r in 0..maze.height - 1 {
            for c in 0..maze.width - 1 {
                assert!(!(free(r, c) && free(r + 1, c) && free(r, c + 1) && free(r + 1, c + 1)));
            }
        }
    }

    #[test]
    fn the_held_out_maps_have_the_corridors_and_dead_ends_their_readme_states() {
        let load = |name: &str| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("maps/{name}.txt"));
            GridMap::load(&path).unwrap()
        };
        let comb = load("comb");
        assert_eq!((comb.n_states(), dead_ends_and_loops(&comb).0), (71, 7));
        let spiral = load("spiral");
        assert_eq!(
            (spiral.n_states(), dead_ends_and_loops(&spiral)),
            (71, (2, 0))
        );
        let corridor = load("corridor");
        assert_eq!(
            (corridor.n_states(), dead_ends_and_loops(&corridor).0),
            (76, 16)
        );
    }

    #[test]
    fn state_ids_are_row_major() {
        let m = GridMap::parse("t", "#..\n.#.\r\n...  \n\n\n").unwrap();
        assert_eq!(
            m.cells,
            vec![(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1), (2, 2)]
        );
        assert_eq!(m.state_at(1, 2), Some(3));
        assert_eq!(m.state_at(1, 1), None);
        assert_eq!(m.state_at(3, 0), None);
        assert_eq!(m.state_at(0, 3), None);
        let drawn = m.render(|s| char::from_digit(s as u32, 10).unwrap_or('?'));
        assert_eq!(drawn, "#01\n2#3\n456\n");
    }

    #[test]
    fn ragged_rows_are_reported_with_line() {
        let e = GridMap::parse("x", "###########\n#.........#\n#........#\n").unwrap_err();
        assert!(matches!(
            e.kind,
            MapErrorKind::Ragged {
                line: 3,
                columns: 10,
                expected: 11
            }
        ));
        assert_eq!(e.line(), Some(3));
        assert_eq!(
            e.to_string(),
            "map 'x', line 3: row has 10 columns, expected 11"
        );
    }

    #[test]
    fn unknown_char_names_char_and_column() {
        let e = GridMap::parse("y", "...\n.x.\n").unwrap_err();
        assert!(matches!(
            e.kind,
            MapErrorKind::UnknownChar {
                line: 2,
                column: 2,
                ch: 'x'
            }
        ));
        assert!(e.to_string().contains("'x'"), "{e}");
        assert!(e.to_string().contains("column 2"), "{e}");
    }

    #[test]
    fn other_errors() {
        assert!(matches!(
            GridMap::parse("e", "\n \n").unwrap_err().kind,
            MapErrorKind::Empty
        ));
        assert!(matches!(
            GridMap::parse("w", "###\n###\n").unwrap_err().kind,
            MapErrorKind::NoFreeCell
        ));
        let e = GridMap::parse("u", "..#.\n###.\n..#.\n").unwrap_err();
        assert!(
            matches!(e.kind, MapErrorKind::Unreachable { line: 1, column: 4 }),
            "{e}"
        );
        let e = GridMap::parse("u2", "..##\n####\n#..#\n").unwrap_err();
        assert!(
            matches!(e.kind, MapErrorKind::Unreachable { line: 3, column: 2 }),
            "{e}"
        );
        assert!(matches!(
            GridMap::parse("b", "..\n\n..\n").unwrap_err().kind,
            MapErrorKind::BlankLine { line: 2 }
        ));
        let e = GridMap::builtin("nope").unwrap_err();
        assert!(matches!(e.kind, MapErrorKind::UnknownBuiltin));
        assert!(e.to_string().contains("open8, fourrooms, maze"));
        let e = GridMap::load(Path::new("/nonexistent/dir/foo.txt")).unwrap_err();
        assert_eq!(e.map, "foo");
        assert!(matches!(e.kind, MapErrorKind::Io { .. }));
        assert!(e.to_string().contains("/nonexistent/dir/foo.txt"));
        assert!(std::error::Error::source(&e).is_some());
    }

    #[test]
    fn load_uses_file_stem() {
        let dir = std::env::temp_dir().join(format!("psm-maps-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("tiny.txt");
        std::fs::write(&path, ".#\n..\n").unwrap();
        let m = GridMap::load(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(m.name, "tiny");
        assert_eq!(m.n_states(), 3);
    }
}
