//! The event log and blob store on the store's own append-only log: [`LogStore`] implements
//! seeswitch-store's [`EventStore`](seeswitch_store::EventStore) and
//! [`BlobStore`](seeswitch_store::BlobStore) and is held to the same conformance suite as the
//! sled and JetStream stores.
//!
//! Why a log of its own: on sled 0.34 a durable event costs three tree inserts (record,
//! stream index, id index, about 7 µs each) on top of the `fdatasync`, a replay pack copies
//! every record again, and the files take about 13× the events' logical bytes
//! (docs/performance.md). Here an event is one frame written once:
//!
//! - **Segments** (`segment.rs`): `<dir>/NNNNNNNN.log`, 64 MiB each, a header and then
//!   frames (`record.rs`): events and small blobs, each length-prefixed and checksummed, in
//!   the log's order. An event's position is its place in that order; it is not stored.
//! - **The index** (`index.rs`) is in memory only, rebuilt by scanning the segments at open
//!   (`recover.rs`): each event's frame, each stream's positions, each id's event, each small
//!   blob's frame. Readers borrow frames from the segments' memory mappings.
//! - **Durability** (`store/commit.rs`, `tail.rs`): an append is acknowledged after one
//!   `fdatasync` of the last segment, shared by the appends of one group commit; the file is
//!   grown with zeros ahead of its frames so that the sync is an overwrite's.
//! - **Large blobs** (over 1 MiB: classifiers) are files of their own
//!   ([`BlobFiles`](seeswitch_store::BlobFiles)), durable before `put_blob` returns.
//!
//! Architecture Invariant: nothing here decides an append rule; `seeswitch_store::append`
//! does, against the index with the group's earlier appends.
//!
//! Architecture Invariant: a reader never sees an event before its `fdatasync` returned:
//! reads stop at `durable`, which moves only after it.

pub mod fuzzing;
mod index;
mod record;
mod recover;
mod segment;
mod store;
mod tail;

pub use store::{LogOptions, LogStore};

#[cfg(test)]
mod tests;
