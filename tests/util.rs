//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs the `lmbope` binary with `args`.
pub fn lmbope(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(args)
        .output()
        .expect("the lmbope binary runs")
}

/// Stdout of a run that must succeed.
pub fn lmbope_ok(args: &[&str]) -> String {
    let out = lmbope(args);
    assert!(
        out.status.success(),
        "lmbope {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Stderr of a run that must fail.
pub fn lmbope_err(args: &[&str]) -> String {
    let out = lmbope(args);
    assert!(!out.status.success(), "lmbope {args:?} should have failed");
    String::from_utf8(out.stderr).expect("utf-8 output")
}

/// The reference data folder `../shared/data` beside the checkout. When it is absent the
/// tests that need it say so and return early, except under CI (`CI` set), where they fail.
pub fn shared_data() -> Option<PathBuf> {
    let p = repo().join("../shared/data");
    if p.join("hopper/medium.hdf5").exists() {
        return Some(p);
    }
    let msg = format!(
        "reference data missing: {} (see the README, 'Development')",
        p.display()
    );
    if std::env::var_os("CI").is_some() {
        panic!("{msg}");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

/// Serialises the tests that open HDF5 files in this process: run side by side on several
/// threads, HDF5 1.10 sometimes refused to open a test's freshly written file ("unable to lock
/// file", errno 11) although no other handle of that file was open.
pub fn hdf5_guard() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}
