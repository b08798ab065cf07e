//! Backups of a live store, and restoring them.
//!
//! A backup is the prefix of the log up to the head at the moment it starts — events are
//! immutable and readers never see past the durable head, so writers may go on appending
//! meanwhile — with every blob that prefix references. The directory it writes:
//! `events.bin` (each record as the sled store keeps it: length, crc32, prost envelope),
//! `blobs/<digest>`, and `MANIFEST`, written last, so a directory without one is an
//! unfinished backup. Restoring writes the same events — positions, versions, timestamps,
//! ids — into an empty store ([`restore`] for sled; [`read_backup`] hands them to another
//! backend's copy), so it replays to the same graphs, as of any version or time.

use std::collections::HashSet;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::sled::{decode_record, encode_record};
use super::{BlobStore, EventStore, RecordedEvent, SledStore, StoreError, StoreOptions};
use seeswitch_digest::Digest;

/// Version of the backup layout.
pub const BACKUP_FORMAT: u32 = 1;

/// Events read from the store per page.
const PAGE: usize = 1024;

/// What a backup holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackupManifest {
    /// The log's head when the backup started: it holds positions `0..position`.
    pub position: u64,
    /// Distinct blobs those events reference.
    pub blobs: u64,
    /// BLAKE3 of `events.bin`.
    pub events_digest: Digest,
}

/// Why a backup or restore failed.
#[derive(Debug, thiserror::Error)]
pub enum BackupError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: std::io::Error,
    },
    /// The store could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The backup directory is not a complete, intact backup.
    #[error("{0}")]
    Damaged(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BackupError + '_ {
    move |source| BackupError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Backs up `store` (events) and `blobs` into `dir`, which must be missing or empty.
/// `progress(done, total)` is called after each page of events.
pub fn backup(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    dir: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<BackupManifest, BackupError> {
    if dir.exists() && std::fs::read_dir(dir).map_err(io(dir))?.next().is_some() {
        return Err(BackupError::Damaged(format!(
            "{} is not empty: back up into a new directory",
            dir.display()
        )));
    }
    let blob_dir = dir.join("blobs");
    std::fs::create_dir_all(&blob_dir).map_err(io(&blob_dir))?;
    let position = store.head();
    let events_path = dir.join("events.bin");
    let file = std::fs::File::create(&events_path).map_err(io(&events_path))?;
    let mut out = BufWriter::new(file);
    let mut hasher = blake3::Hasher::new();
    let mut copied = HashSet::new();
    let mut next = 0;
    while next < position {
        let want = PAGE.min((position - next) as usize);
        let page = store.read_all(next, want)?;
        if page.is_empty() {
            return Err(BackupError::Damaged(format!(
                "the log ends at {next}, below the head {position} the backup started at"
            )));
        }
        for e in page {
            for d in &e.event.blob_refs {
                if copied.insert(*d) {
                    let bytes = blobs.get_blob(d)?.ok_or_else(|| {
                        BackupError::Damaged(format!(
                            "event {} references blob {d}, which the store lacks",
                            e.position
                        ))
                    })?;
                    let p = blob_dir.join(d.to_hex());
                    std::fs::write(&p, bytes).map_err(io(&p))?;
                }
            }
            let record = encode_record(&e);
            let len = (record.len() as u32).to_le_bytes();
            hasher.update(&len);
            hasher.update(&record);
            out.write_all(&len).map_err(io(&events_path))?;
            out.write_all(&record).map_err(io(&events_path))?;
            next = e.position + 1;
        }
        progress(next, position);
    }
    let file = out.into_inner().map_err(|e| BackupError::Io {
        path: events_path.clone(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(io(&events_path))?;
    let manifest = BackupManifest {
        position,
        blobs: copied.len() as u64,
        events_digest: Digest(*hasher.finalize().as_bytes()),
    };
    let text = format!(
        "seeswitch-backup {BACKUP_FORMAT}\nposition {}\nblobs {}\nevents_blake3 {}\n",
        manifest.position,
        manifest.blobs,
        manifest.events_digest.to_hex()
    );
    let m = dir.join("MANIFEST");
    let mut f = std::fs::File::create(&m).map_err(io(&m))?;
    f.write_all(text.as_bytes()).map_err(io(&m))?;
    f.sync_all().map_err(io(&m))?;
    Ok(manifest)
}

/// The manifest of the backup in `dir`.
pub fn read_manifest(dir: &Path) -> Result<BackupManifest, BackupError> {
    let m = dir.join("MANIFEST");
    let text = std::fs::read_to_string(&m).map_err(|e| {
        BackupError::Damaged(format!(
            "{}: {e} (no MANIFEST: not a backup, or one that did not finish)",
            m.display()
        ))
    })?;
    let damaged = |what: &str| BackupError::Damaged(format!("{}: {what}", m.display()));
    let mut lines = text.lines().map(|l| l.split_once(' ').unwrap_or((l, "")));
    match lines.next() {
        Some(("seeswitch-backup", v)) if v == BACKUP_FORMAT.to_string() => {}
        _ => return Err(damaged("not a format-1 seeswitch backup")),
    }
    let mut field = |name: &str| match lines.next() {
        Some((k, v)) if k == name => Ok(v.to_string()),
        _ => Err(damaged(&format!("missing {name}"))),
    };
    let number = |v: String| v.parse::<u64>().map_err(|_| damaged("bad number"));
    let position = number(field("position")?)?;
    let blobs = number(field("blobs")?)?;
    let events_digest = field("events_blake3")?
        .parse()
        .map_err(|_| damaged("bad events_blake3"))?;
    Ok(BackupManifest {
        position,
        blobs,
        events_digest,
    })
}

/// The events of `events.bin`, in order, each checked against its checksum and position.
fn read_events(path: &Path) -> Result<Vec<RecordedEvent>, BackupError> {
    let file = std::fs::File::open(path).map_err(io(path))?;
    let mut r = BufReader::new(file);
    let mut events = Vec::new();
    let mut len = [0u8; 4];
    loop {
        match r.read_exact(&mut len) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(io(path)(e)),
        }
        let mut record = vec![0u8; u32::from_le_bytes(len) as usize];
        r.read_exact(&mut record).map_err(io(path))?;
        events.push(decode_record(events.len() as u64, &record)?);
    }
    Ok(events)
}

/// What a backup holds, read back and checked: its manifest, its blobs, its events.
pub struct BackupContents {
    /// The manifest.
    pub manifest: BackupManifest,
    /// Every blob, each checked against its name.
    pub blobs: Vec<Vec<u8>>,
    /// The events, in order.
    pub events: Vec<RecordedEvent>,
}

/// Reads the backup in `dir`, checking it against its manifest.
pub fn read_backup(dir: &Path) -> Result<BackupContents, BackupError> {
    let manifest = read_manifest(dir)?;
    let events_path = dir.join("events.bin");
    let bytes = std::fs::read(&events_path).map_err(io(&events_path))?;
    if Digest::of(&bytes) != manifest.events_digest {
        return Err(BackupError::Damaged(format!(
            "{} does not match the manifest's digest: the backup is damaged",
            events_path.display()
        )));
    }
    drop(bytes);
    let events = read_events(&events_path)?;
    if events.len() as u64 != manifest.position {
        return Err(BackupError::Damaged(format!(
            "{} holds {} events, the manifest says {}",
            events_path.display(),
            events.len(),
            manifest.position
        )));
    }
    let blob_dir = dir.join("blobs");
    let mut blobs = Vec::new();
    for entry in std::fs::read_dir(&blob_dir).map_err(io(&blob_dir))? {
        let p = entry.map_err(io(&blob_dir))?.path();
        let bytes = std::fs::read(&p).map_err(io(&p))?;
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if Digest::of(&bytes).to_hex() != name {
            return Err(BackupError::Damaged(format!(
                "{} does not hash to its name: the backup is damaged",
                p.display()
            )));
        }
        blobs.push(bytes);
    }
    Ok(BackupContents {
        manifest,
        blobs,
        events,
    })
}

/// Refuses a restore into `dest` unless it is missing or empty.
pub fn check_empty(dest: &Path) -> Result<(), BackupError> {
    if dest.exists() && std::fs::read_dir(dest).map_err(io(dest))?.next().is_some() {
        return Err(BackupError::Damaged(format!(
            "{} is not empty: restore into a new directory",
            dest.display()
        )));
    }
    Ok(())
}

/// Restores the backup in `dir` into a new sled store at `dest` (missing or empty).
pub fn restore(
    dir: &Path,
    dest: &Path,
    options: StoreOptions,
) -> Result<BackupManifest, BackupError> {
    let backup = read_backup(dir)?;
    check_empty(dest)?;
    SledStore::restore_log(
        dest,
        options,
        backup.blobs.into_iter().map(Ok),
        backup.events.into_iter().map(Ok),
    )?;
    Ok(backup.manifest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ExpectedVersion, NewEvent};

    fn event(id: &str, blob: Option<Digest>) -> NewEvent {
        NewEvent {
            id: id.into(),
            event_type: "TaskCreated".into(),
            schema_version: 2,
            actor: "teacher:a".into(),
            correlation_id: String::new(),
            payload: vec![1, 2, 3],
            blob_refs: blob.into_iter().collect(),
        }
    }

    #[test]
    fn a_restored_store_holds_the_same_events_and_blobs() {
        let dir = tempfile::tempdir().unwrap();
        let src = SledStore::open(dir.path().join("src"), StoreOptions::default()).unwrap();
        let d = src.put_blob(b"frame").unwrap();
        for i in 0..5 {
            let blob = (i % 2 == 0).then_some(d);
            src.append(
                &format!("t{}", i % 2),
                ExpectedVersion::Any,
                vec![event(&format!("e{i}"), blob)],
            )
            .unwrap();
        }
        let mut calls = 0;
        let m = backup(&src, &src, &dir.path().join("bk"), &mut |_, _| calls += 1).unwrap();
        assert_eq!((m.position, m.blobs), (5, 1));
        assert!(calls >= 1);
        let restored = restore(
            &dir.path().join("bk"),
            &dir.path().join("dst"),
            StoreOptions::default(),
        )
        .unwrap();
        assert_eq!(restored, m);
        let dst = SledStore::open(dir.path().join("dst"), StoreOptions::default()).unwrap();
        assert_eq!(dst.read_all(0, 100).unwrap(), src.read_all(0, 100).unwrap());
        assert_eq!(dst.get_blob(&d).unwrap().unwrap(), b"frame");
        // The restored store takes new appends after the restored head.
        let r = dst
            .append("t0", ExpectedVersion::Exact(2), vec![event("e5", None)])
            .unwrap();
        assert_eq!(r.first_position, 5);
    }

    #[test]
    fn damage_and_non_empty_targets_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let src = SledStore::open(dir.path().join("src"), StoreOptions::default()).unwrap();
        src.append("t", ExpectedVersion::Any, vec![event("e0", None)])
            .unwrap();
        let bk = dir.path().join("bk");
        backup(&src, &src, &bk, &mut |_, _| {}).unwrap();
        assert!(matches!(
            backup(&src, &src, &bk, &mut |_, _| {}),
            Err(BackupError::Damaged(_))
        ));
        let mut bytes = std::fs::read(bk.join("events.bin")).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(bk.join("events.bin"), bytes).unwrap();
        let e = restore(&bk, &dir.path().join("dst"), StoreOptions::default()).unwrap_err();
        assert!(e.to_string().contains("damaged"), "{e}");
        std::fs::remove_file(bk.join("MANIFEST")).unwrap();
        let e = restore(&bk, &dir.path().join("dst"), StoreOptions::default()).unwrap_err();
        assert!(e.to_string().contains("MANIFEST"), "{e}");
    }
}
