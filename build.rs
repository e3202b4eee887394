//! Checks that `make deps` fetched MuJoCo and the model files, embeds the model files' folder,
//! and sets an rpath so that the binaries find `libmujoco.so` without `LD_LIBRARY_PATH`.
use std::path::PathBuf;

/// The model files the tasks embed, relative to `deps/assets`.
const ASSETS: &[&str] = &[
    "gymnasium/hopper.xml",
    "gymnasium/half_cheetah.xml",
    "gymnasium/walker2d_v5.xml",
    "dm_control/humanoid.xml",
    "dm_control/quadruped.xml",
    "dm_control/common/materials.xml",
    "dm_control/common/skybox.xml",
    "dm_control/common/visual.xml",
];

fn main() {
    println!("cargo::rerun-if-env-changed=LMBOPE_DEPS_DIR");
    let deps = PathBuf::from(
        std::env::var("LMBOPE_DEPS_DIR")
            .unwrap_or_else(|_| format!("{}/deps", env!("CARGO_MANIFEST_DIR"))),
    );
    let lib = deps.join("mujoco/lib/libmujoco.so");
    let mut missing: Vec<String> = Vec::new();
    if !lib.exists() {
        missing.push(lib.display().to_string());
    }
    for a in ASSETS {
        let p = deps.join("assets").join(a);
        println!("cargo::rerun-if-changed={}", p.display());
        if !p.exists() {
            missing.push(p.display().to_string());
        }
    }
    if !missing.is_empty() {
        panic!(
            "\n\nMuJoCo or the task model files are missing:\n  {}\n\
             Run `make deps` (it downloads MuJoCo 3.17.0 and the gymnasium / dm_control model \
             files from PyPI into deps/), then build again.\n\n",
            missing.join("\n  ")
        );
    }
    println!(
        "cargo::rustc-env=LMBOPE_ASSETS_DIR={}",
        deps.join("assets").display()
    );
    println!(
        "cargo::rustc-link-arg=-Wl,-rpath,{}",
        deps.join("mujoco/lib").display()
    );
}
