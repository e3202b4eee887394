//! Adopting recordings: a cell kept from a lost machine has its `result.json` but no
//! `recording.rrd`, so the report makes no tab for it. Running the same file again into another
//! folder with the stage cache (training nothing) makes the recordings; adopting then moves
//! each re-run cell into the kept folder where its episodes' returns equal the kept ones to
//! the last digit, so that the recording is of the very episodes the kept result scores.

use std::path::{Path, PathBuf};

use super::{ExperimentError, read_result};

/// What an adoption did (or, dry, would do).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Adopted {
    /// Cells whose re-run took the kept cell's place, by id.
    pub adopted: Vec<String>,
    /// Cells whose re-run's returns differ from the kept ones (left alone), by id, with the
    /// kept and the new returns.
    pub differ: Vec<(String, Vec<f64>, Vec<f64>)>,
    /// Kept cells without a recording that the source has no finished re-run of yet.
    pub waiting: usize,
    /// Where the replaced kept cells went (`DST.kept/`).
    pub moved_to: PathBuf,
}

fn returns(r: &super::CellResult) -> Vec<f64> {
    r.summary
        .episodes
        .iter()
        .map(|e| e.episode_return)
        .collect()
}

/// The folder replaced kept cells of `dst` are moved to: `DST.kept`.
pub fn replaced_folder(dst: &Path) -> PathBuf {
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    dst.with_file_name(format!("{name}.kept"))
}

/// For every cell of `dst` with a result but no recording whose id `src` holds finished with a
/// recording: where every episode's return is the same, `dst`'s cell folder is moved to
/// `DST.kept/<id>` and `src`'s takes its place (its result's `summary.run` pointed at the new
/// place, written through a temporary name); otherwise the cell is left alone and listed.
/// With `dry_run` nothing moves. Every result is read (version checked) before anything moves.
pub fn adopt_recordings(src: &Path, dst: &Path, dry_run: bool) -> Result<Adopted, ExperimentError> {
    let (src_cells, dst_cells) = (src.join("cells"), dst.join("cells"));
    for d in [&src_cells, &dst_cells] {
        if !d.is_dir() {
            return Err(ExperimentError::io(
                d,
                "no such folder (expected an experiment's output with cells/)",
            ));
        }
    }
    let mut ids: Vec<String> = std::fs::read_dir(&dst_cells)
        .map_err(|e| ExperimentError::io(&dst_cells, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    ids.sort();
    let mut out = Adopted {
        moved_to: replaced_folder(dst),
        ..Default::default()
    };
    let mut moves = Vec::new();
    for id in ids {
        let (d, s) = (dst_cells.join(&id), src_cells.join(&id));
        if d.join("recording.rrd").exists() || !d.join("result.json").exists() {
            continue;
        }
        if !(s.join("result.json").exists() && s.join("recording.rrd").exists()) {
            out.waiting += 1;
            continue;
        }
        let (old, mut new) = (
            read_result(&d.join("result.json"))?,
            read_result(&s.join("result.json"))?,
        );
        if returns(&old) != returns(&new) {
            out.differ.push((id, returns(&old), returns(&new)));
            continue;
        }
        let aside = out.moved_to.join(&id);
        if aside.exists() {
            return Err(ExperimentError::io(
                &aside,
                "a replaced cell of this id is there already; move it away first",
            ));
        }
        // The runner wrote the re-run's own path: point it at where the folder will be.
        let prefix = s.display().to_string();
        if let Some(rest) = new.summary.run.strip_prefix(&prefix) {
            new.summary.run = format!("{}{rest}", d.display());
        }
        moves.push((id, d, s, aside, new));
    }
    for (id, d, s, aside, new) in moves {
        if !dry_run {
            std::fs::create_dir_all(&out.moved_to)
                .map_err(|e| ExperimentError::io(&out.moved_to, e))?;
            std::fs::rename(&d, &aside).map_err(|e| ExperimentError::io(&d, e))?;
            std::fs::rename(&s, &d).map_err(|e| ExperimentError::io(&s, e))?;
            let json = serde_json::to_string_pretty(&new)
                .map_err(|e| ExperimentError::io(&d.join("result.json"), e))?;
            crate::algo::checkpoint::write_atomic(&d.join("result.json"), json.as_bytes())?;
        }
        out.adopted.push(id);
    }
    Ok(out)
}
