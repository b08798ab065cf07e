//! `seeswitch export mcap`: a recorded session, or a whole task (its events, demonstrations
//! and sessions), as an MCAP file for Foxglove, Rerun or any MCAP reader. `seeswitch export
//! lerobot`: a task's recordings as a LeRobot v3.0 dataset, to train policies from.

use std::path::{Path, PathBuf};

use anyhow::Context;
use seeswitch_server::export::lerobot::task_to_lerobot;
use seeswitch_server::export::{session_to_mcap, task_to_mcap};

/// What to export.
#[derive(clap::Subcommand)]
pub enum ExportCommand {
    /// One execution session, or a whole task, as MCAP: every observation's frame, pose and
    /// transform, the gripper, each decision as a log line (and for a task its events and
    /// its demonstrations' samples), on one clock, in zstd chunks.
    Mcap {
        /// Store directory (the server must not be running on it).
        #[arg(long)]
        store: PathBuf,
        /// The session id (as the robot opened it).
        #[arg(long, required_unless_present = "task", conflicts_with = "task")]
        session: Option<String>,
        /// A task: its events, demonstrations and every session.
        #[arg(long)]
        task: Option<String>,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// A task's recordings (its demonstration, recoveries and execution rollouts) as a
    /// LeRobot v3.0 dataset: one episode per recording, frames as image columns of the
    /// Parquet data files, 20 fps; `action` is the next sample's state.
    Lerobot {
        /// Store directory (the server must not be running on it).
        #[arg(long)]
        store: PathBuf,
        /// The task.
        #[arg(long)]
        task: String,
        /// The dataset directory: new, empty, or an earlier export of the same task (which
        /// it replaces).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs `export …`.
pub fn run(c: ExportCommand) -> anyhow::Result<()> {
    match c {
        ExportCommand::Mcap {
            store,
            session,
            task,
            out,
        } => mcap(&store, session, task, &out),
        ExportCommand::Lerobot { store, task, out } => lerobot(&store, &task, &out),
    }
}

/// `export lerobot`.
fn lerobot(store: &Path, task: &str, out: &Path) -> anyhow::Result<()> {
    let store = crate::store_cmd::open_existing(store)?;
    let n = task_to_lerobot(&store, &store, task, out)?;
    println!(
        "task {task}: {} episodes, {} frames, {} data files → {}",
        n.episodes,
        n.frames,
        n.files,
        out.display()
    );
    Ok(())
}

/// `export mcap`.
fn mcap(
    store: &Path,
    session: Option<String>,
    task: Option<String>,
    out: &Path,
) -> anyhow::Result<()> {
    let store = crate::store_cmd::open_existing(store)?;
    let file = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    let (what, n) = match (session, task) {
        (Some(s), _) => (
            format!("session {s}"),
            session_to_mcap(&store, &store, &s, file)?,
        ),
        (None, Some(t)) => (format!("task {t}"), task_to_mcap(&store, &store, &t, file)?),
        (None, None) => unreachable!("clap requires --session or --task"),
    };
    println!(
        "{what}: {} frames, {} messages → {}",
        n.frames,
        n.messages,
        out.display()
    );
    Ok(())
}
