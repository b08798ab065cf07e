//! The persisted form of a session's record: [`SessionEvent`] <-> (type name, prost payload)
//! of the `Execution*` / `SwitchDecided` messages in `events.proto`.

use prost::Message;
use seeswitch_migrations::Schema;
use seeswitch_proto::v1 as pb;

use super::{id, CodecError, Envelope};
use crate::execution::AnswerKind;
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{AnomalyId, DsId, PartId, RecordingId, TaskId};
use seeswitch_domain::session::{
    CameraIntrinsics, SessionEvent, SessionOutcome, Step, StepVerdict, UserCommand,
};
use seeswitch_store::NewEvent;

/// Every session event type this build can decode.
pub const SESSION_EVENT_TYPES: [&str; 8] = [
    "ExecutionStarted",
    "ExecutionResumed",
    "ExecutionTakenOver",
    "SwitchDecided",
    "ExecutionFinished",
    "StepsRecorded",
    "AnomalyAnswered",
    "UserCommanded",
];

fn verdict_to_pb(v: StepVerdict) -> pb::DecisionKind {
    match v {
        StepVerdict::Continue => pb::DecisionKind::Continue,
        StepVerdict::Switch => pb::DecisionKind::Switch,
        StepVerdict::Anomaly => pb::DecisionKind::Anomaly,
    }
}

fn verdict_from_pb(v: i32) -> Option<StepVerdict> {
    Some(match pb::DecisionKind::try_from(v).ok()? {
        pb::DecisionKind::Continue => StepVerdict::Continue,
        pb::DecisionKind::Switch => StepVerdict::Switch,
        pb::DecisionKind::Anomaly => StepVerdict::Anomaly,
        pb::DecisionKind::Unspecified => return None,
    })
}

fn answer_to_pb(k: AnswerKind) -> pb::AnswerKind {
    match k {
        AnswerKind::Approve => pb::AnswerKind::Approve,
        AnswerKind::Branch => pb::AnswerKind::Branch,
        AnswerKind::Dismiss => pb::AnswerKind::Dismiss,
    }
}

fn answer_from_pb(v: i32) -> Option<AnswerKind> {
    Some(match pb::AnswerKind::try_from(v).ok()? {
        pb::AnswerKind::Approve => AnswerKind::Approve,
        pb::AnswerKind::Branch => AnswerKind::Branch,
        pb::AnswerKind::Dismiss => AnswerKind::Dismiss,
        pb::AnswerKind::Unspecified => return None,
    })
}

fn command_to_pb(c: UserCommand) -> pb::UserCommandKind {
    match c {
        UserCommand::Pause => pb::UserCommandKind::Pause,
        UserCommand::Continue => pb::UserCommandKind::Continue,
        UserCommand::Flag => pb::UserCommandKind::Anomaly,
        UserCommand::Approve => pb::UserCommandKind::Approve,
    }
}

fn command_from_pb(v: i32) -> Option<UserCommand> {
    Some(match pb::UserCommandKind::try_from(v).ok()? {
        pb::UserCommandKind::Pause => UserCommand::Pause,
        pb::UserCommandKind::Continue => UserCommand::Continue,
        pb::UserCommandKind::Anomaly => UserCommand::Flag,
        pb::UserCommandKind::Approve => UserCommand::Approve,
        pb::UserCommandKind::Branch | pb::UserCommandKind::Unspecified => return None,
    })
}

/// A recorded step on the wire (a replay's report carries them).
pub fn step_to_pb(s: Step) -> pb::SessionStep {
    pb::SessionStep {
        seq: s.seq,
        frame: s.frame.as_bytes().to_vec(),
        position: s.pose.position.to_vec(),
        orientation: s.pose.orientation.to_vec(),
        gripper: s.gripper,
        t: s.t,
        part: s.part.to_string(),
        next_t: s.next_t,
        next_part: s.next_part.to_string(),
        verdict: verdict_to_pb(s.verdict) as i32,
        sampled: s.sampled,
        ds: s.ds.map(|d| d.to_string()).unwrap_or_default(),
        labels: s.labels,
        scores: s.scores,
        anomaly_score: s.anomaly_score,
        threshold: s.threshold,
        anomaly: s.anomaly.map(|a| a.to_string()).unwrap_or_default(),
        latency_us: s.latency_us,
        done: s.done,
        received_us: s.received_us,
    }
}

fn step_from_pb(ty: &'static str, m: pb::SessionStep) -> Result<Step, CodecError> {
    let missing = |field| CodecError::Missing {
        event_type: ty,
        field,
    };
    let part = |s: String| id(ty, PartId::new, s);
    let optional = |s: String| (!s.is_empty()).then_some(s);
    Ok(Step {
        seq: m.seq,
        frame: Digest::from_slice(&m.frame).map_err(|source| CodecError::BadDigest {
            event_type: ty,
            source,
        })?,
        pose: crate::codec::pose_from_wire(m.position, m.orientation)
            .map_err(|_| missing("a pose: 3 position and 4 orientation values"))?,
        gripper: m.gripper,
        t: m.t,
        part: part(m.part)?,
        next_t: m.next_t,
        next_part: part(m.next_part)?,
        verdict: verdict_from_pb(m.verdict).ok_or_else(|| missing("verdict"))?,
        sampled: m.sampled,
        ds: optional(m.ds).map(|d| id(ty, DsId::new, d)).transpose()?,
        labels: m.labels,
        scores: m.scores,
        anomaly_score: m.anomaly_score,
        threshold: m.threshold,
        anomaly: optional(m.anomaly)
            .map(|a| id(ty, AnomalyId::new, a))
            .transpose()?,
        latency_us: m.latency_us,
        done: m.done,
        received_us: m.received_us,
    })
}

/// A session's outcome on the wire.
pub fn outcome_to_pb(o: SessionOutcome) -> pb::ExecutionOutcome {
    match o {
        SessionOutcome::Done => pb::ExecutionOutcome::Done,
        SessionOutcome::Branched => pb::ExecutionOutcome::Branched,
        SessionOutcome::Stopped => pb::ExecutionOutcome::Stopped,
        SessionOutcome::Abandoned => pb::ExecutionOutcome::Abandoned,
        SessionOutcome::Failed => pb::ExecutionOutcome::Failed,
        SessionOutcome::Shutdown => pb::ExecutionOutcome::Shutdown,
        SessionOutcome::Interrupted => pb::ExecutionOutcome::Interrupted,
    }
}

fn outcome_from_pb(v: i32) -> Option<SessionOutcome> {
    Some(match pb::ExecutionOutcome::try_from(v).ok()? {
        pb::ExecutionOutcome::Done => SessionOutcome::Done,
        pb::ExecutionOutcome::Branched => SessionOutcome::Branched,
        pb::ExecutionOutcome::Stopped => SessionOutcome::Stopped,
        pb::ExecutionOutcome::Abandoned => SessionOutcome::Abandoned,
        pb::ExecutionOutcome::Failed => SessionOutcome::Failed,
        pb::ExecutionOutcome::Shutdown => SessionOutcome::Shutdown,
        pb::ExecutionOutcome::Interrupted => SessionOutcome::Interrupted,
        pb::ExecutionOutcome::Unspecified => return None,
    })
}

/// A camera's intrinsics on the wire.
pub fn camera_to_pb(c: CameraIntrinsics) -> pb::CameraIntrinsics {
    pb::CameraIntrinsics {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
    }
}

/// A camera's intrinsics from the wire (unchecked: see [`CameraIntrinsics::check`]).
pub fn camera_from_pb(c: &pb::CameraIntrinsics) -> CameraIntrinsics {
    CameraIntrinsics {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
    }
}

/// The stored type name and payload bytes of `event`.
pub fn encode_session(event: &SessionEvent) -> (&'static str, Vec<u8>) {
    let bytes = match event.clone() {
        SessionEvent::ExecutionStarted {
            task,
            robot,
            graph_version,
            epsilon,
            camera,
            server,
        } => pb::ExecutionStarted {
            task: task.to_string(),
            robot,
            graph_version,
            epsilon,
            camera: camera.map(camera_to_pb),
            server,
        }
        .encode_to_vec(),
        SessionEvent::ExecutionResumed {
            next_seq,
            t,
            part,
            server,
        } => pb::ExecutionResumed {
            next_seq,
            t,
            part: part.to_string(),
            server,
        }
        .encode_to_vec(),
        SessionEvent::ExecutionTakenOver { server, from } => pb::ExecutionTakenOver {
            server,
            from_server: from,
        }
        .encode_to_vec(),
        SessionEvent::SwitchDecided {
            t,
            from,
            to,
            ds,
            labels,
            scores,
            seq,
        } => pb::SwitchDecided {
            t,
            from_part: from.to_string(),
            to_part: to.to_string(),
            ds: ds.to_string(),
            labels,
            scores,
            seq,
        }
        .encode_to_vec(),
        SessionEvent::StepsRecorded { steps } => pb::StepsRecorded {
            steps: steps.into_iter().map(step_to_pb).collect(),
        }
        .encode_to_vec(),
        SessionEvent::AnomalyAnswered {
            anomaly,
            kind,
            teacher,
            next_seq,
        } => pb::AnomalyAnswered {
            anomaly: anomaly.to_string(),
            kind: answer_to_pb(kind) as i32,
            teacher,
            next_seq,
        }
        .encode_to_vec(),
        SessionEvent::UserCommanded {
            command,
            by,
            next_seq,
        } => pb::UserCommanded {
            kind: command_to_pb(command) as i32,
            by,
            next_seq,
        }
        .encode_to_vec(),
        SessionEvent::ExecutionFinished {
            outcome,
            reason,
            steps,
            t,
            final_part,
            rollout,
            anomalies,
        } => pb::ExecutionFinished {
            outcome: outcome_to_pb(outcome) as i32,
            reason,
            steps,
            t,
            final_part: final_part.to_string(),
            rollout: rollout.map(|r| r.to_string()),
            anomalies,
        }
        .encode_to_vec(),
    };
    (event.type_name(), bytes)
}

/// A switch the session made, from its payload stored as `ty`.
fn switch_from_pb(ty: &'static str, m: pb::SwitchDecided) -> Result<SessionEvent, CodecError> {
    if m.labels.len() != m.scores.len() {
        return Err(CodecError::Missing {
            event_type: ty,
            field: "a score for every label (labels and scores differ in length)",
        });
    }
    let part = |s: String| id(ty, PartId::new, s);
    Ok(SessionEvent::SwitchDecided {
        t: m.t,
        from: part(m.from_part)?,
        to: part(m.to_part)?,
        ds: id(ty, DsId::new, m.ds)?,
        labels: m.labels,
        scores: m.scores,
        seq: m.seq,
    })
}

/// The session event stored as `event_type` with `payload` (already at the current schema).
pub fn decode_session(event_type: &str, payload: &[u8]) -> Result<SessionEvent, CodecError> {
    let ty = super::known_type(&SESSION_EVENT_TYPES, event_type)?;
    let undecodable = |source| CodecError::Undecodable {
        event_type: ty,
        source,
    };
    let part = |s: String| id(ty, PartId::new, s);
    Ok(match ty {
        "ExecutionStarted" => {
            let m = pb::ExecutionStarted::decode(payload).map_err(undecodable)?;
            SessionEvent::ExecutionStarted {
                task: id(ty, TaskId::new, m.task)?,
                robot: m.robot,
                graph_version: m.graph_version,
                epsilon: m.epsilon,
                camera: m.camera.as_ref().map(camera_from_pb),
                server: m.server,
            }
        }
        "ExecutionResumed" => {
            let m = pb::ExecutionResumed::decode(payload).map_err(undecodable)?;
            SessionEvent::ExecutionResumed {
                next_seq: m.next_seq,
                t: m.t,
                part: part(m.part)?,
                server: m.server,
            }
        }
        "ExecutionTakenOver" => {
            let m = pb::ExecutionTakenOver::decode(payload).map_err(undecodable)?;
            SessionEvent::ExecutionTakenOver {
                server: m.server,
                from: m.from_server,
            }
        }
        "SwitchDecided" => {
            switch_from_pb(ty, pb::SwitchDecided::decode(payload).map_err(undecodable)?)?
        }
        "StepsRecorded" => {
            let m = pb::StepsRecorded::decode(payload).map_err(undecodable)?;
            let steps = m.steps.into_iter().map(|s| step_from_pb(ty, s));
            SessionEvent::StepsRecorded {
                steps: steps.collect::<Result<_, _>>()?,
            }
        }
        "AnomalyAnswered" => {
            let m = pb::AnomalyAnswered::decode(payload).map_err(undecodable)?;
            SessionEvent::AnomalyAnswered {
                anomaly: id(ty, AnomalyId::new, m.anomaly)?,
                kind: answer_from_pb(m.kind).ok_or(CodecError::Missing {
                    event_type: ty,
                    field: "kind",
                })?,
                teacher: m.teacher,
                next_seq: m.next_seq,
            }
        }
        "UserCommanded" => {
            let m = pb::UserCommanded::decode(payload).map_err(undecodable)?;
            SessionEvent::UserCommanded {
                command: command_from_pb(m.kind).ok_or(CodecError::Missing {
                    event_type: ty,
                    field: "kind (pause, continue, anomaly or approve)",
                })?,
                by: m.by,
                next_seq: m.next_seq,
            }
        }
        // `ty` is one of SESSION_EVENT_TYPES, so this is ExecutionFinished.
        _ => {
            let m = pb::ExecutionFinished::decode(payload).map_err(undecodable)?;
            SessionEvent::ExecutionFinished {
                outcome: outcome_from_pb(m.outcome).ok_or(CodecError::Missing {
                    event_type: ty,
                    field: "outcome",
                })?,
                reason: m.reason,
                steps: m.steps,
                t: m.t,
                final_part: part(m.final_part)?,
                rollout: m.rollout.map(|r| id(ty, RecordingId::new, r)).transpose()?,
                anomalies: m.anomalies,
            }
        }
    })
}

/// A stored session event, lifted to the current schema by the upcasters, then decoded.
pub fn decode_stored_session(
    schema: &Schema,
    event_type: &str,
    schema_version: u32,
    payload: &[u8],
) -> Result<SessionEvent, CodecError> {
    super::lifted(schema, event_type, schema_version, payload, decode_session)
}

/// `event` as an append to the session's stream, at the current schema version.
pub fn session_to_new_event(
    schema: &Schema,
    event: &SessionEvent,
    meta: Envelope<'_>,
) -> Result<NewEvent, CodecError> {
    let (event_type, payload) = encode_session(event);
    super::enveloped(schema, event_type, payload, meta)
}

/// A replayed step on the wire.
pub fn replayed_step_to_pb(s: &crate::execution::ReplayedStep) -> pb::ReplayedStep {
    pb::ReplayedStep {
        recorded: Some(step_to_pb(s.recorded.clone())),
        replayed: s.replayed.clone().map(step_to_pb),
        changed: s.changed(),
        identical: s.identical(),
        score_diff: s.score_diff(),
    }
}

/// A replay's summary on the wire.
pub fn replay_summary_to_pb(s: crate::execution::ReplaySummary) -> pb::ReplaySummary {
    pb::ReplaySummary {
        course_changed: s.course_changed(),
        session: s.session,
        task: s.task.to_string(),
        recorded_version: s.recorded_version,
        as_of_version: s.as_of_version,
        steps: s.steps,
        changed_decisions: s.changed_decisions,
        identical_steps: s.identical_steps,
        max_score_diff: s.max_score_diff,
        recorded_course: s.recorded_course,
        replayed_course: s.replayed_course,
    }
}

/// Whether a stored event of any kind (task or session) decodes: what `store verify` checks.
pub fn check_stored(
    schema: &Schema,
    event_type: &str,
    schema_version: u32,
    payload: &[u8],
) -> Result<(), CodecError> {
    if SESSION_EVENT_TYPES.contains(&event_type) {
        decode_stored_session(schema, event_type, schema_version, payload).map(|_| ())
    } else {
        super::decode_stored(schema, event_type, schema_version, payload).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_event() -> Vec<SessionEvent> {
        vec![
            SessionEvent::ExecutionStarted {
                task: TaskId::new("peg").unwrap(),
                robot: "robot:fr3/arm-1".into(),
                graph_version: 7,
                epsilon: 0.01,
                camera: Some(CameraIntrinsics::from_fovy(224, 224, 58.0)),
                server: "lab-1".into(),
            },
            SessionEvent::ExecutionStarted {
                task: TaskId::new("peg").unwrap(),
                robot: "robot:fr3/arm-1".into(),
                graph_version: 7,
                epsilon: 0.01,
                camera: None,
                server: String::new(),
            },
            SessionEvent::ExecutionResumed {
                next_seq: 42,
                t: 17,
                part: PartId::new("s0").unwrap(),
                server: "lab-2".into(),
            },
            SessionEvent::ExecutionTakenOver {
                server: "lab-2".into(),
                from: "lab-1".into(),
            },
            SessionEvent::SwitchDecided {
                t: 20,
                from: PartId::new("s0b").unwrap(),
                to: PartId::new("s1").unwrap(),
                ds: DsId::new("ds1").unwrap(),
                labels: vec!["s0b".into(), "s1".into()],
                scores: vec![0.25, 0.75],
                seq: 61,
            },
            SessionEvent::ExecutionFinished {
                outcome: SessionOutcome::Done,
                reason: String::new(),
                steps: 300,
                t: 120,
                final_part: PartId::new("s1").unwrap(),
                rollout: Some(RecordingId::new("run-rollout").unwrap()),
                anomalies: 1,
            },
            SessionEvent::ExecutionFinished {
                outcome: SessionOutcome::Interrupted,
                reason: "crash".into(),
                steps: 3,
                t: 2,
                final_part: PartId::new("s0").unwrap(),
                rollout: None,
                anomalies: 0,
            },
            SessionEvent::StepsRecorded {
                steps: vec![
                    Step {
                        seq: 5,
                        frame: Digest::of(b"frame"),
                        pose: seeswitch_domain::graph::Pose {
                            position: [0.4, 0.0, 0.3],
                            orientation: [0.0, 1.0, 0.0, 0.0],
                        },
                        gripper: 0.04,
                        t: 3,
                        part: PartId::new("s0").unwrap(),
                        next_t: 4,
                        next_part: PartId::new("s1").unwrap(),
                        verdict: StepVerdict::Switch,
                        sampled: true,
                        ds: Some(DsId::new("ds1").unwrap()),
                        labels: vec!["s0b".into(), "s1".into()],
                        scores: vec![0.1, 0.9],
                        anomaly_score: 0.5,
                        threshold: 0.25,
                        anomaly: None,
                        latency_us: 120_000,
                        received_us: 1_766_400_000_000_000,
                        done: false,
                    },
                    Step {
                        seq: 6,
                        frame: Digest::of(b"other"),
                        pose: seeswitch_domain::graph::Pose {
                            position: [0.41, 0.0, 0.3],
                            orientation: [0.0, 1.0, 0.0, 0.0],
                        },
                        gripper: 0.0,
                        t: 4,
                        part: PartId::new("s1").unwrap(),
                        next_t: 4,
                        next_part: PartId::new("s1").unwrap(),
                        verdict: StepVerdict::Anomaly,
                        sampled: false,
                        ds: None,
                        labels: Vec::new(),
                        scores: Vec::new(),
                        anomaly_score: f32::NAN,
                        threshold: f32::NAN,
                        anomaly: Some(AnomalyId::new("run-a1").unwrap()),
                        latency_us: 90_000,
                        received_us: 1_766_400_000_050_000,
                        done: false,
                    },
                ],
            },
            SessionEvent::AnomalyAnswered {
                anomaly: AnomalyId::new("run-a1").unwrap(),
                kind: AnswerKind::Approve,
                teacher: "teacher:alice".into(),
                next_seq: 7,
            },
            SessionEvent::UserCommanded {
                command: UserCommand::Flag,
                by: "robot:arm-1".into(),
                next_seq: 9,
            },
        ]
    }

    #[test]
    fn every_session_event_round_trips_and_checks() {
        let schema = Schema::seeswitch();
        for e in every_event() {
            let (ty, bytes) = encode_session(&e);
            // Compared as text: a step no model judged carries NaN scores (NaN != NaN).
            let back = decode_session(ty, &bytes).unwrap();
            assert_eq!(format!("{back:?}"), format!("{e:?}"));
            let version = schema.current_version(ty).unwrap();
            check_stored(&schema, ty, version, &bytes).unwrap();
        }
    }

    #[test]
    fn malformed_session_payloads_are_named() {
        let bad = pb::SwitchDecided {
            labels: vec!["s0".into()],
            ..Default::default()
        }
        .encode_to_vec();
        let err = decode_session("SwitchDecided", &bad).unwrap_err();
        assert!(err.to_string().contains("a score for every label"), "{err}");
        let no_outcome = pb::ExecutionFinished {
            final_part: "s0".into(),
            ..Default::default()
        }
        .encode_to_vec();
        assert!(matches!(
            decode_session("ExecutionFinished", &no_outcome),
            Err(CodecError::Missing {
                field: "outcome",
                ..
            })
        ));
        assert!(matches!(
            decode_session("ExecutionStarted", &[0xff, 0xff]),
            Err(CodecError::Undecodable { .. })
        ));
    }
}
