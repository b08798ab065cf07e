//! Why a command or event was refused; every message says what to change.

use std::ops::Range;

use super::PoseError;

/// A refused command, event or trajectory. State is never changed by a refused event.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    /// An event other than `TaskCreated` arrived before it.
    #[error("task {task} has not been created yet; create it first")]
    NotCreated {
        /// The task.
        task: String,
    },
    /// `TaskCreated` arrived twice.
    #[error("task {task} already exists; pick another task id")]
    AlreadyCreated {
        /// The task.
        task: String,
    },
    /// The task name is blank.
    #[error("a task needs a non-blank name")]
    BlankName,
    /// The context window length `e` is zero.
    #[error("the DS context window must be at least 1 timestep long (the paper uses 10)")]
    ZeroWindow,
    /// The context window is longer than any DS needs.
    #[error(
        "a DS context window of {context_window} timesteps is over the limit of {} (the paper uses 10)",
        super::limits::MAX_CONTEXT_WINDOW
    )]
    WindowTooLong {
        /// The length asked for.
        context_window: u32,
    },
    /// An id is already taken.
    #[error("{kind} id {id} is already in use in this task; choose a new id")]
    Duplicate {
        /// What kind of id.
        kind: &'static str,
        /// The id.
        id: String,
    },
    /// An id names nothing.
    #[error("no {kind} {id} in this task")]
    Unknown {
        /// What kind of id.
        kind: &'static str,
        /// The id.
        id: String,
    },
    /// A recording with no samples.
    #[error("recording {recording} has no samples; a skill part needs at least one")]
    EmptyRecording {
        /// The recording.
        recording: String,
    },
    /// A second initial demonstration.
    #[error(
        "task already has its initial demonstration (part {root}); a further demonstration \
         is a recovery: name the confirmed anomaly it answers"
    )]
    RootExists {
        /// The root part.
        root: String,
    },
    /// A task time past the end of a part.
    #[error("offset {t} is beyond part {part}, which spans task time {}..{}", span.start, span.end)]
    OffsetBeyondPart {
        /// The task time asked for.
        t: u32,
        /// The part.
        part: String,
        /// Task times the part covers.
        span: Range<u32>,
    },
    /// A task time before a part begins.
    #[error("offset {t} is before part {part}, which spans task time {}..{}", span.start, span.end)]
    OffsetBeforePart {
        /// The task time asked for.
        t: u32,
        /// The part.
        part: String,
        /// Task times the part covers.
        span: Range<u32>,
    },
    /// A split at a part's first timestep, where no decision state could take the branch.
    #[error(
        "offset {t} is the very start of part {part}, which has no decision state at its start: \
         a split there would leave it empty; dismiss the anomaly instead"
    )]
    SplitAtStart {
        /// The task time.
        t: u32,
        /// The part.
        part: String,
    },
    /// The anomaly is not in the state the operation needs.
    #[error("anomaly {anomaly} is {status}; {needed}")]
    AnomalyState {
        /// The anomaly.
        anomaly: String,
        /// Its status, in words.
        status: &'static str,
        /// What would have been needed, in words.
        needed: &'static str,
    },
    /// A branch whose anomaly was not observed on a successor of the decision state.
    #[error("anomaly {anomaly} was observed on part {part}, which does not start at decision state {ds}")]
    AnomalyNotAtDs {
        /// The anomaly.
        anomaly: String,
        /// Its part.
        part: String,
        /// The decision state.
        ds: String,
    },
    /// A branch starting outside the decision state's context window.
    #[error(
        "a branch at decision state {ds} must start inside its window {}..={}, not at {offset}",
        window.start(), window.end()
    )]
    OutsideWindow {
        /// The decision state.
        ds: String,
        /// The requested offset.
        offset: u32,
        /// `W_d`.
        window: std::ops::RangeInclusive<u32>,
    },
    /// A part whose last task time would not fit in a `u32`.
    #[error(
        "part {part} at offset {offset} with {len} samples would end past task time {}",
        u32::MAX
    )]
    TaskTimeOverflow {
        /// The part.
        part: String,
        /// Its offset.
        offset: u32,
        /// Its length.
        len: u32,
    },
    /// A part named as a decision state's successor that is not one.
    #[error("part {part} is not a permitted successor of decision state {ds}")]
    NotASuccessor {
        /// The part.
        part: String,
        /// The decision state.
        ds: String,
    },
    /// A classifier trained on nothing.
    #[error("the retraining of decision state {ds} names no training examples")]
    EmptyTrainingSet {
        /// The decision state.
        ds: String,
    },
    /// Aggregating something that is not a recorded rollout.
    #[error("recording {recording} is not a recorded rollout; record it as a rollout first")]
    NotARollout {
        /// The recording.
        recording: String,
    },
    /// Aggregating a rollout twice into the same part.
    #[error("rollout {recording} is already in the training set of part {part}")]
    AlreadyAggregated {
        /// The rollout.
        recording: String,
        /// The part.
        part: String,
    },
    /// A NaN or infinite anomaly score.
    #[error("anomaly score must be finite, got {score}")]
    NonFiniteScore {
        /// The score.
        score: f32,
    },
    /// A trajectory with no samples.
    #[error("a trajectory needs at least one sample")]
    EmptyTrajectory,
    /// A sample whose `t` is not its index.
    #[error("sample {sample} has t = {t}; samples are numbered 0, 1, 2, ... without gaps, so expected {sample}")]
    SampleOutOfOrder {
        /// Index of the sample.
        sample: usize,
        /// Its `t`.
        t: u32,
    },
    /// A sample with an unusable pose.
    #[error("sample {sample}: {source}")]
    BadPose {
        /// Index of the sample.
        sample: usize,
        /// What is wrong.
        source: PoseError,
    },
    /// A sample whose gripper value is not finite or outside its range.
    #[error(
        "sample {sample}: gripper is {value}; send 0 (open) .. 1 (closed), or a width in metres"
    )]
    NonFiniteGripper {
        /// Index of the sample.
        sample: usize,
        /// Its value.
        value: f64,
    },
}

impl GraphError {
    /// A `Duplicate` error for an id of kind `kind`.
    pub(crate) fn duplicate(kind: &'static str, id: impl ToString) -> Self {
        GraphError::Duplicate {
            kind,
            id: id.to_string(),
        }
    }

    /// An `Unknown` error for an id of kind `kind`.
    pub(crate) fn unknown(kind: &'static str, id: impl ToString) -> Self {
        GraphError::Unknown {
            kind,
            id: id.to_string(),
        }
    }
}
