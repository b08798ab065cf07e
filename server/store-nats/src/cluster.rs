//! A JetStream cluster of nats-server processes on loopback, for tests and benchmarks: each
//! node with its `server_name`, a store directory, routes to all, and `sync_interval: always`
//! (an acknowledged append is on disk on every replica that acknowledged it).
//!
//! The binary is `$SEESWITCH_NATS_SERVER`, else `.deps/bin/nats-server` of this checkout
//! (`.ci/setup.sh` puts it there), else `nats-server` on the `PATH`.

use std::net::TcpListener;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Why a cluster could not be started.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// Starting a node or writing its configuration failed.
    #[error("cannot start nats-server {binary}: {source} (run .ci/setup.sh, or set SEESWITCH_NATS_SERVER)")]
    Spawn {
        /// The binary tried.
        binary: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The nodes did not form a cluster with JetStream in time.
    #[error("the nats-server cluster was not ready after {0:?}; its logs are in {1}")]
    NotReady(Duration, PathBuf),
}

/// Running nodes; each is killed when this is dropped (and when the process that started
/// them dies, so a test that panics leaves none behind).
pub struct LocalCluster {
    nodes: Vec<Child>,
    /// Client URLs of the nodes, in order.
    pub urls: Vec<String>,
    dir: PathBuf,
}

impl LocalCluster {
    /// Starts `size` nodes with their store directories and logs under `dir`, and waits until
    /// JetStream answers on every one.
    pub fn start(dir: &Path, size: usize) -> Result<Self, ClusterError> {
        let client_ports: Vec<u16> = (0..size).map(|_| free_port()).collect();
        let route_ports: Vec<u16> = (0..size).map(|_| free_port()).collect();
        let routes: Vec<String> = route_ports
            .iter()
            .map(|p| format!("nats-route://127.0.0.1:{p}"))
            .collect();
        let mut cluster = LocalCluster {
            nodes: Vec::new(),
            urls: client_ports
                .iter()
                .map(|p| format!("nats://127.0.0.1:{p}"))
                .collect(),
            dir: dir.to_path_buf(),
        };
        for node in 0..size {
            let config = node_config(dir, node, client_ports[node], route_ports[node], &routes);
            let path = dir.join(format!("n{node}.conf"));
            std::fs::create_dir_all(dir).map_err(spawn_error)?;
            std::fs::write(&path, config).map_err(spawn_error)?;
            let child = cluster.spawn(node)?;
            cluster.nodes.push(child);
        }
        cluster.wait_ready(Duration::from_secs(60))?;
        Ok(cluster)
    }

    /// Starts node `node` from its configuration (its store directory kept).
    fn spawn(&self, node: usize) -> Result<Child, ClusterError> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("n{node}.log")))
            .map_err(spawn_error)?;
        let mut command = Command::new(binary());
        command
            .arg("-c")
            .arg(self.dir.join(format!("n{node}.conf")))
            .stdout(Stdio::null())
            .stderr(log);
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            command.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        command.spawn().map_err(spawn_error)
    }

    /// Starts a killed node `node` again on its store directory (it rejoins the cluster and
    /// catches up), and waits until JetStream answers on it.
    pub fn restart(&mut self, node: usize) -> Result<(), ClusterError> {
        self.kill(node);
        self.nodes[node] = self.spawn(node)?;
        self.wait_ready(Duration::from_secs(60))
    }

    /// The client URL of every node, comma-separated, as [`NatsOptions::url`](crate::NatsOptions) takes it.
    pub fn url(&self) -> String {
        self.urls.join(",")
    }

    /// Kills node `node` with SIGKILL (a crash, not a shutdown).
    pub fn kill(&mut self, node: usize) {
        let _ = self.nodes[node].kill();
        let _ = self.nodes[node].wait();
    }

    /// The index of the node leading JetStream stream `stream` (nodes are `n0`, `n1`, …).
    pub fn stream_leader(&self, stream: &str) -> Option<usize> {
        on_own_runtime(async {
            for url in &self.urls {
                let Ok(client) = async_nats::connect(url.as_str()).await else {
                    continue;
                };
                let js = async_nats::jetstream::new(client);
                let Ok(info) = js.get_stream(stream).await.ok()?.get_info().await else {
                    continue;
                };
                let leader = info.cluster.and_then(|c| c.leader)?;
                return leader.trim_start_matches('n').parse().ok();
            }
            None
        })
        .flatten()
    }

    fn wait_ready(&self, limit: Duration) -> Result<(), ClusterError> {
        let start = Instant::now();
        for url in &self.urls {
            while !on_own_runtime(jetstream_answers(url)).unwrap_or(false) {
                if start.elapsed() > limit {
                    return Err(ClusterError::NotReady(limit, self.dir.clone()));
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        Ok(())
    }
}

impl Drop for LocalCluster {
    fn drop(&mut self) {
        for node in &mut self.nodes {
            let _ = node.kill();
            let _ = node.wait();
        }
    }
}

fn spawn_error(source: std::io::Error) -> ClusterError {
    ClusterError::Spawn {
        binary: binary(),
        source,
    }
}

/// Runs `work` to completion on a runtime of its own, on a thread of its own: callable from
/// a test's runtime too. `None` if no runtime could be made.
fn on_own_runtime<T: Send>(work: impl std::future::Future<Output = T> + Send) -> Option<T> {
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                let runtime = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .ok()?;
                Some(runtime.block_on(work))
            })
            .join()
            .ok()
            .flatten()
    })
}

/// Whether JetStream on `url` has a meta leader (account info succeeds).
async fn jetstream_answers(url: &str) -> bool {
    let Ok(Ok(client)) =
        tokio::time::timeout(Duration::from_secs(2), async_nats::connect(url)).await
    else {
        return false;
    };
    let js = async_nats::jetstream::new(client);
    matches!(
        tokio::time::timeout(Duration::from_secs(2), js.query_account()).await,
        Ok(Ok(_))
    )
}

fn node_config(dir: &Path, node: usize, port: u16, route_port: u16, routes: &[String]) -> String {
    let store = dir.join(format!("n{node}"));
    let routes = routes
        .iter()
        .map(|r| format!("    {r}"))
        .collect::<Vec<_>>()
        .join("\n");
    format!(
        "server_name: n{node}\nlisten: 127.0.0.1:{port}\nmax_payload: 8MB\n\
         jetstream {{\n  store_dir: \"{}\"\n  sync_interval: always\n}}\n\
         cluster {{\n  name: seeswitch\n  listen: 127.0.0.1:{route_port}\n  routes: [\n{routes}\n  ]\n}}\n",
        store.display()
    )
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// The nats-server binary to run.
pub fn binary() -> PathBuf {
    if let Some(path) = std::env::var_os("SEESWITCH_NATS_SERVER") {
        return PathBuf::from(path);
    }
    let deps = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.deps/bin/nats-server");
    if deps.exists() {
        return deps;
    }
    PathBuf::from("nats-server")
}
