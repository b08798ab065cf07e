//! `seeswitch serve` as a child process on a loopback port: how `demo` and `bench exec` run
//! the deployable server instead of an in-process one. The child is this same binary
//! (`std::env::current_exe`), so it is the exact server a lab would start.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// How long the child may take to load the Switcher and bind.
const START_TIMEOUT: Duration = Duration::from_secs(120);
/// How long a stopping child may take to finish its sessions and retraining.
const STOP_TIMEOUT: Duration = Duration::from_secs(600);

/// A running `seeswitch serve`; killed if dropped without [`ChildServer::stop`].
pub struct ChildServer {
    child: Child,
    addr: String,
}

/// A loopback port that was free a moment ago.
fn free_port() -> anyhow::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

impl ChildServer {
    /// Starts `seeswitch serve --store STORE` (plaintext, loopback only) and waits until it
    /// listens.
    pub fn start(store: &Path) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("finding this binary to start the server")?;
        let listen = SocketAddr::from(([127, 0, 0, 1], free_port()?));
        let child = Command::new(&exe)
            .arg("serve")
            .arg("--store")
            .arg(store)
            .arg("--listen")
            .arg(listen.to_string())
            .spawn()
            .with_context(|| format!("starting {} serve", exe.display()))?;
        let mut server = ChildServer {
            child,
            addr: format!("http://{listen}"),
        };
        server.wait_listening(listen)?;
        tracing::info!(
            addr = server.addr,
            pid = server.child.id(),
            "seeswitch serve started"
        );
        Ok(server)
    }

    fn wait_listening(&mut self, listen: SocketAddr) -> anyhow::Result<()> {
        let started = Instant::now();
        while TcpStream::connect(listen).is_err() {
            if let Some(status) = self.child.try_wait()? {
                bail!("seeswitch serve exited before listening ({status}); its log is above");
            }
            if started.elapsed() > START_TIMEOUT {
                bail!("seeswitch serve did not listen on {listen} within {START_TIMEOUT:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }

    /// Where clients connect (`http://127.0.0.1:PORT`).
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// SIGTERM, then waits for a clean exit (sessions stored, retraining finished).
    pub fn stop(mut self) -> anyhow::Result<()> {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status()?;
        anyhow::ensure!(
            sent.success(),
            "could not send SIGTERM to the server ({pid})"
        );
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                anyhow::ensure!(status.success(), "seeswitch serve stopped with {status}");
                return Ok(());
            }
            if started.elapsed() > STOP_TIMEOUT {
                bail!("seeswitch serve did not stop within {STOP_TIMEOUT:?} of SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
