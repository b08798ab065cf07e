//! Work one server of the fleet does for all: the first server to create a key in the
//! key-value bucket `<stream>_claims` does what it names. Keys expire after [`CLAIM_TTL`],
//! so work whose claimant died unfinished can be claimed again once that is long past.

use std::time::Duration;

use async_nats::jetstream::{self, kv};
use seeswitch_store::StoreError;

use crate::publish::backend;
use crate::NatsStore;

/// How long a claim holds.
pub const CLAIM_TTL: Duration = Duration::from_secs(600);

/// The fleet's claims on one JetStream log.
pub struct NatsClaims {
    runtime: tokio::runtime::Handle,
    bucket: kv::Store,
}

impl NatsStore {
    /// The claims bucket of this log (created if missing).
    pub fn claims(&self) -> Result<NatsClaims, StoreError> {
        let client = self.shared.client.clone();
        let info = self.shared.stream.cached_info().config.clone();
        let bucket = self.call(async move {
            let config = kv::Config {
                bucket: format!("{}_claims", info.name),
                history: 1,
                max_age: CLAIM_TTL,
                num_replicas: info.num_replicas,
                ..Default::default()
            };
            jetstream::new(client)
                .create_key_value(config)
                .await
                .map_err(|e| backend("claims bucket", e))
        })?;
        Ok(NatsClaims {
            runtime: self.handle(),
            bucket,
        })
    }
}

impl NatsClaims {
    /// Whether this server created `key` first: `true` also where JetStream does not answer
    /// within 2 s (the work done twice rather than never).
    pub fn claim(&self, key: &str) -> bool {
        let (bucket, key) = (self.bucket.clone(), key.to_string());
        // Waited on a channel, not `block_on`: the caller may be a runtime's worker.
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.runtime.spawn(async move {
            let create = bucket.create(&key, bytes::Bytes::new());
            let _ = tx.send(tokio::time::timeout(crate::publish::ANSWER_WITHIN, create).await);
        });
        match rx.recv() {
            Ok(Ok(Ok(_))) => true,
            Ok(Ok(Err(e))) if e.kind() == kv::CreateErrorKind::AlreadyExists => false,
            Ok(Ok(Err(e))) => {
                tracing::warn!(error = %e, "claiming work failed; doing it here");
                true
            }
            Ok(Err(_)) | Err(_) => true,
        }
    }

    /// Gives `key` up, so the work may be claimed again; a claim JetStream does not delete
    /// within 2 s lapses after [`CLAIM_TTL`].
    pub fn release(&self, key: &str) {
        let (bucket, key) = (self.bucket.clone(), key.to_string());
        self.runtime.spawn(async move {
            let delete = bucket.delete(&key);
            let _ = tokio::time::timeout(crate::publish::ANSWER_WITHIN, delete).await;
        });
    }
}
