//! Commands and the decide function: what the user or robot asks for, turned into events.

use super::{AnomalyId, DsId, GraphError, PartId, Recording, RecordingId, TaskEvent, TaskGraph};

/// Ids for a recovery's branch, chosen by the client so that a retry names the same objects.
/// `ds` and `tail` are used only when a new DS is inserted; when the anomaly lies inside the
/// window of the DS the active part starts at, the recovery joins that DS and they are unused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BranchIds {
    /// Id of the new DS.
    pub ds: DsId,
    /// Id of the second half of the split part (`s_oldB`).
    pub tail: PartId,
}

/// A recovery demonstration answering a confirmed anomaly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// The anomaly it answers.
    pub anomaly: AnomalyId,
    /// Ids for the branch.
    pub ids: BranchIds,
}

/// A recovery demonstration given together with the confirmation of its anomaly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecoveryDemonstration {
    /// The demonstration.
    pub recording: Recording,
    /// Id of the part it becomes (`s_new`).
    pub part: PartId,
    /// Ids for the branch.
    pub ids: BranchIds,
}

/// A request to change a task.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Start a task with DS window length `e` ([`DEFAULT_WINDOW`](super::DEFAULT_WINDOW) is
    /// the paper's).
    CreateTask {
        /// Human-readable name.
        name: String,
        /// Context-window length.
        e: u32,
    },
    /// A demonstration: the initial one (no `recovery`), or the recovery for an anomaly
    /// confirmed earlier (Branch).
    RecordDemonstration {
        /// The demonstration.
        recording: Recording,
        /// Id of the part it becomes.
        part: PartId,
        /// The anomaly it answers, for a recovery.
        recovery: Option<Recovery>,
    },
    /// Store an execution rollout of `part`.
    RecordRollout {
        /// The rollout.
        recording: Recording,
        /// The part executed.
        part: PartId,
    },
    /// The Switcher flagged an anomaly.
    RaiseAnomaly {
        /// Client-chosen id.
        anomaly: AnomalyId,
        /// The part being executed.
        part: PartId,
        /// Task time.
        t: u32,
        /// Anomaly score.
        score: f32,
        /// The rollout that observed it, if already recorded.
        rollout: Option<RecordingId>,
    },
    /// The user confirmed an anomaly; with `recovery`, the recovery demonstration is
    /// recorded in the same step (atomic Branch).
    ConfirmAnomaly {
        /// The anomaly.
        anomaly: AnomalyId,
        /// The recovery demonstration.
        recovery: Option<RecoveryDemonstration>,
    },
    /// The user approved continuing (Refine): the rollout, named here or on the anomaly,
    /// joins the active part's training set.
    DismissAnomaly {
        /// The anomaly.
        anomaly: AnomalyId,
        /// The rollout to aggregate, if the anomaly did not name one.
        rollout: Option<RecordingId>,
    },
}

impl TaskGraph {
    /// Decides the events for `cmd`. The events are checked by applying them to a copy, so
    /// whatever this returns, [`apply`](TaskGraph::apply) accepts in order.
    pub fn handle(&self, cmd: Command) -> Result<Vec<TaskEvent>, GraphError> {
        let events = match cmd {
            Command::CreateTask { name, e } => vec![TaskEvent::TaskCreated { name, e }],
            Command::RecordDemonstration {
                recording,
                part,
                recovery: None,
            } => {
                vec![TaskEvent::DemonstrationRecorded { recording, part }]
            }
            Command::RecordDemonstration {
                recording,
                part,
                recovery: Some(r),
            } => self.branch(&r.anomaly, recording, part, r.ids)?,
            Command::RecordRollout { recording, part } => {
                vec![TaskEvent::RolloutRecorded { recording, part }]
            }
            Command::RaiseAnomaly {
                anomaly,
                part,
                t,
                score,
                rollout,
            } => {
                vec![TaskEvent::AnomalyRaised {
                    anomaly,
                    part,
                    t,
                    score,
                    rollout,
                }]
            }
            Command::ConfirmAnomaly {
                anomaly,
                recovery: None,
            } => {
                vec![TaskEvent::AnomalyConfirmed { anomaly }]
            }
            Command::ConfirmAnomaly {
                anomaly,
                recovery: Some(r),
            } => {
                let mut events = vec![TaskEvent::AnomalyConfirmed {
                    anomaly: anomaly.clone(),
                }];
                events.extend(self.branch(&anomaly, r.recording, r.part, r.ids)?);
                events
            }
            Command::DismissAnomaly { anomaly, rollout } => self.dismiss(anomaly, rollout)?,
        };
        let mut scratch = self.clone();
        for event in &events {
            scratch.apply(event)?;
        }
        Ok(events)
    }

    /// Branch: a recovery at anomaly `id` becomes a new part starting where the robot stood.
    /// It joins the DS the active part starts at when the anomaly lies in that DS's window;
    /// otherwise the active part is split there and a new DS inserted.
    fn branch(
        &self,
        id: &AnomalyId,
        recording: Recording,
        part: PartId,
        ids: BranchIds,
    ) -> Result<Vec<TaskEvent>, GraphError> {
        let a = self
            .anomaly(id)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, id))?;
        let offset = a.t;
        let mut events = Vec::new();
        let ds = match self.active_ds(&a.part, a.t) {
            Some(d) => d.id.clone(),
            None => {
                events.push(TaskEvent::DecisionStateInserted {
                    ds: ids.ds.clone(),
                    t: a.t,
                    split: a.part.clone(),
                    tail: ids.tail,
                });
                ids.ds
            }
        };
        events.push(TaskEvent::BranchAdded {
            ds,
            part,
            recording,
            anomaly: id.clone(),
            offset,
        });
        Ok(events)
    }

    /// Refine: dismiss, and aggregate the rollout unless the part already holds it.
    fn dismiss(
        &self,
        id: AnomalyId,
        rollout: Option<RecordingId>,
    ) -> Result<Vec<TaskEvent>, GraphError> {
        let a = self
            .anomaly(&id)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, &id))?;
        let mut events = vec![TaskEvent::AnomalyDismissed {
            anomaly: id.clone(),
        }];
        let Some(recording) = rollout.or_else(|| a.rollout.clone()) else {
            return Ok(events);
        };
        // Two anomalies of one rollout on one part aggregate it once.
        let held = self
            .part(&a.part)
            .is_some_and(|p| p.rollouts.contains(&recording));
        if !held {
            events.push(TaskEvent::RolloutAggregated {
                ds: self.active_ds(&a.part, a.t).map(|d| d.id.clone()),
                part: a.part.clone(),
                recording,
            });
        }
        Ok(events)
    }
}
