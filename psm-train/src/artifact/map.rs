//! The map an artifact was learned on, rebuilt from the grid size and cell table it carries,
//! so that tools need no map file to draw, simulate or evaluate an artifact.

use crate::world::maps::{GridMap, MapError};
use psm_core::Artifact;

/// The artifact's map: its free cells are the artifact's cells, every other grid position is
/// a wall, and its name is the artifact's environment name.
pub fn map_of(artifact: &Artifact<'_>) -> Result<GridMap, MapError> {
    let parts = artifact.parts();
    let (width, height) = (usize::from(parts.width), usize::from(parts.height));
    let mut grid = vec![vec!['#'; width]; height];
    for s in 0..artifact.n_states() {
        if let Some((row, col)) = artifact.cell(s) {
            if let Some(cell) = grid
                .get_mut(usize::from(row))
                .and_then(|r| r.get_mut(usize::from(col)))
            {
                *cell = '.';
            }
        }
    }
    let text: Vec<String> = grid.into_iter().map(String::from_iter).collect();
    GridMap::parse(&env_name(artifact), &text.join("\n"))
}

/// Checks that `map` has the artifact's grid and cells, in the same order; the error says how
/// they differ.
pub fn check_map(artifact: &Artifact<'_>, map: &GridMap) -> Result<(), String> {
    let parts = artifact.parts();
    let (width, height) = (usize::from(parts.width), usize::from(parts.height));
    if (map.width, map.height) != (width, height) {
        return Err(format!(
            "map '{}' is {} × {} cells but the artifact's world '{}' is {width} × {height}",
            map.name,
            map.width,
            map.height,
            env_name(artifact)
        ));
    }
    let same = map.n_states() == artifact.n_states()
        && map
            .cells
            .iter()
            .enumerate()
            .all(|(s, &(r, c))| artifact.cell(s) == Some((r as u16, c as u16)));
    if !same {
        return Err(format!(
            "map '{}' has other free cells than the artifact's world '{}'",
            map.name,
            env_name(artifact)
        ));
    }
    Ok(())
}

/// The artifact's environment name as text (bytes that are not UTF-8 replaced).
pub fn env_name(artifact: &Artifact<'_>) -> String {
    String::from_utf8_lossy(artifact.env()).into_owned()
}
