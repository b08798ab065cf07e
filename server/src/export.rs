//! A session as an MCAP file (the robotics log format), so it opens in Foxglove: the rollout's
//! eye-in-hand frames (`foxglove.CompressedImage`) and poses (`foxglove.PoseInFrame`), the
//! gripper, the session's record (start, switches, resumes, end) and its anomalies.
//!
//! Messages are JSON with JSON Schemas (MCAP's well-known `json` / `jsonschema` encodings);
//! bytes are base64, as Foxglove reads them. Rollout samples are stamped on the task timeline:
//! the session's start plus `t` control periods of [`TASK_PERIOD_NS`] (the 20 Hz of the
//! recordings); record events keep their log timestamps.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use base64::Engine as _;
use seeswitch_migrations::Schema;
use serde_json::json;

use crate::codec::{self, CodecError};
use crate::execution::{read_session, ExecError};
use seeswitch_domain::graph::TaskEvent;
use seeswitch_domain::session::SessionEvent;
use seeswitch_store::{BlobStore, Direction, EventStore, StoreError};

/// One task timestep on the exported timeline: 50 ms (20 Hz).
pub const TASK_PERIOD_NS: u64 = 50_000_000;

/// Why a session could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// No such session in the store.
    #[error("no session '{0}' in this store: `seeswitch history` lists the `$session-…` streams")]
    NoSession(String),
    /// The session's record or task could not be read.
    #[error(transparent)]
    Exec(#[from] ExecError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stored event or trajectory does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// A blob the rollout references is missing.
    #[error("blob {0} of the rollout is missing from the store: run `seeswitch store verify`")]
    MissingBlob(seeswitch_digest::Digest),
    /// Writing the MCAP failed.
    #[error("writing MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Exported {
    /// Frames written (one per rollout sample).
    pub frames: u64,
    /// Messages written on all topics.
    pub messages: u64,
}

const IMAGE_SCHEMA: &str = r#"{"title":"foxglove.CompressedImage","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},
"format":{"type":"string"}}}"#;

const POSE_SCHEMA: &str = r#"{"title":"foxglove.PoseInFrame","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},"pose":{"type":"object","properties":{
"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},
"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#;

const GRIPPER_SCHEMA: &str = r#"{"title":"seeswitch.Gripper","type":"object","properties":{
"t":{"type":"integer","description":"task time"},"gripper":{"type":"number"}}}"#;

const EVENT_SCHEMA: &str = r#"{"title":"seeswitch.Event","type":"object","properties":{
"type":{"type":"string"},"event":{"type":"object"}}}"#;

fn stamp(ns: u64) -> serde_json::Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// The JSON form of a session event.
fn session_json(e: &SessionEvent) -> serde_json::Value {
    match e {
        SessionEvent::ExecutionStarted {
            task,
            robot,
            graph_version,
            epsilon,
        } => {
            json!({"task": task.as_str(), "robot": robot, "graph_version": graph_version, "epsilon": epsilon})
        }
        SessionEvent::ExecutionResumed { next_seq, t, part } => {
            json!({"next_seq": next_seq, "t": t, "part": part.as_str()})
        }
        SessionEvent::SwitchDecided {
            t,
            from,
            to,
            ds,
            labels,
            scores,
            seq,
        } => json!({"t": t, "from": from.as_str(), "to": to.as_str(), "ds": ds.as_str(),
                    "labels": labels, "scores": scores, "seq": seq}),
        SessionEvent::ExecutionFinished {
            outcome,
            reason,
            steps,
            t,
            final_part,
            rollout,
            anomalies,
        } => json!({"outcome": outcome.name(), "reason": reason, "steps": steps, "t": t,
                    "final_part": final_part.as_str(),
                    "rollout": rollout.as_ref().map(|r| r.as_str()), "anomalies": anomalies}),
        SessionEvent::StepsRecorded { steps } => json!({
            "steps": steps.iter().map(|s| json!({
                "seq": s.seq, "t": s.t, "part": s.part.as_str(), "next_t": s.next_t,
                "next_part": s.next_part.as_str(), "verdict": format!("{:?}", s.verdict),
                "sampled": s.sampled, "ds": s.ds.as_ref().map(|d| d.as_str()),
                "scores": s.scores, "anomaly_score": finite(s.anomaly_score),
                "threshold": finite(s.threshold),
                "anomaly": s.anomaly.as_ref().map(|a| a.as_str()), "latency_us": s.latency_us,
            })).collect::<Vec<_>>()
        }),
        SessionEvent::AnomalyAnswered {
            anomaly,
            kind,
            teacher,
            next_seq,
        } => json!({"anomaly": anomaly.as_str(), "answer": kind.name(), "teacher": teacher,
                    "next_seq": next_seq}),
        SessionEvent::UserCommanded {
            command,
            by,
            next_seq,
        } => json!({"command": command.name(), "by": by, "next_seq": next_seq}),
    }
}

/// JSON has no NaN: a score no model gave is null.
fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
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
    let (task, robot, graph_version, started_us) = record
        .started()
        .ok_or_else(|| ExportError::NoSession(session.to_string()))?;
    let rollout = record.finished().and_then(|(_, r)| r.cloned());
    let of_task = session_task_events(store, &schema, task, session, rollout.as_ref())?;

    let mut meta = BTreeMap::new();
    meta.insert("session".to_string(), session.to_string());
    meta.insert("task".to_string(), task.to_string());
    meta.insert("robot".to_string(), robot.to_string());
    meta.insert("graph_version".to_string(), graph_version.to_string());
    let mut mcap = McapSession::create(out, meta)?;
    for (us, e) in &record.events {
        let v = json!({"type": e.type_name(), "event": session_json(e)});
        let channel = match e {
            SessionEvent::StepsRecorded { .. } => mcap.channels.steps,
            _ => mcap.channels.events,
        };
        mcap.put(channel, us * 1000, v)?;
    }
    for (ns, a) in of_task.anomalies {
        let v = json!({"type": "AnomalyRaised", "event": a});
        mcap.put(mcap.channels.anomaly, ns, v)?;
    }
    if let Some(digest) = of_task.trajectory {
        mcap.put_rollout(blobs, digest, started_us * 1000)?;
    }
    mcap.finish()
}

/// What the task's stream holds of a session: its anomalies (log time, ns, and the event
/// as JSON) and its rollout's trajectory.
struct SessionTaskEvents {
    anomalies: Vec<(u64, serde_json::Value)>,
    trajectory: Option<seeswitch_digest::Digest>,
}

/// The session's anomalies and its rollout: task events correlated with the session.
fn session_task_events(
    store: &dyn EventStore,
    schema: &Schema,
    task: &seeswitch_domain::graph::TaskId,
    session: &str,
    rollout: Option<&seeswitch_domain::graph::RecordingId>,
) -> Result<SessionTaskEvents, ExportError> {
    let mut found = SessionTaskEvents {
        anomalies: Vec::new(),
        trajectory: None,
    };
    let mut from = 0;
    loop {
        let page = store.read_stream(task.as_str(), from, Direction::Forward, 512)?;
        if page.is_empty() {
            return Ok(found);
        }
        from += page.len() as u64;
        for r in page.iter().filter(|r| r.event.correlation_id == session) {
            let e = codec::decode_stored(
                schema,
                &r.event.event_type,
                r.event.schema_version,
                &r.event.payload,
            )?;
            match e {
                TaskEvent::AnomalyRaised {
                    anomaly,
                    part,
                    t,
                    score,
                    ..
                } => found.anomalies.push((
                    r.recorded_at_us.max(0) as u64 * 1000,
                    json!({"anomaly": anomaly.as_str(), "part": part.as_str(), "t": t, "score": score}),
                )),
                TaskEvent::RolloutRecorded { recording, .. } if Some(&recording.id) == rollout => {
                    found.trajectory = Some(recording.trajectory)
                }
                _ => {}
            }
        }
    }
}

/// The topics of an exported session.
#[derive(Clone, Copy)]
struct Channels {
    image: u16,
    pose: u16,
    gripper: u16,
    events: u16,
    anomaly: u16,
    /// Every observation's decision, as the record's chunks hold them.
    steps: u16,
}

/// An MCAP file being written: its channels, and what was written so far.
struct McapSession<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: Channels,
    sequence: u32,
    exported: Exported,
}

impl<W: Write + Seek> McapSession<W> {
    /// Starts the file with the session's metadata and every channel.
    fn create(out: W, metadata: BTreeMap<String, String>) -> Result<Self, ExportError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(out)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "seeswitch.session".into(),
            metadata,
        })?;
        let none = BTreeMap::new();
        let mut channel = |topic: &str, name: &str, schema: &str| {
            let id = writer.add_schema(name, "jsonschema", schema.as_bytes())?;
            writer.add_channel(id, topic, "json", &none)
        };
        let channels = Channels {
            image: channel(
                "/eye_in_hand/image",
                "foxglove.CompressedImage",
                IMAGE_SCHEMA,
            )?,
            pose: channel("/robot/pose", "foxglove.PoseInFrame", POSE_SCHEMA)?,
            gripper: channel("/robot/gripper", "seeswitch.Gripper", GRIPPER_SCHEMA)?,
            events: channel("/seeswitch/session", "seeswitch.Event", EVENT_SCHEMA)?,
            anomaly: channel("/seeswitch/anomaly", "seeswitch.Event", EVENT_SCHEMA)?,
            steps: channel("/seeswitch/steps", "seeswitch.Event", EVENT_SCHEMA)?,
        };
        Ok(McapSession {
            writer,
            channels,
            sequence: 0,
            exported: Exported::default(),
        })
    }

    /// Writes `value` on `channel` at `ns`.
    fn put(&mut self, channel: u16, ns: u64, value: serde_json::Value) -> Result<(), ExportError> {
        self.sequence += 1;
        self.exported.messages += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.writer
            .write_to_known_channel(&header, value.to_string().as_bytes())?;
        Ok(())
    }

    /// Each sample of the rollout's trajectory: its frame, pose and gripper, stamped on the
    /// task timeline from `start_ns`.
    fn put_rollout(
        &mut self,
        blobs: &dyn BlobStore,
        trajectory: seeswitch_digest::Digest,
        start_ns: u64,
    ) -> Result<(), ExportError> {
        let bytes = blobs
            .get_blob(&trajectory)?
            .ok_or(ExportError::MissingBlob(trajectory))?;
        let b64 = base64::engine::general_purpose::STANDARD;
        for s in codec::decode_trajectory(&bytes)? {
            let ns = start_ns + s.t as u64 * TASK_PERIOD_NS;
            let frame = blobs
                .get_blob(&s.frame)?
                .ok_or(ExportError::MissingBlob(s.frame))?;
            let format = if frame.starts_with(b"\x89PNG") {
                "png"
            } else {
                "jpeg"
            };
            let image = json!({"timestamp": stamp(ns), "frame_id": "eye_in_hand",
                               "data": b64.encode(&frame), "format": format});
            self.put(self.channels.image, ns, image)?;
            let [x, y, z] = s.pose.position;
            let [qw, qx, qy, qz] = s.pose.orientation;
            let pose = json!({"timestamp": stamp(ns), "frame_id": "base", "pose": {
                "position": {"x": x, "y": y, "z": z},
                "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}});
            self.put(self.channels.pose, ns, pose)?;
            let gripper = json!({"t": s.t, "gripper": s.gripper});
            self.put(self.channels.gripper, ns, gripper)?;
            self.exported.frames += 1;
        }
        Ok(())
    }

    /// Ends the file; what was written.
    fn finish(mut self) -> Result<Exported, ExportError> {
        self.writer.finish()?;
        Ok(self.exported)
    }
}
