//! Which servers serve a JetStream log now: each `seeswitch serve` over the log is present
//! under its own id, and the others see who is alive — so a server takes over the sessions
//! of one that died, and only of one that died.
//!
//! A key per server (`<id>`) in the key-value bucket `<stream>_servers`, whose values expire
//! [`PRESENCE_TTL`] after they were written. Its server rewrites it every third of that, each
//! time by compare-and-set on its own last revision, and reads the bucket's other keys on the
//! same beat. A server that finds its id present waits for it to lapse (a restart of a killed
//! server) or refuses to start (another live server has the id).
//!
//! Architecture Invariant: a server that cannot renew its key in time says so ([`Presence::lost`])
//! and stops serving, since the others may have taken over its sessions by then.

use std::collections::BTreeMap;
use std::time::Duration;

use async_nats::jetstream::{self, kv};
use seeswitch_store::StoreError;
use tokio::sync::watch;
use tokio_stream::StreamExt;

use crate::publish::backend;
use crate::NatsStore;

/// How long a server's presence outlives its last renewal.
pub const PRESENCE_TTL: Duration = Duration::from_secs(10);

/// The servers present, by id: each one's address (where robots and teachers reach it).
pub type Servers = BTreeMap<String, String>;

/// This server's presence over the log. Dropping it withdraws it at once.
pub struct Presence {
    id: String,
    lost: watch::Receiver<bool>,
    servers: watch::Receiver<Servers>,
    withdraw: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Presence {
    /// This server's id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Turns `true` if this server's presence lapsed (it could not renew it in time, or
    /// another took its id): the server must stop serving.
    pub fn lost(&self) -> watch::Receiver<bool> {
        self.lost.clone()
    }

    /// The servers present (this one included), read again every third of [`PRESENCE_TTL`].
    pub fn servers(&self) -> watch::Receiver<Servers> {
        self.servers.clone()
    }
}

impl Drop for Presence {
    fn drop(&mut self) {
        if let Some(withdraw) = self.withdraw.take() {
            let _ = withdraw.send(());
        }
    }
}

/// Whether `id` can name a server: a key of the bucket, 1..=64 of `[A-Za-z0-9_-]`.
pub fn check_server_id(id: &str) -> Result<(), StoreError> {
    let fits = (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    match fits {
        true => Ok(()),
        false => Err(StoreError::Invalid(format!(
            "server id '{id}': use 1 to 64 letters, digits, '-' or '_'"
        ))),
    }
}

impl NatsStore {
    /// Makes this server present over the log as `id`, reachable at `address`, waiting up to
    /// `wait` for an earlier holder of the id to lapse (this server, killed and restarted).
    /// Refuses when a live server has the id.
    pub fn join(&self, id: &str, address: &str, wait: Duration) -> Result<Presence, StoreError> {
        check_server_id(id)?;
        let client = self.shared.client.clone();
        let info = self.shared.stream.cached_info().config.clone();
        let bucket = format!("{}_servers", info.name);
        let (id, address) = (id.to_string(), address.to_string());
        let (lost_tx, lost) = watch::channel(false);
        let (servers_tx, servers) = watch::channel(Servers::new());
        let (withdraw, withdrawn) = tokio::sync::oneshot::channel();
        let key = id.clone();
        self.call(async move {
            let config = kv::Config {
                bucket: bucket.clone(),
                history: 1,
                max_age: PRESENCE_TTL,
                num_replicas: info.num_replicas,
                ..Default::default()
            };
            let store = open_bucket(jetstream::new(client), config, wait).await?;
            let revision = enter(&store, &key, &address, wait).await?;
            let present = Present {
                store,
                key,
                address,
                revision,
            };
            present.read_servers(&servers_tx).await;
            tokio::spawn(present.renew(lost_tx, servers_tx, withdrawn));
            Ok(())
        })?;
        Ok(Presence {
            id,
            lost,
            servers,
            withdraw: Some(withdraw),
        })
    }
}

/// Creates (or opens) the bucket, retrying while the cluster elects leaders.
async fn open_bucket(
    js: jetstream::Context,
    config: kv::Config,
    wait: Duration,
) -> Result<kv::Store, StoreError> {
    let start = tokio::time::Instant::now();
    loop {
        match js.create_key_value(config.clone()).await {
            Ok(store) => return Ok(store),
            // A cluster electing leaders after losing a node answers in seconds.
            Err(e) if start.elapsed() < wait.max(PRESENCE_TTL) => {
                tracing::warn!(error = %e, "JetStream did not answer (servers bucket); retrying");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            Err(e) => return Err(backend(&format!("servers bucket {}", config.bucket), e)),
        }
    }
}

/// Creates the key `id`, waiting up to `wait` for a lapsed holder; its first revision.
async fn enter(
    store: &kv::Store,
    id: &str,
    address: &str,
    wait: Duration,
) -> Result<u64, StoreError> {
    let start = tokio::time::Instant::now();
    loop {
        match store.create(id, address.to_string().into()).await {
            Ok(revision) => return Ok(revision),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => {
                let other = read_value(store, id).await.unwrap_or_default();
                if start.elapsed() >= wait {
                    return Err(StoreError::Backend(format!(
                        "a server with id '{id}' ({other}) serves this JetStream log: stop it, \
                         give this one another --server-id, or wait {PRESENCE_TTL:?} after it died"
                    )));
                }
                tracing::info!(id, holder = %other, "this server's id is present; waiting for it to lapse");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            Err(e) => return Err(backend("presence", e)),
        }
    }
}

async fn read_value(store: &kv::Store, key: &str) -> Option<String> {
    let value = store.get(key).await.ok().flatten()?;
    Some(String::from_utf8_lossy(&value).into_owned())
}

/// Why a renewal did not go through.
enum Renewal {
    /// Another server holds the key.
    Taken(String),
    /// JetStream did not answer in time, or the key must be created again.
    Unanswered(String),
}

/// This server's key, as last written.
struct Present {
    store: kv::Store,
    key: String,
    address: String,
    revision: u64,
}

impl Present {
    /// Renews the key until withdrawn (then deletes it) or lost (then says so), reading the
    /// servers present on each beat. A renewal JetStream does not answer (a leader lost, an
    /// election under way) is tried again every half second; one that has not gone through
    /// within [`PRESENCE_TTL`] enters anew — the others may have taken over this server's
    /// sessions meanwhile, which their records say — and only a key another server holds
    /// loses the presence.
    async fn renew(
        mut self,
        lost: watch::Sender<bool>,
        servers: watch::Sender<Servers>,
        mut withdrawn: tokio::sync::oneshot::Receiver<()>,
    ) {
        let mut tick = tokio::time::interval(PRESENCE_TTL / 3);
        tick.tick().await;
        let mut renewed = tokio::time::Instant::now();
        loop {
            tokio::select! {
                _ = &mut withdrawn => {
                    let _ = self.store.delete_expect_revision(&self.key, Some(self.revision)).await;
                    return;
                }
                _ = tick.tick() => {}
            }
            match self.renew_once(renewed.elapsed() >= PRESENCE_TTL).await {
                Ok(revision) => {
                    self.revision = revision;
                    renewed = tokio::time::Instant::now();
                    self.read_servers(&servers).await;
                }
                Err(Renewal::Taken(why)) => {
                    tracing::error!(why, "this server's id is held by another server: stopping");
                    lost.send_replace(true);
                    return;
                }
                Err(Renewal::Unanswered(why)) => {
                    tracing::warn!(why, "could not renew this server's presence; retrying");
                    tick.reset_after(Duration::from_millis(500));
                }
            }
        }
    }

    /// Rewrites the key at its last revision — or, once it may have lapsed (`lapsed`),
    /// creates it anew; its revision now.
    async fn renew_once(&self, lapsed: bool) -> Result<u64, Renewal> {
        let value = bytes::Bytes::from(self.address.clone());
        let within = crate::publish::ANSWER_WITHIN;
        if lapsed {
            let created = tokio::time::timeout(within, self.store.create(&self.key, value)).await;
            return match created {
                Ok(Ok(revision)) => {
                    tracing::warn!("this server's presence lapsed and is back: the others may have taken over some of its sessions");
                    Ok(revision)
                }
                Ok(Err(e)) if e.kind() == kv::CreateErrorKind::AlreadyExists => {
                    // Still there at our revision: the renewals were lost, not the key.
                    self.still_ours().await
                }
                Ok(Err(e)) => Err(Renewal::Unanswered(e.to_string())),
                Err(_) => Err(Renewal::Unanswered("no answer".into())),
            };
        }
        let update = self.store.update(&self.key, value, self.revision);
        match tokio::time::timeout(within, update).await {
            Ok(Ok(revision)) => Ok(revision),
            Ok(Err(e)) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => {
                Err(Renewal::Taken(e.to_string()))
            }
            Ok(Err(e)) => Err(Renewal::Unanswered(e.to_string())),
            Err(_) => Err(Renewal::Unanswered("no answer".into())),
        }
    }

    /// The key's revision if it is still the one this server last wrote.
    async fn still_ours(&self) -> Result<u64, Renewal> {
        match self.store.entry(&self.key).await {
            Ok(Some(entry)) if entry.revision == self.revision => Ok(entry.revision),
            Ok(Some(entry)) => Err(Renewal::Taken(format!(
                "the key was rewritten ({})",
                String::from_utf8_lossy(&entry.value)
            ))),
            Ok(None) => Err(Renewal::Unanswered(
                "the key is gone; creating it again".into(),
            )),
            Err(e) => Err(Renewal::Unanswered(e.to_string())),
        }
    }

    /// The keys of the bucket with their addresses; `None` where JetStream fails.
    async fn present(&self) -> Option<Servers> {
        let mut keys = self.store.keys().await.ok()?;
        let mut present = Servers::new();
        while let Some(key) = keys.next().await {
            let key = key.ok()?;
            if let Some(address) = read_value(&self.store, &key).await {
                present.insert(key, address);
            }
        }
        Some(present)
    }

    /// Reads the keys present; keeps the last reading where the cluster does not answer.
    async fn read_servers(&self, servers: &watch::Sender<Servers>) {
        let read = tokio::time::timeout(crate::publish::ANSWER_WITHIN, self.present());
        let Ok(Some(mut present)) = read.await else {
            return;
        };
        present.insert(self.key.clone(), self.address.clone());
        servers.send_if_modified(|known| {
            let changed = *known != present;
            *known = present;
            changed
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_ids_are_bucket_keys_a_person_can_type() {
        assert!(check_server_id("lab-1_a").is_ok());
        for bad in ["", "a.b", "a b", "é", &"x".repeat(65)] {
            let refused = check_server_id(bad).unwrap_err();
            assert!(refused.to_string().contains("server id"), "{refused}");
        }
    }
}
