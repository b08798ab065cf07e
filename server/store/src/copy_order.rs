//! The order a log copied from elsewhere (a backup, a migration) must arrive in, checked
//! once for every backend that takes one: gap-free from position 0, contiguous per stream,
//! never earlier in time, referencing only blobs present.

use std::collections::HashMap;

use seeswitch_digest::Digest;

use super::{RecordedEvent, StoreError};

/// What the next copied event must be.
#[derive(Debug, Default)]
pub struct CopyOrder {
    next: u64,
    versions: HashMap<String, u64>,
    last_us: Option<i64>,
}

impl CopyOrder {
    /// The number of events accepted so far: the next position.
    pub fn next(&self) -> u64 {
        self.next
    }

    /// Accepts `e` as the next event of the copy, or says why it cannot be; `has_blob` tells
    /// whether a referenced blob is present.
    pub fn accept(
        &mut self,
        e: &RecordedEvent,
        has_blob: impl Fn(&Digest) -> Result<bool, StoreError>,
    ) -> Result<(), StoreError> {
        let bad =
            |why: String| StoreError::Invalid(format!("event at position {}: {why}", e.position));
        let version = self.versions.get(&e.stream).copied().unwrap_or(0);
        if e.position != self.next {
            return Err(bad(format!("expected position {}", self.next)));
        }
        if e.version != version {
            return Err(bad(format!("expected version {version} of '{}'", e.stream)));
        }
        if self.last_us.is_some_and(|last| e.recorded_at_us < last) {
            return Err(bad("recorded before the event ahead of it".into()));
        }
        for d in &e.event.blob_refs {
            if !has_blob(d)? {
                return Err(bad(format!("references blob {d}, which is missing")));
            }
        }
        self.next += 1;
        self.last_us = Some(e.recorded_at_us);
        self.versions.insert(e.stream.clone(), version + 1);
        Ok(())
    }
}
