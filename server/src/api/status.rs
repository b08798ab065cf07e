//! Store and domain errors as gRPC statuses: the code says what kind of failure it is, the
//! message says what to do about it.

use tonic::{Code, Status};

use crate::store::StoreError;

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
