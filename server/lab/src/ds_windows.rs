//! `seeswitch ds-windows --store DIR [--e N] [--json]`: the DS-window datasets of every task.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use seeswitch_domain::graph::windows::cluster_offsets;
use seeswitch_domain::graph::{ds_window_datasets, DsWindowDataset, TaskGraph};
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_store::EventStore;
use serde::Serialize;

/// Options of `ds-windows`.
#[derive(clap::Args)]
pub struct DsWindowsArgs {
    /// Directory of the store.
    #[arg(long)]
    pub store: PathBuf,
    /// Base window length for clustering the DS timesteps; default: each task's own context window
    /// (10, the paper's `e`, for imported tasks). `--e` is kept as a hidden alias.
    #[arg(long = "context-window", alias = "e")]
    pub context_window: Option<u32>,
    /// Print one JSON document instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One DS-window dataset, as printed.
#[derive(Serialize)]
struct Row {
    task: String,
    start: u32,
    end: u32,
    decision_states: Vec<String>,
    successors: Vec<String>,
    training_frames: u64,
    test_rollouts: usize,
}

#[derive(Serialize)]
struct Document {
    tasks: usize,
    datasets: usize,
    windows: Vec<Row>,
}

/// Lists the DS-window datasets of every task in the store.
pub fn run(a: DsWindowsArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.context_window != Some(0),
        "--context-window must be at least 1 (the paper uses 10)"
    );
    let store: Arc<dyn EventStore> = (host.open_store)(&a.store)?;
    // Each task is read once, at its latest version: snapshots would not be reused.
    let projection = Projection::new(store.clone(), 0);
    let streams: Vec<_> = store
        .streams()
        .context("listing the store's tasks")?
        .into_iter()
        .filter(|(s, _)| !seeswitch_server::principals::is_system_stream(s))
        .collect();
    let mut rows = Vec::new();
    for (task, _) in &streams {
        let g = projection
            .graph(task, AsOf::Latest)
            .with_context(|| format!("rebuilding task '{task}'"))?;
        rows.extend(datasets(&g, a.context_window).iter().map(|d| row(task, d)));
    }
    let doc = Document {
        tasks: streams.len(),
        datasets: rows.len(),
        windows: rows,
    };
    // Written, not printed: a closed pipe (`| head`) is an error to report, not a panic.
    let mut out = std::io::stdout().lock();
    if a.json {
        writeln!(out, "{}", serde_json::to_string(&doc)?)?;
        return Ok(());
    }
    writeln!(
        out,
        "{:<28} {:>11} {:>4} {:>10} {:>8} {:>6}",
        "task", "window", "DSs", "successors", "training", "test"
    )?;
    for r in &doc.windows {
        writeln!(
            out,
            "{:<28} {:>11} {:>4} {:>10} {:>8} {:>6}",
            r.task,
            format!("[{},{}]", r.start, r.end),
            r.decision_states.len(),
            r.successors.len(),
            r.training_frames,
            r.test_rollouts
        )?;
    }
    writeln!(
        out,
        "{} DS-window datasets in {} tasks",
        doc.datasets, doc.tasks
    )?;
    Ok(())
}

/// The DS-window datasets of `g`, its DS timesteps clustered with `e` (default: its own).
pub(crate) fn datasets(g: &TaskGraph, context_window: Option<u32>) -> Vec<DsWindowDataset> {
    let offsets: Vec<u32> = g.decision_states().values().map(|d| d.t).collect();
    ds_window_datasets(
        g,
        &cluster_offsets(&offsets, context_window.unwrap_or(g.context_window())),
    )
}

fn row(task: &str, d: &DsWindowDataset) -> Row {
    Row {
        task: task.to_string(),
        start: d.window.start,
        end: d.window.end,
        decision_states: d.decision_states.iter().map(ToString::to_string).collect(),
        successors: d.successors.iter().map(ToString::to_string).collect(),
        training_frames: d
            .training
            .iter()
            .map(|s| u64::from(s.samples.end - s.samples.start))
            .sum(),
        test_rollouts: d.test.len(),
    }
}
