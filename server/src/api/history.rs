//! The History service: the log itself, for auditors and for replaying past sessions.

use std::sync::Arc;

use seeswitch_proto::v1::{
    history_server::History, AuditEntry, AuditRequest, ExportRequest, ListSessionsRequest,
    ListSessionsResponse, ReadAllRequest, ReadAllResponse, ReadStreamRequest, ReplayRequest,
    StoredEvent, SubscribeRequest,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use super::status::store_status;
use crate::audit::{line_of, AuditFilter, AuditLine};
use seeswitch_migrations::Schema;
use seeswitch_store::{
    event_bytes, read_all_within, read_stream_within, Direction, EventStore, Subscription,
    SubscriptionFilter,
};
use tokio_stream::StreamExt;

/// Most events one read returns; larger asks are cut to it (page with `from_position`).
const MAX_READ: usize = 10_000;
/// Most bytes of events one read returns (at least one event), whatever `max` asks: a page
/// of large events is cut short, and the caller pages on from the last position it got.
/// Below gRPC clients' default 4 MiB message limit.
const MAX_READ_BYTES: usize = 3 << 20;
/// Events buffered per subscriber before the server waits for the client to read.
const SUBSCRIBER_BUFFER: usize = 256;
/// Bytes of events buffered per subscriber (at least one event) before the server waits.
const SUBSCRIBER_BYTES: usize = 512 << 10;

/// Serves `seeswitch.v1.History` over any event store.
pub struct HistoryService {
    store: Arc<dyn EventStore>,
    /// Where demonstrations' trajectories are, for their teaching metrics.
    blobs: Arc<dyn seeswitch_store::BlobStore>,
    closing: tokio::sync::watch::Receiver<bool>,
    /// Execution's engine, which replays sessions; `None` without execution.
    engine: Option<Arc<crate::execution::Engine>>,
}

impl HistoryService {
    /// A history service reading `store` (and `blobs`, for demonstrations' teaching
    /// metrics); its subscriptions end when `closing` turns true.
    pub fn new(
        store: Arc<dyn EventStore>,
        blobs: Arc<dyn seeswitch_store::BlobStore>,
        closing: tokio::sync::watch::Receiver<bool>,
    ) -> Self {
        HistoryService {
            store,
            blobs,
            closing,
            engine: None,
        }
    }

    /// The same service, replaying sessions with `engine` (none: `ReplaySession` answers
    /// UNAVAILABLE).
    pub fn with_engine(mut self, engine: Option<Arc<crate::execution::Engine>>) -> Self {
        self.engine = engine;
        self
    }

    /// Runs a blocking store read off the async executor.
    async fn blocking<T: Send + 'static>(
        &self,
        f: impl FnOnce(&dyn EventStore) -> Result<T, seeswitch_store::StoreError> + Send + 'static,
    ) -> Result<T, Status> {
        let store = self.store.clone();
        super::blocking(move || f(&*store).map_err(store_status)).await
    }
}

fn page_size(max: u32) -> usize {
    if max == 0 {
        MAX_READ
    } else {
        (max as usize).min(MAX_READ)
    }
}

#[tonic::async_trait]
impl History for HistoryService {
    async fn read_all(
        &self,
        req: Request<ReadAllRequest>,
    ) -> Result<Response<ReadAllResponse>, Status> {
        let r = req.into_inner();
        let (events, head) = self
            .blocking(move |s| {
                let page = read_all_within(s, r.from_position, page_size(r.max), MAX_READ_BYTES)?;
                Ok((page, s.head()))
            })
            .await?;
        Ok(Response::new(ReadAllResponse {
            events: events.iter().map(StoredEvent::from).collect(),
            head,
        }))
    }

    async fn read_stream(
        &self,
        req: Request<ReadStreamRequest>,
    ) -> Result<Response<ReadAllResponse>, Status> {
        let r = req.into_inner();
        if r.stream.is_empty() {
            return Err(Status::invalid_argument(
                "name the stream to read (a task id)",
            ));
        }
        let direction = if r.backward {
            Direction::Backward
        } else {
            Direction::Forward
        };
        let (events, head) = self
            .blocking(move |s| {
                let max = page_size(r.max);
                let page = read_stream_within(
                    s,
                    &r.stream,
                    r.from_version,
                    direction,
                    max,
                    MAX_READ_BYTES,
                )?;
                Ok((page, s.head()))
            })
            .await?;
        Ok(Response::new(ReadAllResponse {
            events: events.iter().map(StoredEvent::from).collect(),
            head,
        }))
    }

    type SubscribeStream =
        std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<StoredEvent, Status>> + Send>>;

    async fn subscribe(
        &self,
        req: Request<SubscribeRequest>,
    ) -> Result<Response<Self::SubscribeStream>, Status> {
        let r = req.into_inner();
        let filter = if r.stream.is_empty() {
            SubscriptionFilter::All
        } else {
            SubscriptionFilter::Stream(r.stream)
        };
        let mut sub = Subscription::new(self.store.clone(), filter, r.from_position);
        // Bounded in events and in bytes: a slow client makes this task wait, it does not
        // grow a buffer. Each buffered event holds permits for its size (KiB) until sent.
        let (tx, rx) = tokio::sync::mpsc::channel(SUBSCRIBER_BUFFER);
        let budget = Arc::new(tokio::sync::Semaphore::new(SUBSCRIBER_BYTES >> 10));
        let mut closing = self.closing.clone();
        tokio::spawn(async move {
            loop {
                let next = tokio::select! {
                    next = sub.next() => next,
                    // The server is shutting down: end the stream rather than hold it open.
                    _ = closing.wait_for(|c| *c) => break,
                };
                let kib = next.as_ref().map_or(1, |e| (event_bytes(e) >> 10).max(1));
                let kib = kib.min(SUBSCRIBER_BYTES >> 10) as u32;
                let Ok(permit) = budget.clone().acquire_many_owned(kib).await else {
                    break;
                };
                let item = next.map(|e| StoredEvent::from(&e)).map_err(store_status);
                let failed = item.is_err();
                if tx.send((item, permit)).await.is_err() || failed {
                    break; // client went away, or the store failed and the client was told
                }
            }
        });
        // The permit is released as the event leaves the buffer for the connection.
        let stream = ReceiverStream::new(rx).map(|(item, _permit)| item);
        Ok(Response::new(Box::pin(stream)))
    }

    type AuditStream =
        std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<AuditEntry, Status>> + Send>>;

    async fn audit(
        &self,
        req: Request<AuditRequest>,
    ) -> Result<Response<Self::AuditStream>, Status> {
        let r = req.into_inner();
        let filter = audit_filter(&r)?;
        // Up to the head, a task that does not exist is a typo, not an empty history; with
        // `follow` it may be created later.
        if let (Some(task), false) = (filter.task.clone(), r.follow) {
            self.blocking(move |s| s.read_stream(&task, 0, Direction::Forward, 1).map(|_| ()))
                .await?;
        }
        // Up to the head as asked, or on: every event of the log passes, so the stream sees
        // the head go by whatever the filter keeps.
        let until = (!r.follow).then(|| self.store.head());
        let mut sub =
            Subscription::new(self.store.clone(), SubscriptionFilter::All, r.from_position);
        let (tx, rx) = tokio::sync::mpsc::channel(SUBSCRIBER_BUFFER);
        let mut closing = self.closing.clone();
        let schema = Schema::seeswitch();
        let blobs = self.blobs.clone();
        tokio::spawn(async move {
            let mut next_position = r.from_position;
            while until.is_none_or(|head| next_position < head) {
                let next = tokio::select! {
                    next = sub.next() => next,
                    _ = closing.wait_for(|c| *c) => break,
                };
                let item = match next {
                    Ok(e) => {
                        next_position = e.position + 1;
                        match line_of(&schema, &*blobs, &filter, &e) {
                            Ok(None) => continue,
                            Ok(Some(line)) => Ok(entry(line)),
                            Err(err) => Err(Status::data_loss(format!(
                                "the history cannot be read on at position {}: {err}",
                                e.position
                            ))),
                        }
                    }
                    Err(err) => Err(store_status(err)),
                };
                let failed = item.is_err();
                if tx.send(item).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    type ExportStream = super::export::ExportStream;

    async fn export(
        &self,
        req: Request<ExportRequest>,
    ) -> Result<Response<Self::ExportStream>, Status> {
        let stream =
            super::export::export(self.store.clone(), self.blobs.clone(), req.into_inner()).await?;
        Ok(Response::new(stream))
    }

    async fn list_sessions(
        &self,
        req: Request<ListSessionsRequest>,
    ) -> Result<Response<ListSessionsResponse>, Status> {
        let r = req.into_inner();
        let store = self.store.clone();
        let page = super::blocking(move || super::replay::list_sessions(&*store, r)).await?;
        Ok(Response::new(page))
    }

    type ReplaySessionStream = super::replay::ReplayStream;

    async fn replay_session(
        &self,
        req: Request<ReplayRequest>,
    ) -> Result<Response<Self::ReplaySessionStream>, Status> {
        let stream = super::replay::replay_session(
            self.engine.clone(),
            req.into_inner(),
            self.closing.clone(),
        )
        .await?;
        Ok(Response::new(stream))
    }
}

/// The filter an audit request asks for; kinds this build does not know and an empty time
/// range are the caller's mistake.
fn audit_filter(r: &AuditRequest) -> Result<AuditFilter, Status> {
    let given = |s: &str| (!s.is_empty()).then(|| s.to_string());
    let bound = |us: i64| (us != 0).then_some(us);
    let filter = AuditFilter {
        task: given(&r.task),
        principal: given(&r.principal),
        kinds: r.kinds.clone(),
        since_us: bound(r.since_us),
        until_us: bound(r.until_us),
    };
    if r.kinds.len() > crate::codec::EVENT_TYPES.len() {
        return Err(Status::invalid_argument(format!(
            "{} kinds asked: there are {} event types, name each once",
            r.kinds.len(),
            crate::codec::EVENT_TYPES.len()
        )));
    }
    let unknown = filter.unknown_kinds();
    if !unknown.is_empty() {
        return Err(Status::invalid_argument(format!(
            "unknown kinds {unknown:?}: a kind is an event type, one of {}",
            crate::codec::EVENT_TYPES.join(", ")
        )));
    }
    if let (Some(since), Some(until)) = (filter.since_us, filter.until_us) {
        if until <= since {
            return Err(Status::invalid_argument(format!(
                "until ({until} µs) is not after since ({since} µs): nothing could match"
            )));
        }
    }
    Ok(filter)
}

fn entry(l: AuditLine) -> AuditEntry {
    AuditEntry {
        position: l.position,
        time_us: l.time_us,
        actor: l.actor,
        modality: l.modality,
        kind: l.kind,
        task: l.task,
        version: l.version,
        what: l.what,
        duration_s: l.metrics.map(|m| m.duration_s),
        path_length_m: l.metrics.map(|m| m.path_length_m),
        sparc: l.metrics.and_then(|m| m.sparc),
    }
}
