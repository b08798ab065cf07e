//! See & Switch server library.
//!
//! Modules, one per concept: `store` (event log + blobs), `graph` (the task-graph domain),
//! `codec` (domain events as stored payloads), `projection` (graphs by replay, time travel),
//! `import` (the authors' recordings), `principals` (identity and roles, as events), `metrics`,
//! `api` (gRPC services), `baseline` (the keypoint-matching Switcher baseline).
pub mod api;
pub mod baseline;
pub mod codec;
pub mod digest;
pub mod execution;
pub mod export;
pub mod frame;
pub mod fuzzing;
pub mod graph;
pub mod import;
pub mod metrics;
pub mod policy;
pub mod principals;
pub mod projection;
pub mod retrain;
pub mod store;
pub mod switcher;
pub mod tasks;
