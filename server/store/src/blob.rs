//! The content-addressed blob store: frames and trajectories, named by their digest.

use super::StoreError;
use seeswitch_digest::Digest;

/// Immutable bytes by digest. Putting the same bytes twice stores them once.
///
/// Architecture Invariant: a blob put before an event that references it is durable no later
/// than that event; a blob of an acknowledged event is never missing after a crash.
pub trait BlobStore: Send + Sync + 'static {
    /// Stores `bytes` and returns their digest.
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError>;
    /// The bytes of `digest`, if stored; checked against the digest on the way out.
    fn get_blob(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError>;
    /// Whether `digest` is stored.
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError>;
}

/// Refuses a blob of `len` bytes over `limits.max_blob_bytes`: the one check every backend's
/// `put_blob` makes first.
pub fn check_blob_size(limits: &super::Limits, len: usize) -> Result<(), StoreError> {
    if len > limits.max_blob_bytes {
        return Err(StoreError::TooLarge {
            what: "a blob".into(),
            size: len,
            limit: limits.max_blob_bytes,
        });
    }
    Ok(())
}

/// Checks that bytes read back for `digest` still hash to it.
pub fn check_blob(digest: &Digest, bytes: Vec<u8>) -> Result<Vec<u8>, StoreError> {
    if Digest::of(&bytes) == *digest {
        Ok(bytes)
    } else {
        Err(StoreError::Corrupt {
            location: format!("blob {digest}"),
            reason: "content does not match its digest".into(),
        })
    }
}
