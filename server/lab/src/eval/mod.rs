//! `seeswitch eval …`: the paper's experiments (Sec. V). Each writes a JSON of all its
//! numbers and PNG plots into `--out`, prints a table like the paper's, shows progress, and
//! gives the same numbers for the same seed.

pub mod ds_windows;
pub mod growing;
pub mod plot;

use std::path::Path;

use anyhow::Context;
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};

/// The experiments.
#[derive(Subcommand)]
pub enum EvalCommand {
    /// Sec. V-A: decision success of every head and the two baselines as the competing
    /// decision-state classes grow from 2 to 8 (one demonstration each). Heads: mean, concat,
    /// attn-{hard,soft}-{mean,max}, their time-aligned decisions as execution makes them
    /// (mean@t, concat@t, attn-hard-mean@t), mil, keypoint, aegp; a `mean` head trained on
    /// shuffled labels is the chance control.
    GrowingClasses(growing::GrowingArgs),
    /// Sec. V-B on a store's recorded sessions: per DS-window dataset, branch selection
    /// trained on 1 and 3 recordings per class (whole-window and time-aligned), anomaly
    /// detection (root part in-distribution), per-DS accuracy histograms, and the estimated
    /// autonomous success per task.
    DsWindows(ds_windows::DsWindowsArgs),
}

/// Runs one experiment.
pub fn run(cmd: EvalCommand, host: &crate::Host<'_>) -> anyhow::Result<()> {
    match cmd {
        EvalCommand::GrowingClasses(a) => growing::run(a, host),
        EvalCommand::DsWindows(a) => ds_windows::run(a, host),
    }
}

/// A progress bar on stderr.
fn bar(len: u64, what: &'static str) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({eta})")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    b.set_prefix(what);
    b
}

/// Writes `value` as pretty JSON.
fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))
}
