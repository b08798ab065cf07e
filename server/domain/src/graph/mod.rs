//! The task-graph domain (paper Sec. III-A..III-C). Pure: no tonic, no sled, no store.
//!
//! A [`TaskGraph`] is folded from [`TaskEvent`]s by [`TaskGraph::apply`], the only way it
//! changes; [`TaskGraph::handle`] turns a [`Command`] into the events to append.
#![warn(missing_docs)]

mod anomaly;
mod apply;
mod command;
mod dataset;
mod decision;
mod diff;
mod error;
mod event;
mod id;
pub mod limits;
mod part;
mod pose;
mod recording;
mod retraining;
mod sample;
mod task;
mod teaching_metrics;
mod variant;
pub mod windows;

#[cfg(test)]
mod proptests;
#[cfg(any(test, feature = "testkit"))]
pub mod testkit;

pub use anomaly::{Anomaly, AnomalyStatus};
pub use command::{BranchIds, Command, Recovery, RecoveryDemonstration};
pub use dataset::{ds_window_datasets, task_ds_window_datasets, DsWindowDataset, WindowSlice};
pub use decision::{DecisionState, DEFAULT_WINDOW};
pub use diff::{
    diff, diff_events, Aggregation, Change, EventMeta, GraphDiff, RangeChange, SuccessorChange,
};
pub use error::GraphError;
pub use event::TaskEvent;
pub use id::{quoted, AnomalyId, DsId, InvalidId, PartId, RecordingId, TaskId, MAX_ID_LEN};
pub use limits::Limits;
pub use part::SkillPart;
pub use pose::{Pose, PoseError, UNIT_QUATERNION_TOLERANCE};
pub use recording::{Modality, Recording};
pub use retraining::{stale_classifiers, Retraining};
pub use sample::{validate_samples, validate_samples_within, Sample};
pub use task::TaskGraph;
pub use teaching_metrics::{sparc, TeachingMetrics, SAMPLE_RATE_HZ};
pub use variant::{SkillVariant, TracePoint};
