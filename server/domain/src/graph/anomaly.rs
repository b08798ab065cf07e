//! Anomalies raised during execution, and what the user decided about them (Sec. III-C).

use super::{AnomalyId, PartId, RecordingId};

/// Where an anomaly stands; only `Raised` and `Confirmed` are pending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AnomalyStatus {
    /// Flagged by the Switcher; the user has not answered yet.
    Raised,
    /// The user confirmed it; a recovery demonstration is awaited.
    Confirmed,
    /// Resolved by a branch: the recovery became this part.
    Branched {
        /// The recovery part.
        part: PartId,
    },
    /// The user approved continuing (Refine).
    Dismissed,
}

impl AnomalyStatus {
    /// True while the anomaly still waits for the user or for a recovery.
    pub fn is_pending(&self) -> bool {
        matches!(self, AnomalyStatus::Raised | AnomalyStatus::Confirmed)
    }

    /// A word for messages.
    pub fn describe(&self) -> &'static str {
        match self {
            AnomalyStatus::Raised => "raised",
            AnomalyStatus::Confirmed => "confirmed",
            AnomalyStatus::Branched { .. } => "already resolved by a branch",
            AnomalyStatus::Dismissed => "dismissed",
        }
    }
}

/// An anomaly at task time `t` while executing `part`.
#[derive(Debug, Clone, PartialEq)]
pub struct Anomaly {
    /// Client-chosen id.
    pub id: AnomalyId,
    /// The part being executed. While pending, a split at or before `t` moves it to the
    /// tail, which is where the robot stands; resolved anomalies keep their historical part.
    pub part: PartId,
    /// Task time of the observation.
    pub t: u32,
    /// The Switcher's anomaly score (lower is stranger).
    pub score: f32,
    /// The rollout that observed it, if already recorded.
    pub rollout: Option<RecordingId>,
    /// What the user decided.
    pub status: AnomalyStatus,
}
