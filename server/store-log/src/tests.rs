//! The conformance suite on the log store (default segments, and segments so small that most
//! appends start a new one), and what only this backend has: reopening, an unfinished tail
//! after a crash, damage.

use std::sync::Arc;

use seeswitch_digest::Digest;
use seeswitch_store::conformance::{ev, small_limits, Backend};
use seeswitch_store::{BlobStore, Direction, EventStore, ExpectedVersion, StoreError};

use super::{LogOptions, LogStore};

fn options(segment_bytes: u64, large_blob_bytes: usize) -> LogOptions {
    LogOptions {
        limits: small_limits(),
        segment_bytes,
        large_blob_bytes,
        ..LogOptions::default()
    }
}

fn with(options: LogOptions) -> Backend<LogStore> {
    let dir = tempfile::tempdir().unwrap();
    let store = LogStore::open(dir.path(), options).unwrap();
    Backend::new(Arc::new(store), dir)
}

pub fn backend() -> Backend<LogStore> {
    with(options(64 << 20, 1 << 20))
}

/// Segments of 256 bytes: a frame or two each, so appends and blobs cross segments.
pub fn tiny_segments() -> Backend<LogStore> {
    with(options(256, 1 << 20))
}

/// Every blob but the empty one a file of its own.
pub fn blob_files() -> Backend<LogStore> {
    with(options(64 << 20, 0))
}

seeswitch_store::conformance_suite!(log_store, crate::tests::backend);
seeswitch_store::conformance_suite!(log_store_tiny_segments, crate::tests::tiny_segments);
seeswitch_store::conformance_suite!(log_store_blob_files, crate::tests::blob_files);

fn open(dir: &std::path::Path, segment_bytes: u64) -> LogStore {
    LogStore::open(dir, options(segment_bytes, 1 << 20)).unwrap()
}

/// Appends `n` appends of two events each to a few streams, with a blob per append.
fn fill(store: &LogStore, n: usize) -> Vec<Digest> {
    let mut blobs = Vec::new();
    for i in 0..n {
        let blob = store.put_blob(format!("frame {i}").as_bytes()).unwrap();
        let mut a = ev(&format!("e{i}a"), format!("payload {i}").as_bytes());
        a.blob_refs = vec![blob];
        let b = ev(&format!("e{i}b"), b"second");
        store
            .append(&format!("task-{}", i % 3), ExpectedVersion::Any, vec![a, b])
            .unwrap();
        blobs.push(blob);
    }
    blobs
}

#[test]
fn everything_survives_reopen_across_segments() {
    for segment_bytes in [256, 64 << 20] {
        let dir = tempfile::tempdir().unwrap();
        let store = open(dir.path(), segment_bytes);
        let blobs = fill(&store, 40);
        let before = store.read_all(0, 1000).unwrap();
        let streams = store.streams().unwrap();
        drop(store);
        let store = open(dir.path(), segment_bytes);
        assert_eq!(store.head(), 80);
        assert_eq!(store.read_all(0, 1000).unwrap(), before);
        assert_eq!(store.streams().unwrap(), streams);
        for (i, d) in blobs.iter().enumerate() {
            assert_eq!(
                store.get_blob(d).unwrap().unwrap(),
                format!("frame {i}").as_bytes()
            );
        }
        // Ids are found again: a retry is idempotent, a reuse elsewhere refused.
        let retry = store.append(
            "task-0",
            ExpectedVersion::Any,
            vec![ev("e0a", b"payload 0")],
        );
        assert!(
            matches!(retry, Err(StoreError::IdempotencyConflict { .. })),
            "{retry:?}"
        );
        let next = store.append("task-1", ExpectedVersion::Exact(25), vec![ev("new", b"x")]);
        assert_eq!(next.unwrap().first_position, 80);
        drop(store);
        assert_eq!(
            open(dir.path(), segment_bytes).read_all(80, 1).unwrap()[0]
                .event
                .id,
            "new"
        );
    }
}

fn last_segment(dir: &std::path::Path) -> std::path::PathBuf {
    let mut all: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .collect();
    all.sort();
    all.pop().unwrap()
}

/// The offset past the last non-zero byte of `path`.
fn used(path: &std::path::Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    bytes.iter().rposition(|b| *b != 0).map_or(0, |i| i + 1)
}

#[test]
fn an_append_cut_short_by_a_crash_is_dropped_whole_and_cleared() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 64 << 20);
    fill(&store, 5);
    let kept = used(&last_segment(dir.path()));
    let three = vec![ev("x1", &[1; 40]), ev("x2", &[2; 40]), ev("x3", &[3; 40])];
    store
        .append("task-9", ExpectedVersion::NoStream, three)
        .unwrap();
    drop(store);
    // A crash that wrote the first two frames of the append and part of the third.
    let path = last_segment(dir.path());
    let end = used(&path);
    let mut bytes = std::fs::read(&path).unwrap();
    let cut = end - 20;
    bytes[cut..end].fill(0);
    std::fs::write(&path, &bytes).unwrap();
    let store = open(dir.path(), 64 << 20);
    assert_eq!(
        store.head(),
        10,
        "the whole append is gone, not two of its three events"
    );
    assert_eq!(store.stream_version("task-9").unwrap(), None);
    assert_eq!(store.cleared_on_open() as usize, cut - kept);
    assert_eq!(used(&path), kept, "its frames are cleared to zeros");
    // The next append takes its place, and it is read back after another reopen.
    store
        .append("task-9", ExpectedVersion::NoStream, vec![ev("y", b"short")])
        .unwrap();
    drop(store);
    let store = open(dir.path(), 64 << 20);
    assert_eq!(store.head(), 11);
    assert_eq!(
        store
            .read_stream("task-9", 0, Direction::Forward, 9)
            .unwrap()[0]
            .event
            .id,
        "y"
    );
}

#[test]
fn damage_before_the_last_segment_is_corruption_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 256);
    fill(&store, 10);
    drop(store);
    let first = dir.path().join("00000000.log");
    let mut bytes = std::fs::read(&first).unwrap();
    let i = bytes.len() - 5;
    bytes[i] ^= 0x40;
    std::fs::write(&first, &bytes).unwrap();
    let err = LogStore::open(dir.path(), options(256, 1 << 20))
        .err()
        .expect("the damage is found");
    let text = err.to_string();
    assert!(matches!(err, StoreError::Corrupt { .. }), "{text}");
    assert!(
        text.contains("00000000.log") && text.contains("backup"),
        "{text}"
    );
}

#[test]
fn a_second_open_of_the_directory_is_refused_while_the_first_holds_it() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 64 << 20);
    let err = LogStore::open(dir.path(), LogOptions::default())
        .err()
        .unwrap();
    assert!(err.to_string().contains("another process"), "{err}");
    drop(store);
    open(dir.path(), 64 << 20);
}

#[test]
fn the_files_hold_the_events_about_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 64 << 20);
    let payload = vec![7u8; 200];
    for i in 0..2000 {
        let events = (0..5).map(|j| ev(&format!("e{i}-{j}"), &payload)).collect();
        store
            .append(&format!("task-{}", i % 10), ExpectedVersion::Any, events)
            .unwrap();
    }
    let logical: u64 = store
        .read_all(0, 100_000)
        .unwrap()
        .iter()
        .map(|e| seeswitch_store::event_bytes(e) as u64)
        .sum();
    let used_bytes = used(&last_segment(dir.path())) as u64;
    assert!(
        used_bytes < logical,
        "{used_bytes} bytes of frames for {logical} logical bytes"
    );
}

#[test]
fn a_copied_log_is_written_as_it_was_and_checked() {
    let from = tempfile::tempdir().unwrap();
    let source = open(from.path(), 256);
    fill(&source, 12);
    let events = source.read_all(0, 1000).unwrap();
    let blobs: Vec<_> = events
        .iter()
        .flat_map(|e| e.event.blob_refs.clone())
        .map(|d| Ok(source.get_blob(&d).unwrap().unwrap()))
        .collect();
    let to = tempfile::tempdir().unwrap();
    let copied = LogStore::restore_log(
        to.path(),
        options(256, 1 << 20),
        blobs,
        events.clone().into_iter().map(Ok),
    )
    .unwrap();
    assert_eq!(copied, 24);
    let copy = open(to.path(), 256);
    assert_eq!(copy.read_all(0, 1000).unwrap(), events);
    assert_eq!(copy.streams().unwrap(), source.streams().unwrap());
    drop(copy);
    // Out of order is refused, and so is a second restore into a store that has events.
    let err = LogStore::restore_log(
        to.path(),
        options(256, 1 << 20),
        [],
        events.into_iter().map(Ok),
    );
    assert!(err
        .unwrap_err()
        .to_string()
        .contains("already holds events"));
    let empty = tempfile::tempdir().unwrap();
    let mut skipped = source.read_all(0, 3).unwrap();
    skipped.remove(1);
    let blob = source
        .get_blob(&skipped[0].event.blob_refs[0])
        .unwrap()
        .unwrap();
    let err = LogStore::restore_log(
        empty.path(),
        options(256, 1 << 20),
        [Ok(blob)],
        skipped.into_iter().map(Ok),
    );
    let err = err.unwrap_err().to_string();
    assert!(err.contains("expected position 1"), "{err}");
}

#[test]
fn damage_followed_by_whole_appends_in_the_last_segment_is_corruption_not_a_tail() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 64 << 20);
    fill(&store, 10);
    drop(store);
    let path = last_segment(dir.path());
    let mut bytes = std::fs::read(&path).unwrap();
    // Inside the first frame (the first blob's), after the segment's header.
    bytes[24 + 12] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let err = LogStore::open(dir.path(), options(64 << 20, 1 << 20))
        .err()
        .expect("the damage is found");
    let text = err.to_string();
    assert!(matches!(err, StoreError::Corrupt { .. }), "{text}");
    assert!(
        text.contains("followed by a whole append") && text.contains("backup"),
        "{text}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "nothing was cleared");
}

#[test]
fn appends_larger_than_a_segment_reopen_whole() {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path(), 256);
    for i in 0..6 {
        let events = (0..=i)
            .map(|j| ev(&format!("e{i}-{j}"), &[j as u8; 90]))
            .collect();
        store.append("task", ExpectedVersion::Any, events).unwrap();
    }
    let before = store.read_all(0, 100).unwrap();
    drop(store);
    let store = open(dir.path(), 256);
    assert_eq!(store.head(), 21);
    assert_eq!(store.read_all(0, 100).unwrap(), before);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 32, ..Default::default() })]
    /// Whatever was appended (appends of any size, across segments of any size, blobs
    /// between them) is what a reopen finds, event for event and stream for stream.
    #[test]
    fn a_reopen_finds_what_was_appended(
        segment_bytes in proptest::sample::select(vec![128u64, 256, 1000, 64 << 20]),
        appends in proptest::collection::vec((0u8..3, 1usize..6, 0usize..300, proptest::bool::ANY), 1..30),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let store = open(dir.path(), segment_bytes);
        for (i, (stream, n, payload, blob)) in appends.iter().enumerate() {
            let refs = if *blob { vec![store.put_blob(&vec![i as u8; *payload]).unwrap()] } else { vec![] };
            let events = (0..*n)
                .map(|j| {
                    let mut e = ev(&format!("e{i}-{j}"), &vec![j as u8; *payload]);
                    e.blob_refs = refs.clone();
                    e
                })
                .collect();
            store.append(&format!("task-{stream}"), ExpectedVersion::Any, events).unwrap();
        }
        let (events, streams) = (store.read_all(0, 10_000).unwrap(), store.streams().unwrap());
        drop(store);
        let store = open(dir.path(), segment_bytes);
        proptest::prop_assert_eq!(store.read_all(0, 10_000).unwrap(), events);
        proptest::prop_assert_eq!(store.streams().unwrap(), streams);
        for e in store.read_all(0, 10_000).unwrap() {
            for d in &e.event.blob_refs {
                proptest::prop_assert!(store.get_blob(d).unwrap().is_some());
            }
        }
    }
}
