//! An in-memory [`EventStore`] + [`BlobStore`]: nothing survives the process. For projections'
//! and services' tests, and as the second implementation the conformance suite holds the
//! sled store against.

use std::collections::HashMap;
use std::sync::Mutex;

use tokio::sync::watch;

use super::append::{self, Plan};
use super::{
    blob, AppendResult, BlobStore, Direction, EventStore, ExpectedVersion, Limits, MemoryLog,
    NewEvent, RecordedEvent, StoreError,
};
use seeswitch_digest::Digest;

#[derive(Default)]
struct Inner {
    log: MemoryLog,
    blobs: HashMap<Digest, Vec<u8>>,
}

/// The in-memory store.
pub struct MemoryStore {
    inner: Mutex<Inner>,
    limits: Limits,
    head: watch::Sender<u64>,
}

impl Default for MemoryStore {
    fn default() -> Self {
        Self::new(Limits::default())
    }
}

impl MemoryStore {
    /// An empty store with these limits.
    pub fn new(limits: Limits) -> Self {
        MemoryStore {
            inner: Mutex::default(),
            limits,
            head: watch::channel(0).0,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave Inner half-updated: every mutation below
        // happens after all fallible steps. So a poisoned lock is still consistent.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl EventStore for MemoryStore {
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        let mut inner = self.lock();
        let next = inner.log.len();
        let now = append::stamp(inner.log.last_recorded_at_us());
        let view = inner.log.view(|d| inner.blobs.contains_key(d));
        match append::plan(&view, &self.limits, stream, expected, events, next, now)? {
            Plan::AlreadyAppended(r) => Ok(r),
            Plan::Write(recorded, result) => {
                for e in recorded {
                    inner.log.push(e)?;
                }
                let head = inner.log.len();
                drop(inner);
                // Appends that race publish their heads in any order once the lock is
                // dropped; keeping the largest makes the head only move forwards, so it
                // always ends at the log's length.
                self.head.send_if_modified(|h| {
                    let newer = head > *h;
                    if newer {
                        *h = head;
                    }
                    newer
                });
                Ok(result)
            }
        }
    }

    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        append::check_stream(stream)?;
        self.lock().log.read_stream(stream, from, direction, max)
    }

    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError> {
        Ok(self.lock().log.read_all(from, max))
    }

    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        Ok(self.lock().log.stream_version(stream))
    }

    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError> {
        Ok(self.lock().log.streams())
    }

    fn head(&self) -> u64 {
        *self.head.borrow()
    }

    fn watch_head(&self) -> watch::Receiver<u64> {
        self.head.subscribe()
    }
}

impl BlobStore for MemoryStore {
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        super::check_blob_size(&self.limits, bytes.len())?;
        let d = Digest::of(bytes);
        self.lock().blobs.entry(d).or_insert_with(|| bytes.to_vec());
        Ok(d)
    }
    fn get_blob(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        let bytes = self.lock().blobs.get(digest).cloned();
        bytes.map(|b| blob::check_blob(digest, b)).transpose()
    }
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok(self.lock().blobs.contains_key(digest))
    }
}
