//! Domain events: the only way a [`TaskGraph`](super::TaskGraph) changes.

use super::{AnomalyId, DsId, Modality, PartId, Recording, RecordingId};

/// One fact in a task's history. Applied in order by [`TaskGraph::apply`](super::TaskGraph::apply).
#[derive(Debug, Clone, PartialEq)]
pub enum TaskEvent {
    /// The task exists, with DS context-window length `context_window` (the paper's `e`).
    TaskCreated {
        /// Human-readable name.
        name: String,
        /// The window length of every DS of this task, timesteps.
        context_window: u32,
    },
    /// The initial demonstration: becomes the root part `s_0` at offset 0.
    DemonstrationRecorded {
        /// The demonstration.
        recording: Recording,
        /// Id of the root part.
        part: PartId,
    },
    /// An execution rollout of `part` was stored; it is training data only once aggregated.
    RolloutRecorded {
        /// The rollout.
        recording: Recording,
        /// The part executed.
        part: PartId,
    },
    /// The Switcher flagged an anomaly at task time `t` while executing `part`.
    AnomalyRaised {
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
    /// The user confirmed the anomaly: a recovery demonstration follows.
    AnomalyConfirmed {
        /// The anomaly.
        anomaly: AnomalyId,
    },
    /// The user approved continuing (Refine).
    AnomalyDismissed {
        /// The anomaly.
        anomaly: AnomalyId,
    },
    /// `split` was cut at task time `t`: it keeps its id and the samples before `t`
    /// (`s_oldA`); `tail` takes the rest (`s_oldB`) and whatever followed `split`. A new DS
    /// sits between them with `M^U_d = {tail}`.
    DecisionStateInserted {
        /// The new DS.
        ds: DsId,
        /// `t_d`.
        t: u32,
        /// The part cut.
        split: PartId,
        /// Id of the second half.
        tail: PartId,
    },
    /// A recovery demonstration became a new successor of `ds`, starting at task time
    /// `offset`: where the robot stood when `anomaly` was observed.
    BranchAdded {
        /// The DS it branches from.
        ds: DsId,
        /// Id of the new part `s_new`.
        part: PartId,
        /// The recovery demonstration.
        recording: Recording,
        /// The confirmed anomaly it resolves.
        anomaly: AnomalyId,
        /// `K` of the new part, inside the DS window.
        offset: u32,
    },
    /// DAggr: a rollout joins `part`'s training set; the graph structure is unchanged.
    RolloutAggregated {
        /// The DS whose classifier must be retrained, if `part` is inside one's window.
        ds: Option<DsId>,
        /// The part whose training set grows.
        part: PartId,
        /// The rollout.
        recording: RecordingId,
    },
    /// A DS's classifier was retrained (after a Branch or a Refine), in the background.
    SwitcherRetrained(Box<super::Retraining>),
}

impl TaskEvent {
    /// The event's type name, as stored in the log (`"TaskCreated"`, ...).
    pub fn type_name(&self) -> &'static str {
        match self {
            TaskEvent::TaskCreated { .. } => "TaskCreated",
            TaskEvent::DemonstrationRecorded { .. } => "DemonstrationRecorded",
            TaskEvent::RolloutRecorded { .. } => "RolloutRecorded",
            TaskEvent::AnomalyRaised { .. } => "AnomalyRaised",
            TaskEvent::AnomalyConfirmed { .. } => "AnomalyConfirmed",
            TaskEvent::AnomalyDismissed { .. } => "AnomalyDismissed",
            TaskEvent::DecisionStateInserted { .. } => "DecisionStateInserted",
            TaskEvent::BranchAdded { .. } => "BranchAdded",
            TaskEvent::RolloutAggregated { .. } => "RolloutAggregated",
            TaskEvent::SwitcherRetrained(_) => "SwitcherRetrained",
        }
    }

    /// The recording the event carries, if it carries one.
    pub fn recording(&self) -> Option<&Recording> {
        match self {
            TaskEvent::DemonstrationRecorded { recording, .. }
            | TaskEvent::RolloutRecorded { recording, .. }
            | TaskEvent::BranchAdded { recording, .. } => Some(recording),
            _ => None,
        }
    }

    /// The modality of the recording the event carries, if it carries one: how it was
    /// taught (or `Scripted`, a program's).
    pub fn modality(&self) -> Option<Modality> {
        self.recording().map(|r| r.modality)
    }

    /// What the event did, in a line a person reads in the task's history.
    pub fn describe(&self) -> String {
        let samples = |r: &Recording| format!("{} ({} samples)", r.id, r.len);
        match self {
            TaskEvent::TaskCreated {
                name,
                context_window,
            } => format!("task '{name}' created, context window {context_window}"),
            TaskEvent::DemonstrationRecorded { recording, part } => {
                format!("demonstration {} as root part {part}", samples(recording))
            }
            TaskEvent::RolloutRecorded { recording, part } => {
                format!("rollout {} of part {part}", samples(recording))
            }
            TaskEvent::AnomalyRaised {
                anomaly,
                part,
                t,
                score,
                ..
            } => format!("anomaly {anomaly} raised on part {part} at t={t} (score {score:.3})"),
            TaskEvent::AnomalyConfirmed { anomaly } => {
                format!("anomaly {anomaly} confirmed: a recovery follows")
            }
            TaskEvent::AnomalyDismissed { anomaly } => {
                format!("anomaly {anomaly} dismissed: continue (Refine)")
            }
            TaskEvent::DecisionStateInserted { ds, t, split, tail } => {
                format!(
                    "decision state {ds} inserted at t={t}: part {split} cut, its rest is {tail}"
                )
            }
            TaskEvent::BranchAdded {
                ds,
                part,
                recording,
                anomaly,
                offset,
            } => format!(
                "recovery {} as part {part} from {ds} at t={offset}, resolving {anomaly}",
                samples(recording)
            ),
            TaskEvent::RolloutAggregated {
                ds,
                part,
                recording,
            } => match ds {
                Some(ds) => {
                    format!("rollout {recording} joins part {part}'s training set ({ds} retrains)")
                }
                None => format!("rollout {recording} joins part {part}'s training set"),
            },
            TaskEvent::SwitcherRetrained(r) => format!(
                "switcher of {} retrained: {}, {} examples, train accuracy {:.2}",
                r.ds,
                r.method,
                r.examples.len(),
                r.train_accuracy
            ),
        }
    }
}
