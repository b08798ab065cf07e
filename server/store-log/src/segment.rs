//! Segment files: the log is `<dir>/00000000.log`, `00000001.log`, … in order, each starting
//! with a header and holding whole frames (`record.rs`), mapped into memory for reading.
//!
//! ```text
//! header = "SSWLOG01" | segment number: u64 LE | position of its first event: u64 LE
//! ```
//!
//! Architecture Invariant: every segment but the last is durable and exactly as long as its
//! frames (it was `fdatasync`ed and cut to its end when the next was made), so damage in one
//! is corruption, never a crash's unfinished tail. Only the last segment has one: past its
//! last whole append, bytes an interrupted write left, then pre-written zeros.
//!
//! Architecture Invariant: a mapped byte is read only once written and never written again
//! (frames are appended into zeros; recovery clears an unfinished tail before anything is
//! mapped for readers), so the bytes a reader borrows from a mapping never change.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use memmap2::Mmap;
use seeswitch_store::StoreError;

/// Bytes of a segment's header.
pub const HEADER: usize = 24;
const MAGIC: &[u8; 8] = b"SSWLOG01";

/// The file name of segment `number`.
pub fn file_name(number: u32) -> String {
    format!("{number:08}.log")
}

/// The header of segment `number` whose first event is at `first_position`.
pub fn header(number: u32, first_position: u64) -> [u8; HEADER] {
    let mut h = [0u8; HEADER];
    h[..8].copy_from_slice(MAGIC);
    h[8..16].copy_from_slice(&u64::from(number).to_le_bytes());
    h[16..].copy_from_slice(&first_position.to_le_bytes());
    h
}

/// The segment number and first position a header names, if `bytes` starts with one.
pub fn read_header(bytes: &[u8]) -> Option<(u32, u64)> {
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return None;
    }
    let number = u64::from_le_bytes(bytes[8..16].try_into().ok()?);
    let first = u64::from_le_bytes(bytes[16..24].try_into().ok()?);
    Some((u32::try_from(number).ok()?, first))
}

/// The segments in `dir`, by number; they must be numbered 0, 1, 2, … without a gap.
pub fn list(dir: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let mut numbers = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let name = entry.map_err(io(dir))?.file_name();
        let name = name.to_string_lossy();
        if let Some(n) = name
            .strip_suffix(".log")
            .and_then(|s| s.parse::<u32>().ok())
        {
            numbers.push(n);
        }
    }
    numbers.sort_unstable();
    for (i, n) in numbers.iter().enumerate() {
        if *n as usize != i {
            return Err(StoreError::Corrupt {
                location: dir.join(file_name(i as u32)).display().to_string(),
                reason: format!(
                    "segment {i} is missing (segment {n} is there): the log has a hole; \
                     restore the store from a backup"
                ),
            });
        }
    }
    Ok(numbers
        .into_iter()
        .map(|n| dir.join(file_name(n)))
        .collect())
}

/// Maps `len` bytes of `file` for reading (`len` may run past the file's end, which grows
/// into it; see the module invariants for what is read).
pub fn map(file: &File, len: u64, path: &Path) -> Result<Arc<Mmap>, StoreError> {
    let len = usize::try_from(len).map_err(|_| StoreError::Backend("segment too large".into()))?;
    // SAFETY: the store holds the directory's lock, so no other process writes its files,
    // and this process reads only bytes it will not write again (module invariants).
    let map = unsafe { memmap2::MmapOptions::new().len(len).map(file) }.map_err(io(path))?;
    Ok(Arc::new(map))
}

/// Creates segment `number` in `dir` starting at `first_position`: its header written, the
/// file and the directory entry `fdatasync`ed.
pub fn create(dir: &Path, number: u32, first_position: u64) -> Result<File, StoreError> {
    use std::os::unix::fs::FileExt as _;
    let path = dir.join(file_name(number));
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(&path)
        .map_err(io(&path))?;
    file.write_all_at(&header(number, first_position), 0)
        .and_then(|_| file.sync_all())
        .and_then(|_| File::open(dir).and_then(|d| d.sync_all()))
        .map_err(io(&path))?;
    Ok(file)
}

/// An I/O failure on `path` as the store reports it.
pub fn io(path: &Path) -> impl Fn(std::io::Error) -> StoreError + '_ {
    move |e| StoreError::Backend(format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_round_trip_and_a_hole_in_the_numbers_is_named() {
        assert_eq!(read_header(&header(7, 1234)), Some((7, 1234)));
        assert_eq!(read_header(&[0u8; HEADER]), None);
        let dir = tempfile::tempdir().unwrap();
        create(dir.path(), 0, 0).unwrap();
        create(dir.path(), 2, 10).unwrap();
        let err = list(dir.path()).unwrap_err().to_string();
        assert!(err.contains("segment 1 is missing"), "{err}");
    }
}
