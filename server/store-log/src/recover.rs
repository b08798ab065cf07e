//! Opening the log: every segment scanned in order, every frame checked, the index rebuilt,
//! and the last segment's unfinished tail (what a crash left past its last whole append)
//! cleared to zeros.
//!
//! Architecture Invariant: an append is recovered whole or not at all: its events count only
//! once the frame marked `END` is read, and all its frames are in one segment
//! (`store/commit.rs` places them together). What a crash left after the last such frame was never
//! acknowledged (an append is acknowledged after its `fdatasync`, and the next is written only
//! then), so clearing it loses nothing a writer was told was stored.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use memmap2::Mmap;
use seeswitch_store::StoreError;

use super::index::{loc, split, Index, Loc};
use super::record::{self, Body, EventBody, Frame};
use super::segment;
use super::tail::{self, Tail};

/// The log as found on disk.
pub struct Recovered {
    /// Its index.
    pub index: Index,
    /// Every segment's mapping.
    pub maps: Vec<Arc<Mmap>>,
    /// Where the next frame goes.
    pub tail: Tail,
    /// Bytes of an unfinished tail that were cleared.
    pub cleared: u64,
}

/// An append read but not yet ended: its events' frames and ids.
#[derive(Default)]
struct Unended<'a> {
    /// (frame, id, stream ordinal, stream name where named, timestamp) of each, borrowed
    /// from the segment (an append is within one).
    events: Vec<(Loc, &'a str, u32, Option<&'a str>, i64)>,
}

/// Reads the log in `dir` (creating its first segment when it has none).
pub fn recover(dir: &Path, segment_bytes: u64) -> Result<Recovered, StoreError> {
    let paths = segment::list(dir)?;
    if paths.is_empty() {
        let file = segment::create(dir, 0, 0)?;
        let map = segment::map(&file, segment_bytes, &dir.join(segment::file_name(0)))?;
        let end = segment::HEADER as u64;
        let tail = Tail::new(dir.into(), segment_bytes, 0, file, end, end, segment_bytes);
        return Ok(Recovered {
            index: Index::default(),
            maps: vec![map],
            tail,
            cleared: 0,
        });
    }
    let mut index = Index::default();
    let mut maps = Vec::with_capacity(paths.len());
    let last = paths.len() - 1;
    for (number, path) in paths.iter().enumerate() {
        let file = open_rw(path)?;
        let len = file.metadata().map_err(segment::io(path))?.len();
        let capacity = segment_bytes.max(len);
        let map = segment::map(&file, capacity, path)?;
        let end = scan(&map[..len as usize], number as u32, &mut index, path, &maps)?;
        maps.push(map);
        if number < last {
            if end != len {
                return Err(damaged(
                    path,
                    end,
                    "a segment before the last one ends early",
                ));
            }
            continue;
        }
        let cleared = clear_tail(&file, &maps[number][..len as usize], end, path)?;
        let tail = Tail::new(
            dir.into(),
            segment_bytes,
            number as u32,
            file,
            end,
            len,
            capacity,
        );
        return Ok(Recovered {
            index,
            maps,
            tail,
            cleared,
        });
    }
    unreachable!("the loop returns at the last segment")
}

fn open_rw(path: &Path) -> Result<File, StoreError> {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(segment::io(path))
}

fn damaged(path: &Path, offset: u64, why: &str) -> StoreError {
    StoreError::Corrupt {
        location: format!("{} at byte {offset}", path.display()),
        reason: format!("{why}: restore the store from a backup, or move the file aside"),
    }
}

/// Indexes the frames of segment `number` (`bytes`, its file); returns the offset past its
/// last whole append. `maps` are the earlier segments, for reading ids back.
fn scan(
    bytes: &[u8],
    number: u32,
    index: &mut Index,
    path: &Path,
    maps: &[Arc<Mmap>],
) -> Result<u64, StoreError> {
    match segment::read_header(bytes) {
        Some((n, first)) if n == number && first == index.len() => {}
        Some((n, first)) => {
            let why = format!(
                "its header says segment {n} from position {first}, expected segment {number} \
                 from {}",
                index.len()
            );
            return Err(damaged(path, 0, &why));
        }
        // A segment made but never written to (a crash inside `segment::create`).
        None if bytes.iter().all(|b| *b == 0) => return Ok(0),
        None => return Err(damaged(path, 0, "it does not start with a segment header")),
    }
    let mut scan = Scan {
        bytes,
        number,
        maps,
        unended: Unended::default(),
    };
    let mut offset = segment::HEADER;
    let mut ended = offset;
    loop {
        let (body, len) = match record::read_frame(&bytes[offset..]) {
            Frame::Whole(body, len) => (body, len),
            Frame::Empty => break,
            Frame::Damaged(why) => match whole_append_after(bytes, offset) {
                Some(later) => {
                    let why = format!(
                        "a damaged frame ({why}) is followed by a whole append at byte \
                         {later}: the log is damaged there, not cut short by a crash"
                    );
                    return Err(damaged(path, offset as u64, &why));
                }
                None => break,
            },
        };
        scan.frame(body, offset, index)
            .map_err(|why| damaged(path, offset as u64, &why))?;
        offset += len;
        if scan.unended.events.is_empty() {
            ended = offset;
        }
    }
    Ok(ended as u64)
}

/// One segment being scanned.
struct Scan<'a> {
    bytes: &'a [u8],
    number: u32,
    maps: &'a [Arc<Mmap>],
    unended: Unended<'a>,
}

impl<'a> Scan<'a> {
    /// Takes the whole frame `body` at `offset`: a blob is indexed, an event joins its append,
    /// which is indexed at its end.
    fn frame(&mut self, body: &'a [u8], offset: usize, index: &mut Index) -> Result<(), String> {
        let at = loc(self.number, offset as u64);
        match record::decode(body).map_err(|why| format!("a frame that is no record: {why}"))? {
            Body::Blob(digest, _) if self.unended.events.is_empty() => index.push_blob(digest, at),
            Body::Blob(..) => return Err("a blob inside an append".into()),
            Body::Event(event) => {
                self.unended.check(&event, index)?;
                self.unended.events.push((
                    at,
                    event.id,
                    event.stream,
                    event.name,
                    event.recorded_at_us,
                ));
                if event.end {
                    let id_at = |at: Loc| {
                        let (n, offset) = split(at);
                        let segment = match n == self.number as usize {
                            true => self.bytes,
                            false => &self.maps[n][..],
                        };
                        record::id_in(segment, offset)
                    };
                    self.unended.commit(index, &id_at);
                }
            }
        }
        Ok(())
    }
}

impl Unended<'_> {
    /// Whether `event` may come next: a stream named once, by the next ordinal; the next
    /// version of its stream; the same stream as the rest of its append.
    fn check(&self, event: &EventBody<'_>, index: &Index) -> Result<(), String> {
        if self.events.first().is_some_and(|e| e.2 != event.stream) {
            return Err("an append over two streams".into());
        }
        // Every event before it in its append is of its stream (checked as each came).
        let earlier = self.events.len() as u64;
        let named_here = self.events.first().is_some_and(|e| e.3.is_some());
        let known = index.stream(event.stream).map(|s| s.positions.len() as u64);
        let version = match (known, event.name, named_here) {
            (None, Some(_), false) if event.stream == index.next_ordinal() => 0,
            (None, None, true) => earlier,
            (Some(n), None, _) => n + earlier,
            _ => return Err(format!("stream ordinal {} out of order", event.stream)),
        };
        if event.version != version {
            return Err(format!(
                "version {} where {version} comes next",
                event.version
            ));
        }
        Ok(())
    }

    /// Indexes the append's events; `id_at` reads the id of a frame already indexed.
    fn commit(&mut self, index: &mut Index, id_at: &dyn Fn(Loc) -> Option<String>) {
        for (at, id, stream, name, recorded_at_us) in self.events.drain(..) {
            if let Some(name) = name {
                index.add_stream(name);
            }
            index.push_event(stream, id, at, recorded_at_us, id_at);
        }
    }
}

/// Most bytes [`whole_append_after`] checksums before it gives up.
const RESYNC_BUDGET: usize = 64 << 20;

/// The offset of the first whole frame after `damaged` that ends an append, if any: a torn
/// write leaves damage followed by zeros or by pieces of its own frames, while damage in the
/// middle of the log is followed by the log's later appends. (A write torn with its later
/// sectors on disk and an earlier one lost looks the same, and is refused too: better a
/// person decides than an acknowledged append is cleared.)
fn whole_append_after(bytes: &[u8], damaged: usize) -> Option<usize> {
    let mut budget = RESYNC_BUDGET;
    for at in damaged + 1..bytes.len().saturating_sub(record::FRAME_HEADER) {
        let len = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as usize;
        if len == 0 || len > bytes.len() - at - record::FRAME_HEADER {
            continue;
        }
        if len > budget {
            return None;
        }
        budget -= len;
        if let Frame::Whole(body, _) = record::read_frame(&bytes[at..]) {
            if matches!(record::decode(body), Ok(Body::Event(e)) if e.end) {
                return Some(at);
            }
        }
    }
    None
}

/// Clears `bytes[end..]` of the last segment's file to zeros where a crash left anything
/// there; returns how many bytes were not zero.
fn clear_tail(file: &File, bytes: &[u8], end: u64, path: &Path) -> Result<u64, StoreError> {
    let rest = &bytes[end as usize..];
    let Some(first) = rest.iter().position(|b| *b != 0) else {
        return Ok(0);
    };
    let last = rest.iter().rposition(|b| *b != 0).unwrap_or(first);
    let from = end + first as u64;
    let to = end + last as u64 + 1;
    tail::write_zeros(file, from, to)
        .and_then(|_| file.sync_data())
        .map_err(segment::io(path))?;
    tracing::warn!(
        file = %path.display(),
        bytes = to - from,
        "cleared an unfinished append left by a crash (never acknowledged)"
    );
    Ok(to - from)
}
