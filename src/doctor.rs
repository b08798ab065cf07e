//! `seeswitch doctor`: what this binary finds of the files it needs, where each came from,
//! and whether the Switcher loads and embeds a frame. Exits non-zero when something is
//! missing, saying what to do.

use std::path::Path;

use seeswitch_switcher::synth::{board_scene, png, render};

use crate::switcher_files::{default_threads, SwitcherFiles, BUILT_DEPS};

/// One line of the report.
fn line(ok: bool, what: &str, detail: impl std::fmt::Display) -> bool {
    println!(
        "{} {what:<22} {detail}",
        if ok { "ok     " } else { "MISSING" }
    );
    ok
}

/// The libmujoco this process loaded (it is linked: a binary that runs has found it).
fn loaded_mujoco() -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| p.contains("libmujoco"))
        .map(str::to_string)
}

/// Checks everything and prints one line each.
pub fn run() -> anyhow::Result<()> {
    println!(
        "seeswitch {} (built from {BUILT_DEPS})",
        env!("CARGO_PKG_VERSION")
    );
    let files = SwitcherFiles::from_env();
    let mut ok = line(files.library.path.is_file(), "ONNX Runtime", &files.library);
    ok &= line(files.model.path.is_file(), "backbone model", &files.model);
    if ok {
        let threads = default_threads();
        match files.load(threads).and_then(|e| {
            let frame = png(&render(224, 224, Some(1), &board_scene(1, 0, 0.0)));
            let t = std::time::Instant::now();
            e.embed(&[&frame], seeswitch_switcher::Input::Colour)?;
            Ok((e.model_digest(), t.elapsed()))
        }) {
            Ok((digest, took)) => {
                let detail = format!("{threads} threads, one frame in {took:.0?}, model {digest}");
                line(true, "Switcher embeds", detail);
            }
            Err(e) => ok &= line(false, "Switcher embeds", format!("{e:#}")),
        }
    }
    let fr3 = seeswitch_sim::scene::fr3_dir(&Default::default());
    ok &= line(
        fr3.join("fr3.xml").is_file(),
        "FR3 model (sim)",
        format!("{} (SEESWITCH_FR3_DIR overrides)", fr3.display()),
    );
    let mujoco = loaded_mujoco().unwrap_or_else(|| "linked, not mapped yet".into());
    line(true, "libmujoco (sim)", mujoco);
    let grpcurl = Path::new(BUILT_DEPS).join("bin/grpcurl");
    println!(
        "{} {:<22} {} (tests and examples only)",
        if grpcurl.is_file() {
            "ok     "
        } else {
            "absent "
        },
        "grpcurl",
        grpcurl.display()
    );
    anyhow::ensure!(ok, "something the service needs is missing: run .ci/setup.sh in the checkout this binary was built from, or name the files (seeswitch serve --help)");
    Ok(())
}
