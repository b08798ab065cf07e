//! Shared by the end-to-end tests: a real server on a real sled store, on loopback.
#![allow(dead_code)] // each test binary uses a different subset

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
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(SledStore::open(dir.path(), StoreOptions::default()).unwrap());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = format!("http://{}", listener.local_addr().unwrap());
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(serve(AppState::new(store.clone()), listener, async {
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
