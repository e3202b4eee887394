//! A command's output folder, written by that command alone (`lmbope::output_lock`).

use std::path::Path;

use anyhow::Result;
use lmbope::output_lock::OutputLock;

/// Runs `work` holding `dir/NAME` alone; a second command on the same folder is refused at
/// once, naming this one. When `work` fails, a folder this call made and that holds nothing
/// but the lock is taken away again, so a refused command leaves no empty folder.
pub fn with_output_lock<T>(dir: &Path, name: &str, work: impl FnOnce() -> Result<T>) -> Result<T> {
    let existed = dir.exists();
    let lock = OutputLock::exclusive(dir, name)?;
    let result = work();
    drop(lock);
    if result.is_err() && !existed {
        remove_if_only(dir, |n| n == name);
    }
    result
}

/// Removes `dir`, a folder a failed command made, when every entry in it is scaffolding
/// (`scaffolding(name)`: its lock, a copy of its input) and nothing of worth.
pub fn remove_if_only(dir: &Path, scaffolding: impl Fn(&str) -> bool) {
    let only = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .all(|e| scaffolding(&e.file_name().to_string_lossy()))
        })
        .unwrap_or(false);
    if only {
        let _ = std::fs::remove_dir_all(dir);
    }
}
