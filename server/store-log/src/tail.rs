//! The end of the log, where frames are written: the last segment, its pre-written zeros,
//! and the frames placed but not yet written to the file.
//!
//! Why pre-written zeros: an `fdatasync` after a write that grows a file must also commit the
//! file's new size, which costs about twice an overwrite's (`bench store`'s disk probes). So the
//! file is grown ahead of its frames, [`PREWRITE`] at a time, and a durable append overwrites
//! zeros: one overwrite and one `fdatasync`, the disk's own rate.

use std::fs::File;
use std::os::unix::fs::FileExt as _;
use std::path::PathBuf;
use std::sync::{Arc, RwLock};

use memmap2::Mmap;
use seeswitch_store::StoreError;

use super::index::{loc, Loc};
use super::segment;

/// How far ahead of its frames the last segment's file is grown with zeros.
pub const PREWRITE: u64 = 1 << 20;

/// The mappings of every segment, by number: what readers read.
pub type Maps = RwLock<Vec<Arc<Mmap>>>;

/// The last segment and what is written to it.
pub struct Tail {
    dir: PathBuf,
    /// Most bytes a new segment is given (one holding a larger frame is as large as it).
    segment_bytes: u64,
    number: u32,
    file: Arc<File>,
    /// Offset past the last frame placed.
    end: u64,
    /// Offset up to which placed frames are in the file.
    written: u64,
    /// The file's length: zeros from `end` (once written) to here.
    grown: u64,
    /// This segment's capacity.
    capacity: u64,
    /// Frames placed at `written..end`, not yet in the file.
    pending: Vec<u8>,
}

impl Tail {
    /// The tail at `end` of segment `number`, whose file is `grown` long and mapped for
    /// `capacity` bytes.
    pub fn new(
        dir: PathBuf,
        segment_bytes: u64,
        number: u32,
        file: File,
        end: u64,
        grown: u64,
        capacity: u64,
    ) -> Self {
        Tail {
            dir,
            segment_bytes,
            number,
            file: Arc::new(file),
            end,
            written: end,
            grown,
            capacity,
            pending: Vec::new(),
        }
    }

    /// Places `frame` (one record, or the records of one append), the next of the log whose
    /// next event position is `next_position`: in this segment, or in a new one when it does
    /// not fit. Returns where it goes; it reaches the file at the next
    /// [`write`](Self::write).
    pub fn place(
        &mut self,
        frame: &[u8],
        next_position: u64,
        maps: &Maps,
    ) -> Result<Loc, StoreError> {
        let len = frame.len() as u64;
        if self.end + len > self.capacity {
            self.roll(next_position, len, maps)?;
        }
        let at = loc(self.number, self.end);
        self.pending.extend_from_slice(frame);
        self.end += len;
        Ok(at)
    }

    /// The placed bytes at `at`, `len` long, if they are not in the file yet.
    pub fn pending(&self, at: Loc, len: usize) -> Option<&[u8]> {
        let (number, offset) = super::index::split(at);
        let offset = offset as u64;
        if number != self.number as usize || offset < self.written {
            return None;
        }
        let start = (offset - self.written) as usize;
        self.pending.get(start..start.checked_add(len)?)
    }

    /// Writes the placed frames to the file (not `fdatasync`ed: see [`file`](Self::file)),
    /// growing it ahead with zeros when they reach past what was grown.
    pub fn write(&mut self) -> Result<(), StoreError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let path = self.path();
        self.file
            .write_all_at(&self.pending, self.written)
            .map_err(segment::io(&path))?;
        self.written = self.end;
        self.pending.clear();
        if self.end > self.grown {
            let to = (self.end + PREWRITE).min(self.capacity).max(self.end);
            write_zeros(&self.file, self.end, to).map_err(segment::io(&path))?;
            self.grown = to;
        }
        Ok(())
    }

    /// The file the last frames were written to: `fdatasync` it to make them durable (every
    /// earlier segment already is).
    pub fn file(&self) -> Arc<File> {
        self.file.clone()
    }

    fn path(&self) -> PathBuf {
        self.dir.join(segment::file_name(self.number))
    }

    /// Ends this segment (its frames written, the file cut to its end and `fdatasync`ed) and
    /// starts the next, large enough for a frame of `frame_len` bytes.
    fn roll(&mut self, next_position: u64, frame_len: u64, maps: &Maps) -> Result<(), StoreError> {
        self.write()?;
        let path = self.path();
        self.file
            .set_len(self.end)
            .and_then(|_| self.file.sync_data())
            .map_err(segment::io(&path))?;
        let number = self.number + 1;
        let capacity = self.segment_bytes.max(segment::HEADER as u64 + frame_len);
        let file = segment::create(&self.dir, number, next_position)?;
        let map = segment::map(&file, capacity, &self.dir.join(segment::file_name(number)))?;
        maps.write()
            .map_err(|_| StoreError::Backend("a reader panicked holding the segment list".into()))?
            .push(map);
        self.number = number;
        self.file = Arc::new(file);
        self.end = segment::HEADER as u64;
        self.written = self.end;
        self.grown = self.end;
        self.capacity = capacity;
        tracing::debug!(
            segment = number,
            first_position = next_position,
            "new log segment"
        );
        Ok(())
    }
}

/// Writes zeros to `file` over `from..to`.
pub fn write_zeros(file: &File, from: u64, to: u64) -> std::io::Result<()> {
    static ZEROS: [u8; 64 << 10] = [0; 64 << 10];
    let mut at = from;
    while at < to {
        let n = (to - at).min(ZEROS.len() as u64) as usize;
        file.write_all_at(&ZEROS[..n], at)?;
        at += n as u64;
    }
    Ok(())
}
