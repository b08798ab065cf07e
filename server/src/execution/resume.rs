//! Sessions that outlive their connection. A robot whose stream drops mid-execution is
//! *parked*: its session (policy state, rollout so far) waits the engine's resume grace
//! ([`RESUME_GRACE`] unless configured) for the robot to open again with `resume`; then it
//! goes on at the next observation, so the rollout has every reached timestep once. A session
//! nobody resumes is finished as `Abandoned`.
//!
//! A parked session still waits on its teacher: its anomaly stays before teachers, and an
//! answer given meanwhile is applied to it at once (recorded before the teacher is told it
//! went through) and told to the robot in the first directive of its resume.
//!
//! Invariant: a session id is in at most one place — attached to one stream, or parked — so
//! two streams never step the same session, and an answer is applied by whoever holds it.
//! Invariant: where an anomaly's answer goes (a stream, or the parked session) changes only
//! under the sessions' lock, so an answer is never sent to a stream that has let go.

use std::collections::HashMap;
use std::time::Duration;

use tokio::sync::mpsc;

use super::answers::{AnswerError, Deliver, TeacherAnswer, WaitingAnomaly};
use super::{AnswerKind, Engine, ExecError, Session};
use seeswitch_domain::graph::{AnomalyId, TaskId};
use seeswitch_domain::session::SessionEvent;

/// How long a dropped session waits for its robot, unless the server is configured otherwise.
pub const RESUME_GRACE: Duration = Duration::from_secs(30);

/// Where a live session is.
pub(super) enum Slot {
    /// Stepped by a stream now.
    Attached,
    /// Waiting for its robot; `generation` tells one parking from the next.
    Parked {
        session: Box<Session>,
        generation: u32,
    },
    /// Parked, and taken out for a moment to apply a teacher's answer.
    Answering { generation: u32 },
}

/// What [`Engine::abandon`] found.
pub enum Abandon {
    /// The session, still parked since that generation: finish it.
    Taken(Box<Session>),
    /// A teacher's answer is being applied to it: ask again shortly.
    Busy,
    /// Resumed or finished since.
    Gone,
}

/// Swaps parked `session` out of `slots` (marking it answering, so a resume or an abandon
/// meanwhile is told to retry), with its generation.
fn take_parked(slots: &mut HashMap<String, Slot>, session: &str) -> Option<(Session, u32)> {
    let generation = match slots.get(session) {
        Some(Slot::Parked { generation, .. }) => *generation,
        _ => return None,
    };
    match slots.insert(session.to_string(), Slot::Answering { generation }) {
        Some(Slot::Parked { session, .. }) => Some((*session, generation)),
        _ => unreachable!("checked above"),
    }
}

impl Engine {
    fn slots(&self) -> std::sync::MutexGuard<'_, HashMap<String, Slot>> {
        self.sessions.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Claims `session` for a new stream; refused if it is alive here or has a record.
    pub(super) fn attach_new(&self, session: &str) -> Result<(), ExecError> {
        // The store is read before the lock is taken: a record, once there, stays there, and
        // two opens racing past this check still meet at the map below.
        let recorded = self.session_record(session)?.is_some();
        let mut slots = self.slots();
        if recorded || slots.contains_key(session) {
            return Err(ExecError::SessionExists(session.to_string()));
        }
        slots.insert(session.to_string(), Slot::Attached);
        Ok(())
    }

    /// Forgets `session`: it has finished (or never started).
    pub(super) fn detach(&self, session: &str) {
        let mut slots = self.slots();
        self.answers.withdraw(session);
        slots.remove(session);
    }

    /// Parks `s` after its stream dropped; returns the generation to pass to
    /// [`Engine::abandon`] once the resume grace has passed. Its anomaly goes on waiting.
    pub fn park(&self, s: Session) -> u32 {
        let generation = s.resumes;
        tracing::info!(
            session = s.id,
            next_seq = s.next_seq,
            "session parked, awaiting resume"
        );
        self.repark(s, generation);
        generation
    }

    /// Puts `s` (back) in its parked slot of `generation`; its anomaly's answer comes here.
    fn repark(&self, s: Session, generation: u32) {
        let mut slots = self.slots();
        self.answers.park(&s.id);
        let id = s.id.clone();
        let session = Box::new(s);
        slots.insert(
            id,
            Slot::Parked {
                session,
                generation,
            },
        );
    }

    /// Delivers `kind` by `teacher` to the session waiting on `anomaly` of `task`: sent to
    /// the stream it is attached to, or — parked — applied to it now (in its record before
    /// this returns) and told to its robot when it resumes. What waited is returned.
    pub fn answer(
        &self,
        task: &TaskId,
        anomaly: &AnomalyId,
        kind: AnswerKind,
        teacher: &str,
    ) -> Result<WaitingAnomaly, AnswerError> {
        let answer = TeacherAnswer {
            anomaly: anomaly.clone(),
            kind,
            teacher: teacher.to_string(),
        };
        let (waiting, mut s, generation) = {
            let mut slots = self.slots();
            let (waiting, deliver) = self.answers.take(task, anomaly)?;
            if let Deliver::Stream(to) = deliver {
                // A stream holds few answers at once (one per anomaly it raised); a closed
                // channel is a session that ended as the answer came.
                return match to.try_send(answer) {
                    Ok(()) => Ok(waiting),
                    Err(_) => Err(AnswerError::not_waiting(task, anomaly)),
                };
            }
            let Some((s, generation)) = take_parked(&mut slots, &waiting.session) else {
                return Err(AnswerError::not_waiting(task, anomaly));
            };
            (waiting, s, generation)
        };
        let applied = self.tell_on_resume(&mut s, answer);
        if applied.is_err() {
            self.answers.put_back(waiting.clone(), None);
        }
        self.repark(s, generation);
        applied
            .map(|()| waiting)
            .map_err(|e| AnswerError::NotRecorded {
                anomaly: anomaly.to_string(),
                why: e.to_string(),
            })
    }

    /// Applies `answer`, which reached `s` while its robot is away, and keeps it to tell the
    /// robot when it resumes.
    pub fn tell_on_resume(&self, s: &mut Session, answer: TeacherAnswer) -> Result<(), ExecError> {
        let ends = self.apply_answer(s, &answer)?;
        s.branched |= ends;
        s.told = Some(answer);
        Ok(())
    }

    /// Applies answers that reached `session`'s stream after its last step and before it
    /// parked (drained from that stream's channel once the session is parked).
    pub fn answer_parked(&self, session: &str, answers: Vec<TeacherAnswer>) {
        if answers.is_empty() {
            return;
        }
        let Some((mut s, generation)) = take_parked(&mut self.slots(), session) else {
            return;
        };
        for answer in answers {
            if let Err(e) = self.tell_on_resume(&mut s, answer) {
                tracing::error!(session, error = %e, "recording an answer to a parked session failed");
            }
        }
        self.repark(s, generation);
    }

    /// Finishes `session` as abandoned if it is still parked since `generation`.
    pub fn abandon(&self, session: &str, generation: u32) -> Abandon {
        let mut slots = self.slots();
        match slots.get(session) {
            Some(Slot::Parked { generation: g, .. }) if *g == generation => {}
            Some(Slot::Answering { generation: g }) if *g == generation => return Abandon::Busy,
            _ => return Abandon::Gone,
        }
        match slots.insert(session.to_string(), Slot::Attached) {
            Some(Slot::Parked { session, .. }) => Abandon::Taken(session),
            _ => unreachable!("checked above"),
        }
    }

    /// Takes parked `session` back for the robot `robot` on `task`, recording
    /// `ExecutionResumed`; answers to its anomalies go to `answers` from now on. A session
    /// still attached (its old stream has not noticed the drop yet) answers
    /// [`ExecError::SessionBusy`]: retry shortly.
    pub fn resume(
        &self,
        task: &TaskId,
        session: &str,
        robot: &str,
        answers: mpsc::Sender<TeacherAnswer>,
    ) -> Result<Session, ExecError> {
        let mut s = {
            let mut slots = self.slots();
            match slots.get(session) {
                Some(Slot::Attached | Slot::Answering { .. }) => {
                    return Err(ExecError::SessionBusy(session.to_string()))
                }
                Some(Slot::Parked { session: s, .. }) => {
                    let why = if &s.task != task {
                        Some(format!("executes task '{}', not '{task}'", s.task))
                    } else if s.robot != robot {
                        Some(format!("belongs to '{}', not to '{robot}'", s.robot))
                    } else {
                        None
                    };
                    if let Some(why) = why {
                        return Err(ExecError::SessionMismatch {
                            session: session.to_string(),
                            why,
                        });
                    }
                }
                None => {
                    drop(slots);
                    // Open in the log but alive on no server: rebuilt here, then resumed.
                    let Some((s, from)) = self.adopt(session)? else {
                        return Err(self.not_here(session));
                    };
                    if &s.task != task || s.robot != robot {
                        return Err(ExecError::SessionMismatch {
                            session: session.to_string(),
                            why: format!("belongs to '{}' on task '{}'", s.robot, s.task),
                        });
                    }
                    self.park_restored(s, from);
                    return self.resume(task, session, robot, answers);
                }
            }
            self.answers.attach(session, answers);
            match slots.insert(session.to_string(), Slot::Attached) {
                Some(Slot::Parked { session, .. }) => *session,
                _ => unreachable!("checked above"),
            }
        };
        s.resumes += 1;
        let id = format!("{}/resumed-{}", s.id, s.resumes);
        let event = SessionEvent::ExecutionResumed {
            next_seq: s.next_seq,
            t: s.policy.t(),
            part: s.policy.active().clone(),
            server: self.fleet.server().to_string(),
        };
        if let Err(e) = self.log(&mut s, id, event) {
            s.resumes -= 1;
            self.park(s);
            return Err(e);
        }
        tracing::info!(session, next_seq = s.next_seq, "session resumed");
        Ok(s)
    }

    /// Why `session`, not alive here, cannot be resumed here: it has finished, it lives on
    /// another server, or it never started.
    fn not_here(&self, session: &str) -> ExecError {
        let record = match self.session_record(session) {
            Ok(Some(record)) => record,
            Ok(None) => return ExecError::NoSuchSession(session.to_string()),
            Err(e) => return e,
        };
        if let Some((outcome, _)) = record.finished() {
            return ExecError::SessionFinished {
                session: session.to_string(),
                outcome: outcome.name(),
            };
        }
        match record.server() {
            server if server == self.fleet.server() => {
                ExecError::NoSuchSession(session.to_string())
            }
            server => ExecError::LivesElsewhere {
                session: session.to_string(),
                server: server.to_string(),
                address: self.fleet.address(server),
            },
        }
    }

    /// Where `anomaly` of `task` waits when not on this server: the session that raised it
    /// (the correlation of its `AnomalyRaised`) and the live server that session lives on,
    /// with its address. `None` when it is not waiting on another live server.
    pub fn waits_elsewhere(
        &self,
        task: &TaskId,
        anomaly: &AnomalyId,
    ) -> Option<(String, String, String)> {
        let mut session = None;
        let found = seeswitch_store::try_visit_stream(
            self.store().as_ref(),
            task.as_str(),
            0,
            u64::MAX,
            |e| -> Result<(), ExecError> {
                if e.event_type == "AnomalyRaised" {
                    let raised = crate::codec::decode(e.event_type, e.payload)?;
                    if matches!(raised, seeswitch_domain::graph::TaskEvent::AnomalyRaised { anomaly: ref a, .. } if a == anomaly)
                    {
                        session = Some(e.correlation_id.to_string());
                    }
                }
                Ok(())
            },
        );
        let session = found.ok().and(session).filter(|s| !s.is_empty())?;
        let record = self.session_record(&session).ok()??;
        let server = record.server().to_string();
        if record.finished().is_some() || server == self.fleet.server() {
            return None;
        }
        let address = self.fleet.address(&server)?;
        Some((session, server, address))
    }

    /// The parked sessions and their generations (to finish them at shutdown).
    pub fn parked(&self) -> Vec<(String, u32)> {
        self.slots()
            .iter()
            .filter_map(|(id, slot)| match slot {
                Slot::Parked { generation, .. } => Some((id.clone(), *generation)),
                Slot::Attached | Slot::Answering { .. } => None,
            })
            .collect()
    }
}
