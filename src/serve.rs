//! `seeswitch serve`: the gRPC server on an embedded sled store or a JetStream log, with TLS,
//! metrics and limits.
//!
//! Settings come from, highest first: command-line flags, `SEESWITCH_*` environment
//! variables, the TOML file of `--config`, then defaults.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use seeswitch_domain::graph::Limits;
use seeswitch_server::api::{AppState, CallLimits, ServeOptions, TlsFiles};
use seeswitch_server::execution::Fleet;
use seeswitch_store::{BlobStore, EventStore};
use seeswitch_switcher::{Method, SwitcherConfig};

use crate::store_location::{OpenStore, StoreLocation};
use crate::switcher_files::{default_threads, Named, SwitcherFiles};

/// Options of `serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// TOML file of settings (the flags and SEESWITCH_* variables override it).
    #[arg(long, env = "SEESWITCH_CONFIG")]
    pub config: Option<PathBuf>,
    /// The store: a directory (DIR, created as a log store if missing; `log:DIR`, `sled:DIR`
    /// to name the backend) or a JetStream cluster (`nats://HOST:PORT[,nats://…]`).
    #[arg(long, env = "SEESWITCH_STORE")]
    pub store: Option<String>,
    /// The JetStream stream of a `nats://` store [default: SEESWITCH].
    #[arg(long, env = "SEESWITCH_NATS_STREAM")]
    pub nats_stream: Option<String>,
    /// Address to listen on [default: 127.0.0.1:50051].
    #[arg(long, env = "SEESWITCH_LISTEN")]
    pub listen: Option<SocketAddr>,
    /// This server's id among the servers over one log, recorded in the sessions it runs
    /// (1-64 letters, digits, '-', '_') [default: HOSTNAME-PORT].
    #[arg(long, env = "SEESWITCH_SERVER_ID")]
    pub server_id: Option<String>,
    /// Address of the Prometheus metrics endpoint (`GET /metrics`); none unless set.
    #[arg(long, env = "SEESWITCH_METRICS_LISTEN")]
    pub metrics_listen: Option<SocketAddr>,
    /// Address of the web console (teachers answer anomalies, auditors read the history);
    /// none unless set. Served over TLS with the server's certificate when it has one.
    #[arg(long, env = "SEESWITCH_WEB")]
    pub web: Option<SocketAddr>,
    /// The server's certificate chain (PEM); with --tls-key, the server speaks only TLS.
    #[arg(long, env = "SEESWITCH_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// The server's private key (PEM).
    #[arg(long, env = "SEESWITCH_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// Require client certificates signed by this CA (PEM): mutual TLS.
    #[arg(long, env = "SEESWITCH_CLIENT_CA")]
    pub client_ca: Option<PathBuf>,
    /// Sustained calls per second per principal [default: 200].
    #[arg(long, env = "SEESWITCH_REQUESTS_PER_SECOND")]
    pub requests_per_second: Option<f64>,
    /// Calls above the sustained rate a principal may burst [default: 400].
    #[arg(long, env = "SEESWITCH_BURST")]
    pub burst: Option<u32>,
    /// Calls (streams included) one principal may have open at once [default: 64].
    #[arg(long, env = "SEESWITCH_MAX_STREAMS")]
    pub max_streams: Option<u32>,
    /// Directory live backups (`seeswitch store backup --server`) are written under.
    #[arg(long, env = "SEESWITCH_BACKUP_DIR")]
    pub backup_dir: Option<PathBuf>,
    /// Largest gRPC message in bytes [default: 16 MiB].
    #[arg(long, env = "SEESWITCH_MAX_MESSAGE_BYTES")]
    pub max_message_bytes: Option<usize>,
    /// The ONNX Runtime library [default: $ORT_DYLIB_PATH, else the config's, else this
    /// build's `.deps/`].
    #[arg(long)]
    pub ort_library: Option<PathBuf>,
    /// The Switcher's backbone (`dinov2_vits14.onnx`) [default: $SEESWITCH_MODEL, else the
    /// config's, else this build's `.deps/`].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Threads of one DINOv2 forward pass [default: the machine's cores].
    #[arg(long, env = "SEESWITCH_SWITCHER_THREADS")]
    pub switcher_threads: Option<usize>,
    /// Where embeddings are cached (derived data) [default: the store's folder name +
    /// `.embeddings`].
    #[arg(long, env = "SEESWITCH_EMBEDDING_CACHE")]
    pub embedding_cache: Option<PathBuf>,
    /// Serve teaching and history only, without loading the Switcher: `Execution` answers
    /// UNAVAILABLE and health reports it NOT_SERVING.
    #[arg(long)]
    pub no_execution: bool,
    /// The head new classifiers are trained with: `contrast` (ours) [default], or one of the
    /// paper's heads as the authors' code runs it (`mean`, `concat`, `attn`, `mil`: gray
    /// input, their maths, `attn` keeping 0.4). Recorded classifiers keep their own.
    #[arg(long, env = "SEESWITCH_HEAD")]
    pub head: Option<String>,
    /// Seconds a session whose robot dropped waits for it to resume (also after a restart,
    /// for a session waiting on a teacher) before it is finished as abandoned [default: 30].
    #[arg(long, env = "SEESWITCH_RESUME_GRACE")]
    pub resume_grace: Option<f64>,
}

/// The settings file: every field optional, the same names as the flags.
#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    store: Option<String>,
    nats_stream: Option<String>,
    listen: Option<SocketAddr>,
    server_id: Option<String>,
    metrics_listen: Option<SocketAddr>,
    web: Option<SocketAddr>,
    backup_dir: Option<PathBuf>,
    /// Seconds; the same as `--resume-grace`.
    resume_grace: Option<f64>,
    tls: Option<FileTls>,
    limits: Option<FileLimits>,
    switcher: Option<FileSwitcher>,
}

/// `[switcher]`: the files, threads and cache of execution.
#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FileSwitcher {
    #[serde(flatten)]
    files: Named,
    threads: Option<usize>,
    embedding_cache: Option<PathBuf>,
    /// `false`: the same as `--no-execution`.
    execution: Option<bool>,
    /// The same as `--head`.
    head: Option<String>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FileTls {
    cert: PathBuf,
    key: PathBuf,
    client_ca: Option<PathBuf>,
}

#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FileLimits {
    requests_per_second: Option<f64>,
    burst: Option<u32>,
    max_streams: Option<u32>,
    max_message_bytes: Option<usize>,
    /// Positions within ± this many metres of the robot's base [default: 3].
    workspace_m: Option<f64>,
    /// The gripper's range [default: -0.01 .. 1.01].
    gripper_min: Option<f64>,
    gripper_max: Option<f64>,
}

impl FileLimits {
    /// The ranges of taught and sensed values, over the defaults.
    fn values(&self) -> anyhow::Result<Limits> {
        let d = Limits::default();
        let limits = Limits {
            workspace_half_extent_m: self.workspace_m.unwrap_or(d.workspace_half_extent_m),
            gripper_min: self.gripper_min.unwrap_or(d.gripper_min),
            gripper_max: self.gripper_max.unwrap_or(d.gripper_max),
        };
        limits
            .check()
            .map_err(|why| anyhow::anyhow!("[limits] in the config file: {why}"))?;
        Ok(limits)
    }
}

/// The settings after merging flags, environment and file.
struct Settings {
    store: StoreLocation,
    listen: SocketAddr,
    /// This server's id among the servers over the log.
    server_id: String,
    metrics_listen: Option<SocketAddr>,
    web: Option<SocketAddr>,
    options: ServeOptions,
    /// What taught and sensed values must lie in.
    limits: Limits,
    /// How long a session whose robot dropped waits for it.
    resume_grace: std::time::Duration,
    /// `None`: no execution (`--no-execution`).
    switcher: Option<SwitcherSettings>,
}

/// How execution's Switcher is loaded.
struct SwitcherSettings {
    files: SwitcherFiles,
    threads: usize,
    embedding_cache: PathBuf,
    /// What new classifiers are trained with.
    config: SwitcherConfig,
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("reading the {what} {}", path.display()))
}

impl ServeArgs {
    fn settings(self) -> anyhow::Result<Settings> {
        let file: FileConfig = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading the config file {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("in {}", p.display()))?
            }
            None => FileConfig::default(),
        };
        let store = self.store.or(file.store).context(
            "no store: give --store DIR or nats://HOST:PORT (or SEESWITCH_STORE, or `store = ...` in the config file)",
        )?;
        let store = StoreLocation::parse(&store, self.nats_stream.or(file.nats_stream));
        let file_tls = file.tls;
        let cert = self.tls_cert.or(file_tls.as_ref().map(|t| t.cert.clone()));
        let key = self.tls_key.or(file_tls.as_ref().map(|t| t.key.clone()));
        let client_ca = self
            .client_ca
            .or(file_tls.as_ref().and_then(|t| t.client_ca.clone()));
        let tls = match (cert, key) {
            (Some(c), Some(k)) => Some(TlsFiles {
                cert_pem: read(&c, "TLS certificate")?,
                key_pem: read(&k, "TLS key")?,
                client_ca_pem: client_ca
                    .map(|p| read(&p, "client CA certificate"))
                    .transpose()?,
            }),
            (None, None) if client_ca.is_none() => None,
            _ => anyhow::bail!(
                "TLS needs both a certificate and a key (--tls-cert and --tls-key); a client CA needs them too"
            ),
        };
        let switcher = switcher_settings(
            &store,
            Named {
                ort_library: self.ort_library,
                model: self.model,
            },
            (
                self.switcher_threads,
                self.embedding_cache,
                self.no_execution,
            ),
            self.head,
            file.switcher.unwrap_or_default(),
        )?;
        let fl = file.limits.unwrap_or_default();
        let value_limits = fl.values()?;
        let d = CallLimits::default();
        let limits = CallLimits {
            requests_per_second: self
                .requests_per_second
                .or(fl.requests_per_second)
                .unwrap_or(d.requests_per_second),
            burst: self.burst.or(fl.burst).unwrap_or(d.burst),
            max_streams: self.max_streams.or(fl.max_streams).unwrap_or(d.max_streams),
        };
        let listen = self
            .listen
            .or(file.listen)
            .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 50051)));
        let server_id = self
            .server_id
            .or(file.server_id)
            .unwrap_or_else(|| default_server_id(&hostname(), listen.port()));
        seeswitch_store_nats::check_server_id(&server_id).context("--server-id")?;
        Ok(Settings {
            store,
            listen,
            server_id,
            metrics_listen: self.metrics_listen.or(file.metrics_listen),
            web: self.web.or(file.web),
            resume_grace: resume_grace(self.resume_grace.or(file.resume_grace))?,
            options: ServeOptions {
                tls,
                limits,
                max_message_bytes: self.max_message_bytes.or(fl.max_message_bytes).unwrap_or(0),
                backup_dir: self.backup_dir.or(file.backup_dir),
            },
            limits: value_limits,
            switcher,
        })
    }
}

/// Flags (threads, cache, `--no-execution`, `--head`) over the file's `[switcher]`.
fn switcher_settings(
    store: &StoreLocation,
    flags: Named,
    (threads, cache, no_execution): (Option<usize>, Option<PathBuf>, bool),
    head: Option<String>,
    file: FileSwitcher,
) -> anyhow::Result<Option<SwitcherSettings>> {
    if no_execution || file.execution == Some(false) {
        return Ok(None);
    }
    let config = match head.or(file.head) {
        None => SwitcherConfig::default(),
        Some(name) => {
            let method = Method::from_name(&name).with_context(|| {
                let known: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
                format!(
                    "unknown head '{name}' (--head): one of {}",
                    known.join(", ")
                )
            })?;
            SwitcherConfig::paper(method)
        }
    };
    Ok(Some(SwitcherSettings {
        files: SwitcherFiles::resolve(flags, file.files),
        threads: threads.or(file.threads).unwrap_or_else(default_threads),
        embedding_cache: cache
            .or(file.embedding_cache)
            .unwrap_or_else(|| store.local_name("embeddings")),
        config,
    }))
}

/// The resume grace of `seconds` (30 if unset); refused unless finite and positive.
fn resume_grace(seconds: Option<f64>) -> anyhow::Result<std::time::Duration> {
    let Some(seconds) = seconds else {
        return Ok(seeswitch_server::execution::RESUME_GRACE);
    };
    std::time::Duration::try_from_secs_f64(seconds)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| {
            format!("resume grace {seconds}: give a positive number of seconds, e.g. 30")
        })
}

/// The state over the store, with the Switcher unless execution is off. Loads the model
/// before the server binds, so a missing or wrong one stops it at start-up.
fn app_state<S: EventStore + BlobStore>(
    store: Arc<S>,
    fleet: Fleet,
    (limits, resume_grace): (Limits, std::time::Duration),
    switcher: Option<&SwitcherSettings>,
) -> anyhow::Result<AppState> {
    let state = AppState::new(store)
        .with_limits(limits)
        .with_resume_grace(resume_grace)
        .with_fleet(fleet);
    let Some(s) = switcher else {
        tracing::warn!("started with --no-execution: Execution answers UNAVAILABLE");
        return Ok(state);
    };
    let embedder = s.files.load(s.threads)?;
    tracing::info!(
        library = %s.files.library,
        model = %s.files.model,
        threads = s.threads,
        cache = %s.embedding_cache.display(),
        head = s.config.method.name(),
        input = s.config.input.name(),
        "Switcher loaded"
    );
    state
        .with_switcher(Arc::new(embedder), &s.embedding_cache, s.config)
        .with_context(|| {
            format!(
                "opening the embedding cache in {}",
                s.embedding_cache.display()
            )
        })
}

/// Runs the server until Ctrl-C or SIGTERM (or, on a JetStream log, until its presence
/// among the log's servers lapses).
pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    let s = a.settings()?;
    match OpenStore::open(&s.store)? {
        OpenStore::Log(store) => {
            let sized = store.clone();
            serve_alone(store, s, move || sized.size_on_disk().ok())
        }
        OpenStore::Sled(store) => {
            let sized = store.clone();
            serve_alone(store, s, move || sized.size_on_disk().ok())
        }
        OpenStore::Nats(store) => {
            let wait = seeswitch_store_nats::PRESENCE_TTL + std::time::Duration::from_secs(2);
            let presence = store
                .join(&s.server_id, &s.listen.to_string(), wait)
                .context("joining the servers of the JetStream log")?;
            let claims = Arc::new(FleetClaims(store.claims()?));
            let fleet = Fleet::new(presence.id(), presence.servers()).with_claims(claims);
            tracing::info!(server = presence.id(), servers = ?*presence.servers().borrow(), "joined the servers of the JetStream log");
            serve_on(store, s, Box::new(|| None), (fleet, Some(presence)))
        }
    }
}

/// Serves an embedded store, the one server on it; `size_on_disk` reads its size.
fn serve_alone<S: EventStore + BlobStore>(
    store: Arc<S>,
    s: Settings,
    size_on_disk: impl Fn() -> Option<u64> + Send + Sync + 'static,
) -> anyhow::Result<()> {
    let fleet = Fleet::alone(&s.server_id, &s.listen.to_string());
    serve_on(store, s, Box::new(size_on_disk), (fleet, None))
}

/// The JetStream log's claims, as execution asks for them (one server retrains a DS).
struct FleetClaims(seeswitch_store_nats::NatsClaims);

impl seeswitch_server::execution::Claims for FleetClaims {
    fn claim(&self, key: &str) -> bool {
        self.0.claim(key)
    }
    fn release(&self, key: &str) {
        self.0.release(key)
    }
}

/// This machine's name, for a person looking for the server that holds a log.
fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "this host".into())
}

/// `HOST-PORT`, with what a server id cannot hold replaced by '-' (the host cut to 56).
fn default_server_id(host: &str, port: u16) -> String {
    let host: String = host
        .chars()
        .map(|c| match c.is_ascii_alphanumeric() || c == '_' {
            true => c,
            false => '-',
        })
        .take(56)
        .collect();
    format!("{host}-{port}")
}

/// Serves over `store` until a signal or a lapsed presence.
fn serve_on<S: EventStore + BlobStore>(
    store: Arc<S>,
    s: Settings,
    size_on_disk: Box<dyn Fn() -> Option<u64> + Send + Sync>,
    (fleet, presence): (Fleet, Option<seeswitch_store_nats::Presence>),
) -> anyhow::Result<()> {
    let state = app_state(
        store.clone(),
        fleet,
        (s.limits, s.resume_grace),
        s.switcher.as_ref(),
    )?;
    state.metrics.set_store_size(size_on_disk);
    if state.principals.is_empty()? {
        tracing::warn!(
            store = %s.store,
            "no principals yet: every call will be refused; stop the server and run \
             `seeswitch principal add --store {} --name admin:you --role admin`",
            s.store
        );
    }
    let lost = presence.as_ref().map(|p| p.lost());
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        // Sessions the last server left open are taken over before any robot can reach them.
        let recovered = state
            .recover_sessions()
            .context("taking over the sessions the last server left open")?;
        if !recovered.closed.is_empty() {
            tracing::warn!(sessions = ?recovered.closed, "closed sessions left open that could not go on (outcome interrupted)");
        }
        if !recovered.failed.is_empty() {
            tracing::error!(sessions = ?recovered.failed, "could not take over these sessions now; their robots' resumes will");
        }
        if !recovered.parked.is_empty() {
            let parked: Vec<&str> = recovered.parked.iter().map(|r| r.session.as_str()).collect();
            tracing::warn!(sessions = ?parked, grace_s = s.resume_grace.as_secs_f64(), "sessions left open by a server that stopped wait here for their robots to resume");
        }
        state.take_over_departed();
        let listener = tokio::net::TcpListener::bind(s.listen)
            .await
            .with_context(|| {
                format!(
                    "cannot listen on {}: is another server running there?",
                    s.listen
                )
            })?;
        let (stop_metrics, metrics_stopped) = tokio::sync::oneshot::channel::<()>();
        if let Some(addr) = s.metrics_listen {
            let l = tokio::net::TcpListener::bind(addr)
                .await
                .with_context(|| format!("cannot listen for metrics on {addr}"))?;
            tracing::info!(%addr, "metrics at http://{addr}/metrics");
            let events: Arc<dyn EventStore> = state.store.clone();
            tokio::spawn(seeswitch_server::metrics::serve_metrics(
                l,
                state.metrics.clone(),
                events,
                async {
                    let _ = metrics_stopped.await;
                },
            ));
        }
        if let Some(addr) = s.web {
            start_console(addr, &state, s.options.tls.as_ref()).await?;
        }
        tracing::info!(
            addr = %s.listen,
            tls = s.options.tls.is_some(),
            mutual_tls = s.options.tls.as_ref().is_some_and(|t| t.client_ca_pem.is_some()),
            store = %s.store,
            head = store.head(),
            execution = state.engine.is_some(),
            "serving"
        );
        seeswitch_server::api::serve_with(state, listener, s.options, stop(lost)).await?;
        drop(presence);
        let _ = stop_metrics.send(());
        tracing::info!("stopped: in-flight calls finished");
        anyhow::Ok(())
    })
}

/// Binds the console on `addr` and serves it until the server begins to shut down.
async fn start_console(
    addr: SocketAddr,
    state: &AppState,
    tls: Option<&TlsFiles>,
) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen for the console on {addr}"))?;
    let router = seeswitch_console::router(state.clone(), tls.is_some());
    let tls = tls.map(|t| seeswitch_console::ConsoleTls {
        cert_pem: t.cert_pem.clone(),
        key_pem: t.key_pem.clone(),
        client_ca_pem: t.client_ca_pem.clone(),
    });
    let scheme = if tls.is_some() { "https" } else { "http" };
    tracing::info!(%addr, "console at {scheme}://{addr}/");
    let mut closing = state.closing();
    tokio::spawn(async move {
        let stop = async move {
            let _ = closing.wait_for(|c| *c).await;
        };
        if let Err(e) = seeswitch_console::serve(listener, router, tls, stop).await {
            tracing::error!(error = %e, "the console stopped");
        }
    });
    Ok(())
}

/// Resolves on a signal, or when `lost` turns `true` (this server's presence over the JetStream
/// log lapsed: the other servers may have taken over its sessions).
async fn stop(lost: Option<tokio::sync::watch::Receiver<bool>>) {
    let lost = async move {
        match lost {
            Some(mut lost) => {
                let _ = lost.wait_for(|l| *l).await;
                tracing::error!("stopping: this server's presence over the JetStream log lapsed");
            }
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = shutdown_signal() => {},
        _ = lost => {},
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("installing a SIGTERM handler cannot fail on Unix");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        _ = term.recv() => {},
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_default_server_id_is_the_host_and_port_as_a_bucket_key() {
        let id = default_server_id("lab.example.org", 50051);
        assert_eq!(id, "lab-example-org-50051");
        assert!(seeswitch_store_nats::check_server_id(&id).is_ok());
        let long = default_server_id(&"h".repeat(200), 65535);
        assert!(
            seeswitch_store_nats::check_server_id(&long).is_ok(),
            "{long}"
        );
    }

    #[test]
    fn the_resume_grace_is_positive_seconds_from_the_file_or_flag() {
        let file: FileConfig = toml::from_str("resume_grace = 45").unwrap();
        let grace = resume_grace(file.resume_grace).unwrap();
        assert_eq!(grace, std::time::Duration::from_secs(45));
        assert_eq!(
            resume_grace(Some(0.5)).unwrap(),
            std::time::Duration::from_millis(500)
        );
        assert_eq!(
            resume_grace(None).unwrap(),
            seeswitch_server::execution::RESUME_GRACE
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = resume_grace(Some(bad)).unwrap_err().to_string();
            assert!(e.contains("positive number of seconds"), "{e}");
        }
    }
}
