//! `store verify`: a full consistency check of a store, reported rather than panicking.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::hash::{DefaultHasher, Hash, Hasher};
use std::ops::ControlFlow;

use super::{BlobStore, EventStore, EventView, RecordedEvent};
use seeswitch_digest::Digest;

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
    let mut scan = LogScan::default();
    scan.read_log(store, blobs, decode);
    let mut report = scan.report;
    report.blobs = scan.checked_blobs.len() as u64;
    check_stream_reads(store, scan.fingerprints, &scan.gapped, &mut report.faults);
    check_stream_index(store, &scan.next_version, &mut report);
    report
}

/// What one pass over the log has found so far.
#[derive(Default)]
struct LogScan {
    report: VerifyReport,
    /// Per stream, the version its next event in the log should have.
    next_version: HashMap<String, u64>,
    /// Per stream, the fingerprint of each event read from the log, in version order.
    fingerprints: HashMap<String, Vec<u64>>,
    /// Streams with versions missing from the log (faults already): their reads are not
    /// compared.
    gapped: HashSet<String>,
    checked_blobs: HashSet<Digest>,
    /// The timestamp of the last event read; `None` before the first.
    last_us: Option<i64>,
    /// Records that could not be read: their stream versions show up as gaps, not faults.
    unreadable: u64,
}

impl LogScan {
    /// Reads the whole log a page at a time, checking every event; a page that fails is
    /// read again one event at a time, and a record that cannot be read is stepped over.
    fn read_log(
        &mut self,
        store: &dyn EventStore,
        blobs: &dyn BlobStore,
        decode: &dyn Fn(&RecordedEvent) -> Result<(), String>,
    ) {
        let head = store.head();
        let mut pos = 0;
        let mut page_size = PAGE;
        while pos < head {
            let page = match store.read_all(pos, page_size) {
                Ok(p) if p.is_empty() => {
                    self.fault(format!(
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
                    self.fault(format!("position {pos}: {e}"));
                    self.unreadable += 1;
                    pos += 1;
                    continue;
                }
            };
            page_size = PAGE;
            for e in page {
                if e.position != pos {
                    self.fault(format!(
                        "position {pos}: found event at position {}",
                        e.position
                    ));
                }
                pos = e.position + 1;
                self.check_event(&e, blobs, decode);
            }
        }
    }

    /// Every check of one event read from the log, in the order its faults are reported.
    fn check_event(
        &mut self,
        e: &RecordedEvent,
        blobs: &dyn BlobStore,
        decode: &dyn Fn(&RecordedEvent) -> Result<(), String>,
    ) {
        self.report.events += 1;
        *self
            .report
            .by_type
            .entry(e.event.event_type.clone())
            .or_default() += 1;
        self.check_version(e);
        // The stream's name is copied once, not per event.
        match self.fingerprints.get_mut(&e.stream) {
            Some(f) => f.push(fingerprint(&e.view())),
            None => {
                self.fingerprints
                    .insert(e.stream.clone(), vec![fingerprint(&e.view())]);
            }
        }
        self.check_timestamp(e);
        if let Err(why) = decode(e) {
            self.fault(format!(
                "position {}: {} (schema {}) does not decode: {why}",
                e.position, e.event.event_type, e.event.schema_version
            ));
        }
        self.check_blobs(e, blobs);
    }

    /// The event's stream version must follow the stream's last one, unless records that
    /// could not be read explain the gap.
    fn check_version(&mut self, e: &RecordedEvent) {
        let want = self.next_version.entry(e.stream.clone()).or_default();
        let due = *want;
        *want = e.version + 1;
        let explained = e.version > due && e.version - due <= self.unreadable;
        if e.version != due {
            self.gapped.insert(e.stream.clone());
        }
        if e.version != due && !explained {
            self.fault(format!(
                "position {}: stream '{}' version {} where {due} was due",
                e.position, e.stream, e.version
            ));
        }
    }

    /// Timestamps never decrease along the log.
    fn check_timestamp(&mut self, e: &RecordedEvent) {
        if self.last_us.is_some_and(|last| e.recorded_at_us < last) {
            self.fault(format!("position {}: timestamp goes backwards", e.position));
        }
        self.last_us = Some(e.recorded_at_us);
    }

    /// Every blob the event references, checked once per store, exists with its content.
    fn check_blobs(&mut self, e: &RecordedEvent, blobs: &dyn BlobStore) {
        for d in &e.event.blob_refs {
            if !self.checked_blobs.insert(*d) {
                continue;
            }
            match blobs.get_blob(d) {
                Ok(Some(_)) => {}
                Ok(None) => self.fault(format!("position {}: blob {d} is missing", e.position)),
                Err(err) => self.fault(format!("position {}: blob {d}: {err}", e.position)),
            }
        }
    }

    fn fault(&mut self, fault: String) {
        self.report.faults.push(fault);
    }
}

/// Reading each stream without gaps in the log gives exactly its events of the log (by
/// their `fingerprints`), streams in name order.
fn check_stream_reads(
    store: &dyn EventStore,
    fingerprints: HashMap<String, Vec<u64>>,
    gapped: &HashSet<String>,
    faults: &mut Vec<String>,
) {
    let mut streams: Vec<_> = fingerprints.into_iter().collect();
    streams.sort_by(|a, b| a.0.cmp(&b.0));
    for (stream, want) in streams.iter().filter(|(s, _)| !gapped.contains(s)) {
        if let Some(fault) = stream_read_fault(store, stream, want) {
            faults.push(fault);
        }
    }
}

/// The stream index lists exactly the log's streams, each at its last version.
fn check_stream_index(
    store: &dyn EventStore,
    next_version: &HashMap<String, u64>,
    report: &mut VerifyReport,
) {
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
