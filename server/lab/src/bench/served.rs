//! `seeswitch serve` as its own process, for the benchmarks that run servers over one
//! JetStream log (and kill them).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use seeswitch_client::Endpoint;

/// One `seeswitch serve` process (this binary), its log and embedding cache in `dir`.
pub(super) struct Served {
    child: Child,
    port: u16,
}

impl Served {
    /// Starts server `id` over `store`, its Switcher on `threads` threads, and waits until
    /// it listens.
    pub(super) fn start(
        store: &str,
        id: &str,
        dir: &Path,
        threads: usize,
    ) -> anyhow::Result<Served> {
        let port = free_port()?;
        let log = std::fs::File::create(dir.join(format!("{id}.log")))?;
        let mut command = Command::new(std::env::current_exe()?);
        command
            .args(["serve", "--store", store, "--server-id", id])
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .arg("--embedding-cache")
            .arg(dir.join(format!("{id}.embeddings")))
            .args(["--resume-grace", "60"])
            .args(["--switcher-threads", &threads.to_string()])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(log);
        kill_with_parent(&mut command);
        let mut served = Served {
            child: command.spawn().context("starting seeswitch serve")?,
            port,
        };
        served.wait_listening(dir.join(format!("{id}.log")))?;
        Ok(served)
    }

    fn wait_listening(&mut self, log: PathBuf) -> anyhow::Result<()> {
        let started = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            if let Some(status) = self.child.try_wait()? {
                let said = std::fs::read_to_string(&log).unwrap_or_default();
                anyhow::bail!("seeswitch serve exited ({status}): {said}");
            }
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(120),
                "seeswitch serve did not listen within 120 s (see {})",
                log.display()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(())
    }

    /// Its address, as `token`'s principal.
    pub(super) fn endpoint(&self, token: &str) -> Endpoint {
        Endpoint::new(format!("http://127.0.0.1:{}", self.port), token)
    }

    /// SIGTERM, then waits for it to stop.
    pub(super) fn stop(mut self) -> anyhow::Result<()> {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        self.child.wait()?;
        Ok(())
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The child dies with this process (SIGKILL), so a failed round leaves no server behind.
fn kill_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}
