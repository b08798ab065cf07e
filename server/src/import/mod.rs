//! Importers of recordings made elsewhere (the authors' .npz folders, MCAP files).
//!
//! * [`bag`]: a demonstration in an MCAP file (a ROS 2 bag or a Foxglove recording);
//! * [`folder`]: importing a folder of recordings as task graphs, idempotently;
//! * [`name`]: the file-name grammar that encodes where a recording sits in a task graph;
//! * [`npz`]: a decoder (for untrusted input) and writer of the recordings themselves;
//! * [`index`]: the authors' index of the user study's recording names;
//! * [`study`]: grouping the names of a folder into task groups, skill parts and rollouts.
#![warn(missing_docs)]
pub mod bag;
pub mod folder;
pub mod index;
pub mod name;
pub mod npz;
pub mod study;

#[cfg(test)]
mod index_tests;
