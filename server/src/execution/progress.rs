//! Durable session progress: every observation a session receives and every decision it
//! makes go into its record as it runs, in chunks ([`SessionEvent::StepsRecorded`]) of at most
//! [`STEP_CHUNK`] steps or [`CHUNK_WINDOW`] (and at once with a step that raised an anomaly),
//! so a crash loses at most the last chunk; teachers' answers go in as they arrive
//! ([`SessionEvent::AnomalyAnswered`]). The server that takes over a session a crash left
//! open ([`Engine::recover`], [`Engine::take_over`]) rebuilds it from this record and parks
//! it for its robot; one that cannot go on is closed with what its record holds: its
//! rollout, its Refines, and `ExecutionFinished` with [`SessionOutcome::Interrupted`].
//!
//! Invariant: a chunk's frames are blobs before the chunk is appended, and chunk ids derive
//! from the session id and the first seq, so a retried flush writes nothing twice.
//! Invariant: closing an interrupted session writes exactly what [`Engine::finish`] would
//! have (same event ids), so a crash in the middle of a finish is completed, not doubled.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use super::{Engine, ExecError, RecordAt, Rollout, Session, StepOutcome, TeacherAnswer};
use crate::projection::AsOf;
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{PartId, Pose, Sample};
use seeswitch_domain::session::{
    session_stream, SessionEvent, SessionOutcome, SessionRecord, Step, StepVerdict,
};

/// The record of one step: the observation (seq, frame digest, pose, gripper), the task time
/// and part before it, and what was decided on it.
pub(super) fn step_of(
    (t, part): (u32, PartId),
    (seq, frame, pose, gripper): (u64, Digest, Pose, f64),
    out: &StepOutcome,
    received_us: u64,
) -> Step {
    let d = &out.tracking;
    Step {
        seq,
        frame,
        pose,
        gripper,
        t,
        part,
        next_t: d.t,
        next_part: d.active.clone(),
        verdict: StepVerdict::of(&out.judgement.verdict),
        sampled: d.t > t || d.done,
        ds: out.judgement.ds.clone(),
        labels: out.judgement.labels.clone(),
        scores: out.judgement.scores.clone(),
        anomaly_score: out.judgement.anomaly_score,
        threshold: out.judgement.threshold,
        anomaly: out.judgement.anomaly.clone(),
        latency_us: out.latency_us,
        done: d.done,
        received_us,
    }
}

/// Most steps held before they are appended.
pub const STEP_CHUNK: usize = 16;
/// Longest a step waits to be appended.
pub const CHUNK_WINDOW: Duration = Duration::from_millis(500);

impl Session {
    /// When the steps held now must be appended, if any are held.
    pub fn flush_due(&self) -> Option<Instant> {
        self.chunk_since.map(|since| since + CHUNK_WINDOW)
    }
}

impl Engine {
    /// Holds the step just decided; appends the chunk once it is full or old enough, or at
    /// once when the step raised an anomaly (the session then waits on a teacher, who sees
    /// the frame that raised it; and the raising step is in the log whatever happens next).
    pub(super) fn record_step(
        &self,
        s: &mut Session,
        before: (u32, PartId),
        (seq, frame, pose, gripper): (u64, Vec<u8>, Pose, f64),
        out: &StepOutcome,
        received_us: u64,
    ) -> Result<(), ExecError> {
        let seen = (seq, Digest::of(&frame), pose, gripper);
        let step = step_of(before, seen, out, received_us);
        let raised = step.anomaly.is_some();
        s.unlogged.push((step, frame));
        s.chunk_since.get_or_insert_with(Instant::now);
        if raised
            || s.unlogged.len() >= STEP_CHUNK
            || s.flush_due().is_some_and(|due| due <= Instant::now())
        {
            self.flush(s)?;
        }
        Ok(())
    }

    /// Appends the steps held, their frames first.
    pub fn flush(&self, s: &mut Session) -> Result<(), ExecError> {
        let Some(first) = s.unlogged.first().map(|(step, _)| step.seq) else {
            return Ok(());
        };
        let mut frames = Vec::with_capacity(s.unlogged.len());
        for (_, bytes) in &s.unlogged {
            frames.push(self.blobs.put_blob(bytes)?);
        }
        frames.sort_unstable();
        frames.dedup();
        let steps = s.unlogged.iter().map(|(step, _)| step.clone()).collect();
        let id = format!("{}/steps-{first}", s.id);
        self.log_with(s, id, SessionEvent::StepsRecorded { steps }, frames)?;
        s.unlogged.clear();
        s.chunk_since = None;
        Ok(())
    }

    /// Records that `answer` reached `s` (the steps before it first, to keep their order).
    pub(super) fn log_answer(
        &self,
        s: &mut Session,
        answer: &TeacherAnswer,
    ) -> Result<(), ExecError> {
        self.flush(s)?;
        let id = format!("{}/answer-{}", s.id, answer.anomaly);
        let event = SessionEvent::AnomalyAnswered {
            anomaly: answer.anomaly.clone(),
            kind: answer.kind,
            teacher: answer.teacher.clone(),
            next_seq: s.next_seq,
        };
        self.log(s, id, event)
    }

    /// Stores the rollout of an interrupted session's record and finishes the record.
    pub(super) fn close_from_record(&self, record: &SessionRecord) -> Result<(), ExecError> {
        let Some((task, robot, version, _)) = record.started() else {
            return Ok(()); // nothing started: nothing to close
        };
        let steps: Vec<&Step> = record.steps().collect();
        let samples: Vec<Sample> = steps
            .iter()
            .filter(|s| s.sampled)
            .enumerate()
            .map(|(i, s)| Sample {
                t: i as u32,
                pose: s.pose,
                gripper: s.gripper,
                frame: s.frame,
            })
            .collect();
        let (t, part) = match steps.last() {
            Some(last) => (last.next_t, last.next_part.clone()),
            None => (0, self.root_part(task, version)?),
        };
        let approved = record.approved();
        let rollout = Rollout {
            task,
            session: &record.session,
            robot,
            part: part.clone(),
            samples: &samples,
            approved: &approved,
            frames: &BTreeMap::new(),
        };
        let (rollout, _) = self.record_rollout(&rollout)?;
        let finished = SessionEvent::ExecutionFinished {
            outcome: SessionOutcome::Interrupted,
            reason: "the server stopped without finishing the session (a crash, kill -9 or power loss); closed with what its record holds".into(),
            steps: steps.last().map_or(0, |s| s.seq + 1),
            t,
            final_part: part,
            rollout,
            anomalies: steps.iter().filter(|s| s.anomaly.is_some()).count() as u32,
        };
        let at = RecordAt {
            session: &record.session,
            actor: robot,
            logged: record.events.len() as u64,
        };
        let id = format!("{}/finished", record.session);
        self.append_record(&at, &id, &finished, Vec::new())?;
        tracing::warn!(
            session = record.session,
            steps = steps.len(),
            samples = samples.len(),
            stream = session_stream(&record.session),
            "closed a session a crash left open"
        );
        Ok(())
    }

    /// The part a session of `task` at `version` starts on.
    fn root_part(
        &self,
        task: &seeswitch_domain::graph::TaskId,
        version: u64,
    ) -> Result<PartId, ExecError> {
        let g = self
            .tasks
            .projection()
            .graph(task.as_str(), AsOf::Version(version))?;
        Ok(g.root()
            .cloned()
            .unwrap_or_else(|| PartId::new("s0").expect("a valid id")))
    }
}
