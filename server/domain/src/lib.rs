//! The See & Switch domain: what a task is and how it executes, with nothing of transport,
//! storage or models.
//!
//! - [`graph`]: the task graph (paper Sec. III-A..III-C), folded from its events.
//! - [`policy`]: Algorithm 1, the execution policy over a pinned graph.
//! - [`session`]: the record of an execution session.
//! - [`streams`]: stream names, and which streams are the system's.
//!
//! Architecture Invariant: this crate depends on neither tonic, sled, ort nor image (CI runs
//! `.ci/layers.sh`, which fails if one appears in `cargo tree -p seeswitch-domain`).
#![warn(missing_docs)]

pub mod graph;
pub mod policy;
pub mod principal;
pub mod session;
pub mod streams;
