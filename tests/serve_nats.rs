//! `seeswitch serve --store nats://…`: the deployable server on a 3-node R3 JetStream
//! cluster on loopback. A teacher teaches and a robot executes through it; kill -9 of the
//! server and of the stream's JetStream leader lose nothing acknowledged; the next server
//! (after the dead one's lease lapses) closes the session with what it executed; a second
//! server on a held log refuses to start; `store verify`, `store migrate` and `store backup`
//! work on it.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::kinematic::open;
use common::process::{add_principal, bin, free_port, run_ok, Running};
use seeswitch_client::Endpoint;
use seeswitch_proto::v1::{execute_request::Msg, ExecuteOpen, ExecuteRequest};
use seeswitch_store::{EventStore, SledStore, StoreOptions};
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// `serve` on the JetStream log `store`, its embedding cache in `cache` (by default a
/// JetStream store's cache goes to the working directory).
fn serve(store: &str, cache: &Path, port: u16) -> Running {
    let mut s = Running(
        Command::new(bin())
            .args(["serve", "--store", store])
            .arg("--embedding-cache")
            .arg(cache)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .env("RUST_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    s.wait_listening(port);
    s
}

fn nats_store(cluster: &LocalCluster, stream: &str) -> NatsStore {
    NatsStore::open(NatsOptions {
        stream: stream.into(),
        ..NatsOptions::new(&cluster.url())
    })
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_served_jetstream_log_survives_kill_9_of_the_server_and_of_its_stream_leader() {
    use seeswitch_domain::session::SessionOutcome;
    use seeswitch_migrations::Schema;

    let dir = tempfile::tempdir().unwrap();
    let mut cluster = LocalCluster::start(&dir.path().join("nats"), 3).unwrap();
    let store = format!("{}#LAB", cluster.url());
    let cache = dir.path().join("embeddings");
    let teacher = add_principal(Path::new(&store), "teacher:alice", &["teacher"]);
    let robot_token = add_principal(Path::new(&store), "robot:fr3", &["robot"]);
    let port = free_port();
    let mut server = serve(&store, &cache, port);
    let at = |port: u16, token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    common::kinematic::teach_peg(&at(port, &teacher)).await;

    // A second server on the held log refuses, naming the holder.
    let second = Command::new(bin())
        .args(["serve", "--store", &store, "--no-execution"])
        .args(["--listen", &format!("127.0.0.1:{}", free_port())])
        .output()
        .unwrap();
    assert!(!second.status.success());
    let said = String::from_utf8_lossy(&second.stderr);
    assert!(said.contains("holds this JetStream log"), "{said}");

    let connect = |port: u16| {
        let endpoint = at(port, &robot_token);
        async move {
            seeswitch_proto::v1::execution_client::ExecutionClient::new(
                seeswitch_client::connect(&endpoint).await.unwrap(),
            )
        }
    };
    let req = |m| ExecuteRequest { msg: Some(m) };
    let executed = 30u64;
    let session =
        common::kinematic::execute_steps(&at(port, &robot_token), "crashy", executed).await;
    // Past the chunk window; then the server and the log's leader die without a word.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    drop(session);
    let leader = cluster
        .stream_leader("LAB")
        .expect("the stream has a leader");
    cluster.kill(leader);

    // The next server waits out the dead one's lease, then takes the session over.
    let port = free_port();
    let mut server = serve(&store, &cache, port);
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tx.try_send(req(Msg::Open(ExecuteOpen {
        resume: true,
        ..open("crashy")
    })))
    .unwrap();
    let resumed = connect(port)
        .await
        .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap_err();
    assert_eq!(
        resumed.code(),
        tonic::Code::FailedPrecondition,
        "{resumed:?}"
    );
    assert!(resumed.message().contains("interrupted"), "{resumed:?}");
    assert!(server.terminate().success());

    let verify = run_ok(Command::new(bin()).args(["store", "verify", "--store", &store]));
    assert!(verify.contains("OK: no faults"), "{verify}");
    let log = nats_store(&cluster, "LAB");
    let record = seeswitch_server::execution::read_session(&log, &Schema::seeswitch(), "crashy")
        .unwrap()
        .expect("the session's record");
    assert_eq!(
        record.steps().count() as u64,
        executed,
        "every executed step"
    );
    let (outcome, _) = record.finished().expect("closed by the next server");
    assert_eq!(outcome, SessionOutcome::Interrupted);
}

#[test]
fn a_sled_store_migrates_to_jetstream_and_back_and_the_jetstream_log_backs_up_with_every_position_id_time_and_blob(
) {
    let dir = tempfile::tempdir().unwrap();
    let cluster = LocalCluster::start(&dir.path().join("nats"), 3).unwrap();
    let sled = dir.path().join("sled");
    run_ok(
        Command::new(bin())
            .args(["store", "append-loop", "--count", "40", "--store"])
            .arg(&sled),
    );
    let nats = format!("{}#MOVED", cluster.url());
    let out = run_ok(
        Command::new(bin())
            .args(["store", "migrate", "--from"])
            .arg(&sled)
            .args(["--to", &nats]),
    );
    assert!(out.contains("OK: no faults"), "{out}");
    let back = dir.path().join("back");
    let out = run_ok(
        Command::new(bin())
            .args(["store", "migrate", "--from", &nats, "--to"])
            .arg(&back),
    );
    assert!(out.contains("OK: no faults"), "{out}");
    // An offline backup of the JetStream log restores to the same log.
    let backup = dir.path().join("backup");
    run_ok(
        Command::new(bin())
            .args(["store", "backup", "--store", &nats, "--to"])
            .arg(&backup),
    );
    let restored = dir.path().join("restored");
    let out = run_ok(
        Command::new(bin())
            .args(["store", "restore", "--from"])
            .arg(&backup)
            .arg("--to")
            .arg(&restored),
    );
    assert!(out.contains("OK: no faults"), "{out}");
    // A log that holds events is not a migration's target.
    let again = Command::new(bin())
        .args(["store", "migrate", "--from"])
        .arg(&sled)
        .args(["--to", &nats])
        .output()
        .unwrap();
    assert!(!again.status.success());

    let original = SledStore::open(&sled, StoreOptions::default()).unwrap();
    let log = original.read_all(0, usize::MAX).unwrap();
    assert!(log.len() > 40, "{} events", log.len());
    let moved = nats_store(&cluster, "MOVED");
    assert_eq!(
        moved.read_all(0, usize::MAX).unwrap(),
        log,
        "positions, ids, times"
    );
    let returned = SledStore::open(&back, StoreOptions::default()).unwrap();
    assert_eq!(returned.read_all(0, usize::MAX).unwrap(), log);
    let restored = SledStore::open(&restored, StoreOptions::default()).unwrap();
    assert_eq!(
        restored.read_all(0, usize::MAX).unwrap(),
        log,
        "backup of the JetStream log"
    );
    use seeswitch_store::BlobStore;
    for digest in log.iter().flat_map(|e| &e.event.blob_refs) {
        assert_eq!(
            moved.get_blob(digest).unwrap(),
            original.get_blob(digest).unwrap()
        );
    }
}
