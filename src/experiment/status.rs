//! Where each cell of an experiment file stands in an output folder: finished, finished with
//! other inputs than the file now makes (stale), finished but waiting for its dataset's
//! extrinsic pick, or not run. The report, the runner's pick and `experiment cells` read it.

use std::collections::HashMap;
use std::path::Path;

use serde::Serialize;

use super::{Cell, CellResult, DataCheck, ExperimentFile, ResolvedPicks, read_result, result_path};

/// One cell's state in an output folder.
#[derive(Debug, Clone, PartialEq)]
pub enum CellState {
    /// No result yet.
    Missing,
    /// A result made from the inputs the file makes of the cell.
    Finished(Box<CellResult>),
    /// A result whose stored inputs differ from the file's, with the keys that differ.
    Stale(Vec<String>),
    /// A result of an extrinsic variant whose dataset's extrinsic pick still waits for BC
    /// cells, so it cannot be checked against the policy the file will choose.
    Waiting,
}

impl CellState {
    /// Every state's [`name`](Self::name), in the order `experiment cells` counts them.
    pub const NAMES: [&'static str; 4] = ["finished", "stale", "waiting", "missing"];

    /// The state's name as `experiment cells` prints it.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Missing => "missing",
            Self::Finished(_) => "finished",
            Self::Stale(_) => "stale",
            Self::Waiting => "waiting",
        }
    }
}

/// A cell with its state, as `experiment cells --json` writes it (one JSON object a line).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellLine<'a> {
    /// The cell (index, id, dataset, variant, algo, swept value, seed).
    #[serde(flatten)]
    pub cell: &'a Cell,
    /// [`CellState::name`].
    pub state: &'static str,
    /// The mean normalised score of a finished cell.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    /// What differs, for a stale cell.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub changes: Vec<String>,
}

impl<'a> CellLine<'a> {
    /// The line of `cell` in `state`.
    pub fn new(cell: &'a Cell, state: &CellState) -> Self {
        Self {
            cell,
            state: state.name(),
            score: match state {
                CellState::Finished(r) => Some(r.summary.mean_normalized_score),
                _ => None,
            },
            changes: match state {
                CellState::Stale(k) => k.clone(),
                _ => Vec::new(),
            },
        }
    }
}

/// Every cell of `exp` in grid order with its state under `out`, and the file with the
/// extrinsic picks the finished BC cells decide (the cells' configs are checked against it).
/// A result that cannot be read is an error naming its file.
///
/// With `data` (the data the file names, as it reads now) a cell made on other data than that
/// is stale too; without it only the file's settings are compared.
pub fn cell_states(
    exp: &ExperimentFile,
    out: &Path,
    data: Option<&DataCheck>,
) -> Result<(ResolvedPicks, Vec<(Cell, CellState)>), super::ExperimentError> {
    // A file no cell's config can be made from is refused here as the runner refuses it, not
    // listed (a wrong key in `[defaults]` or a sweep, named by its layer and path).
    for c in exp.cells() {
        exp.config_of(&c)?;
    }
    // Each result is read once: the BC cells' decide the picks, then every cell's its state.
    // A cell's id, and so its result's path, does not depend on the picks.
    let mut results: HashMap<String, CellResult> = HashMap::new();
    for c in exp.cells() {
        let p = result_path(out, &c);
        if p.exists() {
            results.insert(c.id.clone(), read_result(&p)?);
        }
    }
    // A BC cell made on other data decides no pick, as one made with other settings.
    let resolved = super::resolve_picks_from(exp, out, &|c| {
        results
            .get(&c.id)
            .and_then(|r| super::pick_score(exp, r, data))
    });
    let mut states = Vec::new();
    for c in resolved.file.cells() {
        let state = match results.remove(&c.id) {
            None => CellState::Missing,
            Some(r) => {
                if c.algo.extrinsic() && resolved.pending.iter().any(|(d, _)| d == &c.dataset) {
                    CellState::Waiting
                } else {
                    let changes = stale_keys(&resolved.file, &r, data);
                    if changes.is_empty() {
                        CellState::Finished(Box::new(r))
                    } else {
                        CellState::Stale(changes)
                    }
                }
            }
        };
        states.push((c, state));
    }
    Ok((resolved, states))
}

/// What differs between a result's stored inputs and the file's cell: config, evaluation
/// settings, dataset and extrinsic names and paths, and with `data` the data's fingerprint
/// (`experiment run` checks it from the data it reads). The inputs the file makes now are
/// compared as the runner compares them ([`CellInputs::changes`](super::CellInputs::changes)),
/// what this check does not read (the data without `data`, the extrinsic actors' weights)
/// taken as stored.
pub(crate) fn stale_keys(
    exp: &ExperimentFile,
    r: &CellResult,
    data: Option<&DataCheck>,
) -> Vec<String> {
    let Some(stored) = &r.inputs else {
        return vec!["(the result was written before cells recorded their inputs)".into()];
    };
    let config = match exp.config_of(&r.cell) {
        Ok(c) => c,
        Err(e) => return vec![format!("(the file makes no config of this cell: {e})")],
    };
    let (transitions, fingerprint) = data
        .and_then(|d| d.print_of(exp, &r.cell))
        .unwrap_or((stored.dataset.transitions, &stored.dataset.fingerprint));
    let dataset = super::DatasetInputs {
        name: r.cell.dataset.clone(),
        paths: exp
            .datasets
            .iter()
            .find(|d| d.name == r.cell.dataset)
            .map(|d| d.paths.clone())
            .unwrap_or_default(),
        transitions,
        fingerprint: fingerprint.to_string(),
    };
    let extrinsic = exp
        .extrinsic_of(&r.cell)
        .into_iter()
        .enumerate()
        .map(|(i, name)| {
            let path = exp
                .extrinsic
                .iter()
                .find(|e| e.name == name)
                .map(|e| e.path.clone())
                .unwrap_or_default();
            // The actor's weights are not read here: the stored fingerprint of the same entry
            // stands for them, and any other entry differs by name or path anyway.
            let fingerprint = stored
                .extrinsic
                .get(i)
                .filter(|e| e.name == name && e.path == path)
                .map(|e| e.fingerprint.clone())
                .unwrap_or_else(|| "(not read)".into());
            super::ExtrinsicInputs {
                name,
                path,
                fingerprint,
            }
        })
        .collect();
    let now = super::CellInputs::new(config, dataset, extrinsic, super::eval_inputs(exp, &r.cell));
    stored.changes(&now, r.cell.algo)
}
