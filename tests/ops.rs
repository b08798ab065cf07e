//! Operating the real binary: `seeswitch serve` from a TOML config file with an environment
//! override, on TLS made by `seeswitch cert`, the first admin from `seeswitch principal add`;
//! grpcurl lists the services through reflection and calls health; the Prometheus endpoint is
//! scraped and parsed; SIGTERM stops it cleanly and the store verifies.

mod common;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;

use common::process::{bin, free_port, run_ok, Running};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// grpcurl as `.ci/setup.sh` installs it (`.deps/bin/grpcurl`).
fn grpcurl() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".deps/bin/grpcurl");
    assert!(p.exists(), "{} is missing: run .ci/setup.sh", p.display());
    p
}

/// `GET /metrics`, parsed into sample name (with labels) → value; panics on a malformed line.
fn scrape(port: u16) -> BTreeMap<String, f64> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
        .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.contains("text/plain; version=0.0.4"), "{head}");
    let mut samples = BTreeMap::new();
    for line in body.lines().filter(|l| !l.is_empty()) {
        if let Some(c) = line.strip_prefix('#') {
            assert!(
                c.starts_with(" HELP ") || c.starts_with(" TYPE "),
                "bad comment {line:?}"
            );
            continue;
        }
        let (name, value) = line.rsplit_once(' ').unwrap();
        let v: f64 = value
            .parse()
            .unwrap_or_else(|_| panic!("bad value in {line:?}"));
        samples.insert(name.to_string(), v);
    }
    samples
}

fn grpc(args: &[&str]) -> Output {
    Command::new(grpcurl()).args(args).output().unwrap()
}

#[test]
fn serve_from_config_with_tls_reflection_health_metrics_and_a_clean_stop() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    let store = dir.path().join("store");
    run_ok(Command::new(bin()).args(["cert", "init", "--dir", certs.to_str().unwrap()]));
    let token = run_ok(Command::new(bin()).args([
        "principal",
        "add",
        "--store",
        store.to_str().unwrap(),
        "--name",
        "admin:root",
        "--role",
        "admin",
        "--role",
        "teacher",
    ]));
    let token = token.trim();
    assert!(token.starts_with("sst_"), "{token}");

    let (port, metrics_port) = (free_port(), free_port());
    let config = dir.path().join("seeswitch.toml");
    std::fs::write(
        &config,
        format!(
            "store = {store:?}\nlisten = \"127.0.0.1:1\"\nmetrics_listen = \"127.0.0.1:{metrics_port}\"\n\n\
             [tls]\ncert = {:?}\nkey = {:?}\n\n[limits]\nrequests_per_second = 50.0\nburst = 100\n",
            certs.join("server.pem"),
            certs.join("server-key.pem"),
        ),
    )
    .unwrap();
    // The file says port 1; the environment overrides it.
    let mut server = Running(
        Command::new(bin())
            .args(["serve", "--config", config.to_str().unwrap()])
            .env("SEESWITCH_LISTEN", format!("127.0.0.1:{port}"))
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    server.wait_listening(metrics_port);
    let target = format!("127.0.0.1:{port}");
    let ca = certs.join("ca.pem");
    let ca = ca.to_str().unwrap();

    let list = grpc(&["-cacert", ca, &target, "list"]);
    let services = String::from_utf8_lossy(&list.stdout);
    assert!(
        list.status.success(),
        "{}",
        String::from_utf8_lossy(&list.stderr)
    );
    for s in [
        "seeswitch.v1.Tasks",
        "seeswitch.v1.Teaching",
        "seeswitch.v1.Execution",
        "seeswitch.v1.History",
        "seeswitch.v1.Principals",
        "grpc.health.v1.Health",
    ] {
        assert!(services.lines().any(|l| l == s), "{s} not in {services}");
    }
    let health = grpc(&[
        "-cacert",
        ca,
        "-d",
        r#"{"service":""}"#,
        &target,
        "grpc.health.v1.Health/Check",
    ]);
    assert!(
        String::from_utf8_lossy(&health.stdout).contains("\"SERVING\""),
        "{health:?}"
    );
    let create = r#"{"task":"t1","name":"from grpcurl","command_id":"c1"}"#;
    let refused = grpc(&[
        "-cacert",
        ca,
        "-d",
        create,
        &target,
        "seeswitch.v1.Tasks/CreateTask",
    ]);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("Unauthenticated"),
        "{refused:?}"
    );
    let bearer = format!("authorization: Bearer {token}");
    let created = grpc(&[
        "-cacert",
        ca,
        "-H",
        &bearer,
        "-d",
        create,
        &target,
        "seeswitch.v1.Tasks/CreateTask",
    ]);
    assert!(created.status.success(), "{created:?}");

    let m = scrape(metrics_port);
    assert!(m["seeswitch_appends_total"] >= 1.0, "{m:?}");
    assert!(m["seeswitch_refused_calls_total"] >= 1.0, "{m:?}");
    assert!(m["seeswitch_store_events"] >= 3.0, "{m:?}"); // 2 principal events + TaskCreated
    assert!(m["seeswitch_store_size_bytes"] > 0.0, "{m:?}");
    assert_eq!(m["seeswitch_active_sessions"], 0.0);
    assert_eq!(
        m["seeswitch_decision_latency_seconds_bucket{le=\"+Inf\"}"],
        m["seeswitch_decision_latency_seconds_count"]
    );

    // SIGTERM: in-flight calls finish, the process exits 0, the store is sound.
    let status = server.terminate();
    assert!(status.success(), "{status:?}");
    let verify =
        run_ok(Command::new(bin()).args(["store", "verify", "--store", store.to_str().unwrap()]));
    assert!(verify.contains("OK: no faults"), "{verify}");
    assert!(verify.contains("PrincipalAdded"), "{verify}");
}
