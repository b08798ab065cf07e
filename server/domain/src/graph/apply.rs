//! Folding events into a [`TaskGraph`]: the only place state changes. Every check runs
//! before the first mutation, so a refused event leaves the graph untouched.

use super::{
    Anomaly, AnomalyId, AnomalyStatus, DecisionState, GraphError, PartId, Recording, SkillPart,
    TaskEvent, TaskGraph, TaskId,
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
                context_window: e,
            } => {
                if self.is_created() {
                    return Err(GraphError::AlreadyCreated {
                        task: self.task.to_string(),
                    });
                }
                if name.trim().is_empty() {
                    return Err(GraphError::BlankName);
                }
                if *e == 0 {
                    return Err(GraphError::ZeroWindow);
                }
                self.name = name.clone();
                self.context_window = *e;
            }
            TaskEvent::DemonstrationRecorded { recording, part } => {
                if let Some(root) = &self.root {
                    return Err(GraphError::RootExists {
                        root: root.to_string(),
                    });
                }
                self.check_new_recording(recording)?;
                self.check_new_part(part)?;
                self.add_part(part, recording, 0);
                self.root = Some(part.clone());
            }
            TaskEvent::RolloutRecorded { recording, part } => {
                self.existing_part(part)?;
                self.check_new_recording(recording)?;
                self.recordings
                    .insert(recording.id.clone(), recording.clone());
                self.rollouts.insert(recording.id.clone(), part.clone());
            }
            TaskEvent::AnomalyRaised {
                anomaly,
                part,
                t,
                score,
                rollout,
            } => {
                if self.anomalies.contains_key(anomaly) {
                    return Err(GraphError::duplicate(AnomalyId::KIND, anomaly));
                }
                let p = self.existing_part(part)?;
                check_inside(p, *t)?;
                if !score.is_finite() {
                    return Err(GraphError::NonFiniteScore { score: *score });
                }
                if let Some(r) = rollout {
                    if !self.rollouts.contains_key(r) {
                        return Err(GraphError::NotARollout {
                            recording: r.to_string(),
                        });
                    }
                }
                self.pending.insert(anomaly.clone());
                self.anomalies.insert(
                    anomaly.clone(),
                    Anomaly {
                        id: anomaly.clone(),
                        part: part.clone(),
                        t: *t,
                        score: *score,
                        rollout: rollout.clone(),
                        status: AnomalyStatus::Raised,
                    },
                );
            }
            TaskEvent::AnomalyConfirmed { anomaly } => {
                let a = self.anomaly_in(
                    anomaly,
                    &[AnomalyStatus::Raised],
                    "only a raised anomaly can be confirmed",
                )?;
                a.status = AnomalyStatus::Confirmed;
            }
            TaskEvent::AnomalyDismissed { anomaly } => {
                let a = self.anomaly_in(
                    anomaly,
                    &[AnomalyStatus::Raised, AnomalyStatus::Confirmed],
                    "only a pending anomaly can be dismissed",
                )?;
                a.status = AnomalyStatus::Dismissed;
                self.pending.remove(anomaly);
            }
            TaskEvent::DecisionStateInserted { ds, t, split, tail } => {
                if self.decision_states.contains_key(ds) {
                    return Err(GraphError::duplicate(super::DsId::KIND, ds));
                }
                self.check_new_part(tail)?;
                let old = self.existing_part(split)?;
                check_inside(old, *t)?;
                if *t == old.offset {
                    return Err(GraphError::SplitAtStart {
                        t: *t,
                        part: split.to_string(),
                    });
                }
                let cut = old.start + (*t - old.offset);
                let second = SkillPart {
                    id: tail.clone(),
                    recording: old.recording.clone(),
                    start: cut,
                    end: old.end,
                    offset: *t,
                    rollouts: old.rollouts.clone(),
                };
                // Whatever followed the old part now follows its second half.
                for d in self.decision_states.values_mut() {
                    if &d.incoming == split {
                        d.incoming = tail.clone();
                    }
                }
                // A pending anomaly at or after the cut was observed where the tail now is.
                for id in &self.pending {
                    if let Some(a) = self.anomalies.get_mut(id) {
                        if &a.part == split && a.t >= *t {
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
                        t: *t,
                        window: self.context_window,
                        incoming: split.clone(),
                        successors: vec![tail.clone()],
                    },
                );
            }
            TaskEvent::BranchAdded {
                ds,
                part,
                recording,
                anomaly,
                offset,
            } => {
                let d = self
                    .decision_states
                    .get(ds)
                    .ok_or_else(|| GraphError::unknown(super::DsId::KIND, ds))?;
                self.check_new_part(part)?;
                self.check_new_recording(recording)?;
                let a = self
                    .anomalies
                    .get(anomaly)
                    .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, anomaly))?;
                if a.status != AnomalyStatus::Confirmed {
                    return Err(GraphError::AnomalyState {
                        anomaly: anomaly.to_string(),
                        status: a.status.describe(),
                        needed: "a recovery needs a confirmed, unresolved anomaly",
                    });
                }
                if !d.successors.contains(&a.part) {
                    return Err(GraphError::AnomalyNotAtDs {
                        anomaly: anomaly.to_string(),
                        part: a.part.to_string(),
                        ds: ds.to_string(),
                    });
                }
                if !d.context_window().contains(offset) {
                    return Err(GraphError::OutsideWindow {
                        ds: ds.to_string(),
                        offset: *offset,
                        window: d.context_window(),
                    });
                }
                if offset.checked_add(recording.len).is_none() {
                    return Err(GraphError::TaskTimeOverflow {
                        part: part.to_string(),
                        offset: *offset,
                        len: recording.len,
                    });
                }
                self.add_part(part, recording, *offset);
                if let Some(d) = self.decision_states.get_mut(ds) {
                    d.successors.push(part.clone());
                }
                if let Some(a) = self.anomalies.get_mut(anomaly) {
                    a.status = AnomalyStatus::Branched { part: part.clone() };
                }
                self.pending.remove(anomaly);
            }
            TaskEvent::RolloutAggregated {
                ds,
                part,
                recording,
            } => {
                let p = self.existing_part(part)?;
                if !self.rollouts.contains_key(recording) {
                    return Err(GraphError::NotARollout {
                        recording: recording.to_string(),
                    });
                }
                if p.rollouts.contains(recording) {
                    return Err(GraphError::AlreadyAggregated {
                        recording: recording.to_string(),
                        part: part.to_string(),
                    });
                }
                if let Some(ds) = ds {
                    let d = self
                        .decision_states
                        .get(ds)
                        .ok_or_else(|| GraphError::unknown(super::DsId::KIND, ds))?;
                    if !d.successors.contains(part) {
                        return Err(GraphError::NotASuccessor {
                            part: part.to_string(),
                            ds: ds.to_string(),
                        });
                    }
                }
                if let Some(p) = self.parts.get_mut(part) {
                    p.rollouts.push(recording.clone());
                }
            }
            TaskEvent::SwitcherRetrained(r) => {
                let d = self
                    .decision_states
                    .get(&r.ds)
                    .ok_or_else(|| GraphError::unknown(super::DsId::KIND, &r.ds))?;
                if let Some((label, _)) = r.examples.iter().find(|(l, _)| !d.successors.contains(l))
                {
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
                self.classifiers.insert(r.ds.clone(), (**r).clone());
            }
        }
        self.version += 1;
        Ok(())
    }

    fn existing_part(&self, id: &PartId) -> Result<&SkillPart, GraphError> {
        self.parts
            .get(id)
            .ok_or_else(|| GraphError::unknown(PartId::KIND, id))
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
