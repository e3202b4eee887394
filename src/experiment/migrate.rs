//! The one-time migration of finished cells' `result.json` files to the current layout
//! ([`RESULT_SCHEMA_VERSION`]): a file written before results carried a version is stamped
//! with it. Nothing else in the file changes: a file this library would not write back whole
//! (a key it does not know, a value it would read otherwise) is refused by name, never
//! rewritten with a part of it lost.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{CellResult, ExperimentError, RESULT_SCHEMA_VERSION, check_schema_version};

/// What a migration did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Migrated {
    /// Results stamped with [`RESULT_SCHEMA_VERSION`].
    pub stamped: Vec<PathBuf>,
    /// Results already at it.
    pub current: usize,
}

/// Every `cells/<id>/result.json` under `out`, in name order.
fn result_files(out: &Path) -> Result<Vec<PathBuf>, ExperimentError> {
    let cells = out.join("cells");
    let entries = std::fs::read_dir(&cells).map_err(|e| {
        ExperimentError::io(
            &cells,
            format!("{e} (expected an experiment folder with finished cells)"),
        )
    })?;
    let mut files = Vec::new();
    for entry in entries {
        let p = entry
            .map_err(|e| ExperimentError::io(&cells, e))?
            .path()
            .join("result.json");
        if p.is_file() {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

/// Whether `back` says everything `orig` says: the same values at the same places, objects
/// allowed more keys.
fn covers(back: &Value, orig: &Value) -> bool {
    match (back, orig) {
        (Value::Object(b), Value::Object(o)) => o
            .iter()
            .all(|(k, v)| b.get(k).is_some_and(|bv| covers(bv, v))),
        (Value::Array(b), Value::Array(o)) => {
            b.len() == o.len() && b.iter().zip(o).all(|(bv, ov)| covers(bv, ov))
        }
        _ => back == orig,
    }
}

/// The migrated text of one result, or None where it is current already.
fn migrate_text(path: &Path, text: &str) -> Result<Option<String>, ExperimentError> {
    let mut value: Value = serde_json::from_str(text).map_err(|e| ExperimentError::io(path, e))?;
    if check_schema_version(&value).map_err(|e| ExperimentError::io(path, e))?
        == RESULT_SCHEMA_VERSION
    {
        return Ok(None);
    }
    if let Some(obj) = value.as_object_mut() {
        obj.insert("schema_version".into(), RESULT_SCHEMA_VERSION.into());
    }
    let result: CellResult =
        serde_json::from_value(value.clone()).map_err(|e| ExperimentError::io(path, e))?;
    // Written back through the struct, the file must say all it said before (it may gain the
    // keys that readers of its time took as their defaults).
    let back = serde_json::to_value(&result).map_err(|e| ExperimentError::io(path, e))?;
    if !covers(&back, &value) {
        let lost: Vec<String> = value
            .as_object()
            .map(|o| {
                o.iter()
                    .filter(|(k, v)| back.get(k.as_str()).is_none_or(|b| !covers(b, v)))
                    .map(|(k, _)| k.clone())
                    .collect()
            })
            .unwrap_or_default();
        return Err(ExperimentError::io(
            path,
            format!(
                "not migrated: written back, its keys [{}] would change (a file of another \
                 layout; left as it is)",
                lost.join(", ")
            ),
        ));
    }
    // Compact files (the repository's kept results) stay compact.
    let mut out = if text.trim_end().contains('\n') {
        serde_json::to_string_pretty(&result)
    } else {
        serde_json::to_string(&result)
    }
    .map_err(|e| ExperimentError::io(path, e))?;
    if text.ends_with('\n') {
        out.push('\n');
    }
    Ok(Some(out))
}

/// Stamps every finished cell's result under `out` that predates result versions with
/// [`RESULT_SCHEMA_VERSION`] (each file replaced whole); with `check`, writes nothing and lists
/// what it would stamp. A file of a later version, or one that would not be written back whole,
/// stops the migration with its name before any file is written.
pub fn migrate_results(out: &Path, check: bool) -> Result<Migrated, ExperimentError> {
    let mut pending = Vec::new();
    let mut done = Migrated::default();
    for path in result_files(out)? {
        let text = std::fs::read_to_string(&path).map_err(|e| ExperimentError::io(&path, e))?;
        match migrate_text(&path, &text)? {
            Some(new) => pending.push((path, new)),
            None => done.current += 1,
        }
    }
    for (path, text) in pending {
        if !check {
            crate::algo::checkpoint::write_atomic(&path, text.as_bytes())?;
        }
        done.stamped.push(path);
    }
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn legacy() -> Value {
        serde_json::json!({
            "cell": {"index": 0, "id": "d__bc__seed0", "dataset": "d", "variant": "bc",
                "algo": "bc", "sweep_value": null, "seed": 0},
            "summary": {"run": "r", "algo": "bc", "task": "hopper", "episodes": [],
                "mean_return": 1.5, "std_return": 0.25, "mean_normalized_score": 0.1,
                "std_normalized_score": 0.0, "score_reference": "s", "wall_secs": 0.0,
                "planning_ms_per_step": 0.0, "planning": null},
            "converged_p_t": null,
            "train_secs": 2.0,
            "inputs": null,
            "provenance": null,
            "step_stats": null
        })
    }

    fn folder_with(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().expect("temp dir");
        let cell = dir.path().join("cells/d__bc__seed0");
        std::fs::create_dir_all(&cell).expect("cell dir");
        let p = cell.join("result.json");
        std::fs::write(&p, text).expect("write");
        (dir, p)
    }

    #[test]
    fn a_result_from_before_versions_is_stamped_and_keeps_everything_else() {
        let text = format!("{}\n", serde_json::to_string(&legacy()).expect("json"));
        let (dir, p) = folder_with(&text);
        let seen = migrate_results(dir.path(), true).expect("checked");
        assert_eq!(seen.stamped, vec![p.clone()]);
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            text,
            "--check writes nothing"
        );
        let done = migrate_results(dir.path(), false).expect("migrated");
        assert_eq!((done.stamped.len(), done.current), (1, 0));
        let new = std::fs::read_to_string(&p).expect("read");
        assert!(
            new.ends_with("}\n") && new.trim_end().lines().count() == 1,
            "stays compact"
        );
        let mut want = legacy();
        want["schema_version"] = RESULT_SCHEMA_VERSION.into();
        let got: Value = serde_json::from_str(&new).expect("json");
        // Everything the file said, plus the keys its readers took as their defaults.
        assert!(covers(&got, &want) && !covers(&want, &got), "{got}");
        assert_eq!(got["train_secs"], want["train_secs"]);
        assert_eq!(
            super::super::read_result(&p).expect("reads").schema_version,
            1
        );
        // A second migration finds it current.
        let again = migrate_results(dir.path(), false).expect("again");
        assert_eq!((again.stamped.len(), again.current), (0, 1));
    }

    #[test]
    fn a_result_that_would_not_be_written_back_whole_is_left_and_named() {
        let mut v = legacy();
        v["notes"] = "a key this library does not know".into();
        let text = serde_json::to_string(&v).expect("json");
        let (dir, p) = folder_with(&text);
        let e = migrate_results(dir.path(), false)
            .expect_err("refused")
            .to_string();
        assert!(e.contains("result.json") && e.contains("[notes]"), "{e}");
        assert_eq!(std::fs::read_to_string(&p).expect("read"), text);
    }

    #[test]
    fn a_result_of_a_later_version_is_refused_by_name() {
        let mut v = legacy();
        v["schema_version"] = 99.into();
        let (_dir, p) = folder_with(&serde_json::to_string(&v).expect("json"));
        let e = super::super::read_result(&p)
            .expect_err("refused")
            .to_string();
        assert!(
            e.contains("result.json") && e.contains("schema_version 99") && e.contains("newer"),
            "{e}"
        );
    }
}
