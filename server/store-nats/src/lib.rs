//! The event log and blob store on a NATS JetStream cluster: [`NatsStore`] implements
//! seeswitch-store's [`EventStore`](seeswitch_store::EventStore) and
//! [`BlobStore`](seeswitch_store::BlobStore) and is held to the same conformance suite as
//! the sled store.
//!
//! The mapping (ARCHITECTURE.md, "seeswitch-store-nats", says why):
//!
//! - **One JetStream stream for the whole log** (`NatsOptions::stream`, replicated
//!   `NatsOptions::replicas` times, file storage), one subject per task stream
//!   (`<prefix>.ev.<hex of the stream name>`). The global position is the JetStream sequence
//!   minus one: gap-free because nothing is ever deleted (the stream denies delete and purge)
//!   and a rejected append stores nothing.
//! - **Versions and timestamps are derived**, not stored: a stream's version is the count of
//!   its subject's earlier messages; `recorded_at_us` is the time the message carries (the
//!   appending server's clock, or a copied event's), raised to the previous event's where
//!   clocks disagree. Every replica derives the same.
//! - **Every append is a compare-and-append**: its first message carries
//!   `Nats-Expected-Last-Subject-Sequence`, the sequence of the stream's last event in this
//!   server's replica (0: no event), planned on a replica current within 10 s. A concurrent
//!   append to the same stream makes JetStream refuse ours (err 10071) and it is planned
//!   again after catching up; a refusal by the append rules is confirmed the same way.
//! - **An append of several events is one atomic batch** (`Nats-Batch-Id`, ADR-50): all or
//!   none are stored, contiguous. Servers older than 2.12 ignore those headers, so they are
//!   refused at open.
//! - **Idempotent ids**: the append rules find a retried id in the caught-up replica, at any
//!   age. Two retries racing each other on different servers are caught by the
//!   compare-and-append when they go to the same stream, and by JetStream's duplicate window
//!   (`Nats-Msg-Id`, a digest of the event id) when one goes elsewhere.
//! - **Blobs** are messages of a stream of their own (`<stream>_BLOBS`, same replicas) named
//!   by digest, in chunks when larger than a message (`blobs.rs`); a put of a stored digest
//!   writes nothing.
//! - **The replica** (`replica.rs`) follows the stream with an ordered consumer from sequence
//!   1 and serves every read; `head()` is what it has applied. An append returns once the
//!   replica has applied it, so a writer reads its own writes.
//!
//! Architecture Invariant: nothing here decides an append rule; `seeswitch_store::append`
//! does, against the replica.

mod blobs;
mod claims;
pub mod cluster;
mod import;
mod presence;
mod publish;
mod replica;
mod store;

pub use claims::{NatsClaims, CLAIM_TTL};
pub use presence::{check_server_id, Presence, Servers, PRESENCE_TTL};
pub use store::{NatsOptions, NatsStore};
