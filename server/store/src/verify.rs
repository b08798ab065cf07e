//! `store verify`: a full consistency check of a store, reported rather than panicking.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::hash::{DefaultHasher, Hash, Hasher};
use std::ops::ControlFlow;

use super::{BlobStore, EventStore, EventView, RecordedEvent};

/// What `verify` found.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct VerifyReport {
    /// Events read.
    pub events: u64,
    /// Streams seen.
    pub streams: u64,
    /// Distinct blobs referenced (each checked against its digest).
    pub blobs: u64,
    /// Events per type.
    pub by_type: BTreeMap<String, u64>,
    /// Every fault, in log order; empty means the store is sound.
    pub faults: Vec<String>,
}

impl VerifyReport {
    /// Whether no fault was found.
    pub fn ok(&self) -> bool {
        self.faults.is_empty()
    }
}

const PAGE: usize = 4096;

/// Checks that every event decodes (through `decode`: the codec and its upcasters), that
/// positions and stream versions are contiguous, timestamps never decrease, the stream index
/// agrees with the log, reading each stream gives exactly its events of the log (a store may
/// read streams from other copies of its records: sled's packs), and every referenced blob
/// exists with the right content.
pub fn verify(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    decode: &dyn Fn(&RecordedEvent) -> Result<(), String>,
) -> VerifyReport {
    let mut report = VerifyReport::default();
    let head = store.head();
    let mut next_version: HashMap<String, u64> = HashMap::new();
    // Per stream, the fingerprint of each event read from the log, in version order.
    let mut fingerprints: HashMap<String, Vec<u64>> = HashMap::new();
    // Streams with versions missing from the log (faults already): their reads are not compared.
    let mut gapped: HashSet<String> = HashSet::new();
    let mut checked_blobs = HashSet::new();
    let mut last_us = i64::MIN;
    let mut pos = 0;
    // Records that could not be read: their stream versions show up as gaps, not faults.
    let mut unreadable = 0;
    let mut page_size = PAGE;
    while pos < head {
        let page = match store.read_all(pos, page_size) {
            Ok(p) if p.is_empty() => {
                report.faults.push(format!(
                    "position {pos}: below the head {head} but unreadable"
                ));
                break;
            }
            Ok(p) => p,
            Err(_) if page_size > 1 => {
                // Find the bad record by reading this stretch one event at a time.
                page_size = 1;
                continue;
            }
            Err(e) => {
                // Step over the bad record and go on: one fault should not hide the others.
                report.faults.push(format!("position {pos}: {e}"));
                unreadable += 1;
                pos += 1;
                continue;
            }
        };
        page_size = PAGE;
        for e in page {
            if e.position != pos {
                report.faults.push(format!(
                    "position {pos}: found event at position {}",
                    e.position
                ));
            }
            pos = e.position + 1;
            report.events += 1;
            *report
                .by_type
                .entry(e.event.event_type.clone())
                .or_default() += 1;
            let want = next_version.entry(e.stream.clone()).or_default();
            let explained = e.version > *want && e.version - *want <= unreadable;
            if e.version != *want {
                gapped.insert(e.stream.clone());
            }
            if e.version != *want && !explained {
                report.faults.push(format!(
                    "position {}: stream '{}' version {} where {} was due",
                    e.position, e.stream, e.version, want
                ));
            }
            *want = e.version + 1;
            // The stream's name is copied once, not per event.
            match fingerprints.get_mut(&e.stream) {
                Some(f) => f.push(fingerprint(&e.view())),
                None => {
                    fingerprints.insert(e.stream.clone(), vec![fingerprint(&e.view())]);
                }
            }
            if e.recorded_at_us < last_us {
                report
                    .faults
                    .push(format!("position {}: timestamp goes backwards", e.position));
            }
            last_us = e.recorded_at_us;
            if let Err(why) = decode(&e) {
                report.faults.push(format!(
                    "position {}: {} (schema {}) does not decode: {why}",
                    e.position, e.event.event_type, e.event.schema_version
                ));
            }
            for d in &e.event.blob_refs {
                if !checked_blobs.insert(*d) {
                    continue;
                }
                match blobs.get_blob(d) {
                    Ok(Some(_)) => {}
                    Ok(None) => report
                        .faults
                        .push(format!("position {}: blob {d} is missing", e.position)),
                    Err(err) => report
                        .faults
                        .push(format!("position {}: blob {d}: {err}", e.position)),
                }
            }
        }
    }
    report.blobs = checked_blobs.len() as u64;
    let mut streams: Vec<_> = fingerprints.into_iter().collect();
    streams.sort_by(|a, b| a.0.cmp(&b.0));
    for (stream, want) in streams.iter().filter(|(s, _)| !gapped.contains(s)) {
        if let Some(fault) = stream_read_fault(store, stream, want) {
            report.faults.push(fault);
        }
    }
    match store.streams() {
        Ok(index) => {
            report.streams = index.len() as u64;
            let counted: BTreeMap<&String, u64> =
                next_version.iter().map(|(s, v)| (s, v - 1)).collect();
            let indexed: BTreeMap<&String, u64> = index.iter().map(|(s, v)| (s, *v)).collect();
            if counted != indexed {
                report.faults.push(format!(
                    "the stream index ({} streams) disagrees with the log ({} streams)",
                    indexed.len(),
                    counted.len()
                ));
            }
        }
        Err(e) => report.faults.push(format!("stream index: {e}")),
    }
    report
}

/// A hash of every field of an event: equal for the same event read two ways.
fn fingerprint(e: &EventView<'_>) -> u64 {
    let mut h = DefaultHasher::new();
    e.hash(&mut h);
    h.finish()
}

/// Why reading `stream` does not give the events the log holds for it (`want`: their
/// fingerprints in version order, from version 0), if it does not.
fn stream_read_fault(store: &dyn EventStore, stream: &str, want: &[u64]) -> Option<String> {
    let mut i = 0usize;
    let mut differs = None;
    let read = store.visit_stream(stream, 0, u64::MAX, &mut |e| {
        if want.get(i) != Some(&fingerprint(e)) {
            differs = Some(e.version);
            return ControlFlow::Break(());
        }
        i += 1;
        ControlFlow::Continue(())
    });
    match (read, differs) {
        (Err(e), _) => Some(format!("stream '{stream}': reading it fails: {e}")),
        (Ok(()), Some(v)) => Some(format!(
            "stream '{stream}': reading it gives another event at version {v} than the log"
        )),
        (Ok(()), None) if i != want.len() => Some(format!(
            "stream '{stream}': reading it gives {i} events, the log holds {}",
            want.len()
        )),
        (Ok(()), None) => None,
    }
}
