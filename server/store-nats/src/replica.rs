//! This server's copy of the log: a [`MemoryLog`] filled from the JetStream stream in its
//! order, by one ordered consumer, from sequence 1.

use std::sync::{Arc, Mutex, MutexGuard};

use async_nats::jetstream::consumer::{pull::OrderedConfig, DeliverPolicy};
use async_nats::jetstream::stream::Stream;
use seeswitch_store::{wire, MemoryLog, RecordedEvent, StoreError};
use tokio::sync::watch;
use tokio_stream::StreamExt;

/// The replica and what waits on it.
pub(crate) struct Replica {
    log: Mutex<MemoryLog>,
    /// How many events are applied; closed (with `failed` set) if following stopped.
    head: watch::Sender<u64>,
    failed: Mutex<Option<String>>,
}

impl Replica {
    pub(crate) fn new() -> Arc<Self> {
        Arc::new(Replica {
            log: Mutex::default(),
            head: watch::channel(0).0,
            failed: Mutex::default(),
        })
    }

    /// The log as applied so far. A panic cannot leave it half-updated (`push` changes it
    /// only once every check passed), so a poisoned lock is still consistent.
    pub(crate) fn lock(&self) -> MutexGuard<'_, MemoryLog> {
        self.log.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(crate) fn head(&self) -> u64 {
        *self.head.borrow()
    }

    pub(crate) fn watch_head(&self) -> watch::Receiver<u64> {
        self.head.subscribe()
    }

    /// Why the replica stopped following the log, if it did: then the store is unusable.
    pub(crate) fn check(&self) -> Result<(), StoreError> {
        match &*self.failed.lock().unwrap_or_else(|p| p.into_inner()) {
            Some(why) => Err(StoreError::Backend(format!(
                "this server stopped following the JetStream log: {why}; restart it"
            ))),
            None => Ok(()),
        }
    }

    /// Applies the message at JetStream `sequence`, stored at `stored_us`. Its time is
    /// the one it carries if copied from another log, else when JetStream stored it; raised to
    /// the previous event's, so that time never decreases along the log.
    fn apply(&self, sequence: u64, body: &[u8], stored_us: i64) -> Result<(), StoreError> {
        let wire = wire::decode_event(&format!("JetStream sequence {sequence}"), body)?;
        let mut log = self.lock();
        let version = log.stream_version(&wire.stream).map_or(0, |v| v + 1);
        let time = if wire.recorded_at_us != 0 {
            wire.recorded_at_us
        } else {
            stored_us
        }
        .max(log.last_recorded_at_us());
        log.push(RecordedEvent {
            position: sequence - 1,
            stream: wire.stream,
            version,
            recorded_at_us: time,
            event: wire.event,
        })?;
        let head = log.len();
        drop(log);
        self.head.send_replace(head);
        Ok(())
    }

    fn fail(&self, why: String) {
        tracing::error!(%why, "the JetStream replica stopped");
        *self.failed.lock().unwrap_or_else(|p| p.into_inner()) = Some(why);
        // Wakes every waiter, who then finds `failed` set.
        self.head.send_modify(|_| {});
    }

    /// Waits until the replica has applied `count` events (JetStream sequences `1..=count`).
    pub(crate) async fn wait_for(&self, count: u64) -> Result<(), StoreError> {
        let mut head = self.head.subscribe();
        loop {
            self.check()?;
            if *head.borrow_and_update() >= count {
                return Ok(());
            }
            if head.changed().await.is_err() {
                return Err(StoreError::Backend("the store was closed".into()));
            }
        }
    }
}

/// Follows `stream` into `replica` until the connection is dropped or a message is not an
/// event at the next position; then the replica fails with the reason.
pub(crate) async fn follow(stream: Stream, replica: Arc<Replica>) {
    let why = match follow_until_error(stream, &replica).await {
        Ok(()) => "the JetStream consumer ended".to_string(),
        Err(why) => why,
    };
    replica.fail(why);
}

async fn follow_until_error(stream: Stream, replica: &Replica) -> Result<(), String> {
    let consumer = stream
        .create_consumer(OrderedConfig {
            deliver_policy: DeliverPolicy::All,
            ..OrderedConfig::default()
        })
        .await
        .map_err(|e| format!("cannot create the ordered consumer: {e}"))?;
    let mut messages = consumer
        .messages()
        .await
        .map_err(|e| format!("cannot consume: {e}"))?;
    while let Some(message) = messages.next().await {
        let message = message.map_err(|e| format!("consumer: {e}"))?;
        let info = message
            .info()
            .map_err(|e| format!("a message without JetStream metadata: {e}"))?;
        let stored_us = (info.published.unix_timestamp_nanos() / 1_000) as i64;
        replica
            .apply(info.stream_sequence, &message.payload, stored_us)
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}
