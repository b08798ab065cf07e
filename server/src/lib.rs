//! See & Switch server library.
//!
//! Modules, one per concept: `store` (event log + blobs), `graph` (the task-graph domain),
//! `import` (the authors' recordings).
pub mod api;
pub mod digest;
pub mod graph;
pub mod import;
pub mod store;
