//! Large blobs as content-addressed files beside sled's log: `<store>/large-blobs/<digest>`.
//!
//! Why not in sled: sled 0.34 writes a value too large for its log buffers as a file of its
//! own from inside a log reservation, and with the `contrast` head's classifiers (~10 MB each,
//! every training frame's patch tokens) in the blob tree, dropping the store after a
//! background retraining hung for ever in sled's final flush, its stable log offset 32 bytes
//! short of the last reservation (`tests/sessions_grpc.rs`, reproduced on the first run;
//! `gdb` in `make_stable`). Frames and `attn` classifiers (tens of KB) stay in sled.
//!
//! Invariant: a file appears under its final name only complete and on disk (written to a
//! temporary name, `fsync`ed, renamed, and the directory `fsync`ed) before `put` returns, so a
//! blob put before an event that references it is durable before that event is. A crash
//! leaves at worst an unreferenced file or temporary, which nothing reads.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::{blob, StoreError};
use seeswitch_digest::Digest;

/// The folder of large blobs of one store.
#[derive(Debug)]
pub struct BlobFiles {
    dir: PathBuf,
    /// Distinguishes the temporary names of concurrent puts.
    next_temp: AtomicU64,
}

impl BlobFiles {
    /// The folder `dir`, created if missing.
    pub fn open(dir: PathBuf) -> Result<Self, StoreError> {
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(BlobFiles {
            dir,
            next_temp: AtomicU64::new(0),
        })
    }

    fn path(&self, digest: &Digest) -> PathBuf {
        self.dir.join(digest.to_hex())
    }

    /// Stores `bytes` under `digest` durably (see the module invariant); a blob already
    /// stored is left as it is.
    pub fn put(&self, digest: &Digest, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.path(digest);
        if path.exists() {
            return Ok(());
        }
        let n = self.next_temp.fetch_add(1, Ordering::Relaxed);
        let temp = self.dir.join(format!(
            ".tmp-{}-{}-{n}",
            digest.to_hex(),
            std::process::id()
        ));
        let written = std::fs::File::create(&temp)
            .and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all()))
            .and_then(|_| std::fs::rename(&temp, &path))
            .and_then(|_| std::fs::File::open(&self.dir).and_then(|d| d.sync_all()));
        if let Err(e) = written {
            let _ = std::fs::remove_file(&temp);
            return Err(io(&path)(e));
        }
        Ok(())
    }

    /// The bytes of `digest`, if stored, checked against it.
    pub fn get(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        let path = self.path(digest);
        match std::fs::read(&path) {
            Ok(bytes) => blob::check_blob(digest, bytes).map(Some),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io(&path)(e)),
        }
    }

    /// Whether `digest` is stored.
    pub fn has(&self, digest: &Digest) -> bool {
        self.path(digest).exists()
    }

    /// Bytes the folder's files occupy.
    pub fn bytes(&self) -> Result<u64, StoreError> {
        let mut total = 0;
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let meta = entry.and_then(|e| e.metadata()).map_err(io(&self.dir))?;
            total += meta.len();
        }
        Ok(total)
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> StoreError + '_ {
    move |e| StoreError::Backend(format!("large blob file {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_large_blob_file_round_trips_and_is_checked_against_its_digest() {
        let dir = tempfile::tempdir().unwrap();
        let files = BlobFiles::open(dir.path().join("large-blobs")).unwrap();
        let bytes = vec![7u8; 3000];
        let d = Digest::of(&bytes);
        assert!(!files.has(&d));
        assert_eq!(files.get(&d).unwrap(), None);
        files.put(&d, &bytes).unwrap();
        files.put(&d, &bytes).unwrap();
        assert!(files.has(&d));
        assert_eq!(files.get(&d).unwrap().as_deref(), Some(&bytes[..]));
        // No temporary is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path().join("large-blobs"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from(d.to_hex())]);
        assert_eq!(files.bytes().unwrap(), 3000);
        // A file whose bytes changed on disk is reported, not returned.
        std::fs::write(files.path(&d), b"bit rot").unwrap();
        assert!(matches!(files.get(&d), Err(StoreError::Corrupt { .. })));
    }
}
