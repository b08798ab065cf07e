//! What the tests share: one 3-node R3 cluster per test binary, and a store on a stream of
//! its own that is deleted after the test.
#![allow(dead_code)]

use std::sync::{mpsc, OnceLock};

use seeswitch_store::Limits;
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// The cluster's URL. The cluster is started by a thread that lives as long as the test
/// process, so that the nodes (killed when the thread that started them ends) outlive every
/// test and die with the process.
pub fn cluster_url() -> &'static str {
    static URL: OnceLock<String> = OnceLock::new();
    URL.get_or_init(|| {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let dir = tempfile::tempdir().expect("a temp dir");
            match LocalCluster::start(dir.path(), 3) {
                Ok(cluster) => {
                    tx.send(Ok(cluster.url())).unwrap();
                    loop {
                        std::thread::park();
                    }
                }
                Err(e) => tx.send(Err(e.to_string())).unwrap(),
            }
        });
        rx.recv().unwrap().expect("a local nats-server cluster")
    })
}

/// Deletes a case's stream and object store.
pub struct Cleanup {
    url: String,
    stream: String,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        let (url, stream) = (self.url.clone(), self.stream.clone());
        let _ = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async {
                if let Ok(client) = async_nats::connect(url.as_str()).await {
                    let js = async_nats::jetstream::new(client);
                    let _ = js.delete_stream(&stream).await;
                    let _ = js.delete_stream(format!("{stream}_BLOBS")).await;
                    let _ = js.delete_key_value(format!("{stream}_lease")).await;
                }
            });
        })
        .join();
    }
}

/// A name for a stream no other test uses.
pub fn fresh_stream() -> String {
    format!("T{:016x}", rand::random::<u64>())
}

/// A store on `stream` of the shared cluster.
pub fn open(stream: &str, limits: Limits) -> NatsStore {
    let options = NatsOptions {
        stream: stream.to_string(),
        limits,
        ..NatsOptions::new(cluster_url())
    };
    NatsStore::open(options).expect("the store opens on the cluster")
}

/// Deletes `stream` (and its blobs) when dropped.
pub fn cleanup(stream: &str) -> Cleanup {
    Cleanup {
        url: cluster_url().to_string(),
        stream: stream.to_string(),
    }
}
