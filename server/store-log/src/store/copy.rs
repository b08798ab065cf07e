//! A log copied in from elsewhere (a backup, a migration): written as it was — positions,
//! versions, timestamps, ids — into an empty store.

use super::*;
use seeswitch_store::CopyOrder;

/// Copied events written per `write` of the tail.
const WRITE_EVERY: u64 = 1024;

impl LogStore {
    /// Writes into the empty log store in `path` a log copied from elsewhere: `blobs` first,
    /// then `events` exactly as they were, checked by [`CopyOrder`] (gap-free from position
    /// 0, contiguous per stream, never earlier in time, referencing only blobs present). One
    /// `fdatasync` at the end. Returns the number of events; open the result with
    /// [`LogStore::open`].
    pub fn restore_log(
        path: impl AsRef<Path>,
        options: LogOptions,
        blobs: impl IntoIterator<Item = Result<Vec<u8>, StoreError>>,
        events: impl IntoIterator<Item = Result<RecordedEvent, StoreError>>,
    ) -> Result<u64, StoreError> {
        let store = LogStore::open(path.as_ref(), options)?;
        if store.head() > 0 {
            return Err(StoreError::Invalid(format!(
                "{} already holds events: restore into an empty directory",
                path.as_ref().display()
            )));
        }
        for b in blobs {
            store.put_blob(&b?)?;
        }
        let mut order = CopyOrder::default();
        let mut tail = lock(&store.tail);
        let mut index = write(&store.index);
        for e in events {
            let e = e?;
            order.accept(&e, |d| Ok(index.blob(d).is_some() || store.files.has(d)))?;
            store.place(&mut tail, &mut index, &e.stream, std::slice::from_ref(&e))?;
            if order.next() % WRITE_EVERY == 0 {
                tail.write()?;
            }
        }
        tail.write()?;
        let file = tail.file();
        drop((tail, index));
        file.sync_data()
            .map_err(|e| StoreError::Backend(format!("fdatasync of the log: {e}")))?;
        Ok(order.next())
    }
}
