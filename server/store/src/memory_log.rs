//! A log held in memory: events by position, each stream's positions, each id's position.
//! [`MemoryStore`](super::MemoryStore) is one with blobs beside it; a backend over a
//! distributed log keeps one as its replica of that log, filled in the log's order.

use std::collections::{BTreeMap, HashMap};

use seeswitch_digest::Digest;

use super::append::LogView;
use super::{Direction, RecordedEvent, StoreError};

/// Events in global order with the indexes a store answers from.
#[derive(Debug, Default)]
pub struct MemoryLog {
    events: Vec<RecordedEvent>,
    streams: BTreeMap<String, Vec<u64>>,
    ids: HashMap<String, u64>,
}

impl MemoryLog {
    /// The number of events: the next free position.
    pub fn len(&self) -> u64 {
        self.events.len() as u64
    }

    /// Whether the log has no events.
    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// Adds the next event of the log. Its position must be [`len`](Self::len) and its
    /// version the next of its stream: a replica that would skip or repeat one is not a copy
    /// of its log, and says so. An id already in the log keeps naming its first event.
    pub fn push(&mut self, event: RecordedEvent) -> Result<(), StoreError> {
        let next_version = self.stream_version(&event.stream).map_or(0, |v| v + 1);
        if event.position != self.len() || event.version != next_version {
            return Err(StoreError::Corrupt {
                location: format!("event position {}", event.position),
                reason: format!(
                    "expected position {} version {next_version} of stream '{}', got version {}",
                    self.len(),
                    event.stream,
                    event.version
                ),
            });
        }
        self.ids
            .entry(event.event.id.clone())
            .or_insert(event.position);
        self.streams
            .entry(event.stream.clone())
            .or_default()
            .push(event.position);
        self.events.push(event);
        Ok(())
    }

    /// The event at `position`, if the log has it.
    pub fn event(&self, position: u64) -> Option<&RecordedEvent> {
        usize::try_from(position)
            .ok()
            .and_then(|p| self.events.get(p))
    }

    /// The last event's timestamp, 0 for an empty log.
    pub fn last_recorded_at_us(&self) -> i64 {
        self.events.last().map_or(0, |e| e.recorded_at_us)
    }

    /// The position of the event with this id.
    pub fn position_of_id(&self, id: &str) -> Option<u64> {
        self.ids.get(id).copied()
    }

    /// The last version of `stream`, `None` if it has no events.
    pub fn stream_version(&self, stream: &str) -> Option<u64> {
        self.streams.get(stream).map(|v| v.len() as u64 - 1)
    }

    /// The global position of `stream`'s last event.
    pub fn last_position(&self, stream: &str) -> Option<u64> {
        self.streams.get(stream).and_then(|v| v.last().copied())
    }

    /// Every stream with its last version, sorted by name.
    pub fn streams(&self) -> Vec<(String, u64)> {
        self.streams
            .iter()
            .map(|(s, v)| (s.clone(), v.len() as u64 - 1))
            .collect()
    }

    /// [`EventStore::read_stream`](super::EventStore::read_stream) over this log.
    pub fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        let positions = self
            .streams
            .get(stream)
            .ok_or_else(|| StoreError::StreamNotFound(stream.to_string()))?;
        Ok(direction
            .pick(positions, from, max)
            .into_iter()
            .map(|p| self.events[*p as usize].clone())
            .collect())
    }

    /// This log as the append rules see it, with `has_blob` telling which blobs are stored.
    pub fn view<F: Fn(&Digest) -> bool>(&self, has_blob: F) -> MemoryLogView<'_, F> {
        MemoryLogView {
            log: self,
            has_blob,
        }
    }

    /// [`EventStore::read_all`](super::EventStore::read_all) over this log.
    pub fn read_all(&self, from: u64, max: usize) -> Vec<RecordedEvent> {
        let from = usize::try_from(from).unwrap_or(usize::MAX);
        self.events.iter().skip(from).take(max).cloned().collect()
    }
}

/// A [`MemoryLog`] and its blobs, as the append rules ([`LogView`]) see them.
pub struct MemoryLogView<'a, F> {
    log: &'a MemoryLog,
    has_blob: F,
}

impl<F: Fn(&Digest) -> bool> LogView for MemoryLogView<'_, F> {
    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        Ok(self.log.stream_version(stream))
    }
    fn position_of_id(&self, id: &str) -> Result<Option<u64>, StoreError> {
        Ok(self.log.position_of_id(id))
    }
    fn event_at(&self, position: u64) -> Result<RecordedEvent, StoreError> {
        self.log
            .event(position)
            .cloned()
            .ok_or_else(|| StoreError::Corrupt {
                location: format!("event position {position}"),
                reason: "an id names a position the log does not have".into(),
            })
    }
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok((self.has_blob)(digest))
    }
}
