//! Sets an rpath so that `lmbope` finds `libmujoco.so` (fetched by `make deps`) without
//! `LD_LIBRARY_PATH`. The core crate's build script checks that the files are there. Records
//! the git commit and whether the tree was dirty (`LMBOPE_GIT_COMMIT`, `LMBOPE_GIT_DIRTY`) for
//! the provenance of experiment results; it reruns when the sources or the git index change.
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let root = format!("{}/..", env!("CARGO_MANIFEST_DIR"));
    for p in ["src", "cli/src", "viz/src", ".git/HEAD", ".git/index"] {
        println!("cargo::rerun-if-changed={root}/{p}");
    }
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = match git(&["status", "--porcelain", "--untracked-files=no"]) {
        Some(s) => (!s.is_empty()).to_string(),
        None => "unknown".into(),
    };
    println!("cargo::rustc-env=LMBOPE_GIT_COMMIT={commit}");
    println!("cargo::rustc-env=LMBOPE_GIT_DIRTY={dirty}");
    println!("cargo::rerun-if-env-changed=LMBOPE_DEPS_DIR");
    let deps = std::env::var("LMBOPE_DEPS_DIR")
        .unwrap_or_else(|_| format!("{}/../deps", env!("CARGO_MANIFEST_DIR")));
    println!("cargo::rustc-link-arg=-Wl,-rpath,{deps}/mujoco/lib");
}
