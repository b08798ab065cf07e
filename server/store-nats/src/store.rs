//! [`NatsStore`]: the traits over a JetStream stream, an object store and this server's
//! replica of the log.

use std::collections::HashSet;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use async_nats::jetstream::{self, stream};
use seeswitch_digest::Digest;
use seeswitch_store::append::{self, Plan};
use seeswitch_store::{
    AppendResult, BlobStore, Direction, EventStore, ExpectedVersion, Limits, NewEvent,
    RecordedEvent, StoreError,
};
use tokio::sync::watch;

use crate::blobs::Blobs;
use crate::publish::{self, backend, Published};
use crate::replica::{self, Replica};

/// The oldest nats-server that stores atomic batches (older ones ignore the headers and
/// store part of a batch).
const MIN_SERVER: (u64, u64) = (2, 12);
/// Most messages in one atomic batch nats-server accepts by default.
const MAX_BATCH: usize = 1000;
/// Room for a message's headers and envelope beyond its payload.
const MESSAGE_OVERHEAD: usize = 64 << 10;
/// How often an append is planned again when concurrent appends to its stream keep winning.
const MAX_ATTEMPTS: u32 = 200;
/// The longest one append (or catch-up) tries before it fails with `Backend` (UNAVAILABLE
/// to clients, who retry): a cluster electing leaders takes seconds, not a minute.
pub(crate) const APPEND_LIMIT: Duration = Duration::from_secs(30);
/// How long a question to JetStream waits for its answer before it is asked again.
const ANSWER_WITHIN: Duration = Duration::from_secs(2);

/// Where the log is and how it is kept.
#[derive(Debug, Clone)]
pub struct NatsOptions {
    /// Server URLs, comma-separated (`nats://127.0.0.1:4222,nats://…`).
    pub url: String,
    /// The JetStream stream holding the log; the blobs are in `<stream>_blobs`.
    pub stream: String,
    /// Replicas of each (3: survives the loss of one server of three).
    pub replicas: usize,
    /// Size limits, as for every store.
    pub limits: Limits,
    /// How long a request to JetStream may take.
    pub request_timeout: Duration,
    /// How long opening waits for a cluster that does not answer yet (electing leaders).
    pub open_timeout: Duration,
}

impl NatsOptions {
    /// The log `SEESWITCH` at `url`, three replicas, default limits.
    pub fn new(url: &str) -> Self {
        NatsOptions {
            url: url.to_string(),
            stream: "SEESWITCH".into(),
            replicas: 3,
            limits: Limits::default(),
            request_timeout: Duration::from_secs(10),
            open_timeout: Duration::from_secs(60),
        }
    }
}

/// The JetStream-backed store. Its methods block the calling thread (as the sled store's
/// do) while its own runtime talks to the cluster.
pub struct NatsStore {
    runtime: Option<tokio::runtime::Runtime>,
    pub(crate) shared: Arc<Shared>,
}

pub(crate) struct Shared {
    pub(crate) client: async_nats::Client,
    pub(crate) stream: stream::Stream,
    blobs: Blobs,
    pub(crate) prefix: String,
    pub(crate) replica: Arc<Replica>,
    limits: Limits,
}

impl NatsStore {
    /// Connects, creates the log's stream and blob stream if they do not exist, and catches
    /// this server's replica up with the log.
    pub fn open(options: NatsOptions) -> Result<Self, StoreError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("nats-store")
            .enable_all()
            .build()
            .map_err(|e| backend("runtime", e))?;
        let shared = run_on(&runtime, connect(options))?;
        runtime.spawn(replica::follow(
            shared.stream.clone(),
            shared.replica.clone(),
        ));
        runtime.spawn(replica::watch(
            shared.stream.clone(),
            shared.replica.clone(),
        ));
        let store = NatsStore {
            runtime: Some(runtime),
            shared,
        };
        let shared = store.shared.clone();
        store.call(async move { shared.catch_up().await })?;
        Ok(store)
    }

    /// The store's runtime, for work that outlives one call.
    pub(crate) fn handle(&self) -> tokio::runtime::Handle {
        self.runtime
            .as_ref()
            .expect("present until drop")
            .handle()
            .clone()
    }

    /// Runs `work` on the store's runtime and waits for it; callable from any thread,
    /// including a runtime's worker.
    pub(crate) fn call<T: Send + 'static>(
        &self,
        work: impl Future<Output = Result<T, StoreError>> + Send + 'static,
    ) -> Result<T, StoreError> {
        run_on(self.runtime.as_ref().expect("present until drop"), work)
    }
}

/// Runs `work` on `runtime` and waits for it on a channel — not `block_on`, which panics on
/// a thread that is itself a runtime's worker.
fn run_on<T: Send + 'static>(
    runtime: &tokio::runtime::Runtime,
    work: impl Future<Output = Result<T, StoreError>> + Send + 'static,
) -> Result<T, StoreError> {
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    runtime.spawn(async move {
        let _ = tx.send(work.await);
    });
    rx.recv()
        .map_err(|_| StoreError::Backend("the NATS store's runtime stopped".into()))?
}

impl Drop for NatsStore {
    fn drop(&mut self) {
        // Dropping a runtime waits for its tasks, which a runtime's worker may not do.
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_background();
        }
    }
}

async fn connect(options: NatsOptions) -> Result<Arc<Shared>, StoreError> {
    let servers = options
        .url
        .split(',')
        .map(|url| url.trim().parse::<async_nats::ServerAddr>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| StoreError::Invalid(format!("NATS URL {:?}: {e}", options.url)))?;
    let client = async_nats::ConnectOptions::new()
        .request_timeout(Some(options.request_timeout))
        .connect(servers)
        .await
        .map_err(|e| backend(&format!("connect to {}", options.url), e))?;
    let limits = check_server(&client, options.limits)?;
    let js = jetstream::new(client.clone());
    let prefix = format!("ssw.{}", options.stream);
    let config = stream::Config {
        name: options.stream.clone(),
        subjects: vec![format!("{prefix}.ev.>")],
        storage: stream::StorageType::File,
        num_replicas: options.replicas,
        allow_atomic_publish: true,
        deny_delete: true,
        deny_purge: true,
        duplicate_window: Duration::from_secs(120),
        ..stream::Config::default()
    };
    let stream = while_electing(&options, "create stream", || {
        js.get_or_create_stream(config.clone())
    })
    .await?;
    if !stream.cached_info().config.allow_atomic_publish {
        return Err(StoreError::Backend(format!(
            "JetStream stream {} does not allow atomic batches: an append of several events \
             could be stored in part; set allow_atomic on it",
            options.stream
        )));
    }
    let chunk_bytes = client
        .server_info()
        .max_payload
        .saturating_sub(MESSAGE_OVERHEAD)
        .clamp(64 << 10, 4 << 20);
    let blobs = while_electing(&options, "open the blob stream", || {
        Blobs::open(
            &js,
            client.clone(),
            &options.stream,
            options.replicas,
            (chunk_bytes, limits.max_blob_bytes),
        )
    })
    .await?;
    Ok(Arc::new(Shared {
        client,
        stream,
        blobs,
        prefix,
        replica: Replica::new(),
        limits,
    }))
}

/// Retries `attempt` for up to [`NatsOptions::open_timeout`]: a cluster that lost a node
/// answers nothing while it elects new leaders (seconds), and a server started then should
/// wait for it rather than fail.
async fn while_electing<T, E: std::fmt::Display, F: Future<Output = Result<T, E>>>(
    options: &NatsOptions,
    what: &str,
    mut attempt: impl FnMut() -> F,
) -> Result<T, StoreError> {
    let start = tokio::time::Instant::now();
    loop {
        match attempt().await {
            Ok(done) => return Ok(done),
            Err(e) if start.elapsed() < options.open_timeout => {
                tracing::warn!(error = %e, "JetStream did not answer ({what}); retrying");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            Err(e) => return Err(backend(&format!("{what} {}", options.stream), e)),
        }
    }
}

/// Refuses a server too old for atomic batches, and narrows `limits` to what the server
/// carries: a payload must fit its `max_payload`, an append one batch.
fn check_server(client: &async_nats::Client, limits: Limits) -> Result<Limits, StoreError> {
    let info = client.server_info();
    let version: Vec<u64> = info
        .version
        .split(['.', '-'])
        .take(2)
        .map(|p| p.parse().unwrap_or(0))
        .collect();
    if (version[0], *version.get(1).unwrap_or(&0)) < MIN_SERVER {
        return Err(StoreError::Backend(format!(
            "nats-server {} ignores atomic batch publish (an append of several events could \
             be stored in part): use {}.{} or newer (.ci/setup.sh installs one)",
            info.version, MIN_SERVER.0, MIN_SERVER.1
        )));
    }
    let room = info.max_payload.saturating_sub(MESSAGE_OVERHEAD);
    Ok(Limits {
        max_payload_bytes: limits.max_payload_bytes.min(room),
        max_events_per_append: limits.max_events_per_append.min(MAX_BATCH),
        ..limits
    })
}

/// Why [`Shared::plan`] says not to publish.
enum Planned {
    /// The ids are in the log as this append: its result.
    Already(AppendResult),
    /// The rules refuse it (against the replica: confirmed after catching up).
    Refused(StoreError),
}

impl Shared {
    /// Waits until the replica holds every message the stream had when this was called.
    pub(crate) async fn catch_up(&self) -> Result<(), StoreError> {
        self.replica.check()?;
        let start = tokio::time::Instant::now();
        // Asked again every 2 s rather than once for the client's 10: a question sent to a
        // leader that just died is never answered, and its successor is elected in seconds.
        let (asked, info) = loop {
            let asked = tokio::time::Instant::now();
            match tokio::time::timeout(ANSWER_WITHIN, self.stream.get_info()).await {
                Ok(Ok(info)) => break (asked, info),
                Ok(Err(e)) if start.elapsed() >= APPEND_LIMIT => {
                    return Err(backend("stream info", e))
                }
                Err(_) if start.elapsed() >= APPEND_LIMIT => {
                    return Err(StoreError::Backend(format!(
                        "JetStream did not say where the log ends for {APPEND_LIMIT:?}: is the \
                         cluster reachable and does it have a quorum?"
                    )))
                }
                _ => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        };
        self.replica.wait_applied(info.state.last_sequence).await?;
        self.replica.fresh_as_of(asked);
        Ok(())
    }

    async fn append(
        &self,
        stream: String,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        append::check_append(&self.limits, &stream, &events)?;
        let mut stored = HashSet::new();
        for digest in events.iter().flat_map(|e| &e.blob_refs) {
            if !stored.contains(digest) && self.blobs.has(digest).await? {
                stored.insert(*digest);
            }
        }
        let subject = publish::subject(&self.prefix, &stream);
        // Planned against the replica as it is when it is fresh (see `Replica::is_fresh`);
        // an answer other than "write" is confirmed against the log before it is given.
        let mut caught_up = false;
        if !self.replica.is_fresh() {
            self.catch_up().await?;
            caught_up = true;
        }
        let start = tokio::time::Instant::now();
        for attempt in 0..MAX_ATTEMPTS {
            if start.elapsed() >= APPEND_LIMIT {
                return Err(StoreError::Backend(format!(
                    "no append to stream '{stream}' was acknowledged for {APPEND_LIMIT:?}: is \
                     the JetStream cluster reachable and does it have a quorum? Retry"
                )));
            }
            let expect = match self.plan(&stream, expected, &events, &stored) {
                Ok(expect) => expect,
                Err(Planned::Already(result)) => return Ok(result),
                Err(Planned::Refused(_)) if !caught_up => {
                    self.catch_up().await?;
                    caught_up = true;
                    continue;
                }
                Err(Planned::Refused(e)) => return Err(e),
            };
            let sent = tokio::time::Instant::now();
            let now_us = append::stamp(0);
            let bodies = publish::bodies(&stream, &events, now_us);
            match publish::publish(&self.client, subject.clone(), &events, &bodies, expect).await? {
                Published::Stored { last_sequence } => {
                    let first = last_sequence + 1 - events.len() as u64;
                    self.replica.apply_acknowledged(first, &bodies)?;
                    self.replica.wait_applied(last_sequence).await?;
                    self.replica.fresh_as_of(sent);
                    return self.result_of(&events, last_sequence);
                }
                // Unanswered: stored or not, planning again after catching up tells (a
                // stored append is then found by its ids and answered as a retry).
                Published::Stale | Published::Duplicate | Published::Unanswered => {
                    self.catch_up().await?;
                    caught_up = true;
                    if attempt > 2 {
                        let jitter = rand::random::<u64>() % (1 + u64::from(attempt.min(20)));
                        tokio::time::sleep(Duration::from_millis(jitter)).await;
                    }
                }
            }
        }
        Err(StoreError::Backend(format!(
            "stream '{stream}' changed under {MAX_ATTEMPTS} attempts in a row to append to it: \
             too many writers on one stream; retry"
        )))
    }

    /// Plans an append against the replica: the JetStream sequence its subject's last message
    /// must have, or why not to publish.
    fn plan(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: &[NewEvent],
        stored: &HashSet<Digest>,
    ) -> Result<u64, Planned> {
        let log = self.replica.lock();
        let view = log.view(|d| stored.contains(d));
        let next = log.len();
        match append::plan(
            &view,
            &self.limits,
            stream,
            expected,
            events.to_vec(),
            next,
            0,
        ) {
            Ok(Plan::AlreadyAppended(result)) => Err(Planned::Already(result)),
            Ok(Plan::Write(..)) => Ok(log.last_position(stream).map_or(0, |p| p + 1)),
            Err(e) => Err(Planned::Refused(e)),
        }
    }

    /// What an append whose last message is at `last_sequence` returns, from the replica.
    fn result_of(
        &self,
        events: &[NewEvent],
        last_sequence: u64,
    ) -> Result<AppendResult, StoreError> {
        let log = self.replica.lock();
        let count = events.len() as u64;
        let last = log
            .event(last_sequence - 1)
            .filter(|e| e.event.id == events[events.len() - 1].id)
            .ok_or_else(|| StoreError::Corrupt {
                location: format!("JetStream sequence {last_sequence}"),
                reason: "the acknowledged message is not the append's last event".into(),
            })?;
        Ok(AppendResult {
            first_position: last.position + 1 - count,
            last_version: last.version,
            count,
        })
    }
}

impl EventStore for NatsStore {
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        let shared = self.shared.clone();
        let stream = stream.to_string();
        self.call(async move { shared.append(stream, expected, events).await })
    }

    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        append::check_stream(stream)?;
        self.shared.replica.check()?;
        self.shared
            .replica
            .lock()
            .read_stream(stream, from, direction, max)
    }

    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError> {
        self.shared.replica.check()?;
        Ok(self.shared.replica.lock().read_all(from, max))
    }

    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        self.shared.replica.check()?;
        Ok(self.shared.replica.lock().stream_version(stream))
    }

    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError> {
        self.shared.replica.check()?;
        Ok(self.shared.replica.lock().streams())
    }

    fn head(&self) -> u64 {
        self.shared.replica.head()
    }

    fn watch_head(&self) -> watch::Receiver<u64> {
        self.shared.replica.watch_head()
    }
}

impl BlobStore for NatsStore {
    fn put_blob(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        seeswitch_store::check_blob_size(&self.shared.limits, bytes.len())?;
        let digest = Digest::of(bytes);
        let shared = self.shared.clone();
        let bytes = bytes.to_vec();
        self.call(async move { shared.blobs.put(&digest, &bytes).await })?;
        Ok(digest)
    }

    fn get_blob(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        let shared = self.shared.clone();
        let digest = *digest;
        let bytes = self.call(async move { shared.blobs.get(&digest).await })?;
        bytes
            .map(|b| seeswitch_store::check_blob(&digest, b))
            .transpose()
    }

    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError> {
        let shared = self.shared.clone();
        let digest = *digest;
        self.call(async move { shared.blobs.has(&digest).await })
    }
}
