//! Makes libmujoco findable at run time under `cargo run` / `cargo test` of any package that
//! links this crate, whatever the target dir: a link to the library goes into OUT_DIR, and
//! cargo puts the `-L` folders that lie inside the target dir on LD_LIBRARY_PATH of what it
//! runs. (A config `[env] LD_LIBRARY_PATH` does not work: cargo sets that variable itself.)
//! Also fails the build early, saying what to do, when set-up has not fetched the library.

use std::path::PathBuf;

const LIB: &str = "libmujoco.so.3.17.0";

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from) else {
        panic!("MUJOCO_DYNAMIC_LINK_DIR is not set: build from the repository (its .cargo/config.toml sets it) after running .ci/setup.sh");
    };
    let lib = dir.join(LIB);
    if !lib.is_file() {
        panic!(
            "{} is missing: run .ci/setup.sh (it fetches libmujoco 3.17.0 from the mujoco wheel)",
            lib.display()
        );
    }
    println!("cargo::rerun-if-changed={}", lib.display());
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let link = out.join(LIB);
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&lib, &link)
        .unwrap_or_else(|e| panic!("linking {} into {}: {e}", lib.display(), out.display()));
    println!("cargo::rustc-link-search=native={}", out.display());
}
