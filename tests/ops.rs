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

/// A damaged store: `store verify` and `serve` say the store is corrupt, where, and to
/// restore it from a backup; exit non-zero; and do not panic. On the log store (the default),
/// a flipped byte in the first of several appends (the tail's own cases are the store's unit
/// tests); on a sled store, its config made not UTF-8 ("created using a sled version earlier
/// than 0.29") and given a value that does not parse (the log's own flips are the store's
/// unit test).
#[test]
fn a_store_with_a_flipped_byte_is_reported_corrupt_without_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    let sled = dir.path().join("sled");
    for (store, names) in [
        (
            format!("log:{}", log.display()),
            &["admin:root", "teacher:a", "teacher:b"][..],
        ),
        (format!("sled:{}", sled.display()), &["admin:root"][..]),
    ] {
        for name in names {
            let role = if name.starts_with("admin") {
                "admin"
            } else {
                "teacher"
            };
            run_ok(Command::new(bin()).args([
                "principal",
                "add",
                "--store",
                &store,
                "--name",
                name,
                "--role",
                role,
            ]));
        }
    }
    let cases = [
        (&log, "00000000.log", 24 + 12, 0x01),
        (&sled, "conf", 3, 0xff),
        (&sled, "conf", 15, 0x5a),
    ];
    for (store, file, offset, mask) in cases {
        let damaged = dir.path().join(format!("damaged-{file}-{offset}"));
        std::fs::create_dir(&damaged).unwrap();
        for entry in std::fs::read_dir(store).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_file() {
                std::fs::copy(entry.path(), damaged.join(entry.file_name())).unwrap();
            }
        }
        let mut bytes = std::fs::read(damaged.join(file)).unwrap();
        bytes[offset] ^= mask;
        std::fs::write(damaged.join(file), bytes).unwrap();
        assert_reported_corrupt(damaged.to_str().unwrap(), file);
    }
}

/// `store verify` and `serve` on the damaged store at `at` fail, naming it and what to do.
fn assert_reported_corrupt(at: &str, file: &str) {
    let port = free_port().to_string();
    let listen = format!("127.0.0.1:{port}");
    let serve = ["serve", "--store", at, "--listen", &listen];
    for args in [&["store", "verify", "--store", at][..], &serve[..]] {
        let out = Command::new(bin()).args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{args:?} on damaged {file}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert!(
            stderr.contains(at) && stderr.contains("restore the store from a backup"),
            "{args:?} on damaged {file}: {stderr}"
        );
    }
}

/// On the command line a token that never expires is one without `--expires-in-days`; 0 is
/// refused with that advice (not the API's "0 for never"), and stores nothing.
#[test]
fn principal_add_with_zero_days_says_to_leave_the_flag_out() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let out = Command::new(bin())
        .args(["principal", "add", "--store", store.to_str().unwrap()])
        .args([
            "--name",
            "admin:root",
            "--role",
            "admin",
            "--expires-in-days",
            "0",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("leave the flag out"), "{stderr}");
    assert!(!stderr.contains("0 for never"), "{stderr}");
}
