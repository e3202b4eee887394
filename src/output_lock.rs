//! One writer per output: advisory locks (`flock`, through std's `File::lock`) on a file in
//! the folder a command writes. The system ends a lock with its process, also one killed with
//! `kill -9`, so a lock file left behind holds nothing. An exclusive holder writes its pid and
//! command line into the file, so that a refused command can say who holds it.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// A lock held until dropped.
#[derive(Debug)]
pub struct OutputLock {
    file: File,
    exclusive: bool,
    path: PathBuf,
}

/// Why a lock was not taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{folder} is being written by {holder}; wait for it to end, or write into another folder"
    )]
    Held {
        /// The folder.
        folder: String,
        /// Who holds it, as far as can be told (`pid 123: lmbope experiment run ...`).
        holder: String,
    },
    /// The lock file could not be opened or locked.
    #[error("{path}: {detail}")]
    Io {
        /// The lock file.
        path: String,
        /// What failed.
        detail: String,
    },
}

fn io(path: &Path, e: impl std::fmt::Display) -> LockError {
    LockError::Io {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// This process, as a holder names it.
fn this_holder() -> String {
    let args: Vec<String> = std::env::args().collect();
    format!("pid {}: {}", std::process::id(), args.join(" "))
}

/// Who holds `path`, from what its exclusive holder wrote there (checked to be a live process
/// where the system tells: Linux's /proc).
fn holder_of(path: &Path) -> String {
    let mut text = String::new();
    let _ = File::open(path).and_then(|mut f| f.read_to_string(&mut text));
    let text = text.trim();
    let pid = text
        .strip_prefix("pid ")
        .and_then(|r| r.split(':').next())
        .and_then(|p| p.parse::<u32>().ok());
    let alive =
        |pid: u32| !Path::new("/proc").exists() || Path::new(&format!("/proc/{pid}")).exists();
    match pid {
        Some(p) if alive(p) => text.to_string(),
        _ => "another lmbope process (the shards of an `experiment run --shard`, each holding \
              its own .lmbope-shard-*.lock)"
            .to_string(),
    }
}

fn open(dir: &Path, name: &str) -> Result<(File, PathBuf), LockError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| io(dir, format!("cannot make the output folder: {e}")))?;
    let path = dir.join(name);
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| io(&path, e))?;
    Ok((file, path))
}

impl OutputLock {
    /// Takes `dir/NAME` for this process alone, now, or says who holds it.
    pub fn exclusive(dir: &Path, name: &str) -> Result<Self, LockError> {
        let (file, path) = open(dir, name)?;
        match file.try_lock() {
            Ok(()) => Self::held(file, path, true),
            Err(TryLockError::WouldBlock) => Err(LockError::Held {
                folder: dir.display().to_string(),
                holder: holder_of(&path),
            }),
            Err(TryLockError::Error(e)) => Err(io(&path, e)),
        }
    }

    /// Takes `dir/NAME` beside other shared holders (the shards of one run), now, or says who
    /// holds it alone.
    pub fn shared(dir: &Path, name: &str) -> Result<Self, LockError> {
        let (file, path) = open(dir, name)?;
        match file.try_lock_shared() {
            Ok(()) => Ok(Self {
                file,
                exclusive: false,
                path,
            }),
            Err(TryLockError::WouldBlock) => Err(LockError::Held {
                folder: dir.display().to_string(),
                holder: holder_of(&path),
            }),
            Err(TryLockError::Error(e)) => Err(io(&path, e)),
        }
    }

    /// Takes `dir/NAME` for this process alone, waiting while another holds it; `on_wait` is
    /// told the holder once if it has to wait.
    pub fn exclusive_waiting(
        dir: &Path,
        name: &str,
        on_wait: &mut dyn FnMut(&str),
    ) -> Result<Self, LockError> {
        let (file, path) = open(dir, name)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                on_wait(&holder_of(&path));
                file.lock().map_err(|e| io(&path, e))?;
            }
            Err(TryLockError::Error(e)) => return Err(io(&path, e)),
        }
        Self::held(file, path, true)
    }

    fn held(mut file: File, path: PathBuf, exclusive: bool) -> Result<Self, LockError> {
        let who = this_holder();
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(who.as_bytes()))
            .map_err(|e| io(&path, e))?;
        Ok(Self {
            file,
            exclusive,
            path,
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // The holder's name goes with the lock (closing the file releases it).
        if self.exclusive {
            let _ = self.file.set_len(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_by_name_and_shared_holders_coexist() {
        let d = tempfile::tempdir().expect("tmp");
        let first = OutputLock::exclusive(d.path(), ".lock").expect("first");
        let err = OutputLock::exclusive(d.path(), ".lock").expect_err("second");
        let text = err.to_string();
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        assert!(OutputLock::shared(d.path(), ".lock").is_err());
        drop(first);
        let a = OutputLock::shared(d.path(), ".lock").expect("shared a");
        let b = OutputLock::shared(d.path(), ".lock").expect("shared b");
        let err = OutputLock::exclusive(d.path(), ".lock").expect_err("held shared");
        assert!(err.to_string().contains("another lmbope process"), "{err}");
        drop((a, b));
        let mut waited = false;
        let again = OutputLock::exclusive_waiting(d.path(), ".lock", &mut |_| waited = true)
            .expect("free again");
        assert!(!waited);
        assert_eq!(again.path(), d.path().join(".lock"));
    }
}
