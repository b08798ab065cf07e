//! [`LogStore`]: the traits over the segment files, the index and the group commit.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use memmap2::Mmap;
use seeswitch_digest::Digest;
use seeswitch_store::append::{self, LogView, Plan};
use seeswitch_store::group_commit::GroupCommit;
use seeswitch_store::{
    check_blob, check_blob_size, AppendResult, BlobFiles, BlobStore, Direction, EventStore,
    EventView, ExpectedVersion, Limits, NewEvent, RecordedEvent, StoreError,
};
use tokio::sync::watch;

use super::index::{loc, split, Index, Loc};
use super::record::{self, Body, EventBody, EventPlace, Frame};
use super::recover;
use super::tail::{Maps, Tail};

/// How a [`LogStore`] is opened.
#[derive(Debug, Clone, Copy)]
pub struct LogOptions {
    /// Size limits at append.
    pub limits: Limits,
    /// Most appends that share one `fdatasync`.
    pub max_group: usize,
    /// Bytes of a segment file before the next is started.
    pub segment_bytes: u64,
    /// Blobs longer than this are files of their own (`large-blobs/`), not frames of the log.
    pub large_blob_bytes: usize,
}

impl Default for LogOptions {
    fn default() -> Self {
        LogOptions {
            limits: Limits::default(),
            max_group: 512,
            segment_bytes: 64 << 20,
            large_blob_bytes: 1 << 20,
        }
    }
}

/// The store's own append-only log: events and small blobs as checksummed frames in segment
/// files, found through an index in memory; large blobs as files beside them.
pub struct LogStore {
    dir: PathBuf,
    limits: Limits,
    large_blob_bytes: usize,
    /// Held for as long as the store is open: one process per directory.
    _lock: std::fs::File,
    tail: Mutex<Tail>,
    index: RwLock<Index>,
    maps: Maps,
    files: BlobFiles,
    /// One past the last durable position: what readers see.
    durable: AtomicU64,
    head: watch::Sender<u64>,
    commit: GroupCommit,
    /// Why writing stopped, once it has.
    failed: Mutex<Option<String>>,
    cleared: u64,
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}

fn read<T>(lock: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    lock.read().unwrap_or_else(|p| p.into_inner())
}

fn write<T>(lock: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    lock.write().unwrap_or_else(|p| p.into_inner())
}

/// The body of the frame at `at`, read from `maps` or, not yet written, from `tail`.
fn body_at<'a>(
    maps: &'a [Arc<Mmap>],
    tail: Option<&'a Tail>,
    at: Loc,
) -> Result<&'a [u8], StoreError> {
    let (number, offset) = split(at);
    let bad = |why: String| corrupt_at(at, &why);
    let header = |bytes: &[u8]| -> usize {
        u32::from_le_bytes(bytes[..4].try_into().expect("4 bytes")) as usize
    };
    let frame = match tail.and_then(|t| t.pending(at, record::FRAME_HEADER)) {
        Some(h) => {
            let len = record::FRAME_HEADER + header(h);
            tail.and_then(|t| t.pending(at, len))
        }
        None => {
            let map = maps
                .get(number)
                .ok_or_else(|| bad("no such segment".into()))?;
            let h = map
                .get(offset..offset + record::FRAME_HEADER)
                .ok_or_else(|| bad("past the segment's end".into()))?;
            let len = (record::FRAME_HEADER + header(h)).min(record::MAX_BODY);
            map.get(offset..offset + len)
        }
    }
    .ok_or_else(|| bad("a frame past the segment's end".into()))?;
    match record::read_frame(frame) {
        Frame::Whole(body, _) => Ok(body),
        Frame::Empty => Err(bad("no frame where the index has one".into())),
        Frame::Damaged(why) => Err(bad(why)),
    }
}

fn event_at<'a>(
    maps: &'a [Arc<Mmap>],
    tail: Option<&'a Tail>,
    at: Loc,
) -> Result<EventBody<'a>, StoreError> {
    match record::decode(body_at(maps, tail, at)?) {
        Ok(Body::Event(e)) => Ok(e),
        Ok(Body::Blob(..)) => Err(corrupt_at(at, "a blob where the index has an event")),
        Err(why) => Err(corrupt_at(at, &why)),
    }
}

/// Damage found in the frame at `at`.
fn corrupt_at(at: Loc, why: &str) -> StoreError {
    let (number, offset) = split(at);
    record::corrupt(format!("log segment {number} at byte {offset}"), why)
}

fn recorded(position: u64, stream: &str, e: &EventBody<'_>) -> RecordedEvent {
    RecordedEvent {
        position,
        stream: stream.to_string(),
        version: e.version,
        recorded_at_us: e.recorded_at_us,
        event: NewEvent {
            id: e.id.to_string(),
            event_type: e.event_type.to_string(),
            schema_version: e.schema_version,
            actor: e.actor.to_string(),
            correlation_id: e.correlation_id.to_string(),
            payload: e.payload.to_vec(),
            blob_refs: e.digests().collect(),
        },
    }
}

/// The log as the append rules see it while a leader writes: the index with the group's
/// frames placed so far, read from the files or the tail.
struct WriterView<'a> {
    index: &'a Index,
    maps: &'a [Arc<Mmap>],
    tail: &'a Tail,
    files: &'a BlobFiles,
}

impl WriterView<'_> {
    fn id_at(&self, at: Loc) -> Option<String> {
        event_at(self.maps, Some(self.tail), at)
            .ok()
            .map(|e| e.id.to_string())
    }
}

impl LogView for WriterView<'_> {
    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        Ok(self
            .index
            .stream_named(stream)
            .and_then(|s| (s.positions.len() as u64).checked_sub(1)))
    }
    fn position_of_id(&self, id: &str) -> Result<Option<u64>, StoreError> {
        Ok(self.index.position_of_id(id, &|at| self.id_at(at)))
    }
    fn event_at(&self, position: u64) -> Result<RecordedEvent, StoreError> {
        let at = self.index.loc(position).ok_or_else(|| {
            record::corrupt(format!("event position {position}"), "not in the index")
        })?;
        let e = event_at(self.maps, Some(self.tail), at)?;
        let name = self.index.stream(e.stream).map_or("", |s| &s.name);
        Ok(recorded(position, name, &e))
    }
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok(self.index.blob(digest).is_some() || self.files.has(digest))
    }
}

/// How long an open waits for the lock of a store closed a moment ago (its last handle may
/// still be dropping on another thread).
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Takes the lock of the store in `dir`: one process (and one open store) at a time.
fn lock_dir(dir: &Path) -> Result<std::fs::File, StoreError> {
    let io = |e: std::io::Error| StoreError::Backend(format!("{}: {e}", dir.display()));
    let file = std::fs::File::create(dir.join("LOCK")).map_err(io)?;
    let start = std::time::Instant::now();
    loop {
        match file.try_lock() {
            Ok(()) => return Ok(file),
            Err(std::fs::TryLockError::WouldBlock) if start.elapsed() < LOCK_WAIT => {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(StoreError::Backend(format!(
                    "{} is open in another process (its LOCK is held): stop that server first",
                    dir.display()
                )))
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
    }
}

impl LogStore {
    /// Opens (creating if missing) the log store in `dir`: recovers the log (see
    /// `recover.rs`), then serves it.
    pub fn open(dir: impl AsRef<Path>, options: LogOptions) -> Result<Self, StoreError> {
        let dir = dir.as_ref().to_path_buf();
        let io = |e: std::io::Error| StoreError::Backend(format!("{}: {e}", dir.display()));
        std::fs::create_dir_all(&dir).map_err(io)?;
        let lock_file = lock_dir(&dir)?;
        let files = BlobFiles::open(dir.join("large-blobs"))?;
        let found = recover::recover(&dir, options.segment_bytes)?;
        let head = found.index.len();
        tracing::info!(dir = %dir.display(), events = head, segments = found.maps.len(), "opened the log store");
        Ok(LogStore {
            limits: options.limits,
            large_blob_bytes: options.large_blob_bytes,
            _lock: lock_file,
            tail: Mutex::new(found.tail),
            index: RwLock::new(found.index),
            maps: RwLock::new(found.maps),
            files,
            durable: AtomicU64::new(head),
            head: watch::Sender::new(head),
            commit: GroupCommit::new(options.max_group),
            failed: Mutex::new(None),
            cleared: found.cleared,
            dir,
        })
    }

    /// Bytes of an unfinished append this open cleared from the log's end (after a crash;
    /// 0 after a clean close).
    pub fn cleared_on_open(&self) -> u64 {
        self.cleared
    }

    /// Bytes the store occupies on disk: its segment files (with the last one's pre-written
    /// zeros) and the large blobs.
    pub fn size_on_disk(&self) -> Result<u64, StoreError> {
        let mut total = self.files.bytes()?;
        for path in super::segment::list(&self.dir)? {
            total += std::fs::metadata(&path)
                .map_err(super::segment::io(&path))?
                .len();
        }
        Ok(total)
    }

    fn check_writable(&self) -> Result<(), StoreError> {
        match &*lock(&self.failed) {
            Some(why) => Err(StoreError::Backend(format!(
                "the store stopped writing after a failure ({why}): reopen it"
            ))),
            None => Ok(()),
        }
    }

    fn fail(&self, why: &str) {
        tracing::error!(dir = %self.dir.display(), why, "the log store stops writing");
        lock(&self.failed).get_or_insert_with(|| why.to_string());
    }

    fn maps(&self) -> Vec<Arc<Mmap>> {
        read(&self.maps).clone()
    }
}

mod commit;
mod copy;

/// A stream's name and the positions and frames of the versions a read picked.
type PickedVersions = (Arc<str>, Vec<(u64, Loc)>);

impl LogStore {
    /// `stream`'s name and the positions and frames of the versions `pick` chooses among
    /// its durable events' positions (only those are copied out of the index).
    fn pick_versions(
        &self,
        stream: &str,
        pick: impl FnOnce(&[u64]) -> Vec<&u64>,
    ) -> Result<PickedVersions, StoreError> {
        append::check_stream(stream)?;
        let durable = self.durable.load(Ordering::Acquire);
        let index = read(&self.index);
        let found = index
            .stream_named(stream)
            .filter(|s| !s.durable(durable).is_empty())
            .ok_or_else(|| StoreError::StreamNotFound(stream.to_string()))?;
        let locs = pick(found.durable(durable))
            .into_iter()
            .map(|p| (*p, index.loc(*p).expect("an indexed position")))
            .collect();
        Ok((found.name.clone(), locs))
    }
}

impl EventStore for LogStore {
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        self.append_durably(stream, expected, events)
    }

    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        let (name, locs) =
            self.pick_versions(stream, |positions| direction.pick(positions, from, max))?;
        let maps = self.maps();
        locs.iter()
            .map(|(position, at)| Ok(recorded(*position, &name, &event_at(&maps, None, *at)?)))
            .collect()
    }

    fn visit_stream(
        &self,
        stream: &str,
        from: u64,
        to: u64,
        visit: &mut dyn FnMut(&EventView<'_>) -> ControlFlow<()>,
    ) -> Result<(), StoreError> {
        let count = usize::try_from(to.saturating_sub(from)).unwrap_or(usize::MAX);
        let (name, locs) = self.pick_versions(stream, |positions| {
            Direction::Forward.pick(positions, from, count)
        })?;
        let maps = self.maps();
        let mut digests = Vec::new();
        for (position, at) in &locs {
            let e = event_at(&maps, None, *at)?;
            digests.clear();
            digests.extend(e.digests());
            let view = EventView {
                position: *position,
                stream: &name,
                version: e.version,
                recorded_at_us: e.recorded_at_us,
                id: e.id,
                event_type: e.event_type,
                schema_version: e.schema_version,
                actor: e.actor,
                correlation_id: e.correlation_id,
                payload: e.payload,
                blob_refs: &digests,
            };
            if visit(&view).is_break() {
                break;
            }
        }
        Ok(())
    }

    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError> {
        let durable = self.durable.load(Ordering::Acquire);
        let end = from.saturating_add(max as u64).min(durable);
        let index = read(&self.index);
        let maps = self.maps();
        (from..end.max(from))
            .map(|position| {
                let at = index.loc(position).expect("a durable position is indexed");
                let e = event_at(&maps, None, at)?;
                let name = index.stream(e.stream).map_or("", |s| &s.name);
                Ok(recorded(position, name, &e))
            })
            .collect()
    }

    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        let durable = self.durable.load(Ordering::Acquire);
        let index = read(&self.index);
        Ok(index
            .stream_named(stream)
            .and_then(|s| (s.durable(durable).len() as u64).checked_sub(1)))
    }

    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError> {
        let durable = self.durable.load(Ordering::Acquire);
        let index = read(&self.index);
        let mut all: Vec<(String, u64)> = index
            .streams()
            .iter()
            .filter_map(|s| {
                let n = s.durable(durable).len() as u64;
                n.checked_sub(1).map(|v| (s.name.to_string(), v))
            })
            .collect();
        all.sort_unstable();
        Ok(all)
    }

    fn head(&self) -> u64 {
        self.durable.load(Ordering::Acquire)
    }

    fn watch_head(&self) -> watch::Receiver<u64> {
        self.head.subscribe()
    }
}

impl BlobStore for LogStore {
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        check_blob_size(&self.limits, bytes.len())?;
        let digest = Digest::of(bytes);
        if bytes.len() > self.large_blob_bytes {
            self.files.put(&digest, bytes)?;
            return Ok(digest);
        }
        self.check_writable()?;
        let mut tail = lock(&self.tail);
        let next_position = {
            let index = read(&self.index);
            if index.blob(&digest).is_some() {
                return Ok(digest);
            }
            index.len()
        };
        let mut frame = Vec::with_capacity(record::blob_frame_len(bytes.len()));
        record::encode_blob(&mut frame, &digest, bytes);
        let placed = tail
            .place(&frame, next_position, &self.maps)
            .and_then(|at| tail.write().map(|()| at));
        match placed {
            Ok(at) => write(&self.index).push_blob(digest, at),
            Err(e) => {
                self.fail(&e.to_string());
                return Err(e);
            }
        }
        Ok(digest)
    }

    fn get_blob(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(at) = read(&self.index).blob(digest) else {
            return self.files.get(digest);
        };
        let maps = self.maps();
        match record::decode(body_at(&maps, None, at)?) {
            Ok(Body::Blob(stored, bytes)) if stored == *digest => {
                check_blob(digest, bytes.to_vec()).map(Some)
            }
            Ok(_) => Err(corrupt_at(
                at,
                "another record where the index has this blob",
            )),
            Err(why) => Err(corrupt_at(at, &why)),
        }
    }

    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok(read(&self.index).blob(digest).is_some() || self.files.has(digest))
    }
}

impl Drop for LogStore {
    /// Small blobs put since the last append are made durable too.
    fn drop(&mut self) {
        let file = lock(&self.tail).file();
        if let Err(e) = file.sync_data() {
            tracing::warn!(dir = %self.dir.display(), "fdatasync of the log on close: {e}");
        }
    }
}
