//! Sessions that outlive their server. A session lives on the server its record names
//! ([`SessionRecord::server`]); when that server dies (a crash, kill -9, power loss) the
//! session is left open (no `ExecutionFinished`). A server takes it over — at its own start
//! when it was the one that died and restarts, or as soon as another server over the same
//! log sees it gone — and rebuilds it from its record: parked, as if its robot had just
//! dropped, waiting the resume grace (counted from the takeover) for the robot to resume it
//! there; its anomaly, if it waits on a teacher, before teachers again. A session that cannot
//! be rebuilt, or whose policy had reached its end, is closed with what its record holds
//! (`Interrupted`).
//!
//! A takeover by another server is claimed in the record (`ExecutionTakenOver`, appended at
//! the record's next version): of servers racing for one session, one claim is stored and
//! the others are refused by the log, so a session is rebuilt on one server only.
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
use seeswitch_store::StoreError;

use super::{take_sample, Engine, ExecError, Observed, Session, TeacherAnswer};
use crate::projection::AsOf;

/// Claims on one session before giving it up: each refused one was behind the log.
const CLAIM_TRIES: usize = 3;

/// What a claim on a session's record came to.
enum Claimed {
    /// Stored: the session is this server's.
    Yes,
    /// The record had moved on (another claim, or this server's view was behind).
    Refused,
}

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
    /// Whether it waits on a teacher.
    pub waits_on_teacher: bool,
    /// The server it lived on.
    pub from: String,
}

/// The sessions a server took over.
#[derive(Debug, Default)]
pub struct Recovered {
    /// Sessions rebuilt and parked for their robots.
    pub parked: Vec<Restored>,
    /// Sessions closed with what their record holds (outcome `interrupted`).
    pub closed: Vec<String>,
    /// Sessions whose takeover failed (the store did not answer): to try again.
    pub failed: Vec<String>,
}

impl Engine {
    /// At start-up: takes over every session this server left open when it last stopped, and
    /// those of servers that are no longer alive. Sessions alive on this server are never
    /// among them: call it before serving.
    pub fn recover(&self) -> Result<Recovered, ExecError> {
        let me = self.fleet.server().to_string();
        self.take_over_where(|server| server == me || !self.fleet.is_alive(server))
    }

    /// While serving: takes over the open sessions of servers that are no longer alive (call
    /// it when one goes).
    pub fn take_over(&self) -> Result<Recovered, ExecError> {
        self.take_over_where(|server| !self.fleet.is_alive(server))
    }

    /// Takes over each open session whose server `dead` says is gone.
    fn take_over_where(&self, dead: impl Fn(&str) -> bool) -> Result<Recovered, ExecError> {
        let mut found = Recovered::default();
        for (stream, _) in self.store().streams()? {
            let Some(session) = stream.strip_prefix(SESSION_STREAM_PREFIX) else {
                continue;
            };
            if let Err(e) = self.take_over_one(session, &dead, &mut found) {
                tracing::error!(session, error = %e, "taking over a session failed");
                found.failed.push(session.to_string());
            }
        }
        Ok(found)
    }

    /// Takes over `session` if it is open and its server `dead` says is gone, into `found`.
    fn take_over_one(
        &self,
        session: &str,
        dead: &dyn Fn(&str) -> bool,
        found: &mut Recovered,
    ) -> Result<(), ExecError> {
        let Some(record) = self.session_record(session)? else {
            return Ok(());
        };
        if record.finished().is_some() || !dead(record.server()) {
            return Ok(());
        }
        let Some(record) = self.claim(record, dead)? else {
            return Ok(()); // another server took it over first
        };
        let from = record_from(&record);
        let rebuilt = self.rebuild_open(&record).unwrap_or_else(|e| {
            tracing::warn!(session, error = %e, "an open session could not be rebuilt; closing it");
            None
        });
        match rebuilt {
            Some(s) => found.parked.push(self.park_restored(s, from)),
            None => {
                self.close_from_record(&record)?;
                found.closed.push(session.to_string());
            }
        }
        Ok(())
    }

    /// The session `session` rebuilt from its record and claimed for this server (with the
    /// server it lived on), if it is
    /// open and no live server has it (it lived here, or on a server that died): for a robot
    /// resuming it before a takeover got to it. `None` where it is not so, or where it could
    /// not go on (then it is closed).
    pub(super) fn adopt(&self, session: &str) -> Result<Option<(Session, String)>, ExecError> {
        let Some(record) = self.session_record(session)? else {
            return Ok(None);
        };
        let me = self.fleet.server();
        let orphan = |server: &str| server == me || !self.fleet.is_alive(server);
        if record.finished().is_some() || !orphan(record.server()) {
            return Ok(None);
        }
        let Some(record) = self.claim(record, &orphan)? else {
            return Ok(None);
        };
        if let Some(s) = self.rebuild_open(&record)? {
            return Ok(Some((s, record_from(&record))));
        }
        self.close_from_record(&record)?;
        Ok(None)
    }

    /// Claims `record`'s session for this server: the record read again with the claim, or
    /// `None` if another server claimed it first or it moved on (its server, as the log has
    /// it, no longer one `dead` says is gone; or it finished). A claim refused because this
    /// server's view of the record was behind the log is tried again on the record as the
    /// log has it.
    fn claim(
        &self,
        mut record: SessionRecord,
        dead: &dyn Fn(&str) -> bool,
    ) -> Result<Option<SessionRecord>, ExecError> {
        for _ in 0..CLAIM_TRIES {
            match self.claim_once(&record)? {
                Claimed::Yes => return self.session_record(&record.session),
                Claimed::Refused => {}
            }
            record = match self.session_record(&record.session)? {
                Some(r) if r.finished().is_none() && dead(r.server()) => r,
                _ => return Ok(None),
            };
        }
        Ok(None)
    }

    /// One claim on `record` as this server sees it.
    fn claim_once(&self, record: &SessionRecord) -> Result<Claimed, ExecError> {
        // Claimed even by the server it lived on, restarted: another may be taking it over.
        let (me, from) = (self.fleet.server(), record.server().to_string());
        let Some((_, robot, _, _)) = record.started() else {
            return Ok(Claimed::Yes); // nothing started: closed as it is
        };
        let at = super::RecordAt {
            session: &record.session,
            actor: robot,
            logged: record.events.len() as u64,
        };
        let id = format!("{}/taken-over-{}", record.session, record.events.len());
        let event = SessionEvent::ExecutionTakenOver {
            server: me.to_string(),
            from: from.clone(),
        };
        match self.append_record(&at, &id, &event, Vec::new()) {
            Ok(()) => {
                tracing::info!(
                    session = record.session,
                    from,
                    "took over a session of a server that died"
                );
                Ok(Claimed::Yes)
            }
            Err(ExecError::Store(
                StoreError::WrongExpectedVersion { .. } | StoreError::IdempotencyConflict { .. },
            )) => Ok(Claimed::Refused),
            Err(e) => Err(e),
        }
    }

    /// Parks rebuilt `s` for its robot, with its anomaly (if any) before teachers.
    pub(super) fn park_restored(&self, s: Session, from: String) -> Restored {
        let waits_on_teacher = s.pending.is_some();
        if let Some(waiting) = s.waiting.clone().filter(|_| waits_on_teacher) {
            self.answers.wait(waiting, None);
        }
        let (session, task, graph_version) = (s.id.clone(), s.task.clone(), s.graph_version());
        tracing::info!(session, task = %task, from, anomaly = ?s.pending, next_seq = s.next_seq, "a session was rebuilt from its record and parked for its robot");
        let generation = self.park(s);
        Restored {
            session,
            task,
            generation,
            graph_version,
            waits_on_teacher,
            from,
        }
    }

    /// The session of `record` as it stood at its last recorded event; `None` if it had
    /// ended there (a Branch answered, the policy done), or if its record and the policy
    /// disagree.
    fn rebuild_open(&self, record: &SessionRecord) -> Result<Option<Session>, ExecError> {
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
        if ended || s.policy.done() {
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
            // A takeover is a drop the robot resumes from: its generation moves on.
            SessionEvent::ExecutionTakenOver { .. } => s.resumes += 1,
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

/// The server a record's session lived on before the last takeover (or lives on, if none).
fn record_from(record: &SessionRecord) -> String {
    record
        .events
        .iter()
        .rev()
        .find_map(|(_, e)| match e {
            SessionEvent::ExecutionTakenOver { from, .. } => Some(from.clone()),
            _ => None,
        })
        .unwrap_or_else(|| record.server().to_string())
}
