//! The task-graph domain (paper Sec. III-A..III-C). Pure: no tonic, no sled.
pub mod windows;
