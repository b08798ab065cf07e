//! Anomalies that sessions wait on, and teachers' answers to them: **the one mechanism** by
//! which a person answers a robot. The robot's session raises an anomaly and waits, on the
//! server (its robot holds); a teacher principal answers — Approve (Refine), Branch, Dismiss —
//! through `Teaching.AnswerAnomaly` (or the console), and the answer reaches the session's
//! stream through the sender it registered here.
//!
//! Invariant: an anomaly is answered at most once: [`Answers::answer`] takes its entry out
//! before it sends, so two teachers racing get one answer through and one refusal.
//! Invariant: only an attached session waits here; a session that parks or ends withdraws its
//! anomalies ([`Answers::withdraw`]), and registers them again when it resumes.

use std::collections::BTreeMap;
use std::sync::Mutex;

use tokio::sync::{mpsc, watch};

use seeswitch_domain::graph::{AnomalyId, PartId, TaskId};
pub use seeswitch_domain::session::AnswerKind;

/// One teacher's answer to one anomaly.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TeacherAnswer {
    /// The anomaly answered.
    pub anomaly: AnomalyId,
    /// The answer.
    pub kind: AnswerKind,
    /// The teacher principal: the actor of what the answer stores.
    pub teacher: String,
}

/// An anomaly a session waits on: what a teacher needs to see to answer it.
#[derive(Clone, Debug, PartialEq)]
pub struct WaitingAnomaly {
    /// The task executed.
    pub task: TaskId,
    /// The session waiting.
    pub session: String,
    /// Its robot.
    pub robot: String,
    /// The anomaly.
    pub anomaly: AnomalyId,
    /// The active part and task time where it was raised.
    pub part: PartId,
    /// Task time.
    pub t: u32,
    /// The view's anomaly score (NaN: flagged by the robot).
    pub score: f32,
    /// The threshold the score was held to.
    pub threshold: f32,
    /// When it was raised, µs since the Unix epoch.
    pub raised_at_us: i64,
    /// Registration order on this server: watchers emit each number once.
    pub order: u64,
}

/// Why an answer was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AnswerError {
    /// Nothing waits on that anomaly here.
    #[error("no session waits on anomaly '{anomaly}' of task '{task}': it was answered already, its session ended, or its robot is disconnected (answer once it resumes)")]
    NotWaiting {
        /// The task named.
        task: String,
        /// The anomaly named.
        anomaly: String,
    },
}

struct Entry {
    waiting: WaitingAnomaly,
    to: mpsc::Sender<TeacherAnswer>,
}

/// The anomalies sessions on this server wait on.
pub struct Answers {
    entries: Mutex<BTreeMap<AnomalyId, Entry>>,
    /// The last registration number; watchers wake on each change.
    changed: watch::Sender<u64>,
}

impl Default for Answers {
    fn default() -> Self {
        Answers {
            entries: Mutex::default(),
            changed: watch::channel(0).0,
        }
    }
}

impl Answers {
    fn entries(&self) -> std::sync::MutexGuard<'_, BTreeMap<AnomalyId, Entry>> {
        self.entries.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Registers `waiting`; its answer will be sent to `to`. Returns it with its order.
    pub fn wait(
        &self,
        mut waiting: WaitingAnomaly,
        to: mpsc::Sender<TeacherAnswer>,
    ) -> WaitingAnomaly {
        let mut entries = self.entries();
        self.changed.send_modify(|n| {
            *n += 1;
            waiting.order = *n;
        });
        let entry = Entry {
            waiting: waiting.clone(),
            to,
        };
        entries.insert(waiting.anomaly.clone(), entry);
        waiting
    }

    /// Every anomaly waiting now (of `task`, if given), in the order they were registered.
    pub fn waiting(&self, task: Option<&TaskId>) -> Vec<WaitingAnomaly> {
        let mut list: Vec<WaitingAnomaly> = self
            .entries()
            .values()
            .filter(|e| task.is_none_or(|t| &e.waiting.task == t))
            .map(|e| e.waiting.clone())
            .collect();
        list.sort_by_key(|w| w.order);
        list
    }

    /// Wakes on every registration.
    pub fn changes(&self) -> watch::Receiver<u64> {
        self.changed.subscribe()
    }

    /// Delivers `kind` by `teacher` to the session waiting on `anomaly` of `task`.
    pub fn answer(
        &self,
        task: &TaskId,
        anomaly: &AnomalyId,
        kind: AnswerKind,
        teacher: &str,
    ) -> Result<WaitingAnomaly, AnswerError> {
        let not_waiting = || AnswerError::NotWaiting {
            task: task.to_string(),
            anomaly: anomaly.to_string(),
        };
        let entry = {
            let mut entries = self.entries();
            match entries.get(anomaly) {
                Some(e) if &e.waiting.task == task => entries.remove(anomaly),
                _ => None,
            }
        }
        .ok_or_else(not_waiting)?;
        let answer = TeacherAnswer {
            anomaly: anomaly.clone(),
            kind,
            teacher: teacher.to_string(),
        };
        // The stream holds few answers at once (one per anomaly it raised); a full or closed
        // channel means the session is not there to take it.
        entry.to.try_send(answer).map_err(|_| not_waiting())?;
        Ok(entry.waiting)
    }

    /// Takes back every anomaly `session` waits on (it parked or ended).
    pub fn withdraw(&self, session: &str) {
        self.entries().retain(|_, e| e.waiting.session != session);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn waiting(anomaly: &str, task: &str) -> WaitingAnomaly {
        WaitingAnomaly {
            task: TaskId::new(task).unwrap(),
            session: format!("{anomaly}-session"),
            robot: "robot:r".into(),
            anomaly: AnomalyId::new(anomaly).unwrap(),
            part: PartId::new("s0").unwrap(),
            t: 3,
            score: 0.1,
            threshold: 0.2,
            raised_at_us: 0,
            order: 0,
        }
    }

    #[test]
    fn an_anomaly_is_answered_once_and_only_on_its_own_task() {
        let answers = Answers::default();
        let (tx, mut rx) = mpsc::channel(4);
        let w = answers.wait(waiting("a1", "peg"), tx);
        assert_eq!(w.order, 1);
        let (peg, other) = (TaskId::new("peg").unwrap(), TaskId::new("probe").unwrap());
        let a1 = AnomalyId::new("a1").unwrap();
        assert!(answers
            .answer(&other, &a1, AnswerKind::Approve, "teacher:t")
            .is_err());
        answers
            .answer(&peg, &a1, AnswerKind::Dismiss, "teacher:t")
            .unwrap();
        let got = rx.try_recv().unwrap();
        assert_eq!(
            (got.kind, got.teacher.as_str()),
            (AnswerKind::Dismiss, "teacher:t")
        );
        let again = answers.answer(&peg, &a1, AnswerKind::Approve, "teacher:u");
        assert!(matches!(again, Err(AnswerError::NotWaiting { .. })));
        assert!(answers.waiting(None).is_empty());
    }

    #[test]
    fn a_withdrawn_or_gone_session_takes_no_answer() {
        let answers = Answers::default();
        let (tx, rx) = mpsc::channel(4);
        answers.wait(waiting("a1", "peg"), tx.clone());
        answers.wait(waiting("a2", "probe"), tx);
        let peg = TaskId::new("peg").unwrap();
        assert_eq!(answers.waiting(Some(&peg)).len(), 1);
        assert_eq!(
            answers
                .waiting(None)
                .iter()
                .map(|w| w.order)
                .collect::<Vec<_>>(),
            [1, 2]
        );
        answers.withdraw("a1-session");
        assert!(answers.waiting(Some(&peg)).is_empty());
        drop(rx);
        let probe = TaskId::new("probe").unwrap();
        let a2 = AnomalyId::new("a2").unwrap();
        assert!(answers
            .answer(&probe, &a2, AnswerKind::Approve, "teacher:t")
            .is_err());
    }
}
