//! Shared by the end-to-end tests: a real server on a real sled store, on loopback.
#![allow(dead_code)] // each test binary uses a different subset

pub mod kinematic;
pub mod proxy;

use std::sync::Arc;

use seeswitch_server::api::{serve, AppState};
use seeswitch_server::store::{SledStore, StoreOptions};

/// A running server; stops when dropped.
pub struct Server {
    pub addr: String,
    pub store: Arc<SledStore>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), tonic::transport::Error>>>,
    _dir: tempfile::TempDir,
}

impl Server {
    /// Starts a server on a fresh store on 127.0.0.1 (port chosen by the OS).
    pub async fn start() -> Server {
        Self::start_with(false).await
    }

    /// The same, with the Switcher (the real DINOv2 model from `.ci/setup.sh`).
    pub async fn start_with_switcher() -> Server {
        Self::start_with(true).await
    }

    async fn start_with(switcher: bool) -> Server {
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
            Arc::new(SledStore::open(dir.path().join("store"), StoreOptions::default()).unwrap());
        let mut state = AppState::new(store.clone());
        if switcher {
            let embedder = seeswitch_server::switcher::Embedder::from_env(2)
                .unwrap_or_else(|e| panic!("this test needs the real model: {e}"));
            state = state
                .with_switcher(
                    Arc::new(embedder),
                    &dir.path().join("embeddings"),
                    Default::default(),
                )
                .unwrap();
        }
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = format!("http://{}", listener.local_addr().unwrap());
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve(state, listener, async {
            let _ = stopped.await;
        }));
        Server {
            addr,
            store,
            stop: Some(stop),
            task: Some(task),
            _dir: dir,
        }
    }

    /// Stops the server and waits for in-flight calls to finish.
    pub async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        self.task.take().unwrap().await.unwrap().unwrap();
    }
}
