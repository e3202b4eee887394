//! Keeping finished cells: copying the results of an experiment's grid from one folder to
//! another. One operation serves three jobs: keeping a run's results where a repository holds
//! them (`runs/table1` -> `experiments/results/table1`), restoring them on another machine
//! (the other way round, so that the runner skips those cells), and sharing cells between two
//! experiments whose grids hold the same cell (the same id, and inputs that match the
//! receiving file). A cell is copied only when it is finished under the source and not stale
//! against the file; results are written compact and whole, and one already there is left
//! alone.

use std::path::{Path, PathBuf};

use super::status::CellState;
use super::{DataCheck, ExperimentError, ExperimentFile, cell_states, result_path};

/// What a keep did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Kept {
    /// Results copied (new or changed at the destination), by cell id.
    pub copied: Vec<String>,
    /// Results the destination held already, byte for byte.
    pub unchanged: usize,
    /// Finished cells of the source left behind as stale against the file, by id.
    pub stale: Vec<String>,
    /// Extrinsic policies' measured scores copied (`extrinsic/<name>.json`).
    pub scores: usize,
}

/// Writes `text` at `to` unless it holds it already; true when written.
fn write_if_changed(to: &Path, text: &str) -> Result<bool, ExperimentError> {
    if std::fs::read_to_string(to).is_ok_and(|old| old == text) {
        return Ok(false);
    }
    crate::algo::checkpoint::write_atomic(to, text.as_bytes())?;
    Ok(true)
}

/// The JSON file at `from` read as a `T` and written compact, in the writer's key order,
/// ending in a newline.
fn compact<T: serde::Serialize + serde::de::DeserializeOwned>(
    from: &Path,
) -> Result<String, ExperimentError> {
    let text = std::fs::read_to_string(from).map_err(|e| ExperimentError::io(from, e))?;
    let value: T = serde_json::from_str(&text).map_err(|e| ExperimentError::io(from, e))?;
    Ok(serde_json::to_string(&value).map_err(|e| ExperimentError::io(from, e))? + "\n")
}

/// A finished result, version checked, written compact.
fn compact_result(from: &Path) -> Result<String, ExperimentError> {
    let r = super::read_result(from)?;
    Ok(serde_json::to_string(&r).map_err(|e| ExperimentError::io(from, e))? + "\n")
}

/// Keeps one finished result under `to`, compact and written whole (what `experiment run
/// --keep-to` does as each cell ends, so that a kept folder grows cell by cell); true when
/// written, false when `to` held it already.
pub fn keep_result(result: &super::CellResult, to: &Path) -> Result<bool, ExperimentError> {
    let path = result_path(to, &result.cell);
    let text = serde_json::to_string(result).map_err(|e| ExperimentError::io(&path, e))? + "\n";
    write_if_changed(&path, &text)
}

/// Copies the finished cells of `exp`'s grid from `from` to `to` (see the module docs), and the
/// extrinsic scores the source measured. With `data` a cell made on other data than the
/// file's now counts as stale too. Nothing is copied when a source result cannot be read.
pub fn keep_cells(
    exp: &ExperimentFile,
    from: &Path,
    to: &Path,
    data: Option<&DataCheck>,
) -> Result<Kept, ExperimentError> {
    if !from.join("cells").is_dir() {
        return Err(ExperimentError::io(
            from,
            "no cells/ folder (expected an experiment's output or kept folder)",
        ));
    }
    let (_, states) = cell_states(exp, from, data)?;
    let mut kept = Kept::default();
    let mut copies: Vec<(String, PathBuf, String)> = Vec::new();
    for (cell, state) in states {
        match state {
            // Waiting -E cells are finished and match the file; they wait only for the report.
            CellState::Finished(_) | CellState::Waiting => {
                let src = result_path(from, &cell);
                copies.push((
                    cell.id.clone(),
                    result_path(to, &cell),
                    compact_result(&src)?,
                ));
            }
            CellState::Stale(_) => kept.stale.push(cell.id.clone()),
            CellState::Missing => {}
        }
    }
    for (id, dst, text) in copies {
        if write_if_changed(&dst, &text)? {
            kept.copied.push(id);
        } else {
            kept.unchanged += 1;
        }
    }
    let scores = from.join("extrinsic");
    if scores.is_dir() {
        let mut names: Vec<PathBuf> = std::fs::read_dir(&scores)
            .map_err(|e| ExperimentError::io(&scores, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        names.sort();
        for src in names {
            let Some(name) = src.file_name() else {
                continue;
            };
            let text = compact::<super::extrinsic_score::ExtrinsicScore>(&src)?;
            if write_if_changed(&to.join("extrinsic").join(name), &text)? {
                kept.scores += 1;
            }
        }
    }
    Ok(kept)
}
