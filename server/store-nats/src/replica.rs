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
    /// The latest moment the replica is known to hold every message acknowledged before it.
    fresh: Mutex<Option<tokio::time::Instant>>,
    /// Tells the follower to create its consumer again (it stalled).
    restart: tokio::sync::Notify,
}

/// How long the replica counts as current after it was last known to be: well inside
/// JetStream's duplicate window (2 min), so an id acknowledged elsewhere and not yet here
/// is still caught there.
const FRESH_FOR: std::time::Duration = std::time::Duration::from_secs(10);

impl Replica {
    pub(crate) fn new() -> Arc<Self> {
        Arc::new(Replica {
            log: Mutex::default(),
            head: watch::channel(0).0,
            failed: Mutex::default(),
            fresh: Mutex::default(),
            restart: tokio::sync::Notify::new(),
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

    /// The replica holds every message acknowledged before `moment` (it applied the stream's
    /// last sequence as read at `moment`, or a message this server sent then).
    pub(crate) fn fresh_as_of(&self, moment: tokio::time::Instant) {
        let mut fresh = self.fresh.lock().unwrap_or_else(|p| p.into_inner());
        *fresh = Some(fresh.map_or(moment, |f| f.max(moment)));
    }

    /// Whether the replica was current within [`FRESH_FOR`]: an append may be planned on
    /// it without asking the stream for its last sequence first. What it may lack was
    /// acknowledged less than `FRESH_FOR` ago: a concurrent append to the same task stream
    /// fails the compare-and-append, and a retried id is in the duplicate window.
    pub(crate) fn is_fresh(&self) -> bool {
        self.fresh
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .is_some_and(|f| f.elapsed() < FRESH_FOR)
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

    /// Applies the message at JetStream `sequence` as the consumer delivers it, unless this
    /// server applied it already from its own append's ack.
    fn apply(&self, sequence: u64, body: &[u8], stored_us: i64) -> Result<(), StoreError> {
        let mut log = self.lock();
        if sequence <= log.len() {
            return Ok(());
        }
        Self::push(&mut log, sequence, body, stored_us)?;
        let head = log.len();
        drop(log);
        self.head.send_replace(head);
        Ok(())
    }

    /// Applies this server's own append, JetStream sequences `first..` with `bodies`, as soon
    /// as JetStream acknowledged it — when the replica holds every message before it (else
    /// the consumer brings them all in order). Saves waiting for the consumer to deliver what
    /// this server just wrote.
    pub(crate) fn apply_acknowledged(
        &self,
        first: u64,
        bodies: &[bytes::Bytes],
    ) -> Result<(), StoreError> {
        let mut log = self.lock();
        if log.len() + 1 != first {
            return Ok(());
        }
        for (i, body) in bodies.iter().enumerate() {
            Self::push(&mut log, first + i as u64, body, 0)?;
        }
        let head = log.len();
        drop(log);
        self.head.send_replace(head);
        Ok(())
    }

    /// Decodes and pushes the message at `sequence`. Its time is the one it carries (the
    /// appending server's clock, or the original time of a copied event), else `stored_us`
    /// (when JetStream stored it); raised to the previous event's, so that time never
    /// decreases along the log.
    fn push(
        log: &mut MemoryLog,
        sequence: u64,
        body: &[u8],
        stored_us: i64,
    ) -> Result<(), StoreError> {
        let wire = wire::decode_event(&format!("JetStream sequence {sequence}"), body)?;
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
        })
    }

    fn fail(&self, why: String) {
        tracing::error!(%why, "the JetStream replica stopped");
        *self.failed.lock().unwrap_or_else(|p| p.into_inner()) = Some(why);
        // Wakes every waiter, who then finds `failed` set.
        self.head.send_modify(|_| {});
    }

    /// Waits until the replica has applied `count` events (JetStream sequences `1..=count`).
    async fn wait_for(&self, count: u64) -> Result<(), StoreError> {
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

/// How long the replica may stay short of a message this server waits for before its
/// consumer is created again: an ordered consumer lives on one node (the stream leader's, as
/// a rule) and, if that node dies, notices only after two missed heartbeats (30 s).
const STALL: std::time::Duration = std::time::Duration::from_secs(2);
/// How long a wait for the replica may take in all, consumer re-creations included.
const WAIT_LIMIT: std::time::Duration = std::time::Duration::from_secs(60);

impl Replica {
    /// [`wait_for`](Self::wait_for), creating the consumer again whenever the replica stalls
    /// [`STALL`] short of `count`.
    pub(crate) async fn wait_applied(&self, count: u64) -> Result<(), StoreError> {
        let start = tokio::time::Instant::now();
        loop {
            match tokio::time::timeout(STALL, self.wait_for(count)).await {
                Ok(waited) => return waited,
                Err(_) if start.elapsed() < WAIT_LIMIT => {
                    tracing::warn!(
                        applied = self.head(),
                        waiting_for = count,
                        "the JetStream replica stalled; following the stream anew"
                    );
                    self.restart.notify_one();
                }
                Err(_) => {
                    return Err(StoreError::Backend(format!(
                        "this server's replica of the log stayed at {} events for {WAIT_LIMIT:?} \
                         while the log holds {count}: is the JetStream cluster reachable?",
                        self.head()
                    )))
                }
            }
        }
    }
}

/// Watches that the replica keeps up while nothing here waits on it (a server that only
/// reads): each [`STALL`] in which nothing was applied, it asks where the stream ends, and
/// if the replica is short of it, has the consumer created again — an ordered consumer on a
/// node that died would otherwise notice only after missed heartbeats (30 s), and reads
/// would be that stale.
pub(crate) async fn watch(stream: Stream, replica: Arc<Replica>) {
    let mut seen = replica.head();
    loop {
        tokio::time::sleep(STALL).await;
        let head = replica.head();
        if head != seen {
            seen = head;
            continue;
        }
        let asked = tokio::time::timeout(STALL, stream.get_info()).await;
        if let Ok(Ok(info)) = asked {
            if info.state.last_sequence > replica.head() {
                tracing::warn!(
                    applied = replica.head(),
                    log = info.state.last_sequence,
                    "the JetStream replica stalled; following the stream anew"
                );
                replica.restart.notify_one();
            }
        }
    }
}

/// Why following stopped.
enum Stop {
    /// The log holds what is not an event at the next position: the replica fails.
    Fatal(String),
    /// The consumer failed or was told to start again: follow anew from the next position.
    Again(String),
}

/// Follows `stream` into `replica` for as long as the store lives: an ordered consumer from
/// the sequence after the replica's last, created again when it fails or stalls; a message
/// that is not an event at the next position fails the replica.
pub(crate) async fn follow(stream: Stream, replica: Arc<Replica>) {
    loop {
        match follow_once(&stream, &replica).await {
            Stop::Fatal(why) => return replica.fail(why),
            Stop::Again(why) => {
                tracing::debug!(%why, "following the JetStream stream anew");
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
        }
    }
}

async fn follow_once(stream: &Stream, replica: &Replica) -> Stop {
    let from = replica.head() + 1;
    let consumer = match stream
        .create_consumer(OrderedConfig {
            deliver_policy: DeliverPolicy::ByStartSequence {
                start_sequence: from,
            },
            ..OrderedConfig::default()
        })
        .await
    {
        Ok(consumer) => consumer,
        Err(e) => return Stop::Again(format!("cannot create the ordered consumer: {e}")),
    };
    let mut messages = match consumer.messages().await {
        Ok(messages) => messages,
        Err(e) => return Stop::Again(format!("cannot consume: {e}")),
    };
    loop {
        let message = tokio::select! {
            message = messages.next() => message,
            _ = replica.restart.notified() => return Stop::Again("stalled".into()),
        };
        let message = match message {
            Some(Ok(message)) => message,
            Some(Err(e)) => return Stop::Again(format!("consumer: {e}")),
            None => return Stop::Again("the consumer ended".into()),
        };
        let info = match message.info() {
            Ok(info) => info,
            Err(e) => return Stop::Fatal(format!("a message without JetStream metadata: {e}")),
        };
        let stored_us = (info.published.unix_timestamp_nanos() / 1_000) as i64;
        if let Err(e) = replica.apply(info.stream_sequence, &message.payload, stored_us) {
            return Stop::Fatal(e.to_string());
        }
    }
}
