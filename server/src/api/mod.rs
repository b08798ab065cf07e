//! gRPC services (`seeswitch.v1`): the transport adapts to the store and the domain, never the
//! other way round. Each service is a small struct over the shared [`AppState`].

mod admin;
pub mod answers;
pub mod auth;
mod background;
mod convert;
mod execution;
pub mod export;
mod history;
mod principals;
mod replay;
mod status;
mod tasks;
mod teaching;

pub use admin::AdminService;
pub use auth::{AuthLayer, CallLimits};
use background::Background;
pub use convert::{diff_to_pb, graph_to_pb};
pub use execution::ExecutionService;
pub use history::HistoryService;
pub use principals::{principal_status, PrincipalsService};
pub use status::{graph_status, projection_status, store_status, task_status};
pub use tasks::TasksService;
pub use teaching::{TeachingService, MAX_RECORDING_BYTES, MAX_SAMPLES};

use std::sync::Arc;

use seeswitch_proto::v1::{
    admin_server::AdminServer, execution_server::ExecutionServer, history_server::HistoryServer,
    principals_server::PrincipalsServer, tasks_server::TasksServer,
    teaching_server::TeachingServer,
};
use tonic::Status;

use crate::execution::{Engine, ExecError};
use crate::metrics::{MeteredStore, Metrics};
use crate::principals::Principals;
use crate::projection::Projection;
use crate::retrain::Trainer;
use crate::tasks::Tasks;
use seeswitch_store::{BlobStore, EventStore};
use seeswitch_switcher::{Embedder, EmbeddingCache, SwitcherConfig, SwitcherError};

/// Largest gRPC message accepted or sent: a demonstration chunk with its frames fits.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Attempts at taking over a dead server's sessions, 5 s apart, while some fail.
const TAKEOVER_TRIES: usize = 12;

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
    /// Who may call, with which roles (the `$principals` stream of the same log).
    pub principals: Arc<Principals>,
    /// Operational figures, scraped by Prometheus.
    pub metrics: Arc<Metrics>,
    /// What taught and sensed values must lie in.
    pub limits: seeswitch_domain::graph::Limits,
    /// How long a session whose robot dropped waits for it.
    pub resume_grace: std::time::Duration,
    /// This server among the servers over the log.
    pub fleet: crate::execution::Fleet,
    /// Flips to `true` when the server shuts down, so long-lived streams (subscriptions,
    /// execution sessions) end cleanly instead of holding the shutdown open.
    closing: tokio::sync::watch::Sender<bool>,
    /// What requests started and did not await; drained when the server stops.
    background: Background,
}

impl AppState {
    /// State over one store that holds both events and blobs.
    /// Every append goes through a [`MeteredStore`], so the metrics count all writers.
    pub fn new<S: EventStore + BlobStore>(store: Arc<S>) -> Self {
        Self::over(store)
    }

    /// [`AppState::new`] over a store of any backend.
    pub fn over(store: Arc<dyn seeswitch_store::Store>) -> Self {
        let metrics = Arc::new(Metrics::default());
        let events: Arc<dyn EventStore> =
            Arc::new(MeteredStore::new(store.clone(), metrics.clone()));
        let projection = Arc::new(Projection::new(events.clone(), SNAPSHOT_EVERY));
        AppState {
            tasks: Arc::new(Tasks::new(events.clone(), projection)),
            principals: Arc::new(Principals::new(events.clone())),
            metrics,
            store: events,
            blobs: store,
            engine: None,
            limits: seeswitch_domain::graph::Limits::default(),
            resume_grace: crate::execution::RESUME_GRACE,
            fleet: Default::default(),
            closing: tokio::sync::watch::channel(false).0,
            background: Background::default(),
        }
    }

    /// Turns `true` when the server begins to shut down: long-lived streams and other
    /// front ends (the console) end on it.
    pub fn closing(&self) -> tokio::sync::watch::Receiver<bool> {
        self.closing.subscribe()
    }

    /// Checks taught and sensed values against `limits` (call before
    /// [`AppState::with_switcher`], which hands them to execution).
    pub fn with_limits(mut self, limits: seeswitch_domain::graph::Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Parked sessions wait `grace` for their robots (call before
    /// [`AppState::with_switcher`]).
    pub fn with_resume_grace(mut self, grace: std::time::Duration) -> Self {
        self.resume_grace = grace;
        self
    }

    /// Serves as `fleet.server()` among the servers over the log (call before
    /// [`AppState::with_switcher`]).
    pub fn with_fleet(mut self, fleet: crate::execution::Fleet) -> Self {
        self.fleet = fleet;
        self
    }

    /// Takes over the sessions this server left open when it last stopped and those of
    /// servers no longer alive (call once, in the runtime, before serving): each is rebuilt
    /// from its record and parked — its anomaly, if any, before teachers, its robot given the
    /// resume grace from now — or, where it cannot go on, closed with what its record holds.
    /// Nothing to do without execution.
    pub fn recover_sessions(&self) -> Result<crate::execution::Recovered, ExecError> {
        let Some(engine) = &self.engine else {
            return Ok(Default::default());
        };
        let recovered = engine.recover()?;
        execution::await_restored(self, engine, recovered.parked.clone());
        Ok(recovered)
    }

    /// While serving, takes over the sessions of each server over the log that dies (seen
    /// as its leaving the servers alive), until the server stops.
    pub fn take_over_departed(&self) {
        let Some(engine) = self.engine.clone() else {
            return;
        };
        let (state, mut changes) = (self.clone(), engine.fleet().changes());
        let mut closing = self.closing();
        tokio::spawn(async move {
            let mut known = changes.borrow_and_update().clone();
            loop {
                tokio::select! {
                    changed = changes.changed() => if changed.is_err() { return },
                    _ = closing.wait_for(|c| *c) => return,
                }
                let now = changes.borrow_and_update().clone();
                let gone: Vec<String> = known
                    .keys()
                    .filter(|k| !now.contains_key(*k))
                    .cloned()
                    .collect();
                known = now;
                if gone.is_empty() {
                    continue;
                }
                tracing::warn!(servers = ?gone, "servers over this log are gone; taking over their sessions");
                state.take_over_now(&engine).await;
            }
        });
    }

    /// Takes over what servers no longer alive left open, trying again while some takeover
    /// fails (the store not answering), up to a minute.
    async fn take_over_now(&self, engine: &Arc<Engine>) {
        for _ in 0..TAKEOVER_TRIES {
            let e = engine.clone();
            let failed = match tokio::task::spawn_blocking(move || e.take_over()).await {
                Ok(Ok(taken)) => {
                    tracing::info!(parked = taken.parked.len(), closed = ?taken.closed, failed = ?taken.failed, "took over the sessions of servers that died");
                    execution::await_restored(self, engine, taken.parked);
                    !taken.failed.is_empty()
                }
                Ok(Err(e)) => {
                    tracing::error!(error = %e, "taking over sessions failed");
                    true
                }
                Err(e) => {
                    tracing::error!(error = %e, "taking over sessions panicked");
                    return;
                }
            };
            if !failed {
                return;
            }
            tokio::time::sleep(std::time::Duration::from_secs(5)).await;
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
        // 2048 embeddings of about 790 KiB: at most about 1.6 GB in memory.
        let cache = Arc::new(EmbeddingCache::open(cache_dir, 2048)?);
        let trainer = Arc::new(Trainer::new(embedder, cache, self.blobs.clone(), config));
        let engine = Engine::new(self.tasks.clone(), trainer, self.blobs.clone());
        let engine = engine
            .with_limits(self.limits)
            .with_resume_grace(self.resume_grace)
            .with_fleet(self.fleet.clone());
        self.engine = Some(Arc::new(engine));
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

/// TLS material of the server, PEM-encoded.
#[derive(Clone)]
pub struct TlsFiles {
    /// The server's certificate chain.
    pub cert_pem: Vec<u8>,
    /// Its private key.
    pub key_pem: Vec<u8>,
    /// With it, clients must present a certificate signed by this CA (mutual TLS).
    pub client_ca_pem: Option<Vec<u8>>,
}

/// How the server listens: TLS, limits.
#[derive(Clone, Default)]
pub struct ServeOptions {
    /// `None`: plaintext (loopback development only).
    pub tls: Option<TlsFiles>,
    /// Per-principal call limits.
    pub limits: CallLimits,
    /// Largest message accepted or sent; 0: [`MAX_MESSAGE_BYTES`].
    pub max_message_bytes: usize,
    /// Where `Admin.Backup` writes; `None`: backups refused.
    pub backup_dir: Option<std::path::PathBuf>,
}

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The transport (bind, TLS handshake set-up, connection handling).
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The reflection service could not read the descriptors.
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
}

/// Serves every service on a bound listener, plaintext with default limits, until `shutdown`
/// resolves (see [`serve_with`]).
pub async fn serve(
    state: AppState,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    serve_with(state, listener, ServeOptions::default(), shutdown).await
}

/// The health reporter, with every service serving (Execution only with a Switcher).
async fn health_of(
    state: &AppState,
) -> (
    tonic_health::server::HealthReporter,
    tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health>,
) {
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<TasksServer<TasksService>>().await;
    health
        .set_serving::<TeachingServer<TeachingService>>()
        .await;
    health.set_serving::<HistoryServer<HistoryService>>().await;
    health
        .set_serving::<PrincipalsServer<PrincipalsService>>()
        .await;
    if state.engine.is_some() {
        health
            .set_serving::<ExecutionServer<ExecutionService>>()
            .await;
    } else {
        health
            .set_not_serving::<ExecutionServer<ExecutionService>>()
            .await;
    }
    (health, health_service)
}

/// The server's TLS: its identity, and the client CA when clients present certificates.
fn tls_config(tls: &TlsFiles) -> tonic::transport::ServerTlsConfig {
    let mut config = tonic::transport::ServerTlsConfig::new().identity(
        tonic::transport::Identity::from_pem(&tls.cert_pem, &tls.key_pem),
    );
    if let Some(ca) = &tls.client_ca_pem {
        config = config.client_ca_root(tonic::transport::Certificate::from_pem(ca));
    }
    config
}

/// Serves every service on a bound listener until `shutdown` resolves; in-flight calls (and
/// the appends they make) finish first, long-lived streams are ended, and the background
/// work (sessions storing their rollouts, retraining) is waited for. Every `seeswitch.v1`
/// call passes the [`AuthLayer`]; health and reflection are open. (The caller binds, so it
/// can report a taken port and tests can bind port 0.)
pub async fn serve_with(
    state: AppState,
    listener: tokio::net::TcpListener,
    options: ServeOptions,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let max = match options.max_message_bytes {
        0 => MAX_MESSAGE_BYTES,
        n => n,
    };
    macro_rules! limited {
        ($server:expr) => {
            $server
                .max_decoding_message_size(max)
                .max_encoding_message_size(max)
        };
    }
    let (health, health_service) = health_of(&state).await;
    // Both reflection versions: v1 is the standard, v1alpha what older tools (grpcurl < 1.9) ask.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(seeswitch_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1()?;
    let reflection_v1alpha = reflection().build_v1alpha()?;
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = &options.tls {
        builder = builder.tls_config(tls_config(tls))?;
    }
    let closing = state.closing.clone();
    let background = state.background.clone();
    let engine = state.engine.clone();
    let history = HistoryService::new(
        state.store.clone(),
        state.blobs.clone(),
        closing.subscribe(),
    )
    .with_engine(engine.clone());
    let auth = AuthLayer::new(
        state.principals.clone(),
        state.metrics.clone(),
        options.limits,
    );
    builder
        .layer(auth)
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(limited!(HistoryServer::new(history)))
        .add_service(limited!(TasksServer::new(TasksService::new(state.clone()))))
        .add_service(limited!(TeachingServer::new(TeachingService::new(
            state.clone()
        ))))
        .add_service(limited!(PrincipalsServer::new(PrincipalsService::new(
            state.principals.clone()
        ))))
        .add_service(AdminServer::new(AdminService::new(
            state.clone(),
            options.backup_dir.clone(),
        )))
        .add_service(limited!(ExecutionServer::new(ExecutionService::new(state))))
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            async move {
                shutdown.await;
                // Probes see the server going away before its connections do.
                health
                    .set_service_status("", tonic_health::ServingStatus::NotServing)
                    .await;
                closing.send_replace(true);
                // Monitors built ahead are not worth waiting for.
                if let Some(engine) = &engine {
                    engine.stop_preparing();
                }
            },
        )
        .await?;
    background.drain().await;
    Ok(())
}
