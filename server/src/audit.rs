//! The log as people read it (`History.Audit`, `seeswitch history`): one line per task
//! event — when, who, through which modality, what it did, the graph version it made —
//! filtered by task, principal, kind and time.
//!
//! Architecture Invariant: a line is made from the stored event (its envelope and its payload,
//! old schema versions through the upcasters) and the trajectory blob a demonstration names,
//! so the history a server streams and the one read from its stopped store are the same lines.

use seeswitch_domain::graph::{TaskEvent, TeachingMetrics};
use seeswitch_migrations::Schema;
use seeswitch_store::{BlobStore, RecordedEvent};

use crate::codec::{self, CodecError};
use crate::recording_blobs::{read_samples, ReadError};

/// One task event, as a person reads it.
#[derive(Clone, Debug, PartialEq)]
pub struct AuditLine {
    /// Its global position in the log.
    pub position: u64,
    /// When the store accepted it, µs since the Unix epoch.
    pub time_us: i64,
    /// The principal that appended it.
    pub actor: String,
    /// The modality of the recording it carries (`kinesthetic`, …, `scripted`); empty when
    /// it carries none.
    pub modality: String,
    /// Its type (`DemonstrationRecorded`, …).
    pub kind: String,
    /// The id of the recording it carries; empty when it carries none.
    pub recording: String,
    /// The task.
    pub task: String,
    /// The graph version it made: the task's event count with it.
    pub version: u64,
    /// What it did.
    pub what: String,
    /// A demonstration's or recovery's teaching metrics, from its trajectory.
    pub metrics: Option<TeachingMetrics>,
}

/// Which lines to keep: every set field must match.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AuditFilter {
    /// Only this task's.
    pub task: Option<String>,
    /// Only those this principal appended.
    pub principal: Option<String>,
    /// Only these kinds (event types); all when empty.
    pub kinds: Vec<String>,
    /// Only those recorded at or after this time (µs since the Unix epoch).
    pub since_us: Option<i64>,
    /// Only those recorded before this time.
    pub until_us: Option<i64>,
}

impl AuditFilter {
    /// Whether `e`'s envelope (stream, actor, type, time) passes: decided before decoding.
    pub fn admits(&self, e: &RecordedEvent) -> bool {
        codec::EVENT_TYPES.contains(&e.event.event_type.as_str())
            && self.task.as_ref().is_none_or(|t| *t == e.stream)
            && self.principal.as_ref().is_none_or(|p| *p == e.event.actor)
            && (self.kinds.is_empty() || self.kinds.contains(&e.event.event_type))
            && self.since_us.is_none_or(|s| e.recorded_at_us >= s)
            && self.until_us.is_none_or(|u| e.recorded_at_us < u)
    }

    /// The kinds that are not event types this build knows, for a caller to refuse.
    pub fn unknown_kinds(&self) -> Vec<&str> {
        self.kinds
            .iter()
            .map(String::as_str)
            .filter(|k| !codec::EVENT_TYPES.contains(k))
            .collect()
    }
}

/// Why a line could not be made.
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    /// The event does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// A demonstration's trajectory could not be read.
    #[error("the trajectory of the demonstration at position {position}: {source}")]
    Trajectory {
        /// The event's position.
        position: u64,
        /// Why.
        source: ReadError,
    },
}

/// The line of `e` if `filter` admits it, a demonstration's metrics read from its trajectory
/// in `blobs`; an event that does not decode is an error (the log is damaged or newer than
/// this build).
pub fn line_of(
    schema: &Schema,
    blobs: &dyn BlobStore,
    filter: &AuditFilter,
    e: &RecordedEvent,
) -> Result<Option<AuditLine>, AuditError> {
    if !filter.admits(e) {
        return Ok(None);
    }
    let event = codec::decode_stored(
        schema,
        &e.event.event_type,
        e.event.schema_version,
        &e.event.payload,
    )?;
    Ok(Some(AuditLine {
        position: e.position,
        time_us: e.recorded_at_us,
        actor: e.event.actor.clone(),
        modality: event
            .modality()
            .map(|m| m.name().to_string())
            .unwrap_or_default(),
        kind: e.event.event_type.clone(),
        recording: event
            .recording()
            .map(|r| r.id.to_string())
            .unwrap_or_default(),
        task: e.stream.clone(),
        version: e.version + 1,
        what: event.describe(),
        metrics: teaching_metrics(blobs, e.position, &event)?,
    }))
}

/// The teaching metrics of a demonstration or recovery, from its trajectory blob.
fn teaching_metrics(
    blobs: &dyn BlobStore,
    position: u64,
    event: &TaskEvent,
) -> Result<Option<TeachingMetrics>, AuditError> {
    let recording = match event {
        TaskEvent::DemonstrationRecorded { recording, .. }
        | TaskEvent::BranchAdded { recording, .. } => recording,
        _ => return Ok(None),
    };
    let samples = read_samples(blobs, &recording.trajectory)
        .map_err(|source| AuditError::Trajectory { position, source })?;
    Ok(Some(TeachingMetrics::of(&samples)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_domain::graph::TaskEvent;
    use seeswitch_store::{BlobStore, NewEvent};

    fn recorded(stream: &str, actor: &str, at: i64, event: &TaskEvent) -> RecordedEvent {
        let (event_type, payload) = codec::encode(event);
        RecordedEvent {
            position: 7,
            stream: stream.into(),
            version: 1,
            recorded_at_us: at,
            event: NewEvent {
                id: "e".into(),
                event_type: event_type.into(),
                schema_version: Schema::seeswitch().current_version(event_type).unwrap(),
                actor: actor.into(),
                correlation_id: String::new(),
                payload,
                blob_refs: vec![],
            },
        }
    }

    #[test]
    fn a_task_event_reads_as_who_did_what_and_the_version_it_made() {
        use seeswitch_domain::graph::testkit::{part, recording};
        let demo = TaskEvent::DemonstrationRecorded {
            recording: recording("d0", 40),
            part: part("s0"),
        };
        let blobs = seeswitch_store::MemoryStore::default();
        let demo = match demo {
            TaskEvent::DemonstrationRecorded {
                mut recording,
                part,
            } => {
                let samples: Vec<_> = (0..41)
                    .map(|t| seeswitch_domain::graph::Sample {
                        t,
                        pose: seeswitch_domain::graph::Pose {
                            position: [0.4 + 0.01 * f64::from(t), 0.0, 0.3],
                            orientation: [1.0, 0.0, 0.0, 0.0],
                        },
                        gripper: 0.0,
                        frame: seeswitch_digest::Digest::of(b"f"),
                    })
                    .collect();
                recording.trajectory = blobs.put_blob(&codec::encode_trajectory(&samples)).unwrap();
                TaskEvent::DemonstrationRecorded { recording, part }
            }
            _ => unreachable!(),
        };
        let e = recorded("peg", "teacher:alice", 100, &demo);
        let line = line_of(&Schema::seeswitch(), &blobs, &AuditFilter::default(), &e)
            .unwrap()
            .unwrap();
        let m = line.metrics.expect("a demonstration's metrics");
        assert!(
            (m.duration_s - 2.0).abs() < 1e-9 && (m.path_length_m - 0.4).abs() < 1e-9,
            "{m:?}"
        );
        assert_eq!(
            (line.actor.as_str(), line.kind.as_str(), line.task.as_str()),
            ("teacher:alice", "DemonstrationRecorded", "peg")
        );
        assert_eq!((line.version, line.time_us), (2, 100));
        assert!(line.what.contains("d0 (40 samples)"), "{}", line.what);
        assert!(!line.modality.is_empty());

        let only = |f: AuditFilter| {
            line_of(&Schema::seeswitch(), &blobs, &f, &e)
                .unwrap()
                .is_some()
        };
        assert!(only(AuditFilter {
            principal: Some("teacher:alice".into()),
            since_us: Some(100),
            ..Default::default()
        }));
        assert!(!only(AuditFilter {
            task: Some("other".into()),
            ..Default::default()
        }));
        assert!(!only(AuditFilter {
            kinds: vec!["RolloutRecorded".into()],
            ..Default::default()
        }));
        assert!(!only(AuditFilter {
            until_us: Some(100),
            ..Default::default()
        }));
        // A session's or a principal's event is not a task's line.
        let mut session = e.clone();
        session.event.event_type = "ExecutionStarted".into();
        assert!(line_of(
            &Schema::seeswitch(),
            &blobs,
            &AuditFilter::default(),
            &session
        )
        .unwrap()
        .is_none());
        let f = AuditFilter {
            kinds: vec!["BranchAdded".into(), "Nonsense".into()],
            ..Default::default()
        };
        assert_eq!(f.unknown_kinds(), vec!["Nonsense"]);
    }
}
