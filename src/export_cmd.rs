//! `seeswitch export mcap`: a recorded session, or a whole task (its events, demonstrations
//! and sessions), as an MCAP file for Foxglove, Rerun or any MCAP reader. `seeswitch export
//! lerobot`: a task's recordings as a LeRobot v3.0 dataset, to train policies from. Either
//! from a stopped server's store, or made by a running server (`History.Export`) and
//! streamed here.

use std::io::Write;
use std::path::{Component, Path, PathBuf};

use anyhow::Context;
use seeswitch_client::HistoryClient;
use seeswitch_proto::v1::{export_request::What, ExportFormat, ExportRequest};
use seeswitch_server::export::lerobot::task_to_lerobot;
use seeswitch_server::export::{session_to_mcap, task_to_mcap};

use crate::source::Source;

/// What to export.
#[derive(clap::Subcommand)]
pub enum ExportCommand {
    /// One execution session, or a whole task, as MCAP: every observation's frame, pose and
    /// transform, the gripper, each decision as a log line (and for a task its events and
    /// its demonstrations' samples), on one clock, in zstd chunks.
    Mcap {
        /// The session id (as the robot opened it).
        #[arg(long, required_unless_present = "task", conflicts_with = "task")]
        session: Option<String>,
        /// A task: its events, demonstrations and every session.
        #[arg(long)]
        task: Option<String>,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
        /// Where from.
        #[command(flatten)]
        source: Source,
    },
    /// A task's recordings (its demonstration, recoveries and execution rollouts) as a
    /// LeRobot v3.0 dataset: one episode per recording, frames as image columns of the
    /// Parquet data files, 20 fps; `action` is the next sample's state.
    Lerobot {
        /// The task.
        #[arg(long)]
        task: String,
        /// The dataset directory: new, empty, or (from a store) an earlier export of the same
        /// task, which it replaces.
        #[arg(long)]
        out: PathBuf,
        /// Where from.
        #[command(flatten)]
        source: Source,
    },
}

/// Runs `export …`.
pub fn run(c: ExportCommand) -> anyhow::Result<()> {
    match c {
        ExportCommand::Mcap {
            session,
            task,
            out,
            source,
        } => match (&source.store, &source.server) {
            (Some(store), _) => mcap(store, session, task, &out),
            (None, Some(server)) => {
                let what = match (session, task) {
                    (Some(s), _) => What::Session(s),
                    (None, Some(t)) => What::Task(t),
                    (None, None) => unreachable!("clap requires --session or --task"),
                };
                fetch(&source, server, what, ExportFormat::Mcap, &out)
            }
            (None, None) => unreachable!("clap requires --store or --server"),
        },
        ExportCommand::Lerobot { task, out, source } => match (&source.store, &source.server) {
            (Some(store), _) => lerobot(store, &task, &out),
            (None, Some(server)) => fetch(
                &source,
                server,
                What::Task(task),
                ExportFormat::Lerobot,
                &out,
            ),
            (None, None) => unreachable!("clap requires --store or --server"),
        },
    }
}

/// `export lerobot --store`.
fn lerobot(store: &Path, task: &str, out: &Path) -> anyhow::Result<()> {
    let store = crate::store_cmd::open_existing(store)?;
    let n = task_to_lerobot(&*store, &*store, task, out)?;
    println!(
        "task {task}: {} episodes, {} frames, {} data files → {}",
        n.episodes,
        n.frames,
        n.files,
        out.display()
    );
    Ok(())
}

/// `export mcap --store`.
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
            session_to_mcap(&*store, &*store, &s, file)?,
        ),
        (None, Some(t)) => (
            format!("task {t}"),
            task_to_mcap(&*store, &*store, &t, file)?,
        ),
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

/// `export … --server`: the server's export, written to `out` (an MCAP file; a dataset's
/// directory, which must be new or empty).
fn fetch(
    source: &Source,
    server: &str,
    what: What,
    format: ExportFormat,
    out: &Path,
) -> anyhow::Result<()> {
    let dataset = format == ExportFormat::Lerobot;
    if dataset && out.read_dir().is_ok_and(|mut d| d.next().is_some()) {
        anyhow::bail!(
            "{} is not empty: an export through a server writes into a new or empty directory",
            out.display()
        );
    }
    let endpoint = source.endpoint(server)?;
    let request = ExportRequest {
        what: Some(what),
        format: format as i32,
    };
    let rt = tokio::runtime::Runtime::new()?;
    let (files, bytes) = rt.block_on(async {
        let mut history = HistoryClient::connect(&endpoint).await?;
        let mut chunks = history.export(request).await?;
        let mut written = Written::default();
        while let Some(chunk) = chunks.message().await? {
            let path = if dataset {
                out.join(safe_relative(&chunk.path)?)
            } else {
                out.to_path_buf()
            };
            written.write(&path, &chunk.data, chunk.end_of_file)?;
        }
        anyhow::Ok((written.files, written.bytes))
    })?;
    println!(
        "{files} files, {bytes} bytes from {server} → {}",
        out.display()
    );
    Ok(())
}

/// The files written so far, and the one being written.
#[derive(Default)]
struct Written {
    open: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    files: u64,
    bytes: u64,
}

impl Written {
    fn write(&mut self, path: &Path, data: &[u8], end_of_file: bool) -> anyhow::Result<()> {
        if self.open.as_ref().is_none_or(|(p, _)| p != path) {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            self.open = Some((path.to_path_buf(), std::io::BufWriter::new(file)));
        }
        let (_, file) = self.open.as_mut().expect("opened above");
        file.write_all(data)
            .with_context(|| format!("writing {}", path.display()))?;
        self.bytes += data.len() as u64;
        if end_of_file {
            let (_, mut file) = self.open.take().expect("opened above");
            file.flush()?;
            self.files += 1;
        }
        Ok(())
    }
}

/// A server-named path, refused unless it stays inside the output directory.
fn safe_relative(path: &str) -> anyhow::Result<PathBuf> {
    let p = Path::new(path);
    anyhow::ensure!(
        !path.is_empty() && p.components().all(|c| matches!(c, Component::Normal(_))),
        "the server named the file {path:?}, which is not inside the output directory: refused"
    );
    Ok(p.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_may_name_only_paths_inside_the_output() {
        assert!(safe_relative("meta/info.json").is_ok());
        for bad in ["", "/etc/passwd", "../x", "meta/../../x", "./x"] {
            assert!(safe_relative(bad).is_err(), "{bad}");
        }
    }
}
