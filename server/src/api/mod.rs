//! gRPC services (`seeswitch.v1`): the transport adapts to the store and the domain, never the
//! other way round. Each service is a small struct over the shared [`AppState`].

mod convert;
mod execution;
mod history;
mod status;
mod tasks;
mod teaching;

pub use convert::{graph_to_pb, ACTOR_HEADER};
pub use execution::ExecutionService;
pub use history::HistoryService;
pub use status::{graph_status, projection_status, store_status, task_status};
pub use tasks::TasksService;
pub use teaching::TeachingService;

use std::sync::Arc;

use seeswitch_proto::v1::{
    execution_server::ExecutionServer, history_server::HistoryServer, tasks_server::TasksServer,
    teaching_server::TeachingServer,
};
use tonic::Status;

use crate::execution::Engine;
use crate::projection::Projection;
use crate::retrain::Trainer;
use crate::store::{BlobStore, EventStore};
use crate::switcher::{Embedder, EmbeddingCache, SwitcherConfig, SwitcherError};
use crate::tasks::Tasks;

/// Largest gRPC message accepted or sent: a demonstration chunk with its frames fits.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Snapshot interval of the server's projection, in events.
pub const SNAPSHOT_EVERY: u64 = 256;

/// What every service shares: the log, the blobs, and the command side over them.
#[derive(Clone)]
pub struct AppState {
    /// The event log.
    pub store: Arc<dyn EventStore>,
    /// Frames and trajectories.
    pub blobs: Arc<dyn BlobStore>,
    /// Teaching commands and graph reads.
    pub tasks: Arc<Tasks>,
    /// Execution sessions and retraining; `None` on a server without the Switcher's model
    /// (teaching and history still work, execution answers UNAVAILABLE).
    pub engine: Option<Arc<Engine>>,
    /// Flips to `true` when the server shuts down, so long-lived streams (subscriptions,
    /// execution sessions) end cleanly instead of holding the shutdown open.
    closing: tokio::sync::watch::Sender<bool>,
}

impl AppState {
    /// State over one store that holds both events and blobs.
    pub fn new<S: EventStore + BlobStore>(store: Arc<S>) -> Self {
        let events: Arc<dyn EventStore> = store.clone();
        let projection = Arc::new(Projection::new(events.clone(), SNAPSHOT_EVERY));
        AppState {
            tasks: Arc::new(Tasks::new(events.clone(), projection)),
            store: events,
            blobs: store,
            engine: None,
            closing: tokio::sync::watch::channel(false).0,
        }
    }

    /// Adds the Switcher: the embedder, its cache in `cache_dir` (derived data beside the
    /// store), and the configuration new classifiers are trained with.
    pub fn with_switcher(
        mut self,
        embedder: Arc<Embedder>,
        cache_dir: &std::path::Path,
        config: SwitcherConfig,
    ) -> Result<Self, SwitcherError> {
        let cache = Arc::new(EmbeddingCache::open(cache_dir, 4096)?);
        let trainer = Arc::new(Trainer::new(embedder, cache, self.blobs.clone(), config));
        self.engine = Some(Arc::new(Engine::new(
            self.tasks.clone(),
            trainer,
            self.blobs.clone(),
        )));
        Ok(self)
    }
}

/// Runs blocking store or domain work off the async executor.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, Status> + Send + 'static,
) -> Result<T, Status> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Status::internal(format!("server task failed: {e}")))?
}

/// Serves every service on a bound listener until `shutdown` resolves; in-flight calls finish
/// first. (The caller binds, so it can report a taken port and tests can bind port 0.)
pub async fn serve(
    state: AppState,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    macro_rules! limited {
        ($server:expr) => {
            $server
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES)
        };
    }
    let closing = state.closing.clone();
    let history = HistoryService::new(state.store.clone(), closing.subscribe());
    tonic::transport::Server::builder()
        .add_service(limited!(HistoryServer::new(history)))
        .add_service(limited!(TasksServer::new(TasksService::new(state.clone()))))
        .add_service(limited!(TeachingServer::new(TeachingService::new(
            state.clone()
        ))))
        .add_service(limited!(ExecutionServer::new(ExecutionService::new(state))))
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            async move {
                shutdown.await;
                closing.send_replace(true);
            },
        )
        .await
}
