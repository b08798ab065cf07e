//! The sole-server lease: one `seeswitch serve` at a time over a JetStream log, until servers
//! as replicas can share one (sessions owned per server, retraining claimed once per DS).
//!
//! A key `server` in the key-value bucket `<stream>_lease`, whose values expire
//! [`LEASE_TTL`] after they were written. The holder rewrites it every third of that, each
//! time by compare-and-set on its own last revision; a server that finds it held waits for
//! it to expire (its holder was killed) or refuses to start (it is alive).

use std::time::Duration;

use async_nats::jetstream::{self, kv};
use seeswitch_store::StoreError;
use tokio::sync::watch;

use crate::publish::backend;
use crate::NatsStore;

/// How long a lease outlives its holder's last renewal.
pub const LEASE_TTL: Duration = Duration::from_secs(10);
const KEY: &str = "server";

/// A held lease. Dropping it gives it up at once.
pub struct Lease {
    lost: watch::Receiver<bool>,
    give_up: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Lease {
    /// Turns `true` if another server took the lease (this one could not renew it in time):
    /// the holder must stop serving.
    pub fn lost(&self) -> watch::Receiver<bool> {
        self.lost.clone()
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        if let Some(give_up) = self.give_up.take() {
            let _ = give_up.send(());
        }
    }
}

impl NatsStore {
    /// Takes the log's sole-server lease for `holder` (a name a person can find the server
    /// by: host, process, address), waiting up to `wait` for a lapsed holder's lease to
    /// expire. Refuses when another live server holds it.
    pub fn take_lease(&self, holder: &str, wait: Duration) -> Result<Lease, StoreError> {
        let client = self.shared.client.clone();
        let bucket = format!("{}_lease", self.shared.stream.cached_info().config.name);
        let replicas = self.shared.stream.cached_info().config.num_replicas;
        let holder = holder.to_string();
        let (lost_tx, lost) = watch::channel(false);
        let (give_up, given_up) = tokio::sync::oneshot::channel();
        self.call(async move {
            let js = jetstream::new(client);
            let config = kv::Config {
                bucket: bucket.clone(),
                history: 1,
                max_age: LEASE_TTL,
                num_replicas: replicas,
                ..Default::default()
            };
            let start = tokio::time::Instant::now();
            let store = loop {
                match js.create_key_value(config.clone()).await {
                    Ok(store) => break store,
                    // A cluster electing leaders after losing a node answers in seconds.
                    Err(e) if start.elapsed() < wait.max(LEASE_TTL) => {
                        tracing::warn!(error = %e, "JetStream did not answer (lease bucket); retrying");
                        tokio::time::sleep(Duration::from_millis(500)).await;
                    }
                    Err(e) => return Err(backend(&format!("lease bucket {bucket}"), e)),
                }
            };
            let revision = acquire(&store, &holder, wait).await?;
            tokio::spawn(renew(store, holder, revision, lost_tx, given_up));
            Ok(())
        })?;
        Ok(Lease {
            lost,
            give_up: Some(give_up),
        })
    }
}

async fn acquire(store: &kv::Store, holder: &str, wait: Duration) -> Result<u64, StoreError> {
    let start = tokio::time::Instant::now();
    loop {
        match store.create(KEY, holder.to_string().into()).await {
            Ok(revision) => return Ok(revision),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => {
                let other = store
                    .get(KEY)
                    .await
                    .ok()
                    .flatten()
                    .map(|v| String::from_utf8_lossy(&v).into_owned())
                    .unwrap_or_default();
                if start.elapsed() >= wait {
                    return Err(StoreError::Backend(format!(
                        "another seeswitch serve ({other}) holds this JetStream log; one server \
                         at a time serves a log for now: stop it, or wait {LEASE_TTL:?} after it died"
                    )));
                }
                tracing::info!(holder = %other, "the log's lease is held; waiting for it to lapse");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            Err(e) => return Err(backend("lease", e)),
        }
    }
}

/// Renews the lease until given up (then deletes it) or lost (then says so).
async fn renew(
    store: kv::Store,
    holder: String,
    mut revision: u64,
    lost: watch::Sender<bool>,
    mut given_up: tokio::sync::oneshot::Receiver<()>,
) {
    let mut tick = tokio::time::interval(LEASE_TTL / 3);
    tick.tick().await;
    let mut renewed = tokio::time::Instant::now();
    loop {
        tokio::select! {
            _ = &mut given_up => {
                let _ = store.delete_expect_revision(KEY, Some(revision)).await;
                return;
            }
            _ = tick.tick() => {}
        }
        match store.update(KEY, holder.clone().into(), revision).await {
            Ok(next) => {
                revision = next;
                renewed = tokio::time::Instant::now();
            }
            // A cluster electing a leader: try again until the lease would have lapsed.
            Err(e)
                if e.kind() != kv::UpdateErrorKind::WrongLastRevision
                    && renewed.elapsed() < LEASE_TTL =>
            {
                tracing::warn!(error = %e, "could not renew the log's lease; retrying");
            }
            Err(e) => {
                tracing::error!(error = %e, "lost the log's lease: another server may serve it now");
                lost.send_replace(true);
                return;
            }
        }
    }
}
