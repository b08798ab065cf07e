//! Bakes this checkout's set-up folder into the binary, so that `target/release/seeswitch`
//! (or a copy installed with `cargo install --path .`) finds the files `.ci/setup.sh` made
//! without `ORT_DYLIB_PATH` / `SEESWITCH_MODEL` set: `SEESWITCH_BUILT_DEPS` is the absolute
//! `.deps/` of the checkout it was built from (configuration and environment override it;
//! `seeswitch doctor` shows what was found). libmujoco gets an absolute rpath for the same
//! reason (the `$ORIGIN` ones in `.cargo/config.toml` only hold inside `target/`).

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let deps = root.join(".deps");
    println!("cargo::rustc-env=SEESWITCH_BUILT_DEPS={}", deps.display());
    println!(
        "cargo::rustc-link-arg-bins=-Wl,-rpath,{}",
        deps.join("mujoco").display()
    );
    println!("cargo::rerun-if-changed=build.rs");
}
