//! Sessions that outlive their server. A server that starts over a log finds the sessions
//! the last one left open (no `ExecutionFinished`: a crash, kill -9, power loss). One that
//! waits on a teacher — its last anomaly raised and not answered — is rebuilt from its record
//! and parked, as if its robot had just dropped: its anomaly is before teachers again, an
//! answer is applied to it, and its robot resumes it within the resume grace (counted from
//! this start). Every other one is closed with what its record holds (`Interrupted`).
//!
//! Rebuilding runs no model: Algorithm 1 is stepped on each recorded step's pose and verdict,
//! and the commands and answers are applied where they were recorded, with the bookkeeping of
//! a live session and writing nothing (as a replay does).
//!
//! Invariant: a rebuilt session stands exactly where its record's last step left it (part
//! and task time after every step); where the policy and the record disagree, the session is
//! closed instead of resumed.

use seeswitch_domain::graph::{Pose, TaskId};
use seeswitch_domain::policy::{PolicyConfig, Verdict};
use seeswitch_domain::session::{
    SessionEvent, SessionRecord, Step, StepVerdict, SESSION_STREAM_PREFIX,
};

use super::{take_sample, Engine, ExecError, Observed, Session, TeacherAnswer};
use crate::projection::AsOf;

/// A session rebuilt and parked at start-up, waiting for its robot and a teacher.
#[derive(Debug, Clone, PartialEq)]
pub struct Restored {
    /// The session id.
    pub session: String,
    /// Its task.
    pub task: TaskId,
    /// The generation to pass to [`Engine::abandon`] once the grace has passed.
    pub generation: u32,
    /// The graph version it executes.
    pub graph_version: u64,
}

/// What a server found open in the log as it started.
#[derive(Debug, Default)]
pub struct Recovered {
    /// Sessions waiting on a teacher, parked again.
    pub parked: Vec<Restored>,
    /// Sessions closed with what their record holds (outcome `interrupted`).
    pub closed: Vec<String>,
}

impl Engine {
    /// Parks again every session the last server left waiting on a teacher, and closes every
    /// other one it left open. Sessions alive on this server are never among them: call it
    /// before serving.
    pub fn recover(&self) -> Result<Recovered, ExecError> {
        let mut found = Recovered::default();
        for (stream, _) in self.store().streams()? {
            let Some(session) = stream.strip_prefix(SESSION_STREAM_PREFIX) else {
                continue;
            };
            let Some(record) = self.session_record(session)? else {
                continue;
            };
            if record.finished().is_some() {
                continue;
            }
            let rebuilt = self.rebuild_waiting(&record).unwrap_or_else(|e| {
                tracing::warn!(session, error = %e, "a session waiting on a teacher could not be rebuilt; closing it");
                None
            });
            match rebuilt {
                Some(s) => found.parked.push(self.park_restored(s)),
                None => {
                    self.close_from_record(&record)?;
                    found.closed.push(session.to_string());
                }
            }
        }
        Ok(found)
    }

    /// Parks rebuilt `s` with its anomaly before teachers.
    fn park_restored(&self, s: Session) -> Restored {
        let waiting = s
            .waiting
            .clone()
            .expect("rebuilt sessions wait on a teacher");
        self.answers.wait(waiting, None);
        let (session, task, graph_version) = (s.id.clone(), s.task.clone(), s.graph_version());
        tracing::info!(session, task = %task, anomaly = ?s.pending, "a session waiting on a teacher was parked again after a restart");
        let generation = self.park(s);
        Restored {
            session,
            task,
            generation,
            graph_version,
        }
    }

    /// The session of `record` as it stood at its last recorded event, if it waits on a
    /// teacher there; `None` if it does not, or if its record and the policy disagree.
    fn rebuild_waiting(&self, record: &SessionRecord) -> Result<Option<Session>, ExecError> {
        let Some((task, robot, version, _)) = record.started() else {
            return Ok(None);
        };
        let config = PolicyConfig {
            epsilon: record.epsilon().unwrap_or(PolicyConfig::default().epsilon),
            ..PolicyConfig::default()
        };
        let (policy, frame_size) = self.policy_for(task, AsOf::Version(version), config)?;
        let mut s = Session::new(task, &record.session, robot, policy, frame_size);
        s.replaying = true;
        let mut ended = false;
        for (at_us, event) in &record.events {
            if !self.rebuild_event(&mut s, event, *at_us as i64, &mut ended)? {
                tracing::warn!(
                    session = record.session,
                    "the record and the policy disagree"
                );
                return Ok(None);
            }
        }
        if ended || s.pending.is_none() || s.policy.done() {
            return Ok(None);
        }
        s.replaying = false;
        s.logged = record.events.len() as u64;
        Ok(Some(s))
    }

    /// Applies one recorded event (recorded at `at_us`) to the session being rebuilt; `false`
    /// where the record and the policy disagree. `ended`: a Branch was answered.
    fn rebuild_event(
        &self,
        s: &mut Session,
        event: &SessionEvent,
        at_us: i64,
        ended: &mut bool,
    ) -> Result<bool, ExecError> {
        match event {
            SessionEvent::StepsRecorded { steps } => {
                for step in steps {
                    if !self.rebuild_step(s, step)? {
                        return Ok(false);
                    }
                }
            }
            SessionEvent::AnomalyAnswered {
                anomaly,
                kind,
                teacher,
                next_seq,
            } => {
                s.next_seq = s.next_seq.max(*next_seq);
                let answer = TeacherAnswer {
                    anomaly: anomaly.clone(),
                    kind: *kind,
                    teacher: teacher.clone(),
                };
                *ended |= self.apply_answer(s, &answer)?;
            }
            SessionEvent::UserCommanded {
                command,
                by,
                next_seq,
            } => {
                s.next_seq = s.next_seq.max(*next_seq);
                self.apply_command(s, *command, by)?;
                if let Some(w) = s.waiting.as_mut().filter(|_| s.pending.is_some()) {
                    w.raised_at_us = w.raised_at_us.min(at_us);
                }
            }
            SessionEvent::SwitchDecided { .. } => s.switches += 1,
            SessionEvent::ExecutionResumed { next_seq, .. } => {
                s.resumes += 1;
                s.next_seq = s.next_seq.max(*next_seq);
            }
            _ => {}
        }
        Ok(true)
    }

    /// Steps the session being rebuilt as `step` records; `false` where the policy does not
    /// arrive where the record says it did.
    fn rebuild_step(&self, s: &mut Session, step: &Step) -> Result<bool, ExecError> {
        s.next_seq = step.seq + 1;
        if let Some(recorded) = &step.anomaly {
            let raised = self.raise(s, step.anomaly_score, step.threshold)?;
            if &raised != recorded {
                return Ok(false);
            }
            if let Some(w) = s.waiting.as_mut() {
                w.raised_at_us = step.received_us as i64;
                w.frame = Some(step.frame);
            }
        }
        let verdict = match step.verdict {
            StepVerdict::Continue => Verdict::Continue,
            StepVerdict::Switch => Verdict::Switch(step.next_part.clone()),
            StepVerdict::Anomaly => Verdict::Anomaly,
        };
        let tracking = s.policy.step(&step.pose, &verdict);
        if tracking.switched_from.is_some() {
            s.unfamiliar.reset();
        }
        if (tracking.t, &tracking.active) != (step.next_t, &step.next_part) {
            return Ok(false);
        }
        if step.sampled {
            take_sample(s, step.frame, observed(step.seq, step.pose, step.gripper));
        }
        Ok(true)
    }
}

/// A recorded observation without its frame's bytes (a blob already).
fn observed(seq: u64, pose: Pose, gripper: f64) -> Observed {
    Observed {
        seq,
        frame: Vec::new(),
        pose,
        gripper,
    }
}
