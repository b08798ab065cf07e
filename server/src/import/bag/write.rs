//! A [`Demonstration`] read from a file, written as a task's initial demonstration into a
//! stopped server's store — or described for a running server's `Teaching` service, which
//! applies the same checks ([`Target::command_id`] makes both idempotent alike).

use seeswitch_digest::Digest;
use seeswitch_domain::graph::{
    validate_samples, Command, GraphError, InvalidId, Modality, PartId, Recording, RecordingId,
    TaskId, DEFAULT_WINDOW,
};
use seeswitch_domain::principal::IMPORT_MCAP_ACTOR;
use seeswitch_store::{BlobStore, StoreError};

use super::Demonstration;
use crate::codec;
use crate::projection::{AsOf, ProjectionError};
use crate::recording_blobs::store_recording;
use crate::tasks::{CommandMeta, CommandOutcome, TaskError, Tasks};

/// Where an imported demonstration goes.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// The task (created if it does not exist).
    pub task: TaskId,
    /// The name a created task gets.
    pub name: String,
    /// The part the demonstration becomes.
    pub part: PartId,
    /// The recording's id.
    pub recording: RecordingId,
    /// How it was taught.
    pub modality: Modality,
}

/// Why a demonstration could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The samples break a domain rule (e.g. a pose outside the workspace).
    #[error(transparent)]
    Samples(#[from] GraphError),
    /// The task refused the command.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// An id derived from the file is not valid.
    #[error(transparent)]
    Id(#[from] InvalidId),
}

impl Target {
    /// The command id of recording `demo` here: the same file imported into the same place
    /// again is a retry of the same command (it writes nothing new).
    pub fn command_id(&self, demo: &Demonstration) -> String {
        let trajectory = Digest::of(&codec::encode_trajectory(&demo.samples()));
        let key = format!(
            "{}\n{}\n{}\n{}\n{trajectory}",
            self.task,
            self.part,
            self.recording,
            codec::modality_to_pb(self.modality) as i32
        );
        format!(
            "import-mcap-{}",
            &Digest::of(key.as_bytes()).to_string()[..32]
        )
    }

    /// The command id of the task's creation, when the import creates it.
    pub fn create_command_id(&self, demo: &Demonstration) -> String {
        format!("{}-create", self.command_id(demo))
    }
}

/// Writes `demo` into `tasks`' store (its frames and trajectory into `blobs`) as the initial
/// demonstration of `target`'s task, creating the task if it has no events. The command is
/// decided on the latest graph before any blob is stored, so a refusal (the task has its
/// initial demonstration already, the samples break a rule) writes nothing; the same file
/// imported again is a retry and writes nothing new.
pub fn store_demonstration(
    tasks: &Tasks,
    blobs: &dyn BlobStore,
    demo: &Demonstration,
    target: &Target,
) -> Result<CommandOutcome, WriteError> {
    let samples = demo.samples();
    validate_samples(&samples)?;
    let recording = Recording {
        id: target.recording.clone(),
        trajectory: Digest::of(&codec::encode_trajectory(&samples)),
        len: samples.len() as u32,
        modality: target.modality,
    };
    let record = Command::RecordDemonstration {
        recording: recording.clone(),
        part: target.part.clone(),
        recovery: None,
    };
    let exists = match tasks.projection().graph(target.task.as_str(), AsOf::Latest) {
        Ok(graph) => {
            let retry = graph.recordings().get(&target.recording) == Some(&recording);
            if !retry {
                graph.handle(record.clone())?;
            }
            true
        }
        Err(ProjectionError::UnknownTask(_)) => false,
        Err(other) => return Err(TaskError::from(other).into()),
    };
    let meta = |command_id: String, blob_refs| CommandMeta {
        command_id,
        actor: IMPORT_MCAP_ACTOR.to_string(),
        correlation_id: String::new(),
        expected_version: None,
        blob_refs,
    };
    let frames = demo.frames.iter().map(Vec::as_slice);
    let stored = store_recording(blobs, recording.id, recording.modality, &samples, frames)?;
    debug_assert_eq!(stored.recording.trajectory, recording.trajectory);
    if !exists {
        let create = Command::CreateTask {
            name: target.name.clone(),
            context_window: DEFAULT_WINDOW,
        };
        let id = target.create_command_id(demo);
        tasks.execute(&target.task, create, &meta(id, vec![]))?;
    }
    let id = target.command_id(demo);
    Ok(tasks.execute(&target.task, record, &meta(id, stored.blob_refs))?)
}
