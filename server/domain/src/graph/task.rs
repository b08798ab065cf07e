//! The task graph `G = (D, Parts)` of one task, and the queries execution and training need.

use std::collections::{BTreeMap, BTreeSet};

use super::{
    Anomaly, AnomalyId, DecisionState, DsId, PartId, Recording, RecordingId, SkillPart, TaskId,
    DEFAULT_WINDOW,
};

/// The state of one task, folded from its events. Fields are read through accessors so that
/// [`apply`](TaskGraph::apply) stays the only way to change them. Maps are ordered so that two
/// graphs built from the same events compare equal and iterate alike.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskGraph {
    /// The task (the event stream's id).
    pub(super) task: TaskId,
    /// Human-readable name.
    pub(super) name: String,
    /// Context-window length given to every new DS (the paper's `e`).
    pub(super) context_window: u32,
    /// Every recording: demonstrations and rollouts.
    pub(super) recordings: BTreeMap<RecordingId, Recording>,
    /// Recorded rollouts and the part each was executed on.
    pub(super) rollouts: BTreeMap<RecordingId, PartId>,
    /// `Parts^T`.
    pub(super) parts: BTreeMap<PartId, SkillPart>,
    /// `D`.
    pub(super) decision_states: BTreeMap<DsId, DecisionState>,
    /// `s_0`, once demonstrated.
    pub(super) root: Option<PartId>,
    /// Every anomaly ever raised, pending or resolved (ids are never reused).
    pub(super) anomalies: BTreeMap<AnomalyId, Anomaly>,
    /// The ids of the pending ones: an index of `anomalies`, so a split visits only those
    /// and not every anomaly ever raised.
    pub(super) pending: BTreeSet<AnomalyId>,
    /// The latest classifier of each DS.
    pub(super) classifiers: BTreeMap<DsId, super::Retraining>,
    /// Number of events applied; 0 means the task is not created yet.
    pub(super) version: u64,
}

impl TaskGraph {
    /// The state of a task stream before its first event.
    pub fn new(task: TaskId) -> Self {
        TaskGraph {
            task,
            name: String::new(),
            context_window: DEFAULT_WINDOW,
            recordings: BTreeMap::new(),
            rollouts: BTreeMap::new(),
            parts: BTreeMap::new(),
            decision_states: BTreeMap::new(),
            root: None,
            anomalies: BTreeMap::new(),
            pending: BTreeSet::new(),
            classifiers: BTreeMap::new(),
            version: 0,
        }
    }

    /// True once `TaskCreated` has been applied (it must be the first event).
    pub fn is_created(&self) -> bool {
        self.version > 0
    }

    /// The task (the event stream's id).
    pub fn task(&self) -> &TaskId {
        &self.task
    }

    /// Human-readable name; empty before creation.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Context-window length given to every new DS (the paper's `e`).
    pub fn context_window(&self) -> u32 {
        self.context_window
    }

    /// Number of events applied: the stream version the state corresponds to.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// `s_0`, once demonstrated.
    pub fn root(&self) -> Option<&PartId> {
        self.root.as_ref()
    }

    /// Every recording, demonstrations and rollouts, by id.
    pub fn recordings(&self) -> &BTreeMap<RecordingId, Recording> {
        &self.recordings
    }

    /// Recorded rollouts and the part each was executed on (under its id at the time).
    pub fn rollouts(&self) -> &BTreeMap<RecordingId, PartId> {
        &self.rollouts
    }

    /// `Parts^T`, by id.
    pub fn parts(&self) -> &BTreeMap<PartId, SkillPart> {
        &self.parts
    }

    /// `D`, by id.
    pub fn decision_states(&self) -> &BTreeMap<DsId, DecisionState> {
        &self.decision_states
    }

    /// Every anomaly ever raised, pending or resolved, by id.
    pub fn anomalies(&self) -> &BTreeMap<AnomalyId, Anomaly> {
        &self.anomalies
    }

    /// The part `id`.
    pub fn part(&self, id: &PartId) -> Option<&SkillPart> {
        self.parts.get(id)
    }

    /// The decision state `id`.
    pub fn decision_state(&self, id: &DsId) -> Option<&DecisionState> {
        self.decision_states.get(id)
    }

    /// The anomaly `id`.
    pub fn anomaly(&self, id: &AnomalyId) -> Option<&Anomaly> {
        self.anomalies.get(id)
    }

    /// Anomalies still awaiting the user or a recovery, in id order.
    pub fn pending_anomalies(&self) -> impl Iterator<Item = &Anomaly> {
        self.pending.iter().filter_map(|id| self.anomalies.get(id))
    }

    /// `M^U_d` of `ds`, in insertion order.
    pub fn successors(&self, ds: &DsId) -> Option<&[PartId]> {
        self.decision_states
            .get(ds)
            .map(|d| d.successors.as_slice())
    }

    /// The latest classifier trained for `ds`, as of this version.
    pub fn classifier(&self, ds: &DsId) -> Option<&super::Retraining> {
        self.classifiers.get(ds)
    }

    /// The latest classifier of every DS.
    pub fn classifiers(&self) -> &BTreeMap<DsId, super::Retraining> {
        &self.classifiers
    }

    /// The DS that `part` leads to; `None` for a part that ends the task.
    pub fn ds_at_end_of(&self, part: &PartId) -> Option<&DecisionState> {
        self.decision_states.values().find(|d| &d.incoming == part)
    }

    /// The DS that `part` is a successor of; `None` for the root.
    pub fn ds_at_start_of(&self, part: &PartId) -> Option<&DecisionState> {
        self.decision_states
            .values()
            .find(|d| d.successors.contains(part))
    }

    /// The DS whose classifier is active while executing `part` at task time `t`.
    ///
    /// A DS's window `W_d` begins at `t_d`, where its incoming part ends, so during the window
    /// the robot is already on one of the successors and the classifier decides whether to
    /// switch to a sibling. Hence: the DS at which `part` starts, if `t` lies in its window;
    /// otherwise none (only the anomaly monitor runs).
    pub fn active_ds(&self, part: &PartId, t: u32) -> Option<&DecisionState> {
        self.ds_at_start_of(part)
            .filter(|d| d.context_window().contains(&t))
    }

    /// The parts whose frames inside `W_d` train the classifier of `ds`: its permitted
    /// successors, each with its demonstration and aggregated rollouts.
    pub fn training_parts(&self, ds: &DsId) -> Option<Vec<&SkillPart>> {
        let d = self.decision_states.get(ds)?;
        Some(
            d.successors
                .iter()
                .filter_map(|p| self.parts.get(p))
                .collect(),
        )
    }
}
