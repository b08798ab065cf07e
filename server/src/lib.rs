//! See & Switch server library.
//!
//! The service over the lower crates (`seeswitch-domain`, `seeswitch-store`,
//! `seeswitch-switcher`). Modules, one per concept: `codec` (domain events as stored payloads), `projection` (graphs by replay, time travel),
//! `import` (the authors' recordings), `principals` (identity and roles, as events), `metrics`,
//! `api` (gRPC services).
pub mod api;
pub mod audit;
pub mod codec;
pub mod command_ids;
pub mod execution;
pub mod export;
pub mod fuzzing;
pub mod import;
pub mod metrics;
pub mod principals;
pub mod projection;
pub mod recording_blobs;
pub mod retrain;
pub mod tasks;
