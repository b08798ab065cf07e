//! `seeswitch export mcap`: a recorded session as an MCAP file for Foxglove, Rerun or any
//! MCAP reader.

use std::path::PathBuf;

use anyhow::Context;
use seeswitch_server::export::session_to_mcap;

/// What to export.
#[derive(clap::Subcommand)]
pub enum ExportCommand {
    /// One execution session as MCAP: every observation's frame, pose and transform, the
    /// gripper, each decision as a log line, on one clock, in zstd chunks.
    Mcap {
        /// Store directory (the server must not be running on it).
        #[arg(long)]
        store: PathBuf,
        /// The session id (as the robot opened it).
        #[arg(long)]
        session: String,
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
        out,
    } = c;
    let store = crate::store_cmd::open_existing(&store)?;
    let file = std::io::BufWriter::new(
        std::fs::File::create(&out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    let n = session_to_mcap(&store, &store, &session, file)?;
    println!(
        "session {session}: {} frames, {} messages → {}",
        n.frames,
        n.messages,
        out.display()
    );
    Ok(())
}
