//! The journal: what makes an append durable without flushing sled.
//!
//! sled 0.34's flush costs a durable append about three times the disk's own rate
//! (`docs/performance.md`: two appended writes, each waited for by `sync_file_range`, then
//! the `fdatasync`). So the sled store flushes sled only at checkpoints, and makes each
//! group of appends durable in this file instead, with one overwrite and one `fdatasync`.
//!
//! The file has a fixed size ([`crate::StoreOptions::journal_bytes`]) and is written in full
//! when created, so every later write overwrites allocated, written blocks and its
//! `fdatasync` commits no size or extent change through the file system's own journal:
//! `bench store`'s anchor rate. It starts with a header naming its **epoch**; records follow,
//! each naming the epoch too, with a checksum over its kind, epoch, length and body:
//!
//! | bytes | what |
//! | --- | --- |
//! | 0..32 | `SSWJRNL1`, epoch (u64 LE), base (u64 LE), zeros, crc32 of the first 24 bytes (LE) |
//! | then, per record | `SSWJ`, kind, 3 zeros, epoch (u64 LE), body length (u32 LE), crc32 (LE), body |
//!
//! A **checkpoint** flushes sled (which makes everything applied to it durable there) and
//! restarts the journal under the next epoch, so a record of an earlier epoch left further
//! on in the file is never read as one of this epoch. The header's **base** is the log
//! position below which every event was applied to sled before that flush: the events of
//! this epoch's records start there (or below, where a record was applied before it).
//!
//! Invariant: a record is written only after what it holds is applied to sled, and a
//! checkpoint holds the journal's lock while it flushes sled: when a checkpoint flushes, every
//! record of the ending epoch is already in sled.
//!
//! Invariant: the journal's **valid records** — from the first, this epoch's, checksums good,
//! up to the first that is not — hold everything acknowledged since the last checkpoint: an
//! append is acknowledged after an `fdatasync` that covers its record and every byte written
//! before it.

use std::fs::File;
use std::os::unix::fs::FileExt as _;
use std::path::{Path, PathBuf};

use super::StoreError;

const HEADER_MAGIC: &[u8; 8] = b"SSWJRNL1";
const RECORD_MAGIC: &[u8; 4] = b"SSWJ";
/// Bytes of the file's header; records start after it.
pub(super) const HEADER_BYTES: u64 = 32;
/// Bytes of a record's header.
const RECORD_HEADER_BYTES: usize = 24;
/// Zeros written at a time when a journal is created.
const FILL_CHUNK: usize = 1 << 20;

/// What a record holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// A group of recorded events: (position u64 BE, length u32 LE, stored record) each.
    Events = 1,
    /// A small blob's bytes (its digest is recomputed).
    Blob = 2,
}

impl Kind {
    fn of(byte: u8) -> Option<Self> {
        match byte {
            1 => Some(Kind::Events),
            2 => Some(Kind::Blob),
            _ => None,
        }
    }
}

/// A valid record read back: what it holds, and its body.
pub(super) type Record = (Kind, Vec<u8>);

/// The journal file of one store, positioned after its last valid record.
#[derive(Debug)]
pub(super) struct Journal {
    path: PathBuf,
    file: File,
    capacity: u64,
    epoch: u64,
    base: u64,
    offset: u64,
    /// Set when the file on disk is of another size than asked for: the next restart writes
    /// it anew.
    rewrite: bool,
}

fn io<'a>(path: &'a Path, what: &'a str) -> impl Fn(std::io::Error) -> StoreError + 'a {
    move |e| StoreError::Backend(format!("{what} the journal {}: {e}", path.display()))
}

fn header(epoch: u64, base: u64) -> [u8; HEADER_BYTES as usize] {
    let mut h = [0u8; HEADER_BYTES as usize];
    h[..8].copy_from_slice(HEADER_MAGIC);
    h[8..16].copy_from_slice(&epoch.to_le_bytes());
    h[16..24].copy_from_slice(&base.to_le_bytes());
    let crc = crc32fast::hash(&h[..24]);
    h[28..].copy_from_slice(&crc.to_le_bytes());
    h
}

/// The epoch and base a header names, if it is one.
fn read_header(bytes: &[u8]) -> Option<(u64, u64)> {
    let h = bytes.get(..HEADER_BYTES as usize)?;
    let crc = u32::from_le_bytes(h[28..].try_into().expect("4 bytes"));
    let word = |at: usize| u64::from_le_bytes(h[at..at + 8].try_into().expect("8 bytes"));
    (h[..8] == HEADER_MAGIC[..] && crc32fast::hash(&h[..24]) == crc).then(|| (word(8), word(16)))
}

fn record_crc(kind: u8, epoch: u64, body: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&[kind]);
    h.update(&epoch.to_le_bytes());
    h.update(&(body.len() as u32).to_le_bytes());
    h.update(body);
    h.finalize()
}

/// The valid records of `epoch` in `bytes` (a whole journal file), and where the next
/// record would start.
fn valid_records(bytes: &[u8], epoch: u64) -> (Vec<(Kind, &[u8])>, u64) {
    let mut records = Vec::new();
    let mut at = HEADER_BYTES as usize;
    while let Some(head) = bytes.get(at..at + RECORD_HEADER_BYTES) {
        let kind = Kind::of(head[4]);
        let rec_epoch = u64::from_le_bytes(head[8..16].try_into().expect("8 bytes"));
        let len = u32::from_le_bytes(head[16..20].try_into().expect("4 bytes")) as usize;
        let crc = u32::from_le_bytes(head[20..24].try_into().expect("4 bytes"));
        let start = at + RECORD_HEADER_BYTES;
        let (Some(kind), true, Some(body)) = (
            kind,
            head[..4] == RECORD_MAGIC[..] && rec_epoch == epoch,
            bytes.get(start..start.saturating_add(len)),
        ) else {
            break;
        };
        if record_crc(head[4], epoch, body) != crc {
            break;
        }
        records.push((kind, body));
        at = start + len;
    }
    (records, at as u64)
}

impl Journal {
    /// Opens the journal at `path` (creating it, `capacity` bytes, based at `base`, if
    /// missing), with its valid records in order. The journal is positioned after them, in
    /// their epoch: [`Journal::restart`] it once what they hold is durable elsewhere.
    pub(super) fn open(
        path: &Path,
        capacity: u64,
        base: u64,
    ) -> Result<(Self, Vec<Record>), StoreError> {
        let capacity = capacity.max(HEADER_BYTES + RECORD_HEADER_BYTES as u64);
        if !path.exists() {
            let file = create(path, capacity, 1, base)?;
            let journal = Journal {
                path: path.to_path_buf(),
                file,
                capacity,
                epoch: 1,
                base,
                offset: HEADER_BYTES,
                rewrite: false,
            };
            return Ok((journal, Vec::new()));
        }
        let bytes = std::fs::read(path).map_err(io(path, "cannot read"))?;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io(path, "cannot open"))?;
        let (epoch, base) = read_header(&bytes).ok_or_else(|| StoreError::Corrupt {
            location: path.display().to_string(),
            reason: "the journal's header is damaged, so the appends acknowledged since the \
                     last checkpoint cannot be read: restore the store from a backup, or move \
                     the journal aside to open the store without them"
                .into(),
        })?;
        let (records, offset) = valid_records(&bytes, epoch);
        let records = records
            .into_iter()
            .map(|(kind, body)| (kind, body.to_vec()))
            .collect();
        let journal = Journal {
            path: path.to_path_buf(),
            file,
            capacity,
            epoch,
            base,
            offset,
            rewrite: bytes.len() as u64 != capacity,
        };
        Ok((journal, records))
    }

    /// Writes a record (not yet durable: see [`Journal::sync_handle`]); `false` when it does
    /// not fit in what is left, and nothing was written.
    pub(super) fn append(&mut self, kind: Kind, body: &[u8]) -> Result<bool, StoreError> {
        let end = self.offset + (RECORD_HEADER_BYTES + body.len()) as u64;
        if end > self.capacity || self.rewrite || body.len() > u32::MAX as usize {
            return Ok(false);
        }
        let mut record = Vec::with_capacity(RECORD_HEADER_BYTES + body.len());
        record.extend_from_slice(RECORD_MAGIC);
        record.extend_from_slice(&[kind as u8, 0, 0, 0]);
        record.extend_from_slice(&self.epoch.to_le_bytes());
        record.extend_from_slice(&(body.len() as u32).to_le_bytes());
        record.extend_from_slice(&record_crc(kind as u8, self.epoch, body).to_le_bytes());
        record.extend_from_slice(body);
        self.file
            .write_all_at(&record, self.offset)
            .map_err(io(&self.path, "cannot write to"))?;
        self.offset = end;
        Ok(true)
    }

    /// A second handle on the file, to `fdatasync` it without holding the journal.
    pub(super) fn sync_handle(&self) -> Result<File, StoreError> {
        self.file
            .try_clone()
            .map_err(io(&self.path, "cannot share"))
    }

    /// Starts the next epoch, empty, at `base`: call only when everything its records held
    /// and every event below `base` is durable in sled (after a flush). The new header is on
    /// disk when this returns.
    pub(super) fn restart(&mut self, base: u64) -> Result<(), StoreError> {
        self.epoch += 1;
        self.base = base;
        if self.rewrite {
            let fresh = create(&self.path, self.capacity, self.epoch, base)?;
            drop(std::mem::replace(&mut self.file, fresh));
            self.rewrite = false;
        } else {
            self.file
                .write_all_at(&header(self.epoch, base), 0)
                .and_then(|()| self.file.sync_data())
                .map_err(io(&self.path, "cannot restart"))?;
        }
        self.offset = HEADER_BYTES;
        Ok(())
    }

    /// The position below which every event was durable in sled when this epoch began.
    pub(super) fn base(&self) -> u64 {
        self.base
    }

    /// The file's size on disk.
    pub(super) fn capacity(&self) -> u64 {
        self.capacity
    }
}

/// Creates the journal file at `path`: `capacity` bytes, all written (zeros after the header
/// of `epoch`) and on disk under its final name before this returns.
fn create(path: &Path, capacity: u64, epoch: u64, base: u64) -> Result<File, StoreError> {
    let temp = path.with_extension("new");
    let write = || -> std::io::Result<File> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&temp)?;
        let zeros = vec![0u8; FILL_CHUNK];
        let mut at = 0u64;
        while at < capacity {
            let n = FILL_CHUNK.min((capacity - at) as usize);
            file.write_all_at(&zeros[..n], at)?;
            at += n as u64;
        }
        file.write_all_at(&header(epoch, base), 0)?;
        file.sync_all()?;
        std::fs::rename(&temp, path)?;
        if let Some(dir) = path.parent() {
            File::open(dir)?.sync_all()?;
        }
        Ok(file)
    };
    write().map_err(io(path, "cannot create"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn records_of(path: &Path) -> Vec<(Kind, Vec<u8>)> {
        Journal::open(path, 4096, 0).unwrap().1
    }

    fn new_journal(path: &Path, capacity: u64) -> Journal {
        let (journal, records) = Journal::open(path, capacity, 0).unwrap();
        assert!(records.is_empty());
        journal
    }

    #[test]
    fn records_come_back_in_order_until_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal");
        let mut j = new_journal(&path, 4096);
        assert!(j.append(Kind::Blob, b"frame").unwrap());
        assert!(j.append(Kind::Events, b"one group").unwrap());
        assert_eq!(
            records_of(&path),
            [
                (Kind::Blob, b"frame".to_vec()),
                (Kind::Events, b"one group".to_vec())
            ]
        );
        j.restart(7).unwrap();
        assert!(
            records_of(&path).is_empty(),
            "an earlier epoch's records are not read"
        );
        assert_eq!(Journal::open(&path, 4096, 0).unwrap().0.base(), 7);
        assert!(j.append(Kind::Events, b"next").unwrap());
        assert_eq!(records_of(&path), [(Kind::Events, b"next".to_vec())]);
    }

    #[test]
    fn a_record_that_does_not_fit_is_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal");
        let mut j = new_journal(&path, 128);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 128);
        assert!(j.append(Kind::Blob, &[7; 40]).unwrap());
        assert!(!j.append(Kind::Blob, &[8; 40]).unwrap());
        assert_eq!(records_of(&path).len(), 1);
    }

    #[test]
    fn reading_stops_at_the_first_damaged_or_stale_record() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal");
        let mut j = new_journal(&path, 4096);
        for body in [b"aaaa", b"bbbb", b"cccc"] {
            assert!(j.append(Kind::Blob, body).unwrap());
        }
        // A flipped byte in the second record's body.
        let second_body = HEADER_BYTES as usize + 2 * RECORD_HEADER_BYTES + 4;
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[second_body] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(records_of(&path), [(Kind::Blob, b"aaaa".to_vec())]);
        // After a restart, the old epoch's third record still lies further on: a new first
        // record that was never written (zeros where it would be) hides all of them.
        bytes[second_body] ^= 1;
        bytes[HEADER_BYTES as usize..HEADER_BYTES as usize + RECORD_HEADER_BYTES + 4].fill(0);
        bytes[..HEADER_BYTES as usize].copy_from_slice(&header(2, 0));
        std::fs::write(&path, &bytes).unwrap();
        assert!(records_of(&path).is_empty());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]
        /// Whatever a crash leaves of the bytes after the last `fdatasync` — any tail cut,
        /// overwritten with zeros or garbage, or left from an earlier epoch — the records read
        /// back are the synced ones and then a prefix of the rest, in order.
        #[test]
        fn what_is_read_back_is_the_synced_records_then_a_prefix_of_the_rest(
            earlier in proptest::collection::vec(proptest::collection::vec(0u8..=255, 0..40), 0..8),
            synced in proptest::collection::vec(proptest::collection::vec(0u8..=255, 0..40), 0..8),
            unsynced in proptest::collection::vec(proptest::collection::vec(0u8..=255, 0..40), 0..8),
            damage_at in 0usize..2048,
            damage in proptest::collection::vec(0u8..=255, 0..64),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("journal");
            let mut j = new_journal(&path, 2048);
            // An earlier epoch's records, further on in the file than this epoch's may reach.
            for body in &earlier {
                j.append(Kind::Blob, body).unwrap();
            }
            j.restart(1).unwrap();
            let mut written = Vec::new();
            for body in synced.iter().chain(&unsynced) {
                if j.append(Kind::Events, body).unwrap() {
                    written.push(body.clone());
                }
            }
            drop(j);
            let kept = synced.len().min(written.len());
            let synced_end = HEADER_BYTES as usize
                + written[..kept].iter().map(|b| RECORD_HEADER_BYTES + b.len()).sum::<usize>();
            // Damage only what was not synced.
            let mut bytes = std::fs::read(&path).unwrap();
            let at = synced_end + damage_at.min(bytes.len() - synced_end);
            let end = (at + damage.len()).min(bytes.len());
            bytes[at..end].copy_from_slice(&damage[..end - at]);
            std::fs::write(&path, &bytes).unwrap();

            let read: Vec<Vec<u8>> = records_of(&path).into_iter().map(|(kind, body)| {
                assert_eq!(kind, Kind::Events);
                body
            }).collect();
            proptest::prop_assert!(read.len() >= kept, "lost a synced record");
            proptest::prop_assert_eq!(&read[..], &written[..read.len()]);
        }
    }

    #[test]
    fn a_damaged_header_is_corruption_and_a_journal_of_another_size_is_written_anew() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal");
        let mut j = new_journal(&path, 4096);
        assert!(j.append(Kind::Blob, b"x").unwrap());
        drop(j);
        let (mut j, _) = Journal::open(&path, 8192, 0).unwrap();
        assert!(!j.append(Kind::Blob, b"y").unwrap(), "not before a restart");
        j.restart(0).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 8192);
        assert!(j.append(Kind::Blob, b"y").unwrap());
        drop(j);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[3] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        match Journal::open(&path, 8192, 0) {
            Err(StoreError::Corrupt { location, reason }) => {
                assert_eq!(location, path.display().to_string());
                assert!(reason.contains("backup"), "{reason}");
            }
            other => panic!("a damaged header opened: {other:?}"),
        }
    }
}
