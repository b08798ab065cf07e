//! The event store: an append-only log of immutable events, one stream per task, a global
//! order over all streams, and a content-addressed blob store for frames and trajectories.
//!
//! The traits here ([`EventStore`], [`BlobStore`]) are what the rest of the server sees; the
//! implementations ([`SledStore`], [`MemoryStore`]) live apart and are both held to one
//! conformance suite (`conformance.rs`), so a further backend (a distributed log) can be added
//! without touching the domain.
//!
//! Architecture Invariant: a reader never sees an event before it is durable. Positions
//! `0..head()` are on disk; reads and subscriptions stop at `head()`.
//!
//! Architecture Invariant: stored bytes are never rewritten. Old schema versions are upcast on
//! read (crate `seeswitch-migrations`), not migrated in place.

pub mod append;
pub mod backup;
mod blob;
mod blob_files;
#[cfg(any(test, feature = "conformance"))]
pub mod conformance;
mod copy_order;
pub mod group_commit;
mod journal;
mod memory;
mod memory_log;
mod page;
mod sled;
mod subscription;
mod verify;
pub mod wire;

pub use blob::{check_blob, check_blob_size, BlobStore};
pub use blob_files::BlobFiles;
pub use copy_order::CopyOrder;
pub use memory::MemoryStore;
pub use memory_log::{MemoryLog, MemoryLogView};
pub use page::{event_bytes, read_all_within, read_stream_within};
pub use sled::{SledStore, StoreOptions};
pub use subscription::{Subscription, SubscriptionFilter};
pub use verify::{verify, VerifyReport};

use std::ops::ControlFlow;

use seeswitch_digest::Digest;

/// What the appender believes the stream's current version is (optimistic concurrency).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExpectedVersion {
    /// No check.
    Any,
    /// The stream must not exist yet.
    NoStream,
    /// The stream's last event must have exactly this version.
    Exact(u64),
}

impl ExpectedVersion {
    /// What a writer that has read all `count` events of a stream expects: no stream when
    /// it read none, else the version of the last (versions count from 0). The one place
    /// this rule is written.
    pub fn after(count: u64) -> Self {
        match count {
            0 => ExpectedVersion::NoStream,
            n => ExpectedVersion::Exact(n - 1),
        }
    }
}

/// An event to append, before the store has given it a position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewEvent {
    /// Client-chosen id; appending the same ids again is an idempotent retry.
    pub id: String,
    /// Event type, e.g. `DemonstrationRecorded`.
    pub event_type: String,
    /// Schema version of `payload` for `event_type`.
    pub schema_version: u32,
    /// Who wrote it (the authenticated principal, and modality where one applies).
    pub actor: String,
    /// Groups the events of one command or session.
    pub correlation_id: String,
    /// The prost-encoded payload.
    pub payload: Vec<u8>,
    /// Blobs this event references; each must already be in the blob store.
    pub blob_refs: Vec<Digest>,
}

/// An event as stored: a [`NewEvent`] plus where and when the store put it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedEvent {
    /// Global, gap-free position over all streams, from 0.
    pub position: u64,
    /// The stream it belongs to.
    pub stream: String,
    /// Version within the stream, from 0, contiguous.
    pub version: u64,
    /// Microseconds since the Unix epoch; never decreases along the global order.
    pub recorded_at_us: i64,
    /// The event as appended.
    pub event: NewEvent,
}

/// A stored event borrowed for the length of one [`EventStore::visit_stream`] call: the
/// fields of a [`RecordedEvent`] without a copy of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EventView<'a> {
    /// Global position.
    pub position: u64,
    /// The stream it belongs to.
    pub stream: &'a str,
    /// Version within the stream.
    pub version: u64,
    /// Microseconds since the Unix epoch.
    pub recorded_at_us: i64,
    /// Client-chosen id.
    pub id: &'a str,
    /// Event type.
    pub event_type: &'a str,
    /// Schema version of `payload`.
    pub schema_version: u32,
    /// Who wrote it.
    pub actor: &'a str,
    /// The command or session it belongs to.
    pub correlation_id: &'a str,
    /// The prost-encoded payload.
    pub payload: &'a [u8],
    /// Blobs it references.
    pub blob_refs: &'a [Digest],
}

impl RecordedEvent {
    /// This event, borrowed.
    pub fn view(&self) -> EventView<'_> {
        EventView {
            position: self.position,
            stream: &self.stream,
            version: self.version,
            recorded_at_us: self.recorded_at_us,
            id: &self.event.id,
            event_type: &self.event.event_type,
            schema_version: self.event.schema_version,
            actor: &self.event.actor,
            correlation_id: &self.event.correlation_id,
            payload: &self.event.payload,
            blob_refs: &self.event.blob_refs,
        }
    }
}

/// [`EventStore::visit_stream`] with a visitor that can fail: the first error stops the visit
/// and is returned, as is a store error (converted into `E`).
pub fn try_visit_stream<E: From<StoreError>>(
    store: &dyn EventStore,
    stream: &str,
    from: u64,
    to: u64,
    mut visit: impl FnMut(&EventView<'_>) -> Result<(), E>,
) -> Result<(), E> {
    let mut failed = None;
    store.visit_stream(stream, from, to, &mut |e| match visit(e) {
        Ok(()) => ControlFlow::Continue(()),
        Err(err) => {
            failed = Some(err);
            ControlFlow::Break(())
        }
    })?;
    failed.map_or(Ok(()), Err)
}

/// Events [`EventStore::visit_stream`]'s default reads per page.
const VISIT_PAGE: usize = 1024;

/// Where an append landed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AppendResult {
    /// Global position of the first appended event.
    pub first_position: u64,
    /// Stream version of the last appended event: the next `ExpectedVersion::Exact`.
    pub last_version: u64,
    /// Number of events in the append.
    pub count: u64,
}

/// Reading direction within a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// From the given version towards the newest.
    Forward,
    /// From the given version towards version 0.
    Backward,
}

impl Direction {
    /// The versions a stream read returns, of a stream whose versions are `versions`: up to
    /// `max` from version `from` in this direction (the one place this rule is written).
    pub fn pick<T>(self, versions: &[T], from: u64, max: usize) -> Vec<&T> {
        let from = usize::try_from(from).unwrap_or(usize::MAX);
        match self {
            Direction::Forward => versions.iter().skip(from).take(max).collect(),
            Direction::Backward => {
                let end = from.saturating_add(1).min(versions.len());
                versions[..end].iter().rev().take(max).collect()
            }
        }
    }
}

/// Size limits enforced at append, so that one oversize request cannot degrade the log.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest payload of one event, in bytes.
    pub max_payload_bytes: usize,
    /// Most events in one append.
    pub max_events_per_append: usize,
    /// Largest blob, in bytes.
    pub max_blob_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_payload_bytes: 4 << 20,
            max_events_per_append: 10_000,
            // Client bytes are capped before they get here (a frame at 8 MiB, a recording
            // at 100 000 samples); the largest blobs are the server's own `contrast`
            // classifiers, 384 KiB per training frame (every frame's patch tokens): 1 GiB
            // is a DS window trained on ~2 700 frames, where 64 MiB stopped retraining at ~170.
            max_blob_bytes: 1 << 30,
        }
    }
}

/// Every way a store operation can fail. Each is a state the caller can act on; none leaves
/// anything half-written.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Optimistic concurrency: someone else appended first.
    #[error("stream '{stream}' is at version {actual:?}, the append expected {expected:?}: re-read the stream and retry")]
    WrongExpectedVersion {
        /// The stream.
        stream: String,
        /// What the appender expected.
        expected: ExpectedVersion,
        /// The stream's actual last version (`None`: the stream does not exist).
        actual: Option<u64>,
    },
    /// The event ids were used before for different content or a different place.
    #[error("event id '{id}' was already appended with different content or elsewhere: {reason}")]
    IdempotencyConflict {
        /// The offending id.
        id: String,
        /// What differs.
        reason: String,
    },
    /// A payload or blob over the limit.
    #[error("{what} is {size} bytes, over the limit of {limit}: split it or store it as a blob")]
    TooLarge {
        /// Which item.
        what: String,
        /// Its size.
        size: usize,
        /// The limit.
        limit: usize,
    },
    /// A malformed request (empty append, bad stream name, empty id, …).
    #[error("invalid append: {0}")]
    Invalid(String),
    /// An event references a blob the store does not hold.
    #[error("event '{event_id}' references blob {digest} that is not stored: put the blob first")]
    MissingBlob {
        /// The event.
        event_id: String,
        /// The missing blob.
        digest: Digest,
    },
    /// Reading a stream that has no events.
    #[error("stream '{0}' does not exist")]
    StreamNotFound(String),
    /// Stored bytes that fail their checksum or do not decode.
    #[error("corrupt store at {location}: {reason}")]
    Corrupt {
        /// Where (position, key, blob digest).
        location: String,
        /// What is wrong.
        reason: String,
    },
    /// The backend failed (I/O, disk full); the store refuses writes until reopened.
    #[error("storage backend failed: {0}")]
    Backend(String),
}

/// A store of both events and blobs, as every backend is: one handle for a command that needs
/// both (`Arc<dyn Store>` coerces to either trait).
pub trait Store: EventStore + BlobStore {}

impl<T: EventStore + BlobStore> Store for T {}

/// An append-only, multi-stream event log with a global order.
///
/// Architecture Invariant: `append` returns `Ok` only once its events are durable (they
/// survive kill -9 and power loss), and then they are visible to every reader.
pub trait EventStore: Send + Sync + 'static {
    /// Appends `events` to `stream` all-or-nothing if the stream is at `expected`.
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError>;

    /// Up to `max` events of `stream` starting at version `from`, in `direction`.
    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError>;

    /// Hands the events of `stream` with versions `from..to` to `visit`, in order, each
    /// borrowed from the store (a replay need not copy or keep them); stops early when `visit`
    /// returns `Break`. Versions the stream has not reached are not visited.
    fn visit_stream(
        &self,
        stream: &str,
        from: u64,
        to: u64,
        visit: &mut dyn FnMut(&EventView<'_>) -> ControlFlow<()>,
    ) -> Result<(), StoreError> {
        let mut next = from;
        while next < to {
            let max = VISIT_PAGE.min(usize::try_from(to - next).unwrap_or(VISIT_PAGE));
            let page = self.read_stream(stream, next, Direction::Forward, max)?;
            if page.is_empty() {
                break;
            }
            for e in &page {
                if visit(&e.view()).is_break() {
                    return Ok(());
                }
            }
            next += page.len() as u64;
        }
        Ok(())
    }

    /// Up to `max` events of all streams from global position `from`, in order.
    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError>;

    /// The version of the stream's last event, `None` if it has none.
    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError>;

    /// Every stream with its last version, sorted by name.
    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError>;

    /// One past the last durable position: the number of events in the log.
    fn head(&self) -> u64;

    /// Notified with the new `head()` after each durable commit (subscriptions wait on it).
    fn watch_head(&self) -> tokio::sync::watch::Receiver<u64>;
}
