//! The real binary as a child process: `seeswitch serve` started as an operator starts it.

use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The `seeswitch` binary cargo built for these tests.
pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_seeswitch")
}

/// Runs `cmd`, fails the test with its stderr unless it exits 0, returns its stdout.
pub fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A port nothing listens on at the moment.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `seeswitch serve` with `flags` on `store`, plaintext on 127.0.0.1:`port`, logging warnings
/// only; returned once it listens.
pub fn serve(store: &Path, port: u16, flags: &[&str]) -> Running {
    let mut server = Running(
        Command::new(bin())
            .arg("serve")
            .args(flags)
            .arg("--store")
            .arg(store)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .env("RUST_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    server
}

/// A child process, killed if the test fails half-way.
pub struct Running(pub Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Running {
    /// Waits until something accepts connections on `port`; fails if the child exits first.
    pub fn wait_listening(&mut self, port: u16) {
        let t = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                self.0.try_wait().unwrap().is_none(),
                "the server exited before listening"
            );
            assert!(t.elapsed() < Duration::from_secs(60), "server not up");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM, then waits (at most 60 s) for the exit status.
    pub fn terminate(&mut self) -> std::process::ExitStatus {
        run_ok(Command::new("kill").args(["-TERM", &self.0.id().to_string()]));
        let t = Instant::now();
        loop {
            if let Some(s) = self.0.try_wait().unwrap() {
                return s;
            }
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "no exit after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// `principal add --store STORE --name NAME --role ROLE…`: the new principal's token.
pub fn add_principal(store: &Path, name: &str, roles: &[&str]) -> String {
    let mut cmd = Command::new(bin());
    cmd.args(["principal", "add", "--store"])
        .arg(store)
        .args(["--name", name]);
    for r in roles {
        cmd.args(["--role", r]);
    }
    run_ok(&mut cmd).trim().to_string()
}

/// A server certificate and a CA from `seeswitch cert init` in `dir`.
pub fn certificates(dir: &Path) {
    run_ok(Command::new(bin()).args(["cert", "init", "--dir"]).arg(dir));
}

/// `serve`'s TLS flags for the certificate [`certificates`] made in `dir`.
pub fn with_tls<'a>(serve: &'a mut Command, dir: &Path) -> &'a mut Command {
    serve
        .arg("--tls-cert")
        .arg(dir.join("server.pem"))
        .arg("--tls-key")
        .arg(dir.join("server-key.pem"))
}

/// A client's TLS settings trusting the CA [`certificates`] made in `dir` (its server
/// certificate names `localhost`).
pub fn client_tls(dir: &Path) -> seeswitch_client::ClientTls {
    seeswitch_client::ClientTls {
        ca_pem: std::fs::read(dir.join("ca.pem")).unwrap(),
        domain: Some("localhost".into()),
        identity: None,
    }
}
