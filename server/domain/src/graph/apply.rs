//! Folding events into a [`TaskGraph`]: the only place state changes. Every check runs
//! before the first mutation, so a refused event leaves the graph untouched.
//!
//! [`TaskGraph::apply`] dispatches each [`TaskEvent`] to one `apply_*` step; a step that
//! does more than a line or two of checking is itself split into a `check_*` (or `plan_*`)
//! half that only reads the graph, and a mutating half that runs once every check passed.

use super::{
    Anomaly, AnomalyId, AnomalyStatus, DecisionState, DsId, GraphError, PartId, Recording,
    RecordingId, Retraining, SkillPart, TaskEvent, TaskGraph, TaskId,
};

impl TaskGraph {
    /// Rebuilds a task from its event log.
    pub fn replay<'a>(
        task: TaskId,
        events: impl IntoIterator<Item = &'a TaskEvent>,
    ) -> Result<TaskGraph, GraphError> {
        let mut g = TaskGraph::new(task);
        for event in events {
            g.apply(event)?;
        }
        Ok(g)
    }

    /// Applies one event, or refuses it with the graph unchanged.
    pub fn apply(&mut self, event: &TaskEvent) -> Result<(), GraphError> {
        let creates = matches!(event, TaskEvent::TaskCreated { .. });
        if !creates && !self.is_created() {
            return Err(GraphError::NotCreated {
                task: self.task.to_string(),
            });
        }
        match event {
            TaskEvent::TaskCreated {
                name,
                context_window,
            } => self.apply_task_created(name, *context_window),
            TaskEvent::DemonstrationRecorded { recording, part } => {
                self.apply_demonstration(recording, part)
            }
            TaskEvent::RolloutRecorded { recording, part } => self.apply_rollout(recording, part),
            TaskEvent::AnomalyRaised {
                anomaly,
                part,
                t,
                score,
                rollout,
            } => self.apply_anomaly_raised(anomaly, part, *t, *score, rollout.as_ref()),
            TaskEvent::AnomalyConfirmed { anomaly } => self.apply_anomaly_confirmed(anomaly),
            TaskEvent::AnomalyDismissed { anomaly } => self.apply_anomaly_dismissed(anomaly),
            TaskEvent::DecisionStateInserted { ds, t, split, tail } => {
                self.apply_decision_state(ds, *t, split, tail)
            }
            TaskEvent::BranchAdded {
                ds,
                part,
                recording,
                anomaly,
                offset,
            } => self.apply_branch_added(ds, part, recording, anomaly, *offset),
            TaskEvent::RolloutAggregated {
                ds,
                part,
                recording,
            } => self.apply_rollout_aggregated(ds.as_ref(), part, recording),
            TaskEvent::SwitcherRetrained(r) => self.apply_switcher_retrained(r),
        }?;
        self.version += 1;
        Ok(())
    }

    /// `TaskCreated`: names the task and fixes its DS context-window length.
    fn apply_task_created(&mut self, name: &str, context_window: u32) -> Result<(), GraphError> {
        if self.is_created() {
            return Err(GraphError::AlreadyCreated {
                task: self.task.to_string(),
            });
        }
        if name.trim().is_empty() {
            return Err(GraphError::BlankName);
        }
        if context_window == 0 {
            return Err(GraphError::ZeroWindow);
        }
        self.name = name.to_owned();
        self.context_window = context_window;
        Ok(())
    }

    /// `DemonstrationRecorded`: the demonstration becomes the root part at offset 0.
    fn apply_demonstration(
        &mut self,
        recording: &Recording,
        part: &PartId,
    ) -> Result<(), GraphError> {
        if let Some(root) = &self.root {
            return Err(GraphError::RootExists {
                root: root.to_string(),
            });
        }
        self.check_new_recording(recording)?;
        self.check_new_part(part)?;
        self.add_part(part, recording, 0);
        self.root = Some(part.clone());
        Ok(())
    }

    /// `RolloutRecorded`: stores a rollout of an existing part (not yet training data).
    fn apply_rollout(&mut self, recording: &Recording, part: &PartId) -> Result<(), GraphError> {
        self.existing_part(part)?;
        self.check_new_recording(recording)?;
        self.recordings
            .insert(recording.id.clone(), recording.clone());
        self.rollouts.insert(recording.id.clone(), part.clone());
        Ok(())
    }

    /// `AnomalyRaised`: a new pending anomaly at task time `t` of `part`.
    fn apply_anomaly_raised(
        &mut self,
        anomaly: &AnomalyId,
        part: &PartId,
        t: u32,
        score: f32,
        rollout: Option<&RecordingId>,
    ) -> Result<(), GraphError> {
        self.check_new_anomaly(anomaly, part, t, score, rollout)?;
        self.pending.insert(anomaly.clone());
        self.anomalies.insert(
            anomaly.clone(),
            Anomaly {
                id: anomaly.clone(),
                part: part.clone(),
                t,
                score,
                rollout: rollout.cloned(),
                status: AnomalyStatus::Raised,
            },
        );
        Ok(())
    }

    /// The checks of `AnomalyRaised`: a fresh id, inside `part`, a finite score, and a
    /// rollout that is one.
    fn check_new_anomaly(
        &self,
        anomaly: &AnomalyId,
        part: &PartId,
        t: u32,
        score: f32,
        rollout: Option<&RecordingId>,
    ) -> Result<(), GraphError> {
        if self.anomalies.contains_key(anomaly) {
            return Err(GraphError::duplicate(AnomalyId::KIND, anomaly));
        }
        let p = self.existing_part(part)?;
        check_inside(p, t)?;
        if !score.is_finite() {
            return Err(GraphError::NonFiniteScore { score });
        }
        if let Some(r) = rollout {
            self.check_rollout(r)?;
        }
        Ok(())
    }

    /// `AnomalyConfirmed`: a raised anomaly is confirmed (a recovery follows).
    fn apply_anomaly_confirmed(&mut self, anomaly: &AnomalyId) -> Result<(), GraphError> {
        let a = self.anomaly_in(
            anomaly,
            &[AnomalyStatus::Raised],
            "only a raised anomaly can be confirmed",
        )?;
        a.status = AnomalyStatus::Confirmed;
        Ok(())
    }

    /// `AnomalyDismissed`: a pending anomaly is dismissed and stops being pending.
    fn apply_anomaly_dismissed(&mut self, anomaly: &AnomalyId) -> Result<(), GraphError> {
        let a = self.anomaly_in(
            anomaly,
            &[AnomalyStatus::Raised, AnomalyStatus::Confirmed],
            "only a pending anomaly can be dismissed",
        )?;
        a.status = AnomalyStatus::Dismissed;
        self.pending.remove(anomaly);
        Ok(())
    }

    /// `DecisionStateInserted`: cuts `split` at task time `t`, `tail` taking the rest, and
    /// puts the new DS between the halves.
    fn apply_decision_state(
        &mut self,
        ds: &DsId,
        t: u32,
        split: &PartId,
        tail: &PartId,
    ) -> Result<(), GraphError> {
        let second = self.plan_cut(ds, t, split, tail)?;
        self.cut_part(ds, t, split, second);
        Ok(())
    }

    /// The checks of `DecisionStateInserted`, and the second half of `split` they allow.
    fn plan_cut(
        &self,
        ds: &DsId,
        t: u32,
        split: &PartId,
        tail: &PartId,
    ) -> Result<SkillPart, GraphError> {
        if self.decision_states.contains_key(ds) {
            return Err(GraphError::duplicate(DsId::KIND, ds));
        }
        self.check_new_part(tail)?;
        let old = self.existing_part(split)?;
        check_inside(old, t)?;
        if t == old.offset {
            return Err(GraphError::SplitAtStart {
                t,
                part: split.to_string(),
            });
        }
        let cut = old.start + (t - old.offset);
        Ok(SkillPart {
            id: tail.clone(),
            recording: old.recording.clone(),
            start: cut,
            end: old.end,
            offset: t,
            rollouts: old.rollouts.clone(),
        })
    }

    /// Cuts `split` where `second` (its planned tail) starts and inserts DS `ds` at `t`.
    fn cut_part(&mut self, ds: &DsId, t: u32, split: &PartId, second: SkillPart) {
        let tail = second.id.clone();
        let cut = second.start;
        // Whatever followed the old part now follows its second half.
        for d in self.decision_states.values_mut() {
            if &d.incoming == split {
                d.incoming = tail.clone();
            }
        }
        // A pending anomaly at or after the cut was observed where the tail now is.
        for id in &self.pending {
            if let Some(a) = self.anomalies.get_mut(id) {
                if &a.part == split && a.t >= t {
                    a.part = tail.clone();
                }
            }
        }
        if let Some(first) = self.parts.get_mut(split) {
            first.end = cut;
        }
        self.parts.insert(tail.clone(), second);
        self.decision_states.insert(
            ds.clone(),
            DecisionState {
                id: ds.clone(),
                t,
                window: self.context_window,
                incoming: split.clone(),
                successors: vec![tail],
            },
        );
    }

    /// `BranchAdded`: a recovery demonstration becomes a new successor of `ds` at task
    /// time `offset`, resolving `anomaly`.
    fn apply_branch_added(
        &mut self,
        ds: &DsId,
        part: &PartId,
        recording: &Recording,
        anomaly: &AnomalyId,
        offset: u32,
    ) -> Result<(), GraphError> {
        self.check_branch(ds, part, recording, anomaly, offset)?;
        self.add_part(part, recording, offset);
        if let Some(d) = self.decision_states.get_mut(ds) {
            d.successors.push(part.clone());
        }
        if let Some(a) = self.anomalies.get_mut(anomaly) {
            a.status = AnomalyStatus::Branched { part: part.clone() };
        }
        self.pending.remove(anomaly);
        Ok(())
    }

    /// The checks of `BranchAdded`: fresh ids, a confirmed anomaly on a successor of `ds`,
    /// and an offset inside the DS window from which the recording fits in task time.
    fn check_branch(
        &self,
        ds: &DsId,
        part: &PartId,
        recording: &Recording,
        anomaly: &AnomalyId,
        offset: u32,
    ) -> Result<(), GraphError> {
        let d = self.existing_ds(ds)?;
        self.check_new_part(part)?;
        self.check_new_recording(recording)?;
        let a = self
            .anomalies
            .get(anomaly)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, anomaly))?;
        check_recovers(ds, d, anomaly, a)?;
        if !d.context_window().contains(&offset) {
            return Err(GraphError::OutsideWindow {
                ds: ds.to_string(),
                offset,
                window: d.context_window(),
            });
        }
        if offset.checked_add(recording.len).is_none() {
            return Err(GraphError::TaskTimeOverflow {
                part: part.to_string(),
                offset,
                len: recording.len,
            });
        }
        Ok(())
    }

    /// `RolloutAggregated`: DAggr, a rollout joins `part`'s training set.
    fn apply_rollout_aggregated(
        &mut self,
        ds: Option<&DsId>,
        part: &PartId,
        recording: &RecordingId,
    ) -> Result<(), GraphError> {
        let p = self.existing_part(part)?;
        self.check_rollout(recording)?;
        if p.rollouts.contains(recording) {
            return Err(GraphError::AlreadyAggregated {
                recording: recording.to_string(),
                part: part.to_string(),
            });
        }
        if let Some(ds) = ds {
            let d = self.existing_ds(ds)?;
            check_successor(ds, d, part)?;
        }
        if let Some(p) = self.parts.get_mut(part) {
            p.rollouts.push(recording.clone());
        }
        Ok(())
    }

    /// `SwitcherRetrained`: records the classifier of a DS, trained on its successors.
    fn apply_switcher_retrained(&mut self, r: &Retraining) -> Result<(), GraphError> {
        let d = self.existing_ds(&r.ds)?;
        if let Some((label, _)) = r.examples.iter().find(|(l, _)| !d.successors.contains(l)) {
            return Err(GraphError::NotASuccessor {
                part: label.to_string(),
                ds: r.ds.to_string(),
            });
        }
        if r.examples.is_empty() {
            return Err(GraphError::EmptyTrainingSet {
                ds: r.ds.to_string(),
            });
        }
        self.classifiers.insert(r.ds.clone(), r.clone());
        Ok(())
    }

    fn existing_part(&self, id: &PartId) -> Result<&SkillPart, GraphError> {
        self.parts
            .get(id)
            .ok_or_else(|| GraphError::unknown(PartId::KIND, id))
    }

    fn existing_ds(&self, id: &DsId) -> Result<&DecisionState, GraphError> {
        self.decision_states
            .get(id)
            .ok_or_else(|| GraphError::unknown(DsId::KIND, id))
    }

    /// Checks `recording` is a stored rollout.
    fn check_rollout(&self, recording: &RecordingId) -> Result<(), GraphError> {
        if !self.rollouts.contains_key(recording) {
            return Err(GraphError::NotARollout {
                recording: recording.to_string(),
            });
        }
        Ok(())
    }

    fn check_new_part(&self, id: &PartId) -> Result<(), GraphError> {
        if self.parts.contains_key(id) {
            return Err(GraphError::duplicate(PartId::KIND, id));
        }
        Ok(())
    }

    fn check_new_recording(&self, r: &Recording) -> Result<(), GraphError> {
        if self.recordings.contains_key(&r.id) {
            return Err(GraphError::duplicate(super::RecordingId::KIND, &r.id));
        }
        if r.len == 0 {
            return Err(GraphError::EmptyRecording {
                recording: r.id.to_string(),
            });
        }
        Ok(())
    }

    /// Registers `recording` and a part replaying all of it from task time `offset`.
    fn add_part(&mut self, id: &PartId, recording: &Recording, offset: u32) {
        self.recordings
            .insert(recording.id.clone(), recording.clone());
        self.parts.insert(
            id.clone(),
            SkillPart {
                id: id.clone(),
                recording: recording.id.clone(),
                start: 0,
                end: recording.len,
                offset,
                rollouts: Vec::new(),
            },
        );
    }

    fn anomaly_in(
        &mut self,
        id: &AnomalyId,
        allowed: &[AnomalyStatus],
        needed: &'static str,
    ) -> Result<&mut Anomaly, GraphError> {
        let a = self
            .anomalies
            .get_mut(id)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, id))?;
        if !allowed.contains(&a.status) {
            return Err(GraphError::AnomalyState {
                anomaly: id.to_string(),
                status: a.status.describe(),
                needed,
            });
        }
        Ok(a)
    }
}

/// Checks task time `t` falls inside `part`.
fn check_inside(part: &SkillPart, t: u32) -> Result<(), GraphError> {
    let span = part.task_span();
    if t < span.start {
        return Err(GraphError::OffsetBeforePart {
            t,
            part: part.id.to_string(),
            span,
        });
    }
    if t >= span.end {
        return Err(GraphError::OffsetBeyondPart {
            t,
            part: part.id.to_string(),
            span,
        });
    }
    Ok(())
}

/// Checks anomaly `id` (`anomaly`) may be resolved by a recovery from DS `ds_id` (`ds`):
/// confirmed, and observed on one of its successors.
fn check_recovers(
    ds_id: &DsId,
    ds: &DecisionState,
    id: &AnomalyId,
    anomaly: &Anomaly,
) -> Result<(), GraphError> {
    if anomaly.status != AnomalyStatus::Confirmed {
        return Err(GraphError::AnomalyState {
            anomaly: id.to_string(),
            status: anomaly.status.describe(),
            needed: "a recovery needs a confirmed, unresolved anomaly",
        });
    }
    if !ds.successors.contains(&anomaly.part) {
        return Err(GraphError::AnomalyNotAtDs {
            anomaly: id.to_string(),
            part: anomaly.part.to_string(),
            ds: ds_id.to_string(),
        });
    }
    Ok(())
}

/// Checks `part` is a successor of DS `ds_id` (`ds`).
fn check_successor(ds_id: &DsId, ds: &DecisionState, part: &PartId) -> Result<(), GraphError> {
    if !ds.successors.contains(part) {
        return Err(GraphError::NotASuccessor {
            part: part.to_string(),
            ds: ds_id.to_string(),
        });
    }
    Ok(())
}
