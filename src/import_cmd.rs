//! `seeswitch import npz DIR --store DIR`: the authors' recordings as task graphs;
//! `seeswitch import mcap FILE --task T`: a demonstration recorded elsewhere (a ROS 2 bag, a
//! Foxglove recording), into a stopped server's store or through a running server.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use crate::store_location::OpenStore;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use seeswitch_server::import::folder::{import_folder, ImportProgress, ImportStage};
use seeswitch_server::projection::Projection;
use seeswitch_server::tasks::Tasks;
use seeswitch_store::EventStore;

/// Import subcommands.
#[derive(clap::Subcommand)]
pub enum ImportCommand {
    /// Import a folder of the authors' `.npz` recordings (one task per
    /// `<user>_<modality>_<task>`); re-running it writes nothing new.
    Npz {
        /// The folder of `.npz` files.
        dir: PathBuf,
        /// Directory of the store (created if missing).
        #[arg(long)]
        store: PathBuf,
    },
    /// Import a demonstration recorded elsewhere: a ROS 2 bag in MCAP (CDR
    /// `sensor_msgs/msg/CompressedImage` or `Image`, `geometry_msgs/msg/PoseStamped`,
    /// `sensor_msgs/msg/JointState`) or a Foxglove recording (protobuf `foxglove.*`),
    /// resampled to 20 Hz, as a task's initial demonstration (the task is created if new).
    /// Re-running it writes nothing new.
    Mcap(Box<crate::import_mcap::McapArgs>),
}

/// Snapshot interval of the import's projection: each command re-reads its task's latest
/// graph, so a short interval keeps that replay to a few events.
const SNAPSHOT_EVERY: u64 = 16;

/// Runs an import subcommand.
pub fn run(c: ImportCommand) -> anyhow::Result<()> {
    match c {
        ImportCommand::Npz { dir, store } => import_npz(&dir, &store),
        ImportCommand::Mcap(args) => crate::import_mcap::run(*args),
    }
}

fn import_npz(dir: &Path, store_dir: &Path) -> anyhow::Result<()> {
    let started = Instant::now();
    let store = OpenStore::open_dir(store_dir)
        .with_context(|| format!("opening the store in {}", store_dir.display()))?;
    let events: Arc<dyn EventStore> = store.clone();
    let tasks = Tasks::new(
        events.clone(),
        Arc::new(Projection::new(events, SNAPSHOT_EVERY)),
    );
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{msg:>9} [{bar:40}] {pos}/{len} files ({eta})")
            .expect("the template is valid")
            .progress_chars("=> "),
    );
    let progress = |p: ImportProgress| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        bar.set_message(match p.stage {
            ImportStage::Checking => "checking",
            ImportStage::Writing => "writing",
        });
    };
    let result = import_folder(dir, &tasks, &*store, &progress);
    bar.finish_and_clear();
    let r = result.with_context(|| {
        format!(
            "importing {} (a bad file stops the import before anything is written; after a \
             store failure, re-running resumes where it stopped)",
            dir.display()
        )
    })?;
    println!("imported {} into {}", dir.display(), store_dir.display());
    println!(
        "  groups     {} ({} written, {} already imported)",
        r.groups,
        r.groups_written,
        r.groups - r.groups_written
    );
    println!("  files      {}", r.files);
    println!("  parts      {}", r.parts);
    println!("  DSs        {}", r.decision_states);
    println!("  rollouts   {}", r.rollouts);
    println!(
        "  blobs      {} referenced by new events, {} new to the store",
        r.blobs_referenced, r.blobs_stored
    );
    println!("  events     {} written", r.events_written);
    println!("  elapsed    {:.2?}", started.elapsed());
    if r.events_written == 0 {
        println!("nothing to write: the folder was already imported");
    }
    Ok(())
}
