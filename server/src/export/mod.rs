//! Sessions as MCAP files (the robotics log format), for Foxglove, Rerun and any MCAP reader:
//! every observation's eye-in-hand frame (`foxglove.CompressedImage`), the arm's pose
//! (`foxglove.PoseInFrame`) and its transform on `/tf` (`foxglove.FrameTransforms`), the
//! gripper (`foxglove.JointStates`), one `foxglove.Log` per decision, per record event and
//! per anomaly, and every step whole (`seeswitch.v1.SessionStep`). Messages are protobuf; a
//! channel's schema is the `FileDescriptorSet` its message is defined in.
//!
//! Invariant: one clock. A step is stamped when the server received its observation
//! (`Step::received_us`; in records written before steps carried it, when its chunk was
//! appended), an event with its log time; messages are written in that order, in zstd chunks.
//! Frames are read from the blob store as they are written, never all at once.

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
    let mut mcap = out::McapOut::create(out, meta)?;
    for p in &planned {
        mcap.put(blobs, p)?;
    }
    mcap.finish()
}
