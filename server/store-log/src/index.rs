//! What the store keeps in memory to find records: where each event's frame is, each stream's
//! events, each id's event, each small blob's frame. Rebuilt from the log at every open
//! (`recover.rs`), never written to disk.
//!
//! About 40 bytes per event: a location, a position in its stream's list, an id's hash.

use std::collections::HashMap;
use std::hash::{BuildHasher, RandomState};
use std::sync::Arc;

use seeswitch_digest::Digest;

/// Where a frame is: its segment's number in the high 32 bits, its offset in the low.
pub type Loc = u64;

/// The location of a frame at `offset` in segment `segment`.
pub fn loc(segment: u32, offset: u64) -> Loc {
    (u64::from(segment) << 32) | (offset & 0xffff_ffff)
}

/// A location's segment and offset.
pub fn split(at: Loc) -> (usize, usize) {
    ((at >> 32) as usize, (at & 0xffff_ffff) as usize)
}

/// One stream: its name and its events' positions, by version.
#[derive(Debug)]
pub struct Stream {
    /// Its name.
    pub name: Arc<str>,
    /// Position of each version.
    pub positions: Vec<u64>,
}

/// The in-memory index of the log.
#[derive(Debug, Default)]
pub struct Index {
    /// Each event's frame, by position.
    locs: Vec<Loc>,
    /// Streams by ordinal (the order they first appear in).
    streams: Vec<Stream>,
    by_name: HashMap<Arc<str>, u32>,
    /// Event ids by a keyed hash; an id whose hash another id already has is in
    /// `id_overflow`.
    ids: HashMap<u64, u64>,
    id_overflow: HashMap<String, u64>,
    hasher: RandomState,
    /// Small blobs' frames.
    blobs: HashMap<Digest, Loc>,
    last_recorded_at_us: i64,
}

impl Index {
    /// The number of events indexed: the next position.
    pub fn len(&self) -> u64 {
        self.locs.len() as u64
    }

    /// The frame of the event at `position`.
    pub fn loc(&self, position: u64) -> Option<Loc> {
        self.locs.get(usize::try_from(position).ok()?).copied()
    }

    /// The ordinal of `stream`, if it has events.
    pub fn ordinal(&self, stream: &str) -> Option<u32> {
        self.by_name.get(stream).copied()
    }

    /// The stream with ordinal `ordinal`.
    pub fn stream(&self, ordinal: u32) -> Option<&Stream> {
        self.streams.get(ordinal as usize)
    }

    /// The stream named `name`.
    pub fn stream_named(&self, name: &str) -> Option<&Stream> {
        self.ordinal(name).and_then(|o| self.stream(o))
    }

    /// The ordinal the next new stream gets.
    pub fn next_ordinal(&self) -> u32 {
        self.streams.len() as u32
    }

    /// Every stream.
    pub fn streams(&self) -> &[Stream] {
        &self.streams
    }

    /// The last event's timestamp (0 for an empty log).
    pub fn last_recorded_at_us(&self) -> i64 {
        self.last_recorded_at_us
    }

    /// Adds stream `name` as the next ordinal.
    pub fn add_stream(&mut self, name: &str) -> u32 {
        let ordinal = self.next_ordinal();
        let name: Arc<str> = name.into();
        self.by_name.insert(name.clone(), ordinal);
        self.streams.push(Stream {
            name,
            positions: Vec::new(),
        });
        ordinal
    }

    /// Adds the next event: of stream `ordinal` (which must exist), with `id`, its frame at
    /// `at`. `id_at` reads the id in an indexed frame, to tell a hash shared by two ids.
    pub fn push_event(
        &mut self,
        ordinal: u32,
        id: &str,
        at: Loc,
        recorded_at_us: i64,
        id_at: &dyn Fn(Loc) -> Option<String>,
    ) -> u64 {
        let position = self.len();
        let hash = self.hasher.hash_one(id);
        match self.ids.get(&hash) {
            None => {
                self.ids.insert(hash, position);
            }
            Some(&other) if id_at(self.locs[other as usize]).as_deref() != Some(id) => {
                self.id_overflow.entry(id.to_string()).or_insert(position);
            }
            // The same id again (a copied log may hold one): it keeps naming its first event.
            Some(_) => {}
        }
        self.streams[ordinal as usize].positions.push(position);
        self.locs.push(at);
        self.last_recorded_at_us = self.last_recorded_at_us.max(recorded_at_us);
        position
    }

    /// The position of the event with `id`; `id_at` reads the id in an indexed frame.
    pub fn position_of_id(&self, id: &str, id_at: &dyn Fn(Loc) -> Option<String>) -> Option<u64> {
        let hash = self.hasher.hash_one(id);
        let candidate = *self.ids.get(&hash)?;
        if id_at(self.locs[candidate as usize]).as_deref() == Some(id) {
            Some(candidate)
        } else {
            self.id_overflow.get(id).copied()
        }
    }

    /// Adds a small blob's frame.
    pub fn push_blob(&mut self, digest: Digest, at: Loc) {
        self.blobs.entry(digest).or_insert(at);
    }

    /// The frame of a small blob.
    pub fn blob(&self, digest: &Digest) -> Option<Loc> {
        self.blobs.get(digest).copied()
    }
}

impl Stream {
    /// The positions of its events below `durable`.
    pub fn durable(&self, durable: u64) -> &[u64] {
        let n = self.positions.partition_point(|p| *p < durable);
        &self.positions[..n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_sharing_a_hash_are_both_found() {
        let mut index = Index::default();
        let s = index.add_stream("task");
        // The frame at offset 24 holds "a", the one at 90 "b".
        let read = |at: Loc| Some(if split(at).1 == 24 { "a" } else { "b" }.to_string());
        let a = index.push_event(s, "a", loc(0, 24), 1, &read);
        // "b" is given "a"'s hash, so it looks like a collision and goes to the overflow.
        let forced = index.hasher.hash_one("b");
        index.ids.insert(forced, a);
        let b = index.push_event(s, "b", loc(0, 90), 2, &read);
        assert_eq!(index.position_of_id("a", &read), Some(0));
        assert_eq!(index.position_of_id("b", &read), Some(b));
        assert_eq!(index.position_of_id("c", &read), None);
        assert_eq!(index.stream(s).unwrap().durable(1), &[0]);
        assert_eq!(split(loc(3, 77)), (3, 77));
    }
}
