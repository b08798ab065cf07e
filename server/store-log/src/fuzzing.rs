//! The entry of the fuzz target `log_segment` (`fuzz/fuzz_targets/log_segment.rs`): a log
//! store's files are read back at every open, and a damaged disk, a torn write or a file
//! copied in by hand can hold anything. Any input may be refused (`Corrupt`); a panic, a hang
//! or a runaway allocation is a finding. The test below replays `fuzz/corpus/log_segment/`.

use std::sync::atomic::{AtomicU64, Ordering};

use seeswitch_store::{BlobStore as _, Direction, EventStore as _};

use super::{LogOptions, LogStore};

/// Opens a store whose one segment is a valid header followed by `bytes`, and reads
/// everything it then holds: every event, every stream both ways, every referenced blob.
pub fn log_segment(bytes: &[u8]) {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!(
        "seeswitch-fuzz-log-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let file = [&super::segment::header(0, 0)[..], bytes].concat();
    std::fs::write(dir.join(super::segment::file_name(0)), file).expect("the segment file");
    let options = LogOptions {
        segment_bytes: 4096,
        ..LogOptions::default()
    };
    if let Ok(store) = LogStore::open(&dir, options) {
        read_everything(&store);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn read_everything(store: &LogStore) {
    let events = store.read_all(0, usize::MAX).unwrap_or_default();
    assert_eq!(
        events.len() as u64,
        store.head(),
        "read_all reads every event"
    );
    for e in &events {
        for d in &e.event.blob_refs {
            let _ = store.get_blob(d);
        }
    }
    for (stream, last) in store.streams().unwrap_or_default() {
        let forward = store.read_stream(&stream, 0, Direction::Forward, usize::MAX);
        let backward = store.read_stream(&stream, last, Direction::Backward, usize::MAX);
        if let (Ok(f), Ok(b)) = (forward, backward) {
            assert_eq!(f.len() as u64, last + 1, "{stream}: every version");
            assert!(f.iter().rev().eq(b.iter()), "{stream}: both ways alike");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_store::{ExpectedVersion, NewEvent};

    fn corpus() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/log_segment")
    }

    /// A segment's frames (without its header): two streams, a blob, an append of three.
    fn seed() -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let store = LogStore::open(dir.path(), LogOptions::default()).unwrap();
        let blob = store.put_blob(b"a frame").unwrap();
        let event = |id: &str, refs: Vec<seeswitch_digest::Digest>| NewEvent {
            id: id.into(),
            event_type: "RolloutRecorded".into(),
            schema_version: 2,
            actor: "robot:fr3".into(),
            correlation_id: "s1".into(),
            payload: vec![8, 1, 18, 2, 115, 48],
            blob_refs: refs,
        };
        store
            .append(
                "task-a",
                ExpectedVersion::NoStream,
                vec![event("a1", vec![blob])],
            )
            .unwrap();
        let three = vec![
            event("b1", vec![]),
            event("b2", vec![]),
            event("b3", vec![blob]),
        ];
        store
            .append("task-b", ExpectedVersion::NoStream, three)
            .unwrap();
        store
            .append(
                "task-a",
                ExpectedVersion::Exact(0),
                vec![event("a2", vec![])],
            )
            .unwrap();
        drop(store);
        let bytes = std::fs::read(dir.path().join(super::super::segment::file_name(0))).unwrap();
        let end = bytes.iter().rposition(|b| *b != 0).map_or(0, |i| i + 1);
        bytes[super::super::segment::HEADER..end].to_vec()
    }

    #[test]
    fn the_seed_opens_whole() {
        let dir = tempfile::tempdir().unwrap();
        let file = [&super::super::segment::header(0, 0)[..], &seed()].concat();
        std::fs::write(dir.path().join(super::super::segment::file_name(0)), file).unwrap();
        let store = LogStore::open(dir.path(), LogOptions::default()).unwrap();
        assert_eq!(store.head(), 5);
        assert_eq!(store.streams().unwrap().len(), 2);
    }

    /// Rewrites the seed (run by hand when the format changes:
    /// `cargo test -p seeswitch-store-log write_seed_corpus -- --ignored`).
    #[test]
    #[ignore = "writes into the source tree; run by hand"]
    fn write_seed_corpus() {
        std::fs::create_dir_all(corpus()).unwrap();
        std::fs::write(corpus().join("seed-0"), seed()).unwrap();
    }

    /// Replays `fuzz/corpus/log_segment/*` (stable toolchain, no libFuzzer).
    #[test]
    fn every_corpus_file_is_handled_without_a_panic() {
        let files: Vec<_> = std::fs::read_dir(corpus())
            .unwrap_or_else(|e| {
                panic!("{}: {e} (the target has a seed corpus)", corpus().display())
            })
            .map(|f| f.unwrap().path())
            .collect();
        assert!(!files.is_empty());
        for path in files {
            log_segment(&std::fs::read(&path).unwrap());
        }
    }
}
