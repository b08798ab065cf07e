//! Shared by the end-to-end tests: a real server on a real sled store, on loopback, with
//! real principals and bearer tokens (and real TLS where a test asks for it).
#![allow(dead_code)] // each test binary uses a different subset

pub mod branched;
pub mod browser;
pub mod http;
pub mod kinematic;
pub mod lerobot;
pub mod process;
pub mod proxy;

use std::sync::Arc;

use seeswitch_client::Endpoint;
use seeswitch_server::api::{serve_with, AppState, ServeError, ServeOptions};
use seeswitch_server::principals::{Principals, Role};
use seeswitch_store_log::{LogOptions, LogStore};

/// Actor recorded for the principals the harness sets up.
const HARNESS: &str = "local:test-harness";

/// A running server; stops when dropped.
pub struct Server {
    pub addr: String,
    pub store: Arc<LogStore>,
    pub state: AppState,
    /// TLS of the clients, when the server speaks TLS.
    pub client_tls: Option<seeswitch_client::ClientTls>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), ServeError>>>,
    dir: tempfile::TempDir,
}

impl Server {
    /// Starts a server on a fresh store on 127.0.0.1 (port chosen by the OS).
    pub async fn start() -> Server {
        Self::start_with(false, ServeOptions::default()).await
    }

    /// The same, with the Switcher (the real DINOv2 model from `.ci/setup.sh`).
    pub async fn start_with_switcher() -> Server {
        Self::start_with(true, ServeOptions::default()).await
    }

    /// A server listening with `options` (TLS, limits).
    pub async fn start_with(switcher: bool, options: ServeOptions) -> Server {
        let config = switcher.then(seeswitch_switcher::SwitcherConfig::default);
        Self::start_configured(config, options).await
    }

    /// A server with the Switcher configured by `switcher` (none: no Switcher).
    pub async fn start_configured(
        switcher: Option<seeswitch_switcher::SwitcherConfig>,
        options: ServeOptions,
    ) -> Server {
        // Server logs go to the test's output (shown on failure, or with --nocapture).
        let _ = tracing_subscriber::fmt()
            .with_env_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| "info".into()),
            )
            .with_test_writer()
            .try_init();
        let dir = tempfile::tempdir().unwrap();
        let store =
            Arc::new(LogStore::open(dir.path().join("store"), LogOptions::default()).unwrap());
        let mut state = AppState::new(store.clone());
        if let Some(config) = switcher {
            let embedder = seeswitch_switcher::Embedder::from_env(2)
                .unwrap_or_else(|e| panic!("this test needs the real model: {e}"));
            state = state
                .with_switcher(Arc::new(embedder), &dir.path().join("embeddings"), config)
                .unwrap();
        }
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let scheme = if options.tls.is_some() {
            "https"
        } else {
            "http"
        };
        let addr = format!("{scheme}://{}", listener.local_addr().unwrap());
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve_with(state.clone(), listener, options, async {
            let _ = stopped.await;
        }));
        Server {
            addr,
            store,
            state,
            client_tls: None,
            stop: Some(stop),
            task: Some(task),
            dir,
        }
    }

    /// The server's directory of principals.
    pub fn principals(&self) -> &Arc<Principals> {
        &self.state.principals
    }

    /// A fresh token of principal `name` (added with `roles` if it does not exist yet).
    pub fn token(&self, name: &str, roles: &[Role]) -> String {
        self.principals()
            .ensure(name, roles, HARNESS)
            .unwrap()
            .token
    }

    /// Where a client connects as `name` holding `roles`.
    pub fn endpoint(&self, name: &str, roles: &[Role]) -> Endpoint {
        let e = Endpoint::new(self.addr.clone(), self.token(name, roles));
        match &self.client_tls {
            Some(tls) => e.with_tls(tls.clone()),
            None => e,
        }
    }

    /// A teacher's endpoint (`teacher:NAME`).
    pub fn teacher(&self, name: &str) -> Endpoint {
        self.endpoint(&format!("teacher:{name}"), &[Role::Teacher])
    }

    /// A robot's endpoint (`robot:NAME`).
    pub fn robot(&self, name: &str) -> Endpoint {
        self.endpoint(&format!("robot:{name}"), &[Role::Robot])
    }

    /// The auditor's endpoint.
    pub fn auditor(&self) -> Endpoint {
        self.endpoint("auditor:audit", &[Role::Auditor])
    }

    /// A scratch directory that lives as long as the server.
    pub fn dir(&self) -> &std::path::Path {
        self.dir.path()
    }

    /// Stops the server and waits for in-flight calls to finish.
    pub async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        self.task.take().unwrap().await.unwrap().unwrap();
    }

    /// Stops the server, closes its store, and hands over its directory (kept while the
    /// returned value lives).
    pub async fn stop_keeping_dir(mut self) -> tempfile::TempDir {
        let _ = self.stop.take().unwrap().send(());
        self.task.take().unwrap().await.unwrap().unwrap();
        let Server {
            store, state, dir, ..
        } = self;
        drop(state);
        drop(store);
        dir
    }
}

/// Runs the `seeswitch` binary with `args` (logging at `warn`); fails the test with its
/// output unless it exits 0, and returns its standard output.
pub fn seeswitch(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "seeswitch {args:?} failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A small PNG frame whose content depends on `seed` (so frames differ).
pub fn frame(seed: u8) -> Vec<u8> {
    let px: Vec<u8> = (0..32 * 32)
        .map(|i| (i as u8).wrapping_mul(seed | 1))
        .collect();
    seeswitch_switcher::frame::encode_png(32, 32, 1, &px).unwrap()
}

/// `n` samples of a slow straight motion, a new frame every 10 samples.
pub fn samples(n: u32, seed: u8) -> Vec<seeswitch_proto::v1::Sample> {
    (0..n)
        .map(|t| seeswitch_proto::v1::Sample {
            t,
            position: vec![0.4 + t as f64 * 1e-3, 0.0, 0.3],
            orientation: vec![0.0, 1.0, 0.0, 0.0],
            gripper: if t > n / 2 { 1.0 } else { 0.0 },
            frame: frame(seed.wrapping_add((t / 10) as u8)),
        })
        .collect()
}

/// The header of a kinesthetic recording of `part` of `task`.
pub fn header(
    task: &str,
    command: &str,
    recording: &str,
    part: &str,
) -> seeswitch_proto::v1::RecordingHeader {
    seeswitch_proto::v1::RecordingHeader {
        task: task.into(),
        command_id: command.into(),
        expected_version: 0,
        recording: recording.into(),
        modality: seeswitch_proto::v1::TeachingModality::Kinesthetic as i32,
        part: part.into(),
        anomaly: String::new(),
        new_ds: String::new(),
        tail: String::new(),
    }
}

/// A teacher's request to raise anomaly `anomaly` on `part` of task "peg" at task time `t`.
pub fn raise(
    command: &str,
    anomaly: &str,
    part: &str,
    t: u32,
) -> seeswitch_proto::v1::RaiseAnomalyRequest {
    seeswitch_proto::v1::RaiseAnomalyRequest {
        task: "peg".into(),
        command_id: command.into(),
        expected_version: 0,
        anomaly: anomaly.into(),
        part: part.into(),
        t,
        score: 0.2,
        rollout: String::new(),
    }
}
