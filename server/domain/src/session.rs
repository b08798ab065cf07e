//! The record of an execution session: what a robot did, for audit and replay.
//!
//! A session writes its own stream, [`session_stream`], apart from the task's: a robot
//! executing never moves the graph's version under a teacher, and every session can be read
//! back whole. The session's anomalies and its rollout are task events (they change what the
//! graph knows); they carry the session id as correlation id.

use crate::graph::{AnomalyId, DsId, PartId, Pose, RecordingId, TaskId};
use crate::policy::Verdict;
use seeswitch_digest::Digest;

pub use crate::streams::{session_stream, SESSION_STREAM_PREFIX};

/// What a teacher answered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnswerKind {
    /// Refine: the view is fine; go on, and the rollout joins the training set.
    Approve,
    /// Branch: the session ends; the teacher demonstrates a recovery.
    Branch,
    /// A false alarm: go on; nothing joins the training set.
    Dismiss,
}

impl AnswerKind {
    /// Lower-case name, for logs and messages.
    pub fn name(self) -> &'static str {
        match self {
            AnswerKind::Approve => "approve",
            AnswerKind::Branch => "branch",
            AnswerKind::Dismiss => "dismiss",
        }
    }
}

/// A command given in the robot's stream, beside its observations (the wire's
/// `UserCommandKind`, less the answers: an Approve or Branch of a pending anomaly is a
/// teacher's answer, [`SessionEvent::AnomalyAnswered`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UserCommand {
    /// Hold: the Switcher does not judge until `Continue`.
    Pause,
    /// Go on after a pause.
    Continue,
    /// The user flags an anomaly the Switcher missed; it awaits a teacher.
    Flag,
    /// Approve with no anomaly pending: go on (it ends a pause).
    Approve,
}

impl UserCommand {
    /// Lower-case name, for logs and messages.
    pub fn name(self) -> &'static str {
        match self {
            UserCommand::Pause => "pause",
            UserCommand::Continue => "continue",
            UserCommand::Flag => "flag",
            UserCommand::Approve => "approve",
        }
    }
}

/// How a session ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionOutcome {
    /// The task timeline reached its end.
    Done,
    /// The user answered an anomaly with a Branch; a recovery demonstration follows.
    Branched,
    /// The robot closed the stream before the end.
    Stopped,
    /// The connection dropped and the robot did not resume in time.
    Abandoned,
    /// An observation or command was refused.
    Failed,
    /// The server shut down.
    Shutdown,
    /// The server stopped without finishing it (crash, kill -9, power loss) and it could not
    /// go on from its record; closed by the server that took it over with what it holds.
    Interrupted,
}

impl SessionOutcome {
    /// Lower-case name, as printed in reports.
    pub fn name(self) -> &'static str {
        match self {
            SessionOutcome::Done => "done",
            SessionOutcome::Branched => "branched",
            SessionOutcome::Stopped => "stopped",
            SessionOutcome::Abandoned => "abandoned",
            SessionOutcome::Failed => "failed",
            SessionOutcome::Shutdown => "shutdown",
            SessionOutcome::Interrupted => "interrupted",
        }
    }
}

/// What was decided on one observation (the wire form of [`Verdict`] without its target,
/// which [`Step::next_part`] names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepVerdict {
    /// Go on.
    Continue,
    /// Switch to `next_part`.
    Switch,
    /// Hold: an anomaly raised now, waiting on a teacher, or paused.
    Anomaly,
}

impl StepVerdict {
    /// The step verdict of a policy verdict.
    pub fn of(v: &Verdict) -> Self {
        match v {
            Verdict::Continue => StepVerdict::Continue,
            Verdict::Switch(_) => StepVerdict::Switch,
            Verdict::Anomaly => StepVerdict::Anomaly,
        }
    }
}

/// One observation the server received and the decision it made on it: durable session
/// progress, appended in chunks ([`SessionEvent::StepsRecorded`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation's seq.
    pub seq: u64,
    /// Digest of its frame (a blob stored before the chunk).
    pub frame: Digest,
    /// The robot's pose.
    pub pose: Pose,
    /// The robot's gripper.
    pub gripper: f64,
    /// Task time and active part before the step.
    pub t: u32,
    /// The active part before the step.
    pub part: PartId,
    /// Task time after the step.
    pub next_t: u32,
    /// Active part after the step.
    pub next_part: PartId,
    /// What was decided.
    pub verdict: StepVerdict,
    /// Whether the view became the rollout's sample at `t`.
    pub sampled: bool,
    /// The DS whose classifier decided, if one did.
    pub ds: Option<DsId>,
    /// The classifier's labels and scores.
    pub labels: Vec<String>,
    /// Per label, its score.
    pub scores: Vec<f32>,
    /// Anomaly score and threshold (NaN where no model judged the view).
    pub anomaly_score: f32,
    /// The threshold it was held to.
    pub threshold: f32,
    /// The anomaly this step raised.
    pub anomaly: Option<AnomalyId>,
    /// Time to decide, µs.
    pub latency_us: u64,
    /// When the server received the observation, µs since the Unix epoch (0 in records
    /// written before steps carried it).
    pub received_us: u64,
    /// The task was complete after this step.
    pub done: bool,
}

/// A pinhole camera without distortion, in pixels (x right, y down): what a viewer needs to
/// draw what the eye-in-hand camera sees in 3D.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point, x.
    pub cx: f64,
    /// Principal point, y.
    pub cy: f64,
}

impl CameraIntrinsics {
    /// The intrinsics of a camera of `width` × `height` pixels with vertical field of view
    /// `fovy_deg` and square pixels, its principal point at the centre (MuJoCo's cameras).
    pub fn from_fovy(width: u32, height: u32, fovy_deg: f64) -> Self {
        let f = f64::from(height) / 2.0 / (fovy_deg.to_radians() / 2.0).tan();
        CameraIntrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
        }
    }

    /// Refuses a camera no lens makes: a side outside 1..=8192 pixels, a focal length not
    /// positive and finite, a principal point outside the image.
    pub fn check(&self) -> Result<(), String> {
        let sides = (1..=8192).contains(&self.width) && (1..=8192).contains(&self.height);
        let focal = [self.fx, self.fy].iter().all(|f| f.is_finite() && *f > 0.0);
        let inside = (0.0..=f64::from(self.width)).contains(&self.cx)
            && (0.0..=f64::from(self.height)).contains(&self.cy);
        match (sides, focal, inside) {
            (false, _, _) => Err(format!(
                "camera: {}×{} pixels; each side must be 1..=8192",
                self.width, self.height
            )),
            (_, false, _) => Err(format!(
                "camera: focal lengths {} and {} must be positive pixels",
                self.fx, self.fy
            )),
            (_, _, false) => Err(format!(
                "camera: principal point ({}, {}) lies outside the {}×{} image",
                self.cx, self.cy, self.width, self.height
            )),
            _ => Ok(()),
        }
    }
}

/// One fact of a session's record.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEvent {
    /// A robot opened the session.
    ExecutionStarted {
        /// The task executed.
        task: TaskId,
        /// The executing principal and robot.
        robot: String,
        /// The graph version executed from start to end.
        graph_version: u64,
        /// ε of Algorithm 1, metres.
        epsilon: f64,
        /// The eye-in-hand camera's intrinsics, if the robot gave them.
        camera: Option<CameraIntrinsics>,
        /// The server that opened it, where it lives (empty in records from before servers
        /// had ids: the one server of the log).
        server: String,
    },
    /// The robot resumed after a dropped connection.
    ExecutionResumed {
        /// The next observation expected.
        next_seq: u64,
        /// Task time when resuming.
        t: u32,
        /// Active part when resuming.
        part: PartId,
        /// The server it was resumed on, where it lives from now (empty: as before).
        server: String,
    },
    /// The server it lived on died, and another took it over: rebuilt from this record, it
    /// waits there for its robot to resume it.
    ExecutionTakenOver {
        /// The server that took it over, where it lives from now.
        server: String,
        /// The server it lived on.
        from: String,
    },
    /// The Switcher chose a successor.
    SwitchDecided {
        /// Task time of the switch.
        t: u32,
        /// The part left.
        from: PartId,
        /// The part entered.
        to: PartId,
        /// The DS whose classifier chose.
        ds: DsId,
        /// The permitted successors, in score order.
        labels: Vec<String>,
        /// Per label, its score.
        scores: Vec<f32>,
        /// The deciding observation.
        seq: u64,
    },
    /// Observations and decisions since the last chunk, in seq order.
    StepsRecorded {
        /// The steps.
        steps: Vec<Step>,
    },
    /// A teacher's answer reached the session.
    AnomalyAnswered {
        /// The anomaly answered.
        anomaly: AnomalyId,
        /// The answer.
        kind: AnswerKind,
        /// The teacher principal.
        teacher: String,
        /// The session's next observation when it arrived.
        next_seq: u64,
    },
    /// A user command in the robot's stream reached the session.
    UserCommanded {
        /// The command.
        command: UserCommand,
        /// The principal of the stream that gave it.
        by: String,
        /// The session's next observation when it arrived.
        next_seq: u64,
    },
    /// The session ended.
    ExecutionFinished {
        /// How.
        outcome: SessionOutcome,
        /// Why, when it failed.
        reason: String,
        /// Observations processed.
        steps: u64,
        /// Task time at the end.
        t: u32,
        /// Active part at the end.
        final_part: PartId,
        /// The stored rollout, if any timestep was reached.
        rollout: Option<RecordingId>,
        /// Anomalies raised.
        anomalies: u32,
    },
}

impl SessionEvent {
    /// The event's type name, as stored.
    pub fn type_name(&self) -> &'static str {
        match self {
            SessionEvent::ExecutionStarted { .. } => "ExecutionStarted",
            SessionEvent::ExecutionResumed { .. } => "ExecutionResumed",
            SessionEvent::ExecutionTakenOver { .. } => "ExecutionTakenOver",
            SessionEvent::SwitchDecided { .. } => "SwitchDecided",
            SessionEvent::StepsRecorded { .. } => "StepsRecorded",
            SessionEvent::AnomalyAnswered { .. } => "AnomalyAnswered",
            SessionEvent::UserCommanded { .. } => "UserCommanded",
            SessionEvent::ExecutionFinished { .. } => "ExecutionFinished",
        }
    }
}

/// A session's record read back: what replay and audit need.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRecord {
    /// The session id.
    pub session: String,
    /// Its events, in order, with their timestamps (µs since the epoch).
    pub events: Vec<(u64, SessionEvent)>,
}

impl SessionRecord {
    /// Every recorded step, in order.
    pub fn steps(&self) -> impl Iterator<Item = &Step> {
        self.events.iter().flat_map(|(_, e)| match e {
            SessionEvent::StepsRecorded { steps } => steps.as_slice(),
            _ => &[],
        })
    }

    /// The anomalies a teacher approved, with the teacher, in order.
    pub fn approved(&self) -> Vec<(AnomalyId, String)> {
        self.events
            .iter()
            .filter_map(|(_, e)| match e {
                SessionEvent::AnomalyAnswered {
                    anomaly,
                    kind: AnswerKind::Approve,
                    teacher,
                    ..
                } => Some((anomaly.clone(), teacher.clone())),
                _ => None,
            })
            .collect()
    }

    /// The task, robot, graph version and start time, from `ExecutionStarted`.
    pub fn started(&self) -> Option<(&TaskId, &str, u64, u64)> {
        self.events.iter().find_map(|(ts, e)| match e {
            SessionEvent::ExecutionStarted {
                task,
                robot,
                graph_version,
                ..
            } => Some((task, robot.as_str(), *graph_version, *ts)),
            _ => None,
        })
    }

    /// The server the session lives on: the last to open, resume or take it over (empty in
    /// records from before servers had ids).
    pub fn server(&self) -> &str {
        self.events
            .iter()
            .rev()
            .find_map(|(_, e)| match e {
                SessionEvent::ExecutionStarted { server, .. }
                | SessionEvent::ExecutionResumed { server, .. }
                | SessionEvent::ExecutionTakenOver { server, .. } => Some(server.as_str()),
                _ => None,
            })
            .unwrap_or("")
    }

    /// The eye-in-hand camera's intrinsics, if the robot gave them at the start.
    pub fn camera(&self) -> Option<CameraIntrinsics> {
        self.events.iter().find_map(|(_, e)| match e {
            SessionEvent::ExecutionStarted { camera, .. } => *camera,
            _ => None,
        })
    }

    /// ε the session executed with, from `ExecutionStarted`.
    pub fn epsilon(&self) -> Option<f64> {
        self.events.iter().find_map(|(_, e)| match e {
            SessionEvent::ExecutionStarted { epsilon, .. } => Some(*epsilon),
            _ => None,
        })
    }

    /// The outcome and rollout, once the session has ended.
    pub fn finished(&self) -> Option<(SessionOutcome, Option<&RecordingId>)> {
        self.events.iter().find_map(|(_, e)| match e {
            SessionEvent::ExecutionFinished {
                outcome, rollout, ..
            } => Some((*outcome, rollout.as_ref())),
            _ => None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pinhole_from_its_field_of_view_and_cameras_no_lens_makes_are_refused() {
        // 90° over 200 pixels: the focal length is half the side.
        let c = CameraIntrinsics::from_fovy(200, 200, 90.0);
        assert!((c.fx - 100.0).abs() < 1e-9 && (c.cy - 100.0).abs() < 1e-12);
        assert!(c.check().is_ok());
        let bad = [
            CameraIntrinsics { width: 0, ..c },
            CameraIntrinsics { fx: 0.0, ..c },
            CameraIntrinsics { fy: f64::NAN, ..c },
            CameraIntrinsics { cx: 201.0, ..c },
            CameraIntrinsics { cy: -1.0, ..c },
        ];
        for b in bad {
            assert!(b.check().is_err(), "{b:?}");
        }
    }
}
