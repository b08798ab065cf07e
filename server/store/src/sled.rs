//! The embedded, durable store on sled.
//!
//! Layout, all in sled's default tree so one `apply_batch` writes an append atomically:
//!
//! | key | value |
//! | --- | --- |
//! | `E` position (u64 BE) | crc32 (LE) + prost `StoredEvent` |
//! | `S` stream NUL version (u64 BE) | position (u64 BE) |
//! | `I` event id | position (u64 BE) |
//! | `P` stream NUL first version (u64 BE) | a pack: the records of versions first.. (see below) |
//!
//! Packs exist for replay. sled 0.34 splits a leaf at 16 entries, so a scan leaves a leaf
//! every 8–16 records, and each move re-descends the tree and clones the next leaf: with one
//! entry per event, reading the log costs as much as folding it. So every
//! [`StoreOptions::pack_events`] versions of a stream, the append that writes the last of
//! them also writes one `P` entry holding all of their records (position, length, record),
//! and a stream read takes the packs it finds and reads only the rest through the index.
//! Invariant: a pack holds byte for byte the `E` records of its versions, and it is written in
//! the same batch as its last event (or not at all, past `MAX_PACK_BYTES`), so it never exists
//! without that event (a crash keeps both or neither). It is derived data, like the indexes: `E` stays the log, and a store
//! without packs (written before them, or with packs off) reads the same. `store verify`
//! compares every stream read with the log.
//!
//! and blobs in the tree `blobs`, keyed by digest; blobs over
//! [`StoreOptions::large_blob_bytes`] are files instead (`blob_files`, which says why).
//!
//! Writes are group commits without a writer thread (`group_commit.rs`): the leader applies
//! its group's appends one by one to sled, hands the lead on, and makes the whole group
//! durable at once, so the next group is applied while this one syncs. Durable means written to
//! the **journal** (`journal.rs`) and `fdatasync`ed: one overwrite of a pre-written file, the
//! disk's own rate. sled itself is flushed only at checkpoints (when the journal is full, and
//! on close); on open, what the journal holds past what sled recovered is applied again.
//! With [`StoreOptions::journal_bytes`] 0 there is no journal and every group flushes sled.
//!
//! Invariant: an append's reply is sent only after the `fdatasync` (or flush) that made it
//! durable; `durable` (and so every reader) moves only after it.
//!
//! Why a flush of sled is sled's flush *plus* `fdatasync` of sled's log file: on Linux sled
//! 0.34 writes its log with `sync_file_range`, which neither flushes the drive's write cache
//! nor the file's size, so alone it survives kill -9 but not a power cut.
//!
//! Invariant: a small blob is inserted into sled and written to the journal under the
//! journal's lock, before any event that references it is planned (a put that finds it
//! present knows its record is written), and both sled and the journal recover a prefix of
//! what they were given, so a recovered event's blobs are recovered too (a large blob's file
//! is on disk before `put_blob` returns).

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use prost::Message;
use seeswitch_proto::v1::StoredEvent;
use tokio::sync::watch;

use super::append::{self, LogView, Plan};
use super::blob_files::BlobFiles;
use super::group_commit::{GroupCommit, Leading, Request};
use super::journal::{self, Journal};
use super::{
    blob, AppendResult, BlobStore, Direction, EventStore, EventView, ExpectedVersion, Limits,
    NewEvent, RecordedEvent, StoreError,
};
use seeswitch_digest::Digest;

const EVENT: u8 = b'E';
const STREAM: u8 = b'S';
const ID: u8 = b'I';
const PACK: u8 = b'P';
/// Version ranges up to this long that are not one run of positions are read event by event
/// through the stream index (see `Shared::read_versions`).
const INDEXED_RUN: u64 = 16;
/// Most events a read reserves room for before it has found them (`max` may be huge).
const PREALLOCATE_MAX: u64 = 4096;
/// Largest pack written: sled 0.34 writes a value over 128 KiB outside its log buffers, and
/// such values were behind its hang on close (`blob_files`). A group of records larger than
/// this (a few big payloads) gets no pack, and its versions are read through the index.
const MAX_PACK_BYTES: usize = 96 << 10;
/// How long an open waits for sled's lock of a just-closed store to be released.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// How a [`SledStore`] is opened.
#[derive(Debug, Clone, Copy)]
pub struct StoreOptions {
    /// Size limits at append.
    pub limits: Limits,
    /// Most appends that share one flush.
    pub max_group: usize,
    /// sled's page cache, in bytes.
    pub cache_bytes: u64,
    /// Blobs longer than this are kept as files beside sled's log, not in it.
    pub large_blob_bytes: usize,
    /// Versions of a stream per pack (see the module doc); 0 writes no packs.
    pub pack_events: u64,
    /// Size of the journal file that makes appends durable between flushes of sled (see the
    /// module doc); 0 keeps none and flushes sled for every group of appends.
    pub journal_bytes: u64,
}

impl Default for StoreOptions {
    fn default() -> Self {
        StoreOptions {
            limits: Limits::default(),
            max_group: 512,
            cache_bytes: 512 << 20,
            // Frames and `attn` classifiers stay well under it; `contrast` classifiers do not.
            large_blob_bytes: 1 << 20,
            // 64 records of ~250 bytes: one sled entry well under the size sled writes
            // outside its log buffers (128 KiB), and a replay reads one entry per 64 events.
            pack_events: 64,
            // ~30 000 small appends or ~100 frames between two flushes of sled.
            journal_bytes: 8 << 20,
        }
    }
}

/// Where the next append goes; only the leader touches it.
struct Cursor {
    next: u64,
    last_us: i64,
    /// The last version of each stream written since open, applied or not: what the
    /// writer's view would find by a reverse scan of the stream index (about a fifth of a
    /// lone append's time in sled), known without one.
    versions: LastVersions,
}

/// Streams' last versions, at most [`LAST_VERSIONS_MAX`] of them.
type LastVersions = std::collections::HashMap<String, u64>;

/// Streams whose last version the writer keeps; past it, it forgets them all and starts over.
const LAST_VERSIONS_MAX: usize = 100_000;

/// Records `version` as `stream`'s last, allocating the stream's name only the first time.
fn remember_version(versions: &mut LastVersions, stream: &str, version: u64) {
    if let Some(last) = versions.get_mut(stream) {
        *last = version;
        return;
    }
    if versions.len() >= LAST_VERSIONS_MAX {
        versions.clear();
    }
    versions.insert(stream.to_string(), version);
}

struct Shared {
    db: sled::Db,
    /// sled's log file, kept open to `fdatasync` it after each flush.
    log_file: std::fs::File,
    /// The journal, and a handle on its file to `fdatasync` without holding it; none when
    /// every group flushes sled.
    journal: Option<(Mutex<Journal>, std::fs::File)>,
    /// Checkpoints since open.
    checkpoints: AtomicU64,
    /// One past the last position the writer has applied to sled (durable or not).
    applied: AtomicU64,
    commit: GroupCommit,
    cursor: Mutex<Cursor>,
    blobs: Blobs,
    limits: Limits,
    pack_events: u64,
    /// One past the last durable position.
    durable: AtomicU64,
    head: watch::Sender<u64>,
    /// Set when a flush failed: the log may hold unflushed events, so no more writes.
    failed: Mutex<Option<String>>,
}

/// The sled-backed event and blob store. Cheap to share behind an `Arc`.
pub struct SledStore {
    shared: Arc<Shared>,
    /// Events the open applied from the journal because sled had not recovered them.
    journal_applied: u64,
}

fn backend(e: sled::Error) -> StoreError {
    match e {
        sled::Error::Corruption { at, .. } => StoreError::Corrupt {
            location: format!("sled log at {at:?}"),
            reason: "checksum failure in the sled log".into(),
        },
        other => StoreError::Backend(other.to_string()),
    }
}

fn be(n: u64) -> [u8; 8] {
    n.to_be_bytes()
}

fn read_u64(bytes: &[u8], location: &str) -> Result<u64, StoreError> {
    let arr: [u8; 8] = bytes.try_into().map_err(|_| StoreError::Corrupt {
        location: location.to_string(),
        reason: format!("expected 8 bytes, found {}", bytes.len()),
    })?;
    Ok(u64::from_be_bytes(arr))
}

fn event_key(position: u64) -> [u8; 9] {
    let mut k = [EVENT; 9];
    k[1..].copy_from_slice(&be(position));
    k
}

/// `tag` stream NUL: where a stream's keys of one kind (index or packs) begin.
fn prefixed(tag: u8, stream: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(stream.len() + 10);
    k.push(tag);
    k.extend_from_slice(stream.as_bytes());
    k.push(0);
    k
}

fn stream_prefix(stream: &str) -> Vec<u8> {
    prefixed(STREAM, stream)
}

fn stream_key(stream: &str, version: u64) -> Vec<u8> {
    let mut k = stream_prefix(stream);
    k.extend_from_slice(&be(version));
    k
}

fn pack_key(stream: &str, first_version: u64) -> Vec<u8> {
    let mut k = prefixed(PACK, stream);
    k.extend_from_slice(&be(first_version));
    k
}

fn id_key(id: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(id.len() + 1);
    k.push(ID);
    k.extend_from_slice(id.as_bytes());
    k
}

/// Encodes an event as stored: checksum, then the prost envelope.
pub(crate) fn encode_record(e: &RecordedEvent) -> Vec<u8> {
    let body = StoredEvent::from(e).encode_to_vec();
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// Decodes a stored record, checking its checksum and that it sits at `position`.
pub(crate) fn decode_record(position: u64, bytes: &[u8]) -> Result<RecordedEvent, StoreError> {
    let mut s = StoredEvent::default();
    let mut blob_refs = Vec::new();
    decode_record_into(position, bytes, &mut s, &mut blob_refs)?;
    Ok(RecordedEvent {
        position: s.position,
        stream: std::mem::take(&mut s.stream),
        version: s.version,
        recorded_at_us: s.recorded_at_us,
        event: NewEvent {
            id: std::mem::take(&mut s.id),
            event_type: std::mem::take(&mut s.event_type),
            schema_version: s.schema_version,
            actor: std::mem::take(&mut s.actor),
            correlation_id: std::mem::take(&mut s.correlation_id),
            payload: std::mem::take(&mut s.payload),
            blob_refs,
        },
    })
}

/// [`decode_record`] into buffers that are reused from one record to the next: prost's
/// `merge` into a cleared message refills its strings in the capacity they already have, so
/// a replay that decodes record after record into the same two buffers allocates nothing
/// once they have grown.
fn decode_record_into(
    position: u64,
    bytes: &[u8],
    s: &mut StoredEvent,
    blob_refs: &mut Vec<Digest>,
) -> Result<(), StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        location: format!("event position {position}"),
        reason,
    };
    if bytes.len() < 4 {
        return Err(corrupt(format!(
            "record of {} bytes is shorter than its checksum",
            bytes.len()
        )));
    }
    let (crc, body) = bytes.split_at(4);
    let crc = u32::from_le_bytes(crc.try_into().expect("split at 4"));
    if crc32fast::hash(body) != crc {
        return Err(corrupt("checksum mismatch".into()));
    }
    s.clear();
    s.merge(body)
        .map_err(|e| corrupt(format!("envelope does not decode: {e}")))?;
    if s.position != position {
        return Err(corrupt(format!("record claims position {}", s.position)));
    }
    blob_refs.clear();
    for b in &s.blob_refs {
        blob_refs
            .push(Digest::from_slice(b).map_err(|e| corrupt(format!("bad blob reference: {e}")))?);
    }
    Ok(())
}

impl From<&RecordedEvent> for StoredEvent {
    fn from(e: &RecordedEvent) -> Self {
        StoredEvent {
            position: e.position,
            stream: e.stream.clone(),
            version: e.version,
            id: e.event.id.clone(),
            event_type: e.event.event_type.clone(),
            schema_version: e.event.schema_version,
            recorded_at_us: e.recorded_at_us,
            actor: e.event.actor.clone(),
            correlation_id: e.event.correlation_id.clone(),
            payload: e.event.payload.clone(),
            blob_refs: e.event.blob_refs.iter().map(|d| d.0.to_vec()).collect(),
        }
    }
}

/// How [`write_records`] hands its writes to sled.
#[derive(Clone, Copy, PartialEq)]
enum Atomicity {
    /// As one `apply_batch`: all or nothing after a crash. sled 0.34 writes out and waits
    /// for its log buffers before and after every batch (`pin_log`, two `sync_file_range`s):
    /// most of what a durable append cost before the journal.
    Batch,
    /// One insert after the other, in order: for each event its record, then its stream and
    /// id index entries, then the packs. After a crash sled holds a prefix of them; the
    /// journal decides what stays (`apply_journal`).
    InOrder,
}

/// Writes recorded events, their index entries and the packs they complete (every
/// `pack_events` versions of a stream). The earlier versions of a completed pack come from
/// `recorded` or, when written before, from `db`.
fn write_records(
    db: &sled::Db,
    recorded: &[RecordedEvent],
    pack_events: u64,
    atomicity: Atomicity,
) -> Result<Vec<Vec<u8>>, StoreError> {
    let mut batch = sled::Batch::default();
    let mut insert = |key: &[u8], value: &[u8]| -> Result<(), StoreError> {
        match atomicity {
            Atomicity::Batch => batch.insert(key, value),
            Atomicity::InOrder => drop(db.insert(key, value).map_err(backend)?),
        }
        Ok(())
    };
    let encoded: Vec<Vec<u8>> = recorded.iter().map(encode_record).collect();
    for (e, record) in recorded.iter().zip(&encoded) {
        let pos = be(e.position);
        insert(&event_key(e.position)[..], record.as_slice())?;
        insert(&stream_key(&e.stream, e.version), &pos[..])?;
        insert(&id_key(&e.event.id), &pos[..])?;
    }
    let completing: Vec<&RecordedEvent> = recorded
        .iter()
        .filter(|e| pack_events > 0 && (e.version + 1) % pack_events == 0)
        .collect();
    if !completing.is_empty() {
        let in_batch: std::collections::HashMap<(&str, u64), usize> = recorded
            .iter()
            .enumerate()
            .map(|(i, e)| ((e.stream.as_str(), e.version), i))
            .collect();
        for e in completing {
            let mut pack = Vec::new();
            for version in e.version + 1 - pack_events..=e.version {
                match in_batch.get(&(e.stream.as_str(), version)) {
                    Some(&i) => push_record(&mut pack, recorded[i].position, &encoded[i]),
                    None => {
                        let position = position_of(db, &e.stream, version)?;
                        push_record(&mut pack, position, &record_at(db, position)?);
                    }
                }
            }
            if pack.len() <= MAX_PACK_BYTES {
                insert(&pack_key(&e.stream, e.version + 1 - pack_events), &pack)?;
            }
        }
    }
    if atomicity == Atomicity::Batch {
        db.apply_batch(batch).map_err(backend)?;
    }
    Ok(encoded)
}

/// Adds (position, stored record) to a pack or a journal record, as [`pack_records`] reads it.
fn push_record(out: &mut Vec<u8>, position: u64, record: &[u8]) {
    out.extend_from_slice(&be(position));
    out.extend_from_slice(&(record.len() as u32).to_le_bytes());
    out.extend_from_slice(record);
}

/// The stored record at `position`, which must exist.
fn record_at(db: &sled::Db, position: u64) -> Result<sled::IVec, StoreError> {
    db.get(event_key(position))
        .map_err(backend)?
        .ok_or_else(|| StoreError::Corrupt {
            location: format!("event position {position}"),
            reason: "indexed but missing".into(),
        })
}

/// The global position of `stream`'s event at `version`, which must be indexed.
fn position_of(db: &sled::Db, stream: &str, version: u64) -> Result<u64, StoreError> {
    let location = || format!("stream index of '{stream}' at version {version}");
    let v = db
        .get(stream_key(stream, version))
        .map_err(backend)?
        .ok_or_else(|| StoreError::Corrupt {
            location: location(),
            reason: "missing below the stream's last version".into(),
        })?;
    read_u64(&v, &location())
}

/// That the record a stream read found at `position` is `stream`'s event at `version`: the
/// index or a pack pointed there, and a record names its own stream and version.
fn check_member(
    stream: &str,
    version: u64,
    found_stream: &str,
    found_version: u64,
    position: u64,
) -> Result<(), StoreError> {
    if found_stream == stream && found_version == version {
        return Ok(());
    }
    Err(StoreError::Corrupt {
        location: format!("event position {position}"),
        reason: format!(
            "read as version {version} of '{stream}' but recorded as version {found_version} of '{found_stream}'"
        ),
    })
}

/// One pack's records: (position, record) in version order, or why the pack is malformed.
fn pack_records(pack: &[u8]) -> impl Iterator<Item = Result<(u64, &[u8]), String>> {
    let mut rest = pack;
    std::iter::from_fn(move || {
        if rest.is_empty() {
            return None;
        }
        let Some((head, tail)) = rest.split_at_checked(12) else {
            rest = &[];
            return Some(Err("a pack ends inside an entry's header".to_string()));
        };
        let position = u64::from_be_bytes(head[..8].try_into().expect("8 bytes"));
        let len = u32::from_le_bytes(head[8..].try_into().expect("4 bytes")) as usize;
        let Some((record, tail)) = tail.split_at_checked(len) else {
            rest = &[];
            return Some(Err("a pack ends inside a record".to_string()));
        };
        rest = tail;
        Some(Ok((position, record)))
    })
}

/// Where a store's blobs are: small ones in a sled tree, large ones in files.
struct Blobs {
    tree: sled::Tree,
    files: BlobFiles,
    large_bytes: usize,
}

impl Blobs {
    /// Stores `bytes` (large ones as files) and returns their digest; not durable until
    /// sled is flushed.
    fn put(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        let d = Digest::of(bytes);
        if bytes.len() > self.large_bytes {
            self.files.put(&d, bytes)?;
        } else {
            self.put_small(&d, bytes)?;
        }
        Ok(d)
    }

    /// Inserts a small blob into sled unless it is there; whether it was inserted.
    fn put_small(&self, digest: &Digest, bytes: &[u8]) -> Result<bool, StoreError> {
        if self.tree.contains_key(digest.as_bytes()).map_err(backend)? {
            return Ok(false);
        }
        self.tree
            .insert(digest.as_bytes(), bytes)
            .map_err(backend)?;
        Ok(true)
    }

    fn get(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        match self.tree.get(digest.as_bytes()).map_err(backend)? {
            Some(b) => blob::check_blob(digest, b.to_vec()).map(Some),
            None => self.files.get(digest),
        }
    }

    fn has(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok(self.tree.contains_key(digest.as_bytes()).map_err(backend)? || self.files.has(digest))
    }
}

/// What to do about a store sled cannot open.
const RESTORE_ADVICE: &str = "restore the store from a backup (`seeswitch store restore --from BACKUP --to DIR`, then serve --store DIR), and keep this directory for inspection";

/// sled's own error on opening damaged files, as corruption of the file it concerns: its log
/// (`db`), its config (`conf`, which sled calls "created using a sled version earlier than
/// 0.29" when it is not UTF-8), or either, where sled does not say which.
fn damaged(path: &std::path::Path, e: &sled::Error) -> StoreError {
    let file = match e {
        sled::Error::Unsupported(_) => path.join("conf").display().to_string(),
        sled::Error::Corruption { at: Some(_), .. } => path.join("db").display().to_string(),
        _ => format!("{} (sled's log `db` or config `conf`)", path.display()),
    };
    StoreError::Corrupt {
        location: file,
        reason: format!("sled cannot read it ({e}): {RESTORE_ADVICE}"),
    }
}

/// Opens sled's database, reporting a panic inside sled as corruption: sled 0.34 panics
/// instead of returning an error on some damaged logs and snapshots.
fn open_caught(
    config: &sled::Config,
    path: &std::path::Path,
) -> Result<sled::Result<sled::Db>, StoreError> {
    catch_quietly(|| config.open()).map_err(|panic| StoreError::Corrupt {
        location: format!("{} (sled's files)", path.display()),
        reason: format!("sled failed reading them ({panic}): {RESTORE_ADVICE}"),
    })
}

/// Held while the process's panic hook is swapped.
static HOOK_SWAP: Mutex<()> = Mutex::new(());

/// Runs `f`, returning its panic's message instead of unwinding. The panic hook is
/// process-global: while `f` runs, a hook that stays quiet on this thread only (other
/// threads' panics reach the previous hook) replaces it, and the previous one is put back
/// after; a lock keeps two such calls from interleaving their swaps.
fn catch_quietly<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    type Hook = Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Sync + Send + 'static>;
    thread_local! {
        static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }
    let _swap = lock(&HOOK_SWAP);
    let previous: Arc<Hook> = Arc::new(std::panic::take_hook());
    let forward = previous.clone();
    std::panic::set_hook(Box::new(move |info| {
        if !QUIET.with(std::cell::Cell::get) {
            forward(info)
        }
    }));
    QUIET.with(|q| q.set(true));
    let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET.with(|q| q.set(false));
    drop(std::panic::take_hook()); // ours, and with it `forward`
    let restored: Hook =
        Arc::try_unwrap(previous).unwrap_or_else(|shared| Box::new(move |info| shared(info)));
    std::panic::set_hook(restored);
    caught.map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

/// sled's database in `path` with the store's settings, its blobs, and its log file.
fn open_db(
    path: &std::path::Path,
    options: &StoreOptions,
) -> Result<(sled::Db, Blobs, std::fs::File), StoreError> {
    let config = sled::Config::new()
        .path(path)
        .cache_capacity(options.cache_bytes)
        .mode(sled::Mode::HighThroughput);
    // sled 0.34 releases its file lock only when its flusher thread has exited, which can be
    // a moment after the last handle is dropped (sled issues 1234, 1289): a store reopened
    // at once (a restart, a test) would fail. A lock still held after LOCK_WAIT is another
    // process's.
    let started = std::time::Instant::now();
    let lock_held = |e: &sled::Error| matches!(e, sled::Error::Io(e) if e.to_string().contains("could not acquire lock"));
    let db = loop {
        match open_caught(&config, path)? {
            Err(e) if lock_held(&e) && started.elapsed() < LOCK_WAIT => {
                tracing::debug!(path = %path.display(), "sled's lock is still held; retrying");
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            Err(e) if lock_held(&e) => {
                return Err(StoreError::Backend(format!(
                    "the store in {} is open in another process (its lock was held for {} s): \
                     stop that process or use another --store",
                    path.display(),
                    LOCK_WAIT.as_secs()
                )))
            }
            Err(e @ (sled::Error::Corruption { .. } | sled::Error::Unsupported(_))) => {
                return Err(damaged(path, &e))
            }
            other => break other.map_err(backend)?,
        }
    };
    let blobs = Blobs {
        tree: db.open_tree("blobs").map_err(backend)?,
        files: BlobFiles::open(path.join("large-blobs"))?,
        large_bytes: options.large_blob_bytes,
    };
    // sled 0.34 keeps its whole log in the file `db` of its directory.
    let log_file = std::fs::File::open(path.join("db"))
        .map_err(|e| StoreError::Backend(format!("cannot open sled's log file to sync it: {e}")))?;
    Ok((db, blobs, log_file))
}

/// The writer's view: everything applied so far, flushed or not.
struct WriterView<'a>(&'a Shared, &'a LastVersions);

impl LogView for WriterView<'_> {
    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        match self.1.get(stream) {
            Some(&version) => Ok(Some(version)),
            None => self.0.last_stream_version(stream, u64::MAX),
        }
    }
    fn position_of_id(&self, id: &str) -> Result<Option<u64>, StoreError> {
        match self.0.db.get(id_key(id)).map_err(backend)? {
            Some(v) => Ok(Some(read_u64(&v, &format!("id index of '{id}'"))?)),
            None => Ok(None),
        }
    }
    fn event_at(&self, position: u64) -> Result<RecordedEvent, StoreError> {
        self.0.event_at(position)
    }
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        self.0.blobs.has(digest)
    }
}

/// Takes (position, stored record) pairs during a stream read.
type RecordSink<'a> = dyn FnMut(u64, &[u8]) -> Result<ControlFlow<()>, StoreError> + 'a;

impl Shared {
    fn event_at(&self, position: u64) -> Result<RecordedEvent, StoreError> {
        decode_record(position, &record_at(&self.db, position)?)
    }

    /// Hands `sink` (position, stored record), ascending, the events of `stream` with
    /// versions `lo.0..=hi.0`, whose positions are `lo.1` and `hi.1`; stops at a `Break`.
    ///
    /// Why not one index lookup per event: positions grow with versions and are distinct, so
    /// when a version range spans exactly as many positions as versions, its events are
    /// consecutive in the log and one scan of the `E` records reads them all (an append of N
    /// events, or a stream with no other writer in between, is one such run). Otherwise the
    /// range is halved, down to [`INDEXED_RUN`] versions, read through the index. A stream
    /// that interleaves with others event by event costs about what per-event lookups did.
    /// The layout is unchanged: stores written before this read path are read the same way.
    fn read_versions(
        &self,
        stream: &str,
        lo: (u64, u64),
        hi: (u64, u64),
        sink: &mut RecordSink<'_>,
    ) -> Result<ControlFlow<()>, StoreError> {
        let ((vlo, plo), (vhi, phi)) = (lo, hi);
        if phi.checked_sub(plo) == Some(vhi - vlo) {
            return self.scan_events(plo, phi, sink);
        }
        if vhi - vlo < INDEXED_RUN {
            for entry in self
                .db
                .range(stream_key(stream, vlo)..=stream_key(stream, vhi))
            {
                let (_, v) = entry.map_err(backend)?;
                let position = read_u64(&v, "stream index")?;
                if sink(position, &record_at(&self.db, position)?)?.is_break() {
                    return Ok(ControlFlow::Break(()));
                }
            }
            return Ok(ControlFlow::Continue(()));
        }
        let mid = vlo + (vhi - vlo) / 2;
        let (pmid, pnext) = (
            position_of(&self.db, stream, mid)?,
            position_of(&self.db, stream, mid + 1)?,
        );
        if self
            .read_versions(stream, lo, (mid, pmid), sink)?
            .is_break()
        {
            return Ok(ControlFlow::Break(()));
        }
        self.read_versions(stream, (mid + 1, pnext), hi, sink)
    }

    /// Hands `sink` the records at positions `first..=last` (all below the durable head), read
    /// in one scan; every position must be stored.
    fn scan_events(
        &self,
        first: u64,
        last: u64,
        sink: &mut RecordSink<'_>,
    ) -> Result<ControlFlow<()>, StoreError> {
        let mut expected = first;
        for entry in self.db.range(event_key(first)..=event_key(last)) {
            let (k, v) = entry.map_err(backend)?;
            let pos = read_u64(&k[1..], "event key")?;
            if pos != expected {
                return Err(StoreError::Corrupt {
                    location: format!("event position {expected}"),
                    reason: format!("missing; the next stored position is {pos}"),
                });
            }
            if sink(pos, &v)?.is_break() {
                return Ok(ControlFlow::Break(()));
            }
            expected += 1;
        }
        if expected != last + 1 {
            return Err(StoreError::Corrupt {
                location: format!("event position {expected}"),
                reason: "missing below the durable head".into(),
            });
        }
        Ok(ControlFlow::Continue(()))
    }

    /// The versions `lo..=hi` of `stream` (all below the durable head), through `sink`: from
    /// the packs that hold them, the others through the index.
    fn read_range(
        &self,
        stream: &str,
        lo: u64,
        hi: u64,
        sink: &mut RecordSink<'_>,
    ) -> Result<(), StoreError> {
        let prefix = prefixed(PACK, stream);
        // The pack that holds `lo` starts at or before it.
        let start = match self
            .db
            .range(prefix.as_slice()..=pack_key(stream, lo).as_slice())
            .next_back()
        {
            Some(entry) => entry.map_err(backend)?.0.to_vec(),
            None => pack_key(stream, lo),
        };
        let mut next = lo;
        let location = format!("pack of '{stream}'");
        for entry in self
            .db
            .range(start.as_slice()..=pack_key(stream, hi).as_slice())
        {
            let (key, pack) = entry.map_err(backend)?;
            let first = read_u64(&key[prefix.len()..], &location)?;
            if first > next && self.read_indexed(stream, next, first - 1, sink)?.is_break() {
                return Ok(());
            }
            next = next.max(first);
            for (version, record) in (first..).zip(pack_records(&pack)) {
                if next > hi {
                    return Ok(());
                }
                let (position, record) = record.map_err(|reason| StoreError::Corrupt {
                    location: format!("{location} at version {first}"),
                    reason,
                })?;
                if version < next {
                    continue;
                }
                if sink(position, record)?.is_break() {
                    return Ok(());
                }
                next += 1;
            }
        }
        if next <= hi {
            // Whether the sink stopped early changes nothing for the caller.
            let _ = self.read_indexed(stream, next, hi, sink)?;
        }
        Ok(())
    }

    /// The versions `lo..=hi` of `stream` through the stream index.
    fn read_indexed(
        &self,
        stream: &str,
        lo: u64,
        hi: u64,
        sink: &mut RecordSink<'_>,
    ) -> Result<ControlFlow<()>, StoreError> {
        let (plo, phi) = (
            position_of(&self.db, stream, lo)?,
            position_of(&self.db, stream, hi)?,
        );
        self.read_versions(stream, (lo, plo), (hi, phi), sink)
    }

    /// The last version of `stream` whose event lies below position `below`.
    fn last_stream_version(&self, stream: &str, below: u64) -> Result<Option<u64>, StoreError> {
        for entry in self.db.scan_prefix(stream_prefix(stream)).rev() {
            let (k, v) = entry.map_err(backend)?;
            let location = format!("stream index of '{stream}'");
            if read_u64(&v, &location)? < below {
                return Ok(Some(read_u64(&k[k.len() - 8..], &location)?));
            }
        }
        Ok(None)
    }

    /// Applies `recorded` to sled and adds their records to `journal_body` (see
    /// [`journal::Kind::Events`]).
    fn write(
        &self,
        recorded: &[RecordedEvent],
        journal_body: &mut Vec<u8>,
    ) -> Result<(), StoreError> {
        let atomicity = match self.journal {
            Some(_) => Atomicity::InOrder,
            None => Atomicity::Batch,
        };
        let encoded = match write_records(&self.db, recorded, self.pack_events, atomicity) {
            Ok(encoded) => encoded,
            Err(e) => {
                // In order, a part of the group may be in sled, and its index entries would
                // be taken for the next group's.
                if atomicity == Atomicity::InOrder {
                    self.fail(&e.to_string());
                }
                return Err(e);
            }
        };
        if let Some(last) = recorded.last() {
            self.applied.store(last.position + 1, Ordering::Release);
        }
        if self.journal.is_some() {
            for (e, record) in recorded.iter().zip(&encoded) {
                push_record(journal_body, e.position, record);
            }
        }
        Ok(())
    }

    /// Starts making the group of records `journal_body` (applied to sled) durable: writes
    /// it to the journal, or when the journal is full (or there is none) makes it durable at
    /// once by a checkpoint (a flush of sled). Whether a [`Shared::sync_journal`] must follow.
    fn journal_group(&self, journal_body: &[u8]) -> Result<bool, StoreError> {
        let Some((journal, _)) = &self.journal else {
            self.flush_sled()?;
            return Ok(false);
        };
        let mut j = lock(journal);
        if !j.append(journal::Kind::Events, journal_body)? {
            self.checkpoint(&mut j)?;
            return Ok(false);
        }
        Ok(true)
    }

    /// `fdatasync` of the journal: everything written to it before is durable after.
    fn sync_journal(&self) -> Result<(), StoreError> {
        let Some((_, sync)) = &self.journal else {
            return Ok(());
        };
        sync.sync_data()
            .map_err(|e| StoreError::Backend(format!("fdatasync of the journal: {e}")))
    }

    /// Flushes sled: everything applied to it is durable in its own log.
    fn flush_sled(&self) -> Result<(), StoreError> {
        self.db.flush().map_err(backend)?;
        self.log_file
            .sync_data()
            .map_err(|e| StoreError::Backend(format!("fdatasync of the log: {e}")))
    }

    /// Flushes sled and starts the journal's next epoch, empty.
    fn checkpoint(&self, journal: &mut Journal) -> Result<(), StoreError> {
        // Read before the flush: every event below it is in sled when the flush starts.
        let base = self.applied.load(Ordering::Acquire);
        self.flush_sled()?;
        journal.restart(base)?;
        self.checkpoints.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Stores a blob: a large one as a file, a small one in sled and the journal (see the
    /// module's invariant). Made durable by the next append's `fdatasync` or checkpoint.
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        let digest = Digest::of(bytes);
        if bytes.len() > self.blobs.large_bytes {
            self.blobs.files.put(&digest, bytes)?;
            return Ok(digest);
        }
        let Some((journal, _)) = &self.journal else {
            self.blobs.put_small(&digest, bytes)?;
            return Ok(digest);
        };
        let mut j = lock(journal);
        if !self.blobs.put_small(&digest, bytes)? {
            return Ok(digest);
        }
        let journaled = match j.append(journal::Kind::Blob, bytes) {
            Ok(true) => Ok(()),
            Ok(false) => self.checkpoint(&mut j),
            Err(e) => Err(e),
        };
        if let Err(e) = journaled {
            // The blob is in sled but in no journal: a put of it again would find it there
            // and an append referencing it could be acknowledged without it being durable.
            self.fail(&e.to_string());
            return Err(e);
        }
        Ok(digest)
    }

    /// Stops further writes after a failure that may have left the log and sled apart.
    fn fail(&self, why: &str) {
        tracing::error!(error = %why, "a write failed; the store refuses further writes");
        *lock(&self.failed) = Some(why.to_string());
    }

    fn check_writable(&self) -> Result<(), StoreError> {
        match &*lock(&self.failed) {
            Some(why) => Err(StoreError::Backend(format!(
                "an earlier flush failed ({why}); reopen the store"
            ))),
            None => Ok(()),
        }
    }
}

impl Shared {
    /// Writes a group as its leader (see the module doc): hands the lead on before waiting
    /// for the group's `fdatasync`, so the next group is applied to sled while the disk syncs
    /// this one.
    fn lead(
        &self,
        group: &mut [Request],
        leading: &mut Leading<'_>,
    ) -> Vec<Result<AppendResult, StoreError>> {
        let mut written = self.write_group(group);
        leading.hand_on();
        if let Some(end) = written.sync {
            // A sync covers every byte written to the journal before it started, so the
            // durable head only grows, whichever leader's sync ends first.
            match self.sync_journal() {
                Ok(()) => self.publish_durable(end),
                Err(e) => written.fail(self, e),
            }
        }
        written.results
    }

    /// Plans and applies each request of `group` in turn, then writes the group to the
    /// journal (or makes it durable by a checkpoint).
    fn write_group(&self, group: &mut [Request]) -> Written {
        let mut cursor = lock(&self.cursor);
        let mut journal_body = Vec::new();
        let mut wrote = false;
        let results: Vec<_> = group
            .iter_mut()
            .map(|request| {
                self.check_writable()?;
                let now = append::stamp(cursor.last_us);
                let planned = append::plan(
                    &WriterView(self, &cursor.versions),
                    &self.limits,
                    &request.stream,
                    request.expected,
                    std::mem::take(&mut request.events),
                    cursor.next,
                    now,
                )?;
                match planned {
                    Plan::AlreadyAppended(r) => Ok(r),
                    Plan::Write(recorded, r) => {
                        self.write(&recorded, &mut journal_body)?;
                        (cursor.next, cursor.last_us, wrote) = (cursor.next + r.count, now, true);
                        remember_version(&mut cursor.versions, &request.stream, r.last_version);
                        Ok(r)
                    }
                }
            })
            .collect();
        let mut written = Written {
            results,
            sync: None,
        };
        if wrote {
            match self.journal_group(&journal_body) {
                Ok(true) => written.sync = Some(cursor.next),
                Ok(false) => self.publish_durable(cursor.next),
                Err(e) => written.fail(self, e),
            }
        }
        written
    }

    /// Moves the durable head up to `end` (never down).
    fn publish_durable(&self, end: u64) {
        let durable = self.durable.fetch_max(end, Ordering::AcqRel).max(end);
        self.head.send_if_modified(|head| {
            let moved = *head < durable;
            *head = durable.max(*head);
            moved
        });
    }
}

/// A group applied to sled: each request's result, and the head its journal `fdatasync`
/// makes durable, if one is due.
struct Written {
    results: Vec<Result<AppendResult, StoreError>>,
    sync: Option<u64>,
}

impl Written {
    /// The group was not made durable: the store refuses further writes, and each append
    /// that was applied fails.
    fn fail(&mut self, shared: &Shared, e: StoreError) {
        let why = e.to_string();
        shared.fail(&why);
        for r in self.results.iter_mut().filter(|r| r.is_ok()) {
            *r = Err(StoreError::Backend(format!("flush failed: {why}")));
        }
        self.sync = None;
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}

/// Makes sled agree with the journal after an open, and flushes it: sled holds a prefix of
/// what it was given, everything below the journal's base among it. Every small blob the
/// journal holds is put again, and its events from the base on are applied again (in sled
/// already, wholly or in part, or not at all). Events sled holds past the journal's last
/// were never acknowledged — their group's record is not in the journal — and may be a
/// part of one append: they are removed, with their index entries and packs. Returns the
/// journal (none when the store keeps none; a journal file left from an earlier open with
/// one is applied and removed) and the log's head.
fn apply_journal(
    path: &std::path::Path,
    db: &sled::Db,
    blobs: &Blobs,
    options: &StoreOptions,
    sled_head: u64,
) -> Result<(Option<Journal>, u64), StoreError> {
    let journal_path = path.join("journal");
    if options.journal_bytes == 0 && !journal_path.exists() {
        return Ok((None, sled_head));
    }
    let (mut journal, records) = Journal::open(&journal_path, options.journal_bytes, sled_head)?;
    let corrupt = |reason: String| StoreError::Corrupt {
        location: journal_path.display().to_string(),
        reason,
    };
    let base = journal.base();
    if base > sled_head {
        return Err(corrupt(format!(
            "the journal begins at log position {base}, but sled's log ends at {sled_head}: sled lost events it had flushed; {RESTORE_ADVICE}"
        )));
    }
    let mut head = base;
    for (kind, body) in records {
        if kind == journal::Kind::Blob {
            blobs.put(&body)?;
            continue;
        }
        let mut group = Vec::new();
        for entry in pack_records(&body) {
            let (position, record) = entry.map_err(&corrupt)?;
            if position < head {
                continue; // applied before the base was taken
            }
            if position != head + group.len() as u64 {
                return Err(corrupt(format!(
                    "holds the event at log position {position} after {}",
                    head + group.len() as u64
                )));
            }
            group.push(decode_record(position, record)?);
        }
        write_records(db, &group, options.pack_events, Atomicity::InOrder)?;
        head += group.len() as u64;
    }
    let torn = remove_unacknowledged(db, head, sled_head, options.pack_events)?;
    if head > sled_head || torn > 0 {
        tracing::info!(path = %path.display(), sled_head, head, unacknowledged = torn, "sled made to agree with the journal");
    }
    db.flush().map_err(backend)?;
    if options.journal_bytes == 0 {
        drop(journal);
        std::fs::remove_file(&journal_path).map_err(|e| {
            StoreError::Backend(format!("cannot remove {}: {e}", journal_path.display()))
        })?;
        return Ok((None, head));
    }
    journal.restart(head)?;
    Ok((Some(journal), head))
}

/// Removes the events at positions `from..to` from sled (some may be missing), with the
/// stream and id index entries that point at them and the packs that hold them; returns how
/// many records it removed.
fn remove_unacknowledged(
    db: &sled::Db,
    from: u64,
    to: u64,
    pack_events: u64,
) -> Result<u64, StoreError> {
    let mut removed = 0;
    for position in from..to {
        let Some(record) = db.get(event_key(position)).map_err(backend)? else {
            continue;
        };
        if let Ok(e) = decode_record(position, &record) {
            let pointing_here = |key: &[u8]| -> Result<bool, StoreError> {
                Ok(db.get(key).map_err(backend)?.as_deref() == Some(&be(position)[..]))
            };
            for key in [stream_key(&e.stream, e.version), id_key(&e.event.id)] {
                if pointing_here(&key)? {
                    db.remove(key).map_err(backend)?;
                }
            }
            if pack_events > 0 {
                let first = e.version - e.version % pack_events;
                db.remove(pack_key(&e.stream, first)).map_err(backend)?;
            }
        }
        db.remove(event_key(position)).map_err(backend)?;
        removed += 1;
    }
    Ok(removed)
}

impl SledStore {
    /// Opens (or creates) the store in directory `path`.
    pub fn open(
        path: impl AsRef<std::path::Path>,
        options: StoreOptions,
    ) -> Result<Self, StoreError> {
        let (db, blobs, log_file) = open_db(path.as_ref(), &options)?;
        let sled_head = match db.scan_prefix([EVENT]).next_back() {
            Some(entry) => {
                let (k, _) = entry.map_err(backend)?;
                read_u64(&k[1..], "last event key")? + 1
            }
            None => 0,
        };
        let mut head = sled_head;
        let (journal, recovered) = apply_journal(path.as_ref(), &db, &blobs, &options, head)?;
        log_file
            .sync_data()
            .map_err(|e| StoreError::Backend(format!("fdatasync of the log: {e}")))?;
        head = recovered;
        let journal = match journal {
            Some(journal) => {
                let sync = journal.sync_handle()?;
                Some((Mutex::new(journal), sync))
            }
            None => None,
        };
        let shared = Arc::new(Shared {
            db,
            log_file,
            journal,
            checkpoints: AtomicU64::new(0),
            applied: AtomicU64::new(head),
            blobs,
            limits: options.limits,
            pack_events: options.pack_events,
            durable: AtomicU64::new(head),
            head: watch::channel(head).0,
            failed: Mutex::new(None),
            commit: GroupCommit::new(options.max_group),
            cursor: Mutex::new(Cursor {
                next: head,
                last_us: 0,
                versions: LastVersions::new(),
            }),
        });
        if let Some(last) = head.checked_sub(1) {
            lock(&shared.cursor).last_us = shared.event_at(last)?.recorded_at_us;
        }
        tracing::debug!(path = %path.as_ref().display(), head, "opened sled store");
        Ok(SledStore {
            shared,
            journal_applied: head.saturating_sub(sled_head),
        })
    }

    /// Fills the store in `path`, which must hold no events, with a log recorded elsewhere
    /// (a backup): `blobs` first, then `events` exactly as they were — positions, stream
    /// versions, timestamps, ids — checked to be gap-free from position 0, contiguous per
    /// stream, never earlier in time, and to reference only blobs present. No writer runs
    /// meanwhile; one flush and `fdatasync` at the end. Returns the number of events; open
    /// the result with [`SledStore::open`].
    pub fn restore_log(
        path: impl AsRef<std::path::Path>,
        options: StoreOptions,
        blobs: impl IntoIterator<Item = Result<Vec<u8>, StoreError>>,
        events: impl IntoIterator<Item = Result<RecordedEvent, StoreError>>,
    ) -> Result<u64, StoreError> {
        let (db, blob_area, log_file) = open_db(path.as_ref(), &options)?;
        if db.scan_prefix([EVENT]).next().is_some() {
            return Err(StoreError::Invalid(format!(
                "{} already holds events: restore into an empty directory",
                path.as_ref().display()
            )));
        }
        for b in blobs {
            blob_area.put(&b?)?;
        }
        let mut order = super::CopyOrder::default();
        let mut batch = Vec::new();
        for e in events {
            let e = e?;
            order.accept(&e, |d| blob_area.has(d))?;
            batch.push(e);
            if batch.len() == 1024 {
                write_records(&db, &batch, options.pack_events, Atomicity::Batch)?;
                batch.clear();
            }
        }
        write_records(&db, &batch, options.pack_events, Atomicity::Batch)?;
        db.flush().map_err(backend)?;
        log_file
            .sync_data()
            .map_err(|e| StoreError::Backend(format!("fdatasync of the log: {e}")))?;
        Ok(order.next())
    }

    /// How many events this open applied from the journal, past what sled had recovered
    /// (after a crash; 0 after a clean close).
    pub fn journal_applied(&self) -> u64 {
        self.journal_applied
    }

    /// Checkpoints (flushes of sled when the journal was full) since this open.
    pub fn checkpoints(&self) -> u64 {
        self.shared.checkpoints.load(Ordering::Relaxed)
    }

    /// Bytes the store occupies on disk: sled's files, the large blobs beside them and the
    /// journal.
    pub fn size_on_disk(&self) -> Result<u64, StoreError> {
        let journal = match &self.shared.journal {
            Some((j, _)) => lock(j).capacity(),
            None => 0,
        };
        Ok(self.shared.db.size_on_disk().map_err(backend)?
            + self.shared.blobs.files.bytes()?
            + journal)
    }

    /// Overwrites the stored record at `position` with `bytes`, bypassing every check: only for
    /// tests that prove corruption is detected.
    #[cfg(test)]
    pub(crate) fn overwrite_record_for_test(&self, position: u64, bytes: &[u8]) {
        self.shared.db.insert(event_key(position), bytes).unwrap();
        self.shared.db.flush().unwrap();
    }
}

#[cfg(test)]
impl SledStore {
    /// Replaces the pack of `stream` that starts at `first` with `f` of it, bypassing every
    /// check: only for tests that prove a bad pack is detected.
    pub(crate) fn overwrite_pack_for_test(
        &self,
        stream: &str,
        first: u64,
        f: impl FnOnce(Vec<u8>) -> Vec<u8>,
    ) {
        let pack = self.pack_for_test(stream, first).expect("the pack exists");
        self.shared
            .db
            .insert(pack_key(stream, first), f(pack))
            .unwrap();
        self.shared.db.flush().unwrap();
    }

    /// The pack of `stream` that starts at `first`, if there is one.
    pub(crate) fn pack_for_test(&self, stream: &str, first: u64) -> Option<Vec<u8>> {
        let key = pack_key(stream, first);
        self.shared.db.get(key).unwrap().map(|p| p.to_vec())
    }
}

impl Drop for SledStore {
    fn drop(&mut self) {
        // Closing: a checkpoint leaves the next open nothing to apply again. No append is
        // under way: each holds the store.
        let shared = &self.shared;
        if let (Some((journal, _)), Ok(())) = (&shared.journal, shared.check_writable()) {
            if let Err(e) = shared.checkpoint(&mut lock(journal)) {
                tracing::warn!(error = %e, "the closing checkpoint failed; the next open applies the journal");
            }
        }
    }
}

impl SledStore {
    /// The version of `stream`'s last durable event; a stream with none is not found.
    fn durable_last_version(&self, stream: &str) -> Result<u64, StoreError> {
        append::check_stream(stream)?;
        let durable = self.shared.durable.load(Ordering::Acquire);
        self.shared
            .last_stream_version(stream, durable)?
            .ok_or_else(|| StoreError::StreamNotFound(stream.to_string()))
    }
}

impl EventStore for SledStore {
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        let shared = &self.shared;
        shared
            .commit
            .append(stream, expected, events, |group, leading| {
                shared.lead(group, leading)
            })
    }

    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        let last = self.durable_last_version(stream)?;
        let (lo, hi) = match direction {
            Direction::Forward if from > last || max == 0 => return Ok(Vec::new()),
            Direction::Forward => (from, last.min(from.saturating_add(max as u64 - 1))),
            Direction::Backward if max == 0 => return Ok(Vec::new()),
            Direction::Backward => {
                let hi = from.min(last);
                (hi.saturating_sub(max as u64 - 1), hi)
            }
        };
        let mut out: Vec<RecordedEvent> =
            Vec::with_capacity((hi - lo + 1).min(PREALLOCATE_MAX) as usize);
        self.shared
            .read_range(stream, lo, hi, &mut |position, record| {
                let e = decode_record(position, record)?;
                check_member(
                    stream,
                    lo + out.len() as u64,
                    &e.stream,
                    e.version,
                    position,
                )?;
                out.push(e);
                Ok(ControlFlow::Continue(()))
            })?;
        if direction == Direction::Backward {
            out.reverse();
        }
        Ok(out)
    }

    fn visit_stream(
        &self,
        stream: &str,
        from: u64,
        to: u64,
        visit: &mut dyn FnMut(&EventView<'_>) -> ControlFlow<()>,
    ) -> Result<(), StoreError> {
        let last = self.durable_last_version(stream)?;
        if from >= to || from > last {
            return Ok(());
        }
        let (mut record, mut blob_refs) = (StoredEvent::default(), Vec::new());
        let mut version = from;
        self.shared
            .read_range(stream, from, last.min(to - 1), &mut |position, bytes| {
                decode_record_into(position, bytes, &mut record, &mut blob_refs)?;
                check_member(stream, version, &record.stream, record.version, position)?;
                version += 1;
                Ok(visit(&EventView {
                    position: record.position,
                    stream: &record.stream,
                    version: record.version,
                    recorded_at_us: record.recorded_at_us,
                    id: &record.id,
                    event_type: &record.event_type,
                    schema_version: record.schema_version,
                    actor: &record.actor,
                    correlation_id: &record.correlation_id,
                    payload: &record.payload,
                    blob_refs: &blob_refs,
                }))
            })
    }

    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError> {
        let durable = self.shared.durable.load(Ordering::Acquire);
        let end = durable.min(from.saturating_add(max as u64));
        if from >= end {
            return Ok(Vec::new());
        }
        let mut out = Vec::with_capacity((end - from) as usize);
        // The sink never breaks, so the scan covers the whole range.
        let _ = self
            .shared
            .scan_events(from, end - 1, &mut |position, record| {
                out.push(decode_record(position, record)?);
                Ok(ControlFlow::Continue(()))
            })?;
        Ok(out)
    }

    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        append::check_stream(stream)?;
        self.shared
            .last_stream_version(stream, self.shared.durable.load(Ordering::Acquire))
    }

    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError> {
        // One seek per stream, not a scan of every index entry: after a stream's keys
        // (`S` name NUL version) come the next stream's, at or after `S` name 0x01, as names
        // hold no NUL. A million-event log of 100 streams is 100 seeks.
        let durable = self.shared.durable.load(Ordering::Acquire);
        let mut out: Vec<(String, u64)> = Vec::new();
        let mut from = vec![STREAM];
        while let Some(entry) = self.shared.db.range(from.as_slice()..).next() {
            let (k, _) = entry.map_err(backend)?;
            if k.first() != Some(&STREAM) {
                break;
            }
            let name = k
                .len()
                .checked_sub(9)
                .filter(|end| *end >= 1 && k[*end] == 0)
                .and_then(|end| std::str::from_utf8(&k[1..end]).ok())
                .ok_or_else(|| StoreError::Corrupt {
                    location: "stream index".into(),
                    reason: "a key is not a UTF-8 stream name, NUL and version".into(),
                })?;
            if let Some(version) = self.shared.last_stream_version(name, durable)? {
                out.push((name.to_string(), version));
            }
            from = stream_prefix(name);
            *from.last_mut().expect("a prefix ends in NUL") = 1;
        }
        Ok(out)
    }

    fn head(&self) -> u64 {
        self.shared.durable.load(Ordering::Acquire)
    }

    fn watch_head(&self) -> watch::Receiver<u64> {
        self.shared.head.subscribe()
    }
}

impl BlobStore for SledStore {
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        super::check_blob_size(&self.shared.limits, bytes.len())?;
        // Not durable here: the first append that references it makes it durable.
        self.shared.put_blob(bytes)
    }

    fn get_blob(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        self.shared.blobs.get(digest)
    }

    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        self.shared.blobs.has(digest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Direction, EventStore, ExpectedVersion, NewEvent};

    /// A closed store of a few events.
    fn small_store() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let store = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
        for i in 0..20 {
            let e = NewEvent {
                id: format!("e{i}"),
                event_type: "X".into(),
                schema_version: 1,
                actor: "teacher:a".into(),
                correlation_id: String::new(),
                payload: vec![i as u8; 100],
                blob_refs: vec![],
            };
            store.append("t", ExpectedVersion::Any, vec![e]).unwrap();
        }
        drop(store);
        // Reopened (it waits for sled's lock) and closed: the files are at rest.
        drop(SledStore::open(dir.path(), StoreOptions::default()).unwrap());
        dir
    }

    fn rollout(id: &str) -> NewEvent {
        NewEvent {
            id: id.into(),
            event_type: "X".into(),
            schema_version: 1,
            actor: "robot:a".into(),
            correlation_id: String::new(),
            payload: vec![1; 10],
            blob_refs: vec![],
        }
    }

    #[test]
    fn events_sled_kept_past_the_journal_are_removed_on_open_with_their_index_and_packs() {
        let dir = tempfile::tempdir().unwrap();
        let options = StoreOptions {
            pack_events: 4,
            ..StoreOptions::default()
        };
        let store = SledStore::open(dir.path(), options).unwrap();
        let first: Vec<NewEvent> = (0..3).map(|i| rollout(&format!("a{i}"))).collect();
        store.append("t", ExpectedVersion::NoStream, first).unwrap();
        // What a crash can leave: the first two events of an append of three (the second
        // completing a pack) in sled, and no record of them in the journal.
        let torn: Vec<RecordedEvent> = (0..2)
            .map(|i| RecordedEvent {
                position: 3 + i,
                stream: "t".into(),
                version: 3 + i,
                recorded_at_us: 1,
                event: rollout(&format!("torn{i}")),
            })
            .collect();
        let db = store.shared.db.clone();
        drop(store);
        write_records(&db, &torn, 4, Atomicity::InOrder).unwrap();
        assert!(db.get(pack_key("t", 0)).unwrap().is_some());
        db.flush().unwrap();
        drop(db);

        let store = SledStore::open(dir.path(), options).unwrap();
        assert_eq!(store.head(), 3);
        assert_eq!(store.stream_version("t").unwrap(), Some(2));
        assert!(store.pack_for_test("t", 0).is_none());
        // The torn ids are free again: appended, they land as new events.
        let again = vec![rollout("torn0"), rollout("torn1"), rollout("b")];
        let r = store.append("t", ExpectedVersion::Exact(2), again).unwrap();
        assert_eq!((r.first_position, r.last_version, r.count), (3, 5, 3));
        assert!(store.pack_for_test("t", 0).is_some());
        let events = store.read_stream("t", 0, Direction::Forward, 10).unwrap();
        let ids: Vec<&str> = events.iter().map(|e| e.event.id.as_str()).collect();
        assert_eq!(ids, ["a0", "a1", "a2", "torn0", "torn1", "b"]);
        assert!(crate::verify(&store, &store, &|_| Ok(())).ok());
    }

    /// A copy of the store in `src` with one byte of `file` XORed with `mask`.
    fn flipped(src: &std::path::Path, file: &str, offset: usize, mask: u8) -> tempfile::TempDir {
        let copy = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(src).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_file() {
                std::fs::copy(entry.path(), copy.path().join(entry.file_name())).unwrap();
            }
        }
        let path = copy.path().join(file);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[offset] ^= mask;
        std::fs::write(&path, bytes).unwrap();
        copy
    }

    #[test]
    fn a_flipped_byte_in_sleds_files_is_corruption_naming_the_file_and_what_to_do() {
        let store = small_store();
        // In the log's first message; in the config's text (not UTF-8 any more: sled
        // says "created using a sled version earlier than 0.29"); in a config value.
        for (file, offset, mask) in [("db", 40, 0xff), ("conf", 3, 0xff), ("conf", 15, 0x5a)] {
            let copy = flipped(store.path(), file, offset, mask);
            match SledStore::open(copy.path(), StoreOptions::default()) {
                Err(e @ StoreError::Corrupt { .. }) => {
                    let msg = e.to_string();
                    let at = copy.path().display().to_string();
                    assert!(msg.contains(&at), "{file}@{offset}: {msg}");
                    assert!(msg.contains("restore"), "{file}@{offset}: {msg}");
                }
                Err(e) => panic!("{file}@{offset}: not reported as corruption: {e}"),
                Ok(_) => panic!("{file}@{offset}: opened"),
            }
        }
    }

    #[test]
    fn a_panic_inside_sled_is_caught_quietly_and_the_previous_hook_restored() {
        use std::sync::atomic::AtomicUsize;
        static SEEN: AtomicUsize = AtomicUsize::new(0);
        // Hooks are swapped under the lock catch_quietly takes, as other tests open stores.
        let swap = HOOK_SWAP.lock().unwrap();
        let original = Arc::new(std::panic::take_hook());
        let forward = original.clone();
        std::panic::set_hook(Box::new(move |info| {
            if info.payload().downcast_ref::<&str>() == Some(&"counted") {
                SEEN.fetch_add(1, Ordering::SeqCst);
            } else {
                forward(info);
            }
        }));
        drop(swap);
        let caught = catch_quietly(|| -> u32 { panic!("counted") });
        assert_eq!(caught, Err("counted".to_string()));
        assert_eq!(SEEN.load(Ordering::SeqCst), 0, "the panic was not reported");
        assert_eq!(catch_quietly(|| 7), Ok(7));
        // Our hook is back: a panic outside reaches it.
        assert!(std::panic::catch_unwind(|| panic!("counted")).is_err());
        assert_eq!(
            SEEN.load(Ordering::SeqCst),
            1,
            "the previous hook is in place"
        );
        let _swap = HOOK_SWAP.lock().unwrap();
        drop(std::panic::take_hook());
        let original = Arc::try_unwrap(original).unwrap_or_else(|_| unreachable!());
        std::panic::set_hook(original);
    }
}
