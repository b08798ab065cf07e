//! The persisted form of domain events: `TaskEvent` <-> (type name, prost payload) of
//! `seeswitch.v1` messages in `events.proto`. Storage adapts to the domain here, so the
//! domain never sees protobuf.
#![warn(missing_docs)]

use prost::Message;
use seeswitch_migrations::Schema;
use seeswitch_proto::v1 as pb;

use seeswitch_digest::{Digest, DigestError};
use seeswitch_domain::graph::{
    AnomalyId, DsId, InvalidId, Modality, PartId, Pose, Recording, RecordingId, Sample, TaskEvent,
};
use seeswitch_store::NewEvent;

pub mod session;

/// Every event type this build can decode.
pub const EVENT_TYPES: [&str; 10] = [
    "TaskCreated",
    "DemonstrationRecorded",
    "RolloutRecorded",
    "AnomalyRaised",
    "AnomalyConfirmed",
    "AnomalyDismissed",
    "DecisionStateInserted",
    "BranchAdded",
    "RolloutAggregated",
    "SwitcherRetrained",
];

/// A stored event that cannot become a [`TaskEvent`].
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// The type name is not one this build knows.
    #[error(
        "unknown event type {0:?}; this build knows {known}: upgrade the server or add an upcaster",
        known = EVENT_TYPES.join(", ")
    )]
    UnknownType(String),
    /// The bytes are not a valid payload of the type.
    #[error("cannot decode a {event_type} payload: {source}")]
    Undecodable {
        /// The event type.
        event_type: &'static str,
        /// What prost reported.
        source: prost::DecodeError,
    },
    /// An id field holds an invalid id.
    #[error("{event_type}: {source}")]
    InvalidId {
        /// The event type.
        event_type: &'static str,
        /// Which id and why.
        source: InvalidId,
    },
    /// A required message field is absent.
    #[error("{event_type}: field {field} is missing")]
    Missing {
        /// The event type.
        event_type: &'static str,
        /// The field.
        field: &'static str,
    },
    /// A trajectory digest of the wrong length.
    #[error("{event_type}: trajectory {source}")]
    BadDigest {
        /// The event type.
        event_type: &'static str,
        /// The problem.
        source: DigestError,
    },
    /// A trajectory blob whose samples are malformed.
    #[error("trajectory sample {index}: {problem}")]
    BadTrajectory {
        /// Index of the sample.
        index: usize,
        /// What is wrong.
        problem: String,
    },
    /// The payload's schema version cannot be lifted to the current one.
    #[error(transparent)]
    Migration(#[from] seeswitch_migrations::MigrationError),
    /// A modality value that names no modality.
    #[error("{event_type}: modality {value} is not kinesthetic, joystick, gesture or scripted")]
    BadModality {
        /// The event type.
        event_type: &'static str,
        /// The raw value.
        value: i32,
    },
}

/// The stored type name and payload bytes of `event`.
pub fn encode(event: &TaskEvent) -> (&'static str, Vec<u8>) {
    let bytes = match event.clone() {
        TaskEvent::TaskCreated {
            name,
            context_window: e,
        } => pb::TaskCreated {
            name,
            context_window: e,
        }
        .encode_to_vec(),
        TaskEvent::DemonstrationRecorded { recording, part } => pb::DemonstrationRecorded {
            recording: Some(recording_to_pb(recording)),
            part: part.to_string(),
        }
        .encode_to_vec(),
        TaskEvent::RolloutRecorded { recording, part } => pb::RolloutRecorded {
            recording: Some(recording_to_pb(recording)),
            part: part.to_string(),
        }
        .encode_to_vec(),
        TaskEvent::AnomalyRaised { .. }
        | TaskEvent::AnomalyConfirmed { .. }
        | TaskEvent::AnomalyDismissed { .. }
        | TaskEvent::RolloutAggregated { .. } => encode_anomaly_event(event),
        TaskEvent::DecisionStateInserted { ds, t, split, tail } => pb::DecisionStateInserted {
            ds: ds.to_string(),
            t,
            split: split.to_string(),
            tail: tail.to_string(),
        }
        .encode_to_vec(),
        TaskEvent::BranchAdded {
            ds,
            part,
            recording,
            anomaly,
            offset,
        } => pb::BranchAdded {
            ds: ds.to_string(),
            part: part.to_string(),
            recording: Some(recording_to_pb(recording)),
            anomaly: anomaly.to_string(),
            offset,
        }
        .encode_to_vec(),
        TaskEvent::SwitcherRetrained(r) => retraining_to_pb(*r).encode_to_vec(),
    };
    (event.type_name(), bytes)
}

/// The payload of an anomaly's events, and of a rollout aggregated on answering one.
fn encode_anomaly_event(event: &TaskEvent) -> Vec<u8> {
    match event.clone() {
        TaskEvent::AnomalyRaised {
            anomaly,
            part,
            t,
            score,
            rollout,
        } => pb::AnomalyRaised {
            anomaly: anomaly.to_string(),
            part: part.to_string(),
            t,
            score,
            rollout: rollout.map(|r| r.to_string()),
        }
        .encode_to_vec(),
        TaskEvent::AnomalyConfirmed { anomaly } => pb::AnomalyConfirmed {
            anomaly: anomaly.to_string(),
        }
        .encode_to_vec(),
        TaskEvent::AnomalyDismissed { anomaly } => pb::AnomalyDismissed {
            anomaly: anomaly.to_string(),
        }
        .encode_to_vec(),
        TaskEvent::RolloutAggregated {
            ds,
            part,
            recording,
        } => pb::RolloutAggregated {
            ds: ds.map(|d| d.to_string()),
            part: part.to_string(),
            recording: recording.to_string(),
        }
        .encode_to_vec(),
        _ => unreachable!("encode_anomaly_event is called for anomaly events only"),
    }
}

/// The payload of a retraining record.
fn retraining_to_pb(r: seeswitch_domain::graph::Retraining) -> pb::SwitcherRetrained {
    pb::SwitcherRetrained {
        ds: r.ds.to_string(),
        method: r.method,
        config: r.config,
        seed: r.seed,
        labels: r.examples.iter().map(|(l, _)| l.to_string()).collect(),
        inputs: r
            .examples
            .iter()
            .map(|(_, d)| d.as_bytes().to_vec())
            .collect(),
        backbone: r.backbone.as_bytes().to_vec(),
        classifier: r.classifier.as_bytes().to_vec(),
        train_accuracy: r.train_accuracy,
        thresholds: r.thresholds,
        timesteps: r.timesteps,
    }
}

/// A pose from its wire form (`position` x y z, `orientation` w x y z), naming what is
/// malformed. Values are checked later, by [`Pose::validate`].
pub fn pose_from_wire(position: Vec<f64>, orientation: Vec<f64>) -> Result<Pose, String> {
    let position: [f64; 3] = position
        .try_into()
        .map_err(|v: Vec<f64>| format!("position has {} values; x y z needed", v.len()))?;
    let orientation: [f64; 4] = orientation.try_into().map_err(|v: Vec<f64>| {
        format!(
            "orientation has {} values; a quaternion w x y z needed",
            v.len()
        )
    })?;
    Ok(Pose {
        position,
        orientation,
    })
}

/// The bytes of a trajectory blob: `samples` as a `seeswitch.v1.Trajectory`.
pub fn encode_trajectory(samples: &[Sample]) -> Vec<u8> {
    pb::Trajectory {
        samples: samples
            .iter()
            .map(|s| pb::TrajectorySample {
                t: s.t,
                position: s.pose.position.to_vec(),
                orientation: s.pose.orientation.to_vec(),
                gripper: s.gripper,
                frame: s.frame.as_bytes().to_vec(),
            })
            .collect(),
    }
    .encode_to_vec()
}

/// The samples of a trajectory blob. Shapes are checked here; values (finite, unit
/// quaternions) by [`validate_samples`](seeswitch_domain::graph::validate_samples).
pub fn decode_trajectory(bytes: &[u8]) -> Result<Vec<Sample>, CodecError> {
    let t = pb::Trajectory::decode(bytes).map_err(|source| CodecError::Undecodable {
        event_type: "Trajectory",
        source,
    })?;
    t.samples
        .into_iter()
        .enumerate()
        .map(|(index, s)| {
            let bad = |problem: String| CodecError::BadTrajectory { index, problem };
            let pose = pose_from_wire(s.position, s.orientation).map_err(bad)?;
            let frame = Digest::from_slice(&s.frame).map_err(|e| bad(format!("frame {e}")))?;
            Ok(Sample {
                t: s.t,
                pose,
                gripper: s.gripper,
                frame,
            })
        })
        .collect()
}

/// A stored event: its payload lifted from `schema_version` to the current schema by the
/// upcasters (never rewritten on disk), then decoded.
pub fn decode_stored(
    schema: &Schema,
    event_type: &str,
    schema_version: u32,
    payload: &[u8],
) -> Result<TaskEvent, CodecError> {
    lifted(schema, event_type, schema_version, payload, decode)
}

/// `event_type` as one of `types` (with its `'static` name), or [`CodecError::UnknownType`].
pub(crate) fn known_type(
    types: &[&'static str],
    event_type: &str,
) -> Result<&'static str, CodecError> {
    types
        .iter()
        .copied()
        .find(|t| *t == event_type)
        .ok_or_else(|| CodecError::UnknownType(event_type.to_string()))
}

/// A payload lifted to the current schema by the upcasters, then decoded by `decode`.
pub(crate) fn lifted<T>(
    schema: &Schema,
    event_type: &str,
    schema_version: u32,
    payload: &[u8],
    decode: fn(&str, &[u8]) -> Result<T, CodecError>,
) -> Result<T, CodecError> {
    let current = schema.upcast(event_type, schema_version, payload)?;
    decode(event_type, &current)
}

/// `event` as an append to the store, at the current schema version.
pub fn to_new_event(
    schema: &Schema,
    event: &TaskEvent,
    meta: Envelope<'_>,
) -> Result<NewEvent, CodecError> {
    let (event_type, payload) = encode(event);
    enveloped(schema, event_type, payload, meta)
}

/// An encoded payload of `event_type` with its envelope, at the current schema version.
pub(crate) fn enveloped(
    schema: &Schema,
    event_type: &str,
    payload: Vec<u8>,
    meta: Envelope<'_>,
) -> Result<NewEvent, CodecError> {
    Ok(NewEvent {
        id: meta.id.to_string(),
        event_type: event_type.to_string(),
        schema_version: schema.current_version(event_type)?,
        actor: meta.actor.to_string(),
        correlation_id: meta.correlation_id.to_string(),
        payload,
        blob_refs: meta.blob_refs,
    })
}

/// The envelope fields of an event about to be appended.
#[derive(Debug, Clone)]
pub struct Envelope<'a> {
    /// Client-chosen event id (the idempotency key).
    pub id: &'a str,
    /// The authenticated principal.
    pub actor: &'a str,
    /// The command or session it belongs to.
    pub correlation_id: &'a str,
    /// Blobs it references (trajectories, frames); stored first.
    pub blob_refs: Vec<Digest>,
}

/// The event stored as `event_type` with `payload`.
pub fn decode(event_type: &str, payload: &[u8]) -> Result<TaskEvent, CodecError> {
    let ty = known_type(&EVENT_TYPES, event_type)?;
    let undecodable = |source| CodecError::Undecodable {
        event_type: ty,
        source,
    };
    let part = |s: String| id(ty, PartId::new, s);
    let anomaly = |s: String| id(ty, AnomalyId::new, s);
    let ds = |s: String| id(ty, DsId::new, s);
    let event = match ty {
        "TaskCreated" => {
            let m = pb::TaskCreated::decode(payload).map_err(undecodable)?;
            TaskEvent::TaskCreated {
                name: m.name,
                context_window: m.context_window,
            }
        }
        "DemonstrationRecorded" => {
            let m = pb::DemonstrationRecorded::decode(payload).map_err(undecodable)?;
            TaskEvent::DemonstrationRecorded {
                recording: recording_from_pb(ty, m.recording)?,
                part: part(m.part)?,
            }
        }
        "RolloutRecorded" => {
            let m = pb::RolloutRecorded::decode(payload).map_err(undecodable)?;
            TaskEvent::RolloutRecorded {
                recording: recording_from_pb(ty, m.recording)?,
                part: part(m.part)?,
            }
        }
        "AnomalyRaised" | "AnomalyConfirmed" | "AnomalyDismissed" | "RolloutAggregated" => {
            decode_anomaly_event(ty, payload)?
        }
        "DecisionStateInserted" => {
            let m = pb::DecisionStateInserted::decode(payload).map_err(undecodable)?;
            TaskEvent::DecisionStateInserted {
                ds: ds(m.ds)?,
                t: m.t,
                split: part(m.split)?,
                tail: part(m.tail)?,
            }
        }
        "BranchAdded" => {
            let m = pb::BranchAdded::decode(payload).map_err(undecodable)?;
            TaskEvent::BranchAdded {
                ds: ds(m.ds)?,
                part: part(m.part)?,
                recording: recording_from_pb(ty, m.recording)?,
                anomaly: anomaly(m.anomaly)?,
                offset: m.offset,
            }
        }
        // `ty` is one of EVENT_TYPES, so this is SwitcherRetrained.
        _ => {
            let m = pb::SwitcherRetrained::decode(payload).map_err(undecodable)?;
            TaskEvent::SwitcherRetrained(Box::new(retraining_from_pb(ty, m)?))
        }
    };
    Ok(event)
}

/// The events of an anomaly, and of a rollout aggregated on answering one, stored as `ty`.
fn decode_anomaly_event(ty: &'static str, payload: &[u8]) -> Result<TaskEvent, CodecError> {
    let undecodable = |source| CodecError::Undecodable {
        event_type: ty,
        source,
    };
    let part = |s: String| id(ty, PartId::new, s);
    let anomaly = |s: String| id(ty, AnomalyId::new, s);
    let rec_id = |s: String| id(ty, RecordingId::new, s);
    Ok(match ty {
        "AnomalyRaised" => {
            let m = pb::AnomalyRaised::decode(payload).map_err(undecodable)?;
            TaskEvent::AnomalyRaised {
                anomaly: anomaly(m.anomaly)?,
                part: part(m.part)?,
                t: m.t,
                score: m.score,
                rollout: m.rollout.map(rec_id).transpose()?,
            }
        }
        "AnomalyConfirmed" => {
            let m = pb::AnomalyConfirmed::decode(payload).map_err(undecodable)?;
            TaskEvent::AnomalyConfirmed {
                anomaly: anomaly(m.anomaly)?,
            }
        }
        "AnomalyDismissed" => {
            let m = pb::AnomalyDismissed::decode(payload).map_err(undecodable)?;
            TaskEvent::AnomalyDismissed {
                anomaly: anomaly(m.anomaly)?,
            }
        }
        "RolloutAggregated" => {
            let m = pb::RolloutAggregated::decode(payload).map_err(undecodable)?;
            TaskEvent::RolloutAggregated {
                ds: m.ds.map(|s| id(ty, DsId::new, s)).transpose()?,
                part: part(m.part)?,
                recording: rec_id(m.recording)?,
            }
        }
        _ => unreachable!("decode_anomaly_event is called for anomaly events only"),
    })
}

/// A retraining record from its payload, stored as `ty`.
fn retraining_from_pb(
    ty: &'static str,
    m: pb::SwitcherRetrained,
) -> Result<seeswitch_domain::graph::Retraining, CodecError> {
    let part = |s: String| id(ty, PartId::new, s);
    let digest = |b: &[u8]| {
        Digest::from_slice(b).map_err(|source| CodecError::BadDigest {
            event_type: ty,
            source,
        })
    };
    if m.labels.len() != m.inputs.len() {
        return Err(CodecError::Missing {
            event_type: ty,
            field: "a label for every input (labels and inputs differ in length)",
        });
    }
    if !m.timesteps.is_empty() && m.timesteps.len() != m.inputs.len() {
        return Err(CodecError::Missing {
            event_type: ty,
            field: "a timestep for every input (timesteps and inputs differ in length)",
        });
    }
    let mut examples = Vec::with_capacity(m.inputs.len());
    for (label, input) in m.labels.into_iter().zip(&m.inputs) {
        examples.push((part(label)?, digest(input)?));
    }
    Ok(seeswitch_domain::graph::Retraining {
        ds: id(ty, DsId::new, m.ds)?,
        method: m.method,
        config: m.config,
        seed: m.seed,
        examples,
        timesteps: m.timesteps,
        backbone: digest(&m.backbone)?,
        classifier: digest(&m.classifier)?,
        train_accuracy: m.train_accuracy,
        thresholds: m.thresholds,
    })
}

fn id<T>(
    event_type: &'static str,
    new: fn(String) -> Result<T, InvalidId>,
    value: String,
) -> Result<T, CodecError> {
    new(value).map_err(|source| CodecError::InvalidId { event_type, source })
}

/// The wire value of a modality.
pub fn modality_to_pb(m: Modality) -> pb::TeachingModality {
    match m {
        Modality::Kinesthetic => pb::TeachingModality::Kinesthetic,
        Modality::Joystick => pb::TeachingModality::Joystick,
        Modality::Gesture => pb::TeachingModality::Gesture,
        Modality::Scripted => pb::TeachingModality::Scripted,
    }
}

/// The modality a wire value names; `None` for unspecified or unknown values.
pub fn modality_from_pb(value: i32) -> Option<Modality> {
    match pb::TeachingModality::try_from(value) {
        Ok(pb::TeachingModality::Kinesthetic) => Some(Modality::Kinesthetic),
        Ok(pb::TeachingModality::Joystick) => Some(Modality::Joystick),
        Ok(pb::TeachingModality::Gesture) => Some(Modality::Gesture),
        Ok(pb::TeachingModality::Scripted) => Some(Modality::Scripted),
        Ok(pb::TeachingModality::Unspecified) | Err(_) => None,
    }
}

/// The wire form of a recording reference.
pub fn recording_to_pb(r: Recording) -> pb::RecordingRef {
    pb::RecordingRef {
        id: r.id.to_string(),
        trajectory: r.trajectory.as_bytes().to_vec(),
        len: r.len,
        modality: modality_to_pb(r.modality) as i32,
    }
}

fn recording_from_pb(
    event_type: &'static str,
    m: Option<pb::RecordingRef>,
) -> Result<Recording, CodecError> {
    let m = m.ok_or(CodecError::Missing {
        event_type,
        field: "recording",
    })?;
    let modality = modality_from_pb(m.modality).ok_or(CodecError::BadModality {
        event_type,
        value: m.modality,
    })?;
    Ok(Recording {
        id: id(event_type, RecordingId::new, m.id)?,
        trajectory: Digest::from_slice(&m.trajectory)
            .map_err(|source| CodecError::BadDigest { event_type, source })?,
        len: m.len,
        modality,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use seeswitch_domain::graph::testkit::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        /// Every event survives the stored form (a NaN score aside, which equals nothing).
        #[test]
        fn every_event_survives_the_stored_form(event in arbitrary_event()) {
            if let TaskEvent::AnomalyRaised { score, .. } = &event {
                prop_assume!(!score.is_nan());
            }
            let (ty, bytes) = encode(&event);
            prop_assert_eq!(decode(ty, &bytes).unwrap(), event);
        }
    }

    fn every_event() -> Vec<TaskEvent> {
        vec![
            TaskEvent::TaskCreated {
                name: "peg pick".into(),
                context_window: 10,
            },
            TaskEvent::DemonstrationRecorded {
                recording: recording("d0", 100),
                part: part("s0"),
            },
            TaskEvent::RolloutRecorded {
                recording: Recording {
                    modality: Modality::Scripted,
                    ..recording("ro", 7)
                },
                part: part("s0"),
            },
            TaskEvent::AnomalyRaised {
                anomaly: anomaly("a1"),
                part: part("s0"),
                t: 40,
                score: 0.25,
                rollout: Some(rec("ro")),
            },
            TaskEvent::AnomalyRaised {
                anomaly: anomaly("a2"),
                part: part("s0"),
                t: 0,
                score: -1.5,
                rollout: None,
            },
            TaskEvent::AnomalyConfirmed {
                anomaly: anomaly("a1"),
            },
            TaskEvent::AnomalyDismissed {
                anomaly: anomaly("a2"),
            },
            TaskEvent::DecisionStateInserted {
                ds: ds("d1"),
                t: 40,
                split: part("s0"),
                tail: part("s0b"),
            },
            TaskEvent::BranchAdded {
                ds: ds("d1"),
                part: part("n1"),
                recording: Recording {
                    modality: Modality::Gesture,
                    ..recording("r1", 3)
                },
                anomaly: anomaly("a1"),
                offset: 40,
            },
            TaskEvent::RolloutAggregated {
                ds: Some(ds("d1")),
                part: part("s0b"),
                recording: rec("ro"),
            },
            TaskEvent::SwitcherRetrained(Box::new(seeswitch_domain::graph::Retraining {
                ds: ds("d1"),
                method: "attn".into(),
                config: "gating=hard reduce=mean attn_keep=0.2 percentile_keep=0.1".into(),
                seed: 7,
                examples: vec![
                    (part("s0b"), Digest::of(b"f1")),
                    (part("s1"), Digest::of(b"f2")),
                ],
                timesteps: vec![40, 41],
                backbone: Digest::of(b"dinov2"),
                classifier: Digest::of(b"params"),
                train_accuracy: 1.0,
                thresholds: vec![0.8, 0.75],
            })),
            TaskEvent::RolloutAggregated {
                ds: None,
                part: part("s0"),
                recording: rec("ro"),
            },
        ]
    }

    #[test]
    fn every_event_round_trips() {
        for e in every_event() {
            let (ty, bytes) = encode(&e);
            assert_eq!(ty, e.type_name());
            assert_eq!(decode(ty, &bytes), Ok(e));
        }
    }

    #[test]
    fn task_created_payload_is_the_documented_message() {
        let (_, bytes) = encode(&TaskEvent::TaskCreated {
            name: "n".into(),
            context_window: 12,
        });
        let m = pb::TaskCreated::decode(bytes.as_slice()).unwrap();
        assert_eq!((m.name.as_str(), m.context_window), ("n", 12));
    }

    #[test]
    fn refusals_are_typed() {
        assert!(matches!(decode("Nope", &[]), Err(CodecError::UnknownType(t)) if t == "Nope"));
        assert!(matches!(
            decode("TaskCreated", &[0xff, 0xff]),
            Err(CodecError::Undecodable { .. })
        ));
        let bad_id = pb::AnomalyConfirmed {
            anomaly: String::new(),
        }
        .encode_to_vec();
        assert!(matches!(
            decode("AnomalyConfirmed", &bad_id),
            Err(CodecError::InvalidId { .. })
        ));
        let missing = pb::DemonstrationRecorded {
            recording: None,
            part: "s0".into(),
        }
        .encode_to_vec();
        assert_eq!(
            decode("DemonstrationRecorded", &missing),
            Err(CodecError::Missing {
                event_type: "DemonstrationRecorded",
                field: "recording"
            })
        );
        let mut r = recording_to_pb(recording("d0", 5));
        r.trajectory.truncate(3);
        let short = pb::RolloutRecorded {
            recording: Some(r.clone()),
            part: "s0".into(),
        }
        .encode_to_vec();
        assert!(matches!(
            decode("RolloutRecorded", &short),
            Err(CodecError::BadDigest { .. })
        ));
        r = recording_to_pb(recording("d0", 5));
        r.modality = 0;
        let unspecified = pb::RolloutRecorded {
            recording: Some(r),
            part: "s0".into(),
        }
        .encode_to_vec();
        assert!(matches!(
            decode("RolloutRecorded", &unspecified),
            Err(CodecError::BadModality { value: 0, .. })
        ));
    }
}

#[cfg(test)]
mod stored_tests {
    use super::*;
    use seeswitch_store::{EventStore, ExpectedVersion, SledStore, StoreOptions};

    /// The v1 wire form of `TaskCreated`, written out by hand: field 1 (name) only.
    fn task_created_v1(name: &str) -> Vec<u8> {
        let mut b = vec![0x0a, name.len() as u8];
        b.extend_from_slice(name.as_bytes());
        b
    }

    #[test]
    fn v1_bytes_on_disk_read_as_v2() {
        let dir = tempfile::tempdir().unwrap();
        let store = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
        let stored = task_created_v1("old task");
        let event = NewEvent {
            id: "v1".into(),
            event_type: "TaskCreated".into(),
            schema_version: 1,
            actor: "migration-test".into(),
            correlation_id: String::new(),
            payload: stored.clone(),
            blob_refs: vec![],
        };
        store
            .append("task-old", ExpectedVersion::NoStream, vec![event])
            .unwrap();
        let read = &store.read_all(0, 1).unwrap()[0];
        let schema = Schema::seeswitch();
        let e = decode_stored(
            &schema,
            &read.event.event_type,
            read.event.schema_version,
            &read.event.payload,
        )
        .unwrap();
        assert_eq!(
            e,
            TaskEvent::TaskCreated {
                name: "old task".into(),
                context_window: 10
            }
        );
        assert_eq!(read.event.payload, stored, "the stored bytes are untouched");
        assert_eq!(read.event.schema_version, 1);
    }

    #[test]
    fn trajectories_round_trip_and_bad_shapes_are_named() {
        let samples: Vec<Sample> = (0..3)
            .map(|t| Sample {
                t,
                pose: Pose {
                    position: [0.1, 0.2, t as f64],
                    orientation: [1.0, 0.0, 0.0, 0.0],
                },
                gripper: 0.5,
                frame: Digest::of(&[t as u8]),
            })
            .collect();
        assert_eq!(
            decode_trajectory(&encode_trajectory(&samples)).unwrap(),
            samples
        );
        let mut bad = pb::Trajectory::decode(&*encode_trajectory(&samples)).unwrap();
        bad.samples[1].orientation.pop();
        match decode_trajectory(&bad.encode_to_vec()) {
            Err(CodecError::BadTrajectory { index: 1, problem }) => {
                assert!(problem.contains("w x y z"), "{problem}")
            }
            other => panic!("{other:?}"),
        }
        assert!(decode_trajectory(b"\xff\xff\xff").is_err());
    }

    #[test]
    fn new_events_carry_the_current_schema_version() {
        let schema = Schema::seeswitch();
        let e = TaskEvent::TaskCreated {
            name: "t".into(),
            context_window: 7,
        };
        let meta = Envelope {
            id: "x",
            actor: "a",
            correlation_id: "c",
            blob_refs: vec![],
        };
        let n = to_new_event(&schema, &e, meta).unwrap();
        assert_eq!(
            (n.event_type.as_str(), n.schema_version),
            ("TaskCreated", 2)
        );
        assert_eq!(
            decode_stored(&schema, &n.event_type, n.schema_version, &n.payload).unwrap(),
            e
        );
    }
}
