//! Replay of a recorded session: its observations and the commands and answers it received,
//! fed in their recorded order through the decide path of a live session — Algorithm 1 and
//! the Switcher of a chosen graph version (classifiers and monitors rebuilt from the log) —
//! writing nothing. At the session's own version it shows the log is complete; at another it
//! shows what a later (or earlier) teaching would have changed on that run.
//!
//! Invariant: a replay decides with [`Engine::decide`], the function live sessions decide
//! with, on a [`Session`] marked `replaying`; so at the session's own version every step is
//! reproduced bit for bit (its latency aside). A replayed step's embedding is the backbone's
//! on the recorded frame, alone, as live; the embedding cache keeps it for the next replay.
//!
//! Invariant: teachers' answers and user commands are applied where they were recorded
//! (after the steps before them); an answer reaches whatever anomaly the replay then has
//! pending, and none when it has none — as a live session treats an answer that comes late.

use std::sync::Arc;

use super::{Engine, ExecError, Observed, Session, TeacherAnswer};
use crate::projection::AsOf;
use seeswitch_domain::graph::TaskId;
use seeswitch_domain::policy::PolicyConfig;
use seeswitch_domain::session::{SessionEvent, SessionRecord, Step, StepVerdict};
use seeswitch_switcher::{Embedding, Input, SwitcherError};

/// One recorded step beside its replay.
#[derive(Debug, Clone)]
pub struct ReplayedStep {
    /// The step as the session recorded it.
    pub recorded: Step,
    /// The step as the replay decided it; `None` where the replay had ended before (a Branch
    /// answered earlier in the replay than in the record).
    pub replayed: Option<Step>,
}

impl ReplayedStep {
    /// Whether the decision differs: continue, switch or anomaly, or, for a switch, the part
    /// it switches to. (Where the two graphs name parts differently — a part split at a later
    /// DS — a continue into either is the same decision.)
    pub fn changed(&self) -> bool {
        self.replayed.as_ref().is_none_or(|r| {
            let switch = r.verdict == StepVerdict::Switch;
            r.verdict != self.recorded.verdict || (switch && r.next_part != self.recorded.next_part)
        })
    }

    /// Whether the replay reproduced the recorded step bit for bit, its latency aside.
    pub fn identical(&self) -> bool {
        self.replayed
            .as_ref()
            .is_some_and(|r| same_bits(r, &self.recorded))
    }

    /// The largest difference of a score both gave: a label's score, or the anomaly score
    /// (0 where none is comparable).
    pub fn score_diff(&self) -> f32 {
        let Some(r) = &self.replayed else {
            return 0.0;
        };
        let (a, b) = (&self.recorded, r);
        let labels = a.labels.iter().zip(&a.scores).filter_map(|(label, x)| {
            let i = b.labels.iter().position(|l| l == label)?;
            Some((*x, b.scores[i]))
        });
        labels
            .chain([(a.anomaly_score, b.anomaly_score)])
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }
}

/// Two steps equal bit for bit (NaN scores included), latency aside.
fn same_bits(a: &Step, b: &Step) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let scalar = |s: &Step| {
        (
            (s.seq, s.received_us),
            s.frame,
            s.pose.position.map(f64::to_bits),
            s.pose.orientation.map(f64::to_bits),
            s.gripper.to_bits(),
            (s.t, s.next_t, s.verdict, s.sampled, s.done),
        )
    };
    let named = |s: &Step| {
        (
            s.part.clone(),
            s.next_part.clone(),
            s.ds.clone(),
            s.labels.clone(),
            s.anomaly.clone(),
            (s.anomaly_score.to_bits(), s.threshold.to_bits()),
        )
    };
    scalar(a) == scalar(b) && named(a) == named(b) && bits(&a.scores) == bits(&b.scores)
}

/// What a replay of one session found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySummary {
    /// The session replayed.
    pub session: String,
    /// Its task.
    pub task: TaskId,
    /// The graph version the session executed.
    pub recorded_version: u64,
    /// The graph version the replay decided with.
    pub as_of_version: u64,
    /// Recorded steps.
    pub steps: u64,
    /// Steps whose decision (continue, switch or anomaly, or a switch's target) differs.
    pub changed_decisions: u64,
    /// Steps reproduced bit for bit.
    pub identical_steps: u64,
    /// The largest score difference of any step ([`ReplayedStep::score_diff`]).
    pub max_score_diff: f32,
    /// The switches and anomalies of the record, in order (`switch s0→s1 at t=12`).
    pub recorded_course: Vec<String>,
    /// Those of the replay.
    pub replayed_course: Vec<String>,
}

impl ReplaySummary {
    /// Whether the replay branched differently: another switch or anomaly, or one elsewhere.
    pub fn course_changed(&self) -> bool {
        self.recorded_course != self.replayed_course
    }
}

/// A step's place in a session's course: its switch or its anomaly, if it made one.
fn course_of(step: &Step) -> Option<String> {
    if step.anomaly.is_some() {
        return Some(format!("anomaly on {} at t={}", step.part, step.t));
    }
    (step.verdict == StepVerdict::Switch && step.next_part != step.part)
        .then(|| format!("switch {}→{} at t={}", step.part, step.next_part, step.t))
}

impl ReplaySummary {
    /// Counts one more step.
    fn add(&mut self, step: &ReplayedStep) {
        let s = self;
        s.steps += 1;
        s.changed_decisions += u64::from(step.changed());
        s.identical_steps += u64::from(step.identical());
        s.max_score_diff = s.max_score_diff.max(step.score_diff());
        s.recorded_course.extend(course_of(&step.recorded));
        if let Some(r) = &step.replayed {
            s.replayed_course.extend(course_of(r));
        }
    }
}

impl Engine {
    /// The record of `session` to replay; refused if the log has none.
    pub fn recorded_session(&self, session: &str) -> Result<SessionRecord, ExecError> {
        self.session_record(session)?
            .filter(|r| r.started().is_some())
            .ok_or_else(|| ExecError::NotRecorded(session.to_string()))
    }

    /// Replays the session of `record` with the graph as of `as_of` (`None`: the version it
    /// executed), handing each step to `each` as it is decided (`false` from it stops the
    /// replay).
    pub fn replay(
        &self,
        record: &SessionRecord,
        as_of: Option<AsOf>,
        mut each: impl FnMut(&ReplayedStep) -> bool,
    ) -> Result<ReplaySummary, ExecError> {
        let session = record.session.as_str();
        let (task, robot, recorded_version, _) = record
            .started()
            .ok_or_else(|| ExecError::NotRecorded(session.to_string()))?;
        let as_of = as_of.unwrap_or(AsOf::Version(recorded_version));
        let config = PolicyConfig {
            epsilon: record.epsilon().unwrap_or(PolicyConfig::default().epsilon),
            ..PolicyConfig::default()
        };
        let (policy, frame_size) = self.policy_for(task, as_of, config)?;
        let mut s = Session::new(task, session, robot, policy, frame_size);
        s.replaying = true;
        let mut summary = ReplaySummary {
            session: session.to_string(),
            task: task.clone(),
            recorded_version,
            as_of_version: s.graph_version(),
            steps: 0,
            changed_decisions: 0,
            identical_steps: 0,
            max_score_diff: 0.0,
            recorded_course: Vec::new(),
            replayed_course: Vec::new(),
        };
        let mut ended = false;
        for (_, event) in &record.events {
            let go_on = self.replay_event(&mut s, event, &mut ended, &mut |step| {
                summary.add(step);
                each(step)
            })?;
            if !go_on {
                break;
            }
        }
        Ok(summary)
    }

    /// Applies one recorded event to the replay `s`; `false` when the caller stopped it.
    fn replay_event(
        &self,
        s: &mut Session,
        event: &SessionEvent,
        ended: &mut bool,
        each: &mut dyn FnMut(&ReplayedStep) -> bool,
    ) -> Result<bool, ExecError> {
        match event {
            SessionEvent::StepsRecorded { steps } => {
                for recorded in steps {
                    let replayed = if *ended {
                        None
                    } else {
                        Some(self.replay_step(s, recorded)?)
                    };
                    let step = ReplayedStep {
                        recorded: recorded.clone(),
                        replayed,
                    };
                    if !each(&step) {
                        return Ok(false);
                    }
                }
            }
            SessionEvent::AnomalyAnswered { kind, teacher, .. } if !*ended => {
                if let Some(anomaly) = s.pending.clone() {
                    let answer = TeacherAnswer {
                        anomaly,
                        kind: *kind,
                        teacher: teacher.clone(),
                    };
                    *ended = self.apply_answer(s, &answer)?;
                }
            }
            SessionEvent::UserCommanded { command, by, .. } if !*ended => {
                self.apply_command(s, *command, by)?;
            }
            _ => {}
        }
        Ok(true)
    }

    /// Decides the recorded observation `recorded` again, on `s`.
    fn replay_step(&self, s: &mut Session, recorded: &Step) -> Result<Step, ExecError> {
        let frame = self
            .blobs
            .get_blob(&recorded.frame)?
            .ok_or(ExecError::MissingFrame {
                seq: recorded.seq,
                frame: recorded.frame,
            })?;
        // A replay that branched elsewhere has another next seq than the record: it takes the
        // recorded observations as they come.
        s.next_seq = recorded.seq;
        let before = (s.policy.t(), s.policy.active().clone());
        let o = Observed {
            seq: recorded.seq,
            frame,
            pose: recorded.pose,
            gripper: recorded.gripper,
        };
        let seen = (o.seq, recorded.frame, o.pose, o.gripper);
        let out = self.decide(s, o)?;
        Ok(super::progress::step_of(
            before,
            seen,
            &out,
            recorded.received_us,
        ))
    }

    /// The embedding of a replayed frame: from the cache, else the backbone's on the frame
    /// alone (as a live session embeds it), kept in the cache for the next replay.
    pub(super) fn replayed_embedding(
        &self,
        o: &Observed,
        input: Input,
    ) -> Result<Embedding, SwitcherError> {
        let embedder = self.trainer.embedder();
        let mut embedded = self
            .trainer
            .cache()
            .embed_frames(embedder, &[&o.frame], input)?;
        Ok(Arc::unwrap_or_clone(embedded.remove(0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use proptest::strategy::ValueTree;
    use seeswitch_digest::Digest;
    use seeswitch_domain::graph::{DsId, PartId, Pose};

    fn score() -> impl Strategy<Value = f32> {
        prop_oneof![Just(f32::NAN), -1.0f32..1.0]
    }

    prop_compose! {
        fn step()(seq in 0u64..1000, t in 0u32..300, switch in any::<bool>(),
                  scores in proptest::collection::vec(-1.0f32..1.0, 0..3),
                  anomaly_score in score(), threshold in score(),
                  latency_us in any::<u64>()) -> Step {
            let labels: Vec<String> = (0..scores.len()).map(|i| format!("s{i}")).collect();
            Step {
                seq,
                frame: Digest::of(&seq.to_le_bytes()),
                pose: Pose { position: [0.4, 0.0, 0.3], orientation: [0.0, 1.0, 0.0, 0.0] },
                gripper: 0.0,
                t,
                part: PartId::new("s0").unwrap(),
                next_t: t + 1,
                next_part: PartId::new(if switch { "s1" } else { "s0" }).unwrap(),
                verdict: if switch { StepVerdict::Switch } else { StepVerdict::Continue },
                sampled: true,
                ds: (!labels.is_empty()).then(|| DsId::new("d1").unwrap()),
                labels,
                scores,
                anomaly_score,
                threshold,
                anomaly: None,
                latency_us,
                done: false,
                received_us: 1_766_400_000_000_000 + seq * 50_000,
            }
        }
    }

    proptest! {
        /// A step replayed as it was recorded is identical (NaN scores included, whatever
        /// its latency), unchanged, and differs in no score.
        #[test]
        fn a_step_reproduced_is_identical_and_unchanged(recorded in step(), latency in any::<u64>()) {
            let replayed = Step { latency_us: latency, ..recorded.clone() };
            let r = ReplayedStep { recorded, replayed: Some(replayed) };
            prop_assert!(r.identical());
            prop_assert!(!r.changed());
            prop_assert_eq!(r.score_diff(), 0.0);
        }

        /// Another verdict is a changed decision and not identical; a moved score is neither
        /// identical nor a changed decision, and its difference is the score difference.
        #[test]
        fn a_changed_verdict_or_score_is_told_apart(recorded in step(), by in 0.01f32..1.0) {
            let other = Step {
                verdict: StepVerdict::Anomaly,
                anomaly: Some(seeswitch_domain::graph::AnomalyId::new("run-a1").unwrap()),
                ..recorded.clone()
            };
            let r = ReplayedStep { recorded: recorded.clone(), replayed: Some(other) };
            prop_assert!(r.changed() && !r.identical());
            prop_assert!(course_of(r.replayed.as_ref().unwrap()).unwrap().starts_with("anomaly on s0"));
            if let Some(first) = recorded.scores.first().copied() {
                let mut moved = recorded.clone();
                moved.scores[0] = first + by;
                let r = ReplayedStep { recorded, replayed: Some(moved) };
                prop_assert!(!r.changed() && !r.identical());
                prop_assert!((r.score_diff() - by).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn a_step_the_replay_never_reached_is_changed() {
        let recorded = step()
            .new_tree(&mut proptest::test_runner::TestRunner::deterministic())
            .unwrap()
            .current();
        let r = ReplayedStep {
            recorded,
            replayed: None,
        };
        assert!(r.changed() && !r.identical());
        assert_eq!(r.score_diff(), 0.0);
    }
}
