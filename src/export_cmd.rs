//! `seeswitch export mcap`: a recorded session, or a whole task (its events, demonstrations
//! and sessions), as an MCAP file for Foxglove, Rerun or any MCAP reader.

use std::path::PathBuf;

use anyhow::Context;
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
}

/// Runs `export …`.
pub fn run(c: ExportCommand) -> anyhow::Result<()> {
    let ExportCommand::Mcap {
        store,
        session,
        task,
        out,
    } = c;
    let store = crate::store_cmd::open_existing(&store)?;
    let file = std::io::BufWriter::new(
        std::fs::File::create(&out).with_context(|| format!("cannot create {}", out.display()))?,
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
