//! Blobs as objects of a JetStream object store, named by their digest.

use async_nats::jetstream::object_store::{GetErrorKind, InfoErrorKind, ObjectStore};
use seeswitch_digest::Digest;
use seeswitch_store::StoreError;
use tokio::io::AsyncReadExt;

use crate::publish::backend;

/// Whether `digest` is stored (an object deleted by hand is not).
pub(crate) async fn has(objects: &ObjectStore, digest: &Digest) -> Result<bool, StoreError> {
    match objects.info(digest.to_string()).await {
        Ok(info) => Ok(!info.deleted),
        Err(e) if e.kind() == InfoErrorKind::NotFound => Ok(false),
        Err(e) => Err(backend("object info", e)),
    }
}

/// Stores `bytes` under `digest` unless they are there already.
pub(crate) async fn put(
    objects: &ObjectStore,
    digest: &Digest,
    bytes: &[u8],
) -> Result<(), StoreError> {
    if has(objects, digest).await? {
        return Ok(());
    }
    let mut reader = bytes;
    objects
        .put(digest.to_string().as_str(), &mut reader)
        .await
        .map_err(|e| backend("object put", e))?;
    Ok(())
}

/// The bytes stored under `digest`, unchecked (the caller checks them against it).
pub(crate) async fn get(
    objects: &ObjectStore,
    digest: &Digest,
) -> Result<Option<Vec<u8>>, StoreError> {
    let mut object = match objects.get(digest.to_string()).await {
        Ok(object) => object,
        Err(e) if e.kind() == GetErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(backend("object get", e)),
    };
    if object.info().deleted {
        return Ok(None);
    }
    let mut bytes = Vec::with_capacity(object.info().size);
    object
        .read_to_end(&mut bytes)
        .await
        .map_err(|e| backend("object read", e))?;
    Ok(Some(bytes))
}
