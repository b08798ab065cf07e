//! A store written before the crates were split (`tests/fixtures/store-v1/`, made by
//! `write_store_fixture` at commit 4d3c6f2) still opens, verifies and replays to the same
//! graphs — served by today's `seeswitch serve` — and its `attn` classifier still decodes to
//! the same bytes.
//!
//! To write the fixture again (only when the store's format changes on purpose, with a
//! migration): `cargo test --test store_fixture -- --ignored write_store_fixture`.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::process::{bin, free_port, run_ok, Running};
use common::{header, raise, samples, Server};
use prost::Message;
use seeswitch_client::{Endpoint, GraphAt, TeachClient};
use seeswitch_proto::v1::{AnomalyRequest, RecordingHeader};

const TASK: &str = "peg";

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store-v1")
}

/// What the fixture's store replays to: the encoded graph at every version (BLAKE3, hex) and
/// each decision state's classifier at the last version.
#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Expected {
    graphs: BTreeMap<u64, String>,
    classifiers: BTreeMap<String, String>,
}

async fn replayed(endpoint: &Endpoint) -> Expected {
    let mut teach = TeachClient::connect(endpoint).await.unwrap();
    let latest = teach.graph(TASK, GraphAt::Latest).await.unwrap();
    let mut graphs = BTreeMap::new();
    for version in 1..=latest.version {
        let graph = teach.graph(TASK, GraphAt::Version(version)).await.unwrap();
        let digest = blake3::hash(&graph.encode_to_vec()).to_hex().to_string();
        graphs.insert(version, digest);
    }
    let classifiers = latest
        .decision_states
        .iter()
        .map(|ds| (ds.id.clone(), ds.classifier.clone()))
        .collect();
    Expected {
        graphs,
        classifiers,
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_written_before_the_split_opens_verifies_and_replays_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    copy_dir(&fixture().join("store"), &store);
    let expected: Expected =
        serde_json::from_slice(&std::fs::read(fixture().join("expected.json")).unwrap()).unwrap();

    let verify = run_ok(
        Command::new(bin())
            .args(["store", "verify", "--store"])
            .arg(&store),
    );
    assert!(verify.contains("OK: no faults"), "{verify}");

    let auditor = common::process::add_principal(&store, "auditor:fixture", &["auditor"]);
    let port = free_port();
    let mut server = Running(
        Command::new(bin())
            .args(["serve", "--no-execution", "--store"])
            .arg(&store)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    let endpoint = Endpoint::new(format!("http://127.0.0.1:{port}"), auditor);
    assert_eq!(replayed(&endpoint).await, expected);
    assert!(server.terminate().success());

    // The classifier's bytes decode, and encode again to the same bytes.
    use seeswitch_store::{BlobStore, SledStore, StoreOptions};
    let opened = SledStore::open(&store, StoreOptions::default()).unwrap();
    for digest in expected.classifiers.values() {
        let digest: seeswitch_digest::Digest = digest.parse().unwrap();
        let bytes = opened
            .get_blob(&digest)
            .unwrap()
            .expect("the classifier's blob");
        let classifier = seeswitch_switcher::TrainedClassifier::from_bytes(&bytes).unwrap();
        assert_eq!(classifier.to_bytes(), bytes);
    }
}

/// Writes `tests/fixtures/store-v1/`: task "peg" with a demonstration, an anomaly confirmed
/// and a recovery that inserts decision state "d1", whose `attn` classifier is trained.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "writes the checked-in fixture"]
async fn write_store_fixture() {
    use seeswitch_switcher::{Method, SwitcherConfig};
    let config = SwitcherConfig {
        method: Method::Attn,
        ..SwitcherConfig::default()
    };
    let server = Server::start_configured(Some(config), Default::default()).await;
    let teacher = server.teacher("alice");
    let mut teach = TeachClient::connect(&teacher).await.unwrap();
    teach.create_task(TASK, "peg pick", 10, "c0").await.unwrap();
    teach
        .record_demonstration(header(TASK, "c1", "d0", "s0"), samples(60, 1))
        .await
        .unwrap();
    teach
        .raise_anomaly(raise("c2", "a1", "s0", 40))
        .await
        .unwrap();
    let confirm = AnomalyRequest {
        task: TASK.into(),
        command_id: "c3".into(),
        expected_version: 0,
        anomaly: "a1".into(),
    };
    teach.confirm_anomaly(confirm).await.unwrap();
    let recovery = RecordingHeader {
        anomaly: "a1".into(),
        new_ds: "d1".into(),
        tail: "s0b".into(),
        ..header(TASK, "c4", "r1", "s1")
    };
    teach
        .record_demonstration(recovery, samples(40, 7))
        .await
        .unwrap();
    let trained = tokio::time::timeout(Duration::from_secs(300), async {
        loop {
            let g = teach.graph(TASK, GraphAt::Latest).await.unwrap();
            if g.decision_states.iter().all(|ds| !ds.classifier.is_empty()) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    });
    trained.await.expect("the attn classifier within 5 minutes");
    let expected = replayed(&teacher).await;
    let kept = server.stop_keeping_dir().await;
    let store_dir = kept.path().join("store");

    let out = fixture();
    let _ = std::fs::remove_dir_all(&out);
    copy_dir(&store_dir, &out.join("store"));
    let json = serde_json::to_string_pretty(&expected).unwrap();
    std::fs::write(out.join("expected.json"), json + "\n").unwrap();
}
