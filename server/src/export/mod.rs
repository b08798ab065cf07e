//! Sessions as MCAP files (the robotics log format), for Foxglove, Rerun and any MCAP reader:
//! every observation's eye-in-hand frame (`foxglove.CompressedImage`), the arm's pose
//! (`foxglove.PoseInFrame`) and its transform on `/tf` (`foxglove.FrameTransforms`), the
//! gripper (`foxglove.JointStates`), one `foxglove.Log` per decision, per record event and
//! per anomaly, and every step whole (`seeswitch.v1.SessionStep`). Messages are protobuf; a
//! channel's schema is the `FileDescriptorSet` its message is defined in. A whole task
//! ([`task_to_mcap`]) adds its events (`/seeswitch/task`) and its demonstrations' and
//! recoveries' samples (`/teaching/image`, `/teaching/pose`, `/teaching/gripper`; a
//! recording's last sample at its event's time, each before it one 20 Hz period earlier) to
//! every session of the task.
//!
//! Invariant: one clock. A step is stamped when the server received its observation
//! (`Step::received_us`; in records written before steps carried it, when its chunk was
//! appended), an event with its log time; messages are written in that order, in zstd chunks.
//! Frames are read from the blob store as they are written, never all at once.
//!
//! [`lerobot`] writes a task's recordings as a LeRobot v3.0 dataset instead.

pub mod lerobot;
mod out;
mod plan;
mod text;

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use seeswitch_migrations::Schema;

use crate::codec::CodecError;
use crate::execution::{read_session, ExecError};
use seeswitch_store::{BlobStore, EventStore, StoreError};

pub use out::Exported;

/// Why a session could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// No such session in the store.
    #[error("no session '{0}' in this store: `seeswitch replay --all-sessions --task T` and `History.ListSessions` list them")]
    NoSession(String),
    /// No such task in the store.
    #[error("no task '{0}' in this store: `seeswitch history --summary` lists the tasks")]
    NoTask(String),
    /// The session's record or task could not be read.
    #[error(transparent)]
    Exec(#[from] ExecError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stored event does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// A frame a step names is missing.
    #[error("blob {0} of the session is missing from the store: run `seeswitch store verify`")]
    MissingBlob(seeswitch_digest::Digest),
    /// Writing the MCAP failed.
    #[error("writing MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// Writes session `session` of `store` as MCAP to `out`.
pub fn session_to_mcap<W: Write + Seek>(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    session: &str,
    out: W,
) -> Result<Exported, ExportError> {
    let schema = Schema::seeswitch();
    let record = read_session(store, &schema, session)?
        .ok_or_else(|| ExportError::NoSession(session.to_string()))?;
    let (task, robot, graph_version, _) = record
        .started()
        .ok_or_else(|| ExportError::NoSession(session.to_string()))?;
    let anomalies = plan::session_anomalies(store, &schema, task, session)?;
    let planned = plan::session_plan(&record, anomalies);

    let mut meta = BTreeMap::new();
    meta.insert("session".to_string(), session.to_string());
    meta.insert("task".to_string(), task.to_string());
    meta.insert("robot".to_string(), robot.to_string());
    meta.insert("graph_version".to_string(), graph_version.to_string());
    write(out, meta, blobs, &planned)
}

/// Writes every event, demonstration and session of task `task` as MCAP to `out`.
pub fn task_to_mcap<W: Write + Seek>(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    task: &str,
    out: W,
) -> Result<Exported, ExportError> {
    let schema = Schema::seeswitch();
    let id = seeswitch_domain::graph::TaskId::new(task.to_string())
        .map_err(|_| ExportError::NoTask(task.to_string()))?;
    if store.stream_version(task)?.is_none() {
        return Err(ExportError::NoTask(task.to_string()));
    }
    let planned = plan::task_plan(store, blobs, &schema, &id)?;
    let meta = BTreeMap::from([("task".to_string(), task.to_string())]);
    write(out, meta, blobs, &planned)
}

/// The file: `metadata`, then what `planned` makes, in its order.
fn write<W: Write + Seek>(
    out: W,
    metadata: BTreeMap<String, String>,
    blobs: &dyn BlobStore,
    planned: &[plan::Planned],
) -> Result<Exported, ExportError> {
    let mut mcap = out::McapOut::create(out, metadata)?;
    for p in planned {
        mcap.put(blobs, p)?;
    }
    mcap.finish()
}
