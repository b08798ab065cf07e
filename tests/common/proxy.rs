//! A TCP proxy in front of the server whose connections the test can cut, to drop a client's
//! connection mid-stream the way a flaky network would (the server sees a reset).

use std::sync::{Arc, Mutex};

use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;

/// Forwards `addr` (the proxy's) to the server; [`Proxy::cut`] drops every open connection.
pub struct Proxy {
    /// `http://host:port` of the proxy.
    pub addr: String,
    connections: Arc<Mutex<Vec<JoinHandle<()>>>>,
    accept: JoinHandle<()>,
}

impl Proxy {
    /// A proxy to `server` (`http://host:port`).
    pub async fn start(server: &str) -> Proxy {
        let upstream = server.trim_start_matches("http://").to_string();
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = format!("http://{}", listener.local_addr().unwrap());
        let connections: Arc<Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let held = connections.clone();
        let accept = tokio::spawn(async move {
            while let Ok((mut client, _)) = listener.accept().await {
                let upstream = upstream.clone();
                let forward = tokio::spawn(async move {
                    if let Ok(mut server) = TcpStream::connect(&upstream).await {
                        let _ = tokio::io::copy_bidirectional(&mut client, &mut server).await;
                    }
                });
                held.lock().unwrap().push(forward);
            }
        });
        Proxy {
            addr,
            connections,
            accept,
        }
    }

    /// Drops every connection open now (both sides see the socket close); new ones are
    /// forwarded as before.
    pub fn cut(&self) {
        for c in self.connections.lock().unwrap().drain(..) {
            c.abort();
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.accept.abort();
        self.cut();
    }
}
