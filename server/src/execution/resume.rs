//! Sessions that outlive their connection. A robot whose stream drops mid-execution is
//! *parked*: its session (policy state, rollout so far) waits [`RESUME_GRACE`] for the robot
//! to open again with `resume`; then it goes on at the next observation, so the rollout has
//! every reached timestep once. A session nobody resumes is finished as `Abandoned`.
//!
//! Invariant: a session id is in at most one place — attached to one stream, or parked — so
//! two streams never step the same session.

use std::time::Duration;

use super::{Engine, ExecError, Session};
use seeswitch_domain::graph::TaskId;
use seeswitch_domain::session::SessionEvent;

/// How long a dropped session waits for its robot.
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
}

impl Engine {
    fn slots(&self) -> std::sync::MutexGuard<'_, std::collections::HashMap<String, Slot>> {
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
        self.answers.withdraw(session);
        self.slots().remove(session);
    }

    /// Parks `s` after its stream dropped; returns the generation to pass to
    /// [`Engine::abandon`] once [`RESUME_GRACE`] has passed.
    pub fn park(&self, s: Session) -> u32 {
        let generation = s.resumes;
        self.answers.withdraw(&s.id);
        tracing::info!(
            session = s.id,
            next_seq = s.next_seq,
            "session parked, awaiting resume"
        );
        self.slots().insert(
            s.id.clone(),
            Slot::Parked {
                session: Box::new(s),
                generation,
            },
        );
        generation
    }

    /// Finishes `session` as abandoned if it is still parked since `generation`.
    pub fn abandon(&self, session: &str, generation: u32) -> Option<Session> {
        let mut slots = self.slots();
        match slots.get(session) {
            Some(Slot::Parked { generation: g, .. }) if *g == generation => {}
            _ => return None,
        }
        match slots.insert(session.to_string(), Slot::Attached) {
            Some(Slot::Parked { session, .. }) => Some(*session),
            _ => unreachable!("checked above"),
        }
    }

    /// Takes parked `session` back for the robot `robot` on `task`, recording
    /// `ExecutionResumed`. A session still attached (its old stream has not noticed the drop
    /// yet) answers [`ExecError::SessionBusy`]: retry shortly.
    pub fn resume(&self, task: &TaskId, session: &str, robot: &str) -> Result<Session, ExecError> {
        let mut s = {
            let mut slots = self.slots();
            match slots.get(session) {
                Some(Slot::Attached) => return Err(ExecError::SessionBusy(session.to_string())),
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
                    return Err(
                        match self
                            .session_record(session)?
                            .and_then(|r| r.finished().map(|(o, _)| o.name()))
                        {
                            Some(outcome) => ExecError::SessionFinished {
                                session: session.to_string(),
                                outcome,
                            },
                            // Started on a server that has since restarted: its state is gone.
                            None => ExecError::NoSuchSession(session.to_string()),
                        },
                    );
                }
            }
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
        };
        if let Err(e) = self.log(&mut s, id, event) {
            self.park(s);
            return Err(e);
        }
        tracing::info!(session, next_seq = s.next_seq, "session resumed");
        Ok(s)
    }

    /// The parked sessions and their generations (to finish them at shutdown).
    pub fn parked(&self) -> Vec<(String, u32)> {
        self.slots()
            .iter()
            .filter_map(|(id, slot)| match slot {
                Slot::Parked { generation, .. } => Some((id.clone(), *generation)),
                Slot::Attached => None,
            })
            .collect()
    }
}
