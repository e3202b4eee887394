//! `lmbope experiment diff OUT_A OUT_B`: the keys that differ between the finished cells of two
//! output folders (cells matched by id), from the inputs and provenance each result stores.

use std::collections::BTreeMap;
use std::path::Path;

use super::{CellResult, ExperimentError, read_result};

/// The finished cells of an output folder, by id.
pub fn finished_cells(out: &Path) -> Result<BTreeMap<String, CellResult>, ExperimentError> {
    let dir = out.join("cells");
    let entries = std::fs::read_dir(&dir).map_err(|e| ExperimentError::Io {
        file: dir.display().to_string(),
        detail: format!(
            "{e} (is {} an output folder of `experiment run`?)",
            out.display()
        ),
    })?;
    let mut cells = BTreeMap::new();
    for e in entries.flatten() {
        let p = e.path().join("result.json");
        if p.exists() {
            let r = read_result(&p)?;
            cells.insert(r.cell.id.clone(), r);
        }
    }
    Ok(cells)
}

/// What differs between two output folders.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OutputDiff {
    /// Finished in A only.
    pub only_a: Vec<String>,
    /// Finished in B only.
    pub only_b: Vec<String>,
    /// Each cell finished in both, with the keys of its inputs and provenance that differ
    /// (`inputs.config.planner.kappa: 3.0 -> 2.0`); cells that agree have an empty list.
    pub cells: Vec<(String, Vec<String>)>,
}

impl OutputDiff {
    /// Each differing key (its value pair left out) with the number of cells it differs in,
    /// most frequent first.
    pub fn keys(&self) -> Vec<(String, usize, String)> {
        let mut count: BTreeMap<String, (usize, String)> = BTreeMap::new();
        for (_, keys) in &self.cells {
            for k in keys {
                let name = k.split(": ").next().unwrap_or(k).to_string();
                count.entry(name).or_insert((0, k.clone())).0 += 1;
            }
        }
        let mut v: Vec<(String, usize, String)> =
            count.into_iter().map(|(k, (n, ex))| (k, n, ex)).collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }
}

/// Keys of a result that say what made it; the command line, host and CPU (which differ between
/// two runs of one experiment more often than not) are compared only when `with_invocation`.
fn comparable(r: &CellResult, with_invocation: bool) -> serde_json::Value {
    let mut v = serde_json::json!({ "inputs": r.inputs });
    if let Some(p) = &r.provenance {
        v["provenance"] = serde_json::json!({
            "git_commit": p.git_commit,
            "git_dirty": p.git_dirty,
            "library_version": p.library_version,
        });
        if with_invocation {
            v["provenance"]["host"] = p.host.clone().into();
            v["provenance"]["cpu"] = p.cpu.clone().into();
            v["provenance"]["command_line"] = p.command_line.join(" ").into();
        }
    }
    v
}

/// The differences between the finished cells of `a` and `b`.
pub fn diff_outputs(
    a: &Path,
    b: &Path,
    with_invocation: bool,
) -> Result<OutputDiff, ExperimentError> {
    let (ca, cb) = (finished_cells(a)?, finished_cells(b)?);
    let mut d = OutputDiff {
        only_a: ca
            .keys()
            .filter(|k| !cb.contains_key(*k))
            .cloned()
            .collect(),
        only_b: cb
            .keys()
            .filter(|k| !ca.contains_key(*k))
            .cloned()
            .collect(),
        cells: Vec::new(),
    };
    for (id, ra) in &ca {
        if let Some(rb) = cb.get(id) {
            let keys = crate::diff::differing_keys(
                &comparable(ra, with_invocation),
                &comparable(rb, with_invocation),
            )
            .into_iter()
            .filter(|k| !k.starts_with("inputs.key:"))
            .collect();
            d.cells.push((id.clone(), keys));
        }
    }
    Ok(d)
}
