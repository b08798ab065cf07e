//! Store and domain errors as gRPC statuses: the code says what kind of failure it is, the
//! message says what to do about it.

use tonic::{Code, Status};

use crate::projection::ProjectionError;
use crate::tasks::TaskError;
use seeswitch_domain::graph::GraphError;
use seeswitch_store::StoreError;

/// The status for a store error.
pub fn store_status(e: StoreError) -> Status {
    let code = match &e {
        // Optimistic concurrency lost: re-read and retry, per gRPC's guidance for ABORTED.
        StoreError::WrongExpectedVersion { .. } => Code::Aborted,
        StoreError::IdempotencyConflict { .. } => Code::AlreadyExists,
        StoreError::TooLarge { .. } | StoreError::Invalid(_) => Code::InvalidArgument,
        StoreError::MissingBlob { .. } => Code::FailedPrecondition,
        StoreError::StreamNotFound(_) => Code::NotFound,
        StoreError::Corrupt { .. } => Code::DataLoss,
        StoreError::Backend(_) => Code::Unavailable,
    };
    Status::new(code, e.to_string())
}

/// The status for a refused or failed command.
pub fn task_status(e: TaskError) -> Status {
    match e {
        TaskError::Refused(g) => graph_status(g),
        TaskError::Stale { .. } => Status::aborted(e.to_string()),
        TaskError::AlreadyExists(_) | TaskError::CommandIdReused { .. } => {
            Status::already_exists(e.to_string())
        }
        TaskError::Projection(p) => projection_status(p),
        TaskError::Store(s) => store_status(s),
        TaskError::Codec(c) => Status::internal(c.to_string()),
    }
}

/// The status for a graph that could not be rebuilt.
pub fn projection_status(e: ProjectionError) -> Status {
    match e {
        ProjectionError::UnknownTask(_) => Status::not_found(e.to_string()),
        ProjectionError::VersionAhead { .. } | ProjectionError::BeforeCreation { .. } => {
            Status::out_of_range(e.to_string())
        }
        ProjectionError::InvalidTask(_) => Status::invalid_argument(e.to_string()),
        ProjectionError::Store(s) => store_status(s),
        ProjectionError::Codec { .. } | ProjectionError::Graph { .. } => {
            Status::data_loss(e.to_string())
        }
    }
}

/// The status for a command the domain refused: the code says which kind of mistake it is.
pub fn graph_status(e: GraphError) -> Status {
    let code = match &e {
        GraphError::NotCreated { .. } | GraphError::Unknown { .. } => Code::NotFound,
        GraphError::AlreadyCreated { .. }
        | GraphError::Duplicate { .. }
        | GraphError::RootExists { .. }
        | GraphError::AlreadyAggregated { .. } => Code::AlreadyExists,
        GraphError::OffsetBeyondPart { .. }
        | GraphError::OffsetBeforePart { .. }
        | GraphError::OutsideWindow { .. }
        | GraphError::TaskTimeOverflow { .. } => Code::OutOfRange,
        GraphError::AnomalyState { .. }
        | GraphError::AnomalyNotAtDs { .. }
        | GraphError::NotASuccessor { .. }
        | GraphError::NotARollout { .. } => Code::FailedPrecondition,
        _ => Code::InvalidArgument,
    };
    Status::new(code, e.to_string())
}
