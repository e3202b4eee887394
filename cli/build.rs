//! Sets an rpath so that `lmbope` finds `libmujoco.so` (fetched by `make deps`) without
//! `LD_LIBRARY_PATH`. The core crate's build script checks that the files are there.
fn main() {
    println!("cargo::rerun-if-env-changed=LMBOPE_DEPS_DIR");
    let deps = std::env::var("LMBOPE_DEPS_DIR")
        .unwrap_or_else(|_| format!("{}/../deps", env!("CARGO_MANIFEST_DIR")));
    println!("cargo::rustc-link-arg=-Wl,-rpath,{deps}/mujoco/lib");
}
