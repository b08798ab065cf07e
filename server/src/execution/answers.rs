//! Anomalies that sessions wait on, and teachers' answers to them: **the one mechanism** by
//! which a person answers a robot. The robot's session raises an anomaly and waits, on the
//! server (its robot holds); a teacher principal answers — Approve (Refine), Branch, Dismiss —
//! through `Teaching.AnswerAnomaly` (or the console), and the answer reaches the session's
//! stream through the sender it registered here.
//!
//! Invariant: an anomaly is answered at most once: [`Answers::take`] takes its entry out
//! before the answer is delivered, so two teachers racing get one answer through and one
//! refusal.
//! Invariant: an anomaly waits here as long as its session lives on this server — attached
//! to a stream (the answer is sent to it) or parked for its robot (the answer is applied to
//! the parked session and told to the robot when it resumes, see `Engine::answer`); a
//! session that ends withdraws its anomalies ([`Answers::withdraw`]).

use std::collections::BTreeMap;
use std::sync::Mutex;

use tokio::sync::{mpsc, watch};

use seeswitch_digest::Digest;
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
    /// The frame that raised it (a blob); `None` for an anomaly the robot flagged.
    pub frame: Option<Digest>,
    /// For each part the robot could go on with from there (the DS's successors inside a DS
    /// window, else the active part), the taught frame nearest to the view.
    pub nearest: Vec<NearestFrame>,
    /// Whether its robot is away (the session is parked): an answer is recorded now and told
    /// to the robot when it resumes. Set when listed ([`Answers::waiting`]).
    pub robot_away: bool,
    /// Registration order on this server: watchers emit each number once.
    pub order: u64,
}

/// The taught frame of one part nearest to a view, as that part's monitor finds it: among
/// the part's recorded frames near the view's task time, the one the view matches best.
#[derive(Clone, Debug, PartialEq)]
pub struct NearestFrame {
    /// The part.
    pub part: PartId,
    /// Its frame the view matched best; `None` where the part has no frame near that time.
    pub frame: Option<Digest>,
    /// The view's match with it (NaN where none).
    pub score: f32,
    /// The part's threshold there: below it, the view is not what the part was taught.
    pub threshold: f32,
}

/// Why an answer was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AnswerError {
    /// Nothing waits on that anomaly here.
    #[error("no session waits on anomaly '{anomaly}' of task '{task}': it was answered already, or its session ended")]
    NotWaiting {
        /// The task named.
        task: String,
        /// The anomaly named.
        anomaly: String,
    },
    /// The answer reached its session, which could not record it.
    #[error("the answer to anomaly '{anomaly}' could not be recorded: {why}")]
    NotRecorded {
        /// The anomaly named.
        anomaly: String,
        /// What failed.
        why: String,
    },
}

impl AnswerError {
    /// Nothing waits on `anomaly` of `task`.
    pub fn not_waiting(task: &TaskId, anomaly: &AnomalyId) -> Self {
        AnswerError::NotWaiting {
            task: task.to_string(),
            anomaly: anomaly.to_string(),
        }
    }
}

struct Entry {
    waiting: WaitingAnomaly,
    /// The stream of the session; `None` while it is parked.
    to: Option<mpsc::Sender<TeacherAnswer>>,
}

/// Where an answer taken out goes.
pub enum Deliver {
    /// To the stream the session is attached to.
    Stream(mpsc::Sender<TeacherAnswer>),
    /// To the session itself: it is parked, waiting for its robot.
    Parked,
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

    /// Registers `waiting`; its answer will be sent to `to` (`None`: its session is parked).
    /// Returns it with its order.
    pub fn wait(
        &self,
        mut waiting: WaitingAnomaly,
        to: Option<mpsc::Sender<TeacherAnswer>>,
    ) -> WaitingAnomaly {
        let mut entries = self.entries();
        match entries.get(&waiting.anomaly) {
            // Registered again (its session resumed): watchers have seen it already.
            Some(e) => waiting.order = e.waiting.order,
            None => self.changed.send_modify(|n| {
                *n += 1;
                waiting.order = *n;
            }),
        }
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
            .map(|e| WaitingAnomaly {
                robot_away: e.to.is_none(),
                ..e.waiting.clone()
            })
            .collect();
        list.sort_by_key(|w| w.order);
        list
    }

    /// Wakes on every registration.
    pub fn changes(&self) -> watch::Receiver<u64> {
        self.changed.subscribe()
    }

    /// Takes out the entry of `anomaly` of `task`, to deliver its answer: what waited, and
    /// where the answer goes.
    pub fn take(
        &self,
        task: &TaskId,
        anomaly: &AnomalyId,
    ) -> Result<(WaitingAnomaly, Deliver), AnswerError> {
        let mut entries = self.entries();
        match entries.get(anomaly) {
            Some(e) if &e.waiting.task == task => {}
            _ => return Err(AnswerError::not_waiting(task, anomaly)),
        }
        let entry = entries.remove(anomaly).expect("checked above");
        let deliver = entry.to.map_or(Deliver::Parked, Deliver::Stream);
        Ok((entry.waiting, deliver))
    }

    /// Puts back an entry [`Answers::take`] took out whose answer could not be applied.
    pub fn put_back(&self, waiting: WaitingAnomaly, to: Option<mpsc::Sender<TeacherAnswer>>) {
        let anomaly = waiting.anomaly.clone();
        self.entries().insert(anomaly, Entry { waiting, to });
    }

    /// Adds the nearest taught frames to waiting `anomaly` (found after it was registered);
    /// watchers are woken.
    pub fn show_nearest(&self, anomaly: &AnomalyId, nearest: Vec<NearestFrame>) {
        let mut entries = self.entries();
        if let Some(e) = entries.get_mut(anomaly) {
            e.waiting.nearest = nearest;
            self.changed.send_modify(|_| {});
        }
    }

    /// `session`'s anomalies go on waiting, their answers held for the session (it parked).
    pub fn park(&self, session: &str) {
        self.route(session, None);
    }

    /// `session`'s anomalies are answered to `to` from now on (it is attached again).
    pub fn attach(&self, session: &str, to: mpsc::Sender<TeacherAnswer>) {
        self.route(session, Some(to));
    }

    fn route(&self, session: &str, to: Option<mpsc::Sender<TeacherAnswer>>) {
        for e in self.entries().values_mut() {
            if e.waiting.session == session {
                e.to = to.clone();
            }
        }
    }

    /// Takes back every anomaly `session` waits on (it ended).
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
            frame: None,
            nearest: Vec::new(),
            robot_away: false,
            order: 0,
        }
    }

    fn stream_of(deliver: Deliver) -> mpsc::Sender<TeacherAnswer> {
        match deliver {
            Deliver::Stream(to) => to,
            Deliver::Parked => panic!("routed to a parked session"),
        }
    }

    #[test]
    fn an_anomaly_is_taken_once_and_only_on_its_own_task() {
        let answers = Answers::default();
        let (tx, _rx) = mpsc::channel(4);
        let w = answers.wait(waiting("a1", "peg"), Some(tx));
        assert_eq!(w.order, 1);
        let (peg, other) = (TaskId::new("peg").unwrap(), TaskId::new("probe").unwrap());
        let a1 = AnomalyId::new("a1").unwrap();
        assert!(answers.take(&other, &a1).is_err());
        let (taken, deliver) = answers.take(&peg, &a1).unwrap();
        assert_eq!(taken.anomaly, a1);
        stream_of(deliver);
        let again = answers.take(&peg, &a1);
        assert!(matches!(again, Err(AnswerError::NotWaiting { .. })));
        assert!(answers.waiting(None).is_empty());
    }

    #[test]
    fn a_parked_session_keeps_its_anomaly_and_its_answer_goes_to_the_session() {
        let answers = Answers::default();
        let (tx, _rx) = mpsc::channel(4);
        answers.wait(waiting("a1", "peg"), Some(tx.clone()));
        answers.park("a1-session");
        let peg = TaskId::new("peg").unwrap();
        let listed = answers.waiting(Some(&peg));
        assert_eq!(listed.len(), 1, "still before teachers");
        assert!(listed[0].robot_away);
        let a1 = AnomalyId::new("a1").unwrap();
        let (w, deliver) = answers.take(&peg, &a1).unwrap();
        assert!(matches!(deliver, Deliver::Parked));
        // Not recorded: put back, it waits again, its order kept.
        answers.put_back(w.clone(), None);
        answers.attach("a1-session", tx);
        assert_eq!(answers.waiting(None)[0].order, w.order);
        assert!(!answers.waiting(None)[0].robot_away);
        stream_of(answers.take(&peg, &a1).unwrap().1);
    }

    #[test]
    fn registering_again_keeps_the_order_and_withdrawing_takes_every_anomaly_back() {
        let answers = Answers::default();
        let mut changes = answers.changes();
        let (tx, _rx) = mpsc::channel(4);
        answers.wait(waiting("a1", "peg"), Some(tx.clone()));
        answers.wait(waiting("a2", "probe"), Some(tx.clone()));
        assert!(changes.has_changed().unwrap());
        changes.mark_unchanged();
        let again = answers.wait(waiting("a1", "peg"), Some(tx));
        assert_eq!(again.order, 1);
        assert!(!changes.has_changed().unwrap(), "watchers saw it already");
        assert_eq!(
            answers
                .waiting(None)
                .iter()
                .map(|w| w.order)
                .collect::<Vec<_>>(),
            [1, 2]
        );
        answers.withdraw("a1-session");
        let peg = TaskId::new("peg").unwrap();
        assert!(answers.waiting(Some(&peg)).is_empty());
        assert_eq!(answers.waiting(None).len(), 1);
    }
}
