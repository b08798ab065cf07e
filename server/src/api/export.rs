//! `History.Export`: a session or a task exported by the server from its own store — the
//! same files `seeswitch export` writes offline — into a private temporary directory, then
//! streamed file by file in bounded chunks. The directory goes when the stream ends.
//!
//! Invariant: a request is checked (what, format, ids) before anything is written, and a
//! missing session or task is `NOT_FOUND`; the stream holds at most [`CHUNK_BYTES`] ×
//! [`BUFFER`] bytes in memory, whatever the export's size.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use seeswitch_proto::v1::{export_request::What, ExportChunk, ExportFormat, ExportRequest};
use seeswitch_store::{BlobStore, EventStore};
use tokio_stream::wrappers::ReceiverStream;
use tonic::Status;

use super::convert::{command_id, task_id};
use crate::export::lerobot::{task_to_lerobot, LerobotError};
use crate::export::{session_to_mcap, task_to_mcap, ExportError};

/// Bytes of a file in one chunk.
pub const CHUNK_BYTES: usize = 1 << 20;
/// Chunks a slow reader may have unread before the server waits for it.
pub const BUFFER: usize = 4;

/// The stream of an export's chunks.
pub type ExportStream = ReceiverStream<Result<ExportChunk, Status>>;

/// What a request asks for, checked.
enum Asked {
    SessionMcap(String),
    TaskMcap(String),
    TaskLerobot(String),
}

fn asked(req: ExportRequest) -> Result<Asked, Status> {
    let format = ExportFormat::try_from(req.format).unwrap_or(ExportFormat::Unspecified);
    match (req.what, format) {
        (_, ExportFormat::Unspecified) => Err(Status::invalid_argument(
            "format: MCAP (a session or a task) or LEROBOT (a task)",
        )),
        (None, _) => Err(Status::invalid_argument(
            "name a session or a task to export",
        )),
        // A session id follows the rules Execution opened it by.
        (Some(What::Session(s)), ExportFormat::Mcap) => Ok(Asked::SessionMcap(command_id(s)?)),
        (Some(What::Session(_)), ExportFormat::Lerobot) => Err(Status::invalid_argument(
            "a LeRobot dataset is a task's: name a task (a session exports as MCAP)",
        )),
        (Some(What::Task(t)), format) => {
            let t = task_id(t)?.to_string();
            Ok(match format {
                ExportFormat::Lerobot => Asked::TaskLerobot(t),
                _ => Asked::TaskMcap(t),
            })
        }
    }
}

/// Starts the export `req` asks for.
pub async fn export(
    store: Arc<dyn EventStore>,
    blobs: Arc<dyn BlobStore>,
    req: ExportRequest,
) -> Result<ExportStream, Status> {
    let asked = asked(req)?;
    let dir = tempfile::Builder::new()
        .prefix("seeswitch-export-")
        .tempdir()
        .map_err(|e| Status::unavailable(format!("no room for the export: {e}")))?;
    let root = dir.path().to_path_buf();
    let written = tokio::task::spawn_blocking(move || write(&*store, &*blobs, &asked, &root))
        .await
        .map_err(|_| Status::internal("the export stopped"))??;
    let (tx, rx) = tokio::sync::mpsc::channel(BUFFER);
    tokio::task::spawn_blocking(move || {
        let _keep = dir; // removed when the stream has been sent
        for (relative, path) in written {
            if let Err(status) = send_file(&tx, &relative, &path) {
                let _ = tx.blocking_send(Err(status));
                return;
            }
        }
    });
    Ok(ReceiverStream::new(rx))
}

/// Writes the export under `root`; its files, relative (with `/`) and absolute.
fn write(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    asked: &Asked,
    root: &Path,
) -> Result<Vec<(String, PathBuf)>, Status> {
    let mcap = |name: &str| -> Result<(std::io::BufWriter<std::fs::File>, PathBuf), Status> {
        let path = root.join(format!("{name}.mcap"));
        let file = std::fs::File::create(&path)
            .map_err(|e| Status::unavailable(format!("no room for the export: {e}")))?;
        Ok((std::io::BufWriter::new(file), path))
    };
    match asked {
        Asked::SessionMcap(s) => {
            let (out, path) = mcap(s)?;
            session_to_mcap(store, blobs, s, out).map_err(export_status)?;
            Ok(vec![(format!("{s}.mcap"), path)])
        }
        Asked::TaskMcap(t) => {
            let (out, path) = mcap(t)?;
            task_to_mcap(store, blobs, t, out).map_err(export_status)?;
            Ok(vec![(format!("{t}.mcap"), path)])
        }
        Asked::TaskLerobot(t) => {
            let out = root.join("dataset");
            task_to_lerobot(store, blobs, t, &out).map_err(lerobot_status)?;
            files_under(&out)
        }
    }
}

fn export_status(e: ExportError) -> Status {
    match e {
        ExportError::NoSession(_) | ExportError::NoTask(_) => Status::not_found(e.to_string()),
        e => Status::data_loss(format!("the export cannot be written: {e}")),
    }
}

fn lerobot_status(e: LerobotError) -> Status {
    match e {
        LerobotError::NoTask(_) => Status::not_found(e.to_string()),
        LerobotError::NoRecordings(_) | LerobotError::FrameShape { .. } => {
            Status::failed_precondition(e.to_string())
        }
        e => Status::data_loss(format!("the dataset cannot be written: {e}")),
    }
}

/// Every file under `root`, sorted, with its path relative to `root`.
fn files_under(root: &Path) -> Result<Vec<(String, PathBuf)>, Status> {
    let mut out = Vec::new();
    let mut dirs = vec![root.to_path_buf()];
    let io = |e: std::io::Error| Status::unavailable(format!("reading the export: {e}"));
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            if path.is_dir() {
                dirs.push(path);
            } else {
                let relative = path.strip_prefix(root).expect("under root");
                let parts: Vec<String> = relative
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push((parts.join("/"), path));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Sends the file at `path` as `relative`, in chunks; `Err` when it cannot be read.
fn send_file(
    tx: &tokio::sync::mpsc::Sender<Result<ExportChunk, Status>>,
    relative: &str,
    path: &Path,
) -> Result<(), Status> {
    let io = |e: std::io::Error| Status::unavailable(format!("reading {relative}: {e}"));
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut buf = vec![0u8; CHUNK_BYTES];
    loop {
        let n = read_full(&mut file, &mut buf).map_err(io)?;
        let end_of_file = n < CHUNK_BYTES;
        let chunk = ExportChunk {
            path: relative.to_string(),
            data: buf[..n].to_vec(),
            end_of_file,
        };
        if tx.blocking_send(Ok(chunk)).is_err() {
            return Ok(()); // the client went away
        }
        if end_of_file {
            return Ok(());
        }
    }
}

/// Fills `buf` from `file` as far as it goes; the bytes read.
fn read_full(file: &mut std::fs::File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}
