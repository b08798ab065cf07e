//! `seeswitch serve --store nats://…`: the deployable server on a 3-node R3 JetStream
//! cluster on loopback. Two servers serve one log: robots execute and a teacher teaches
//! through both; kill -9 of the stream's JetStream leader and of one server lose nothing
//! acknowledged, and the other server takes over the dead one's sessions, which their robots
//! resume there; a second server with a live one's id refuses to start; `store verify`,
//! `store migrate` and `store backup` work on it.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::kinematic::open;
use common::process::{add_principal, bin, free_port, run_ok, Running};
use seeswitch_client::Endpoint;
use seeswitch_store::{EventStore, SledStore, StoreOptions};
use seeswitch_store_log::{LogOptions, LogStore};
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

fn nats_store(cluster: &LocalCluster, stream: &str) -> NatsStore {
    NatsStore::open(NatsOptions {
        stream: stream.into(),
        ..NatsOptions::new(&cluster.url())
    })
    .unwrap()
}

/// What the fault test runs through: the cluster, the log's location, principals, and the
/// servers' embedding cache.
struct Lab {
    _dir: tempfile::TempDir,
    cluster: LocalCluster,
    store: String,
    cache: std::path::PathBuf,
    teacher: String,
    robot: String,
}

impl Lab {
    fn start() -> Lab {
        let dir = tempfile::tempdir().unwrap();
        let cluster = LocalCluster::start(&dir.path().join("nats"), 3).unwrap();
        let store = format!("{}#LAB", cluster.url());
        let teacher = add_principal(Path::new(&store), "teacher:alice", &["teacher"]);
        let robot = add_principal(Path::new(&store), "robot:fr3", &["robot"]);
        let cache = dir.path().join("embeddings");
        Lab {
            _dir: dir,
            cluster,
            store,
            cache,
            teacher,
            robot,
        }
    }

    /// `serve` as server `id` on the lab's log, at `port`.
    fn serve(&self, id: &str, port: u16) -> Running {
        let mut s = Running(
            Command::new(bin())
                .args(["serve", "--store", &self.store, "--server-id", id])
                .arg("--embedding-cache")
                .arg(&self.cache)
                .args(["--listen", &format!("127.0.0.1:{port}")])
                .env("RUST_LOG", "warn")
                .spawn()
                .unwrap(),
        );
        s.wait_listening(port);
        s
    }
}

fn at(port: u16, token: &str) -> Endpoint {
    Endpoint::new(format!("http://127.0.0.1:{port}"), token)
}

/// A robot of the fault test: session `session` on task "peg" at 8 Hz through `first`,
/// failing over to `then`.
async fn robot_run(
    first: Endpoint,
    then: Endpoint,
    session: String,
) -> seeswitch_client::ExecutionReport {
    let mut exec = common::kinematic::executor(&first)
        .await
        .fallback(&then)
        .unwrap()
        .rate(8.0);
    let mut robot = common::kinematic::robot(0);
    exec.run(open(&session), &mut robot, 200)
        .await
        .unwrap_or_else(|e| panic!("session {session}: {e}"))
}

/// Two servers over one JetStream log: four robots execute and a teacher teaches through
/// both; the stream's JetStream leader and then one server are killed with -9. Every
/// acknowledged event is in the log once, the dead server's sessions resume on the other
/// (their robots fail over to it) and go on to their end, `store verify` passes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_servers_serve_one_log_and_a_killed_ones_sessions_resume_on_the_other() {
    use seeswitch_domain::session::{SessionEvent, SessionOutcome};
    use seeswitch_migrations::Schema;

    let mut lab = Lab::start();
    let (port_a, port_b) = (free_port(), free_port());
    let mut a = lab.serve("lab-a", port_a);
    let mut b = lab.serve("lab-b", port_b);
    common::kinematic::teach_peg(&at(port_a, &lab.teacher)).await;

    // One id is one live server.
    let twin = Command::new(bin())
        .args(["serve", "--store", &lab.store, "--server-id", "lab-a"])
        .args([
            "--no-execution",
            "--listen",
            &format!("127.0.0.1:{}", free_port()),
        ])
        .output()
        .unwrap();
    assert!(!twin.status.success());
    let said = String::from_utf8_lossy(&twin.stderr);
    assert!(said.contains(&format!("127.0.0.1:{port_a}")), "{said}");

    let (ea, eb) = (at(port_a, &lab.robot), at(port_b, &lab.robot));
    let mut robots = Vec::new();
    for i in 0..4 {
        let (first, then) = match i % 2 {
            0 => (ea.clone(), eb.clone()),
            _ => (eb.clone(), ea.clone()),
        };
        robots.push(tokio::spawn(robot_run(first, then, format!("fleet-{i}"))));
    }
    // The teacher teaches through the other server meanwhile.
    let mut teach = seeswitch_client::TeachClient::connect(&at(port_b, &lab.teacher))
        .await
        .unwrap();
    teach.create_task("bolt", "bolt", 10, "b0").await.unwrap();
    use common::kinematic::{header, samples};
    let demo = |c: &str, r: &str| seeswitch_proto::v1::RecordingHeader {
        task: "bolt".into(),
        ..header(c, r, "s0")
    };
    teach
        .record_demonstration(demo("b1", "bolt-d0"), samples(0, 0, 20))
        .await
        .unwrap();

    tokio::time::sleep(Duration::from_millis(2500)).await;
    let leader = lab.cluster.stream_leader("LAB").expect("a stream leader");
    lab.cluster.kill(leader);
    a.0.kill().unwrap();
    a.0.wait().unwrap();
    teach.create_task("nut", "nut", 10, "n0").await.unwrap();
    let nut = seeswitch_proto::v1::RecordingHeader {
        task: "nut".into(),
        ..header("n1", "nut-d0", "s0")
    };
    teach
        .record_demonstration(nut, samples(0, 0, 20))
        .await
        .unwrap();

    let mut reports = Vec::new();
    for r in robots {
        reports.push(r.await.unwrap());
    }
    for (i, r) in reports.iter().enumerate() {
        assert!(r.done, "fleet-{i} went on to its end: {r:?}");
    }
    assert!(
        reports[0].resumed > 0 && reports[2].resumed > 0,
        "the killed server's robots resumed elsewhere"
    );
    // The killed server comes back; a clean stop of the other hands its open session over.
    let port_a = free_port();
    let mut a = lab.serve("lab-a", port_a);
    let left = common::kinematic::execute_steps(&at(port_b, &lab.robot), "handover", 10).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(b.terminate().success());
    drop(left);
    let after = common::kinematic::resume_to_end(
        &at(port_a, &lab.robot),
        "handover",
        10,
        Duration::from_secs(30),
    )
    .await;
    assert!(after > 0, "the robot went on on the other server");
    assert!(a.terminate().success());

    let verify = run_ok(Command::new(bin()).args(["store", "verify", "--store", &lab.store]));
    assert!(verify.contains("OK: no faults"), "{verify}");
    let log = nats_store(&lab.cluster, "LAB");
    let mut ids = Vec::new();
    loop {
        let page = log.read_all(ids.len() as u64, 1000).unwrap();
        if page.is_empty() {
            break;
        }
        ids.extend(page.into_iter().map(|e| e.event.id));
    }
    let mut once = ids.clone();
    once.sort_unstable();
    once.dedup();
    assert_eq!(once.len(), ids.len(), "every event once");
    for command in ["b1/", "n1/"] {
        assert!(
            ids.iter().any(|i| i.starts_with(command)),
            "{command}: acknowledged teaching is in the log"
        );
    }
    for i in 0..4 {
        let session = format!("fleet-{i}");
        let record =
            seeswitch_server::execution::read_session(&log, &Schema::seeswitch(), &session)
                .unwrap()
                .expect("a record");
        let seqs: Vec<u64> = record.steps().map(|s| s.seq).collect();
        assert_eq!(
            seqs,
            (0..seqs.len() as u64).collect::<Vec<_>>(),
            "{session}: each step once"
        );
        assert_eq!(
            record.finished().map(|f| f.0),
            Some(SessionOutcome::Done),
            "{session}"
        );
        let taken = record
            .events
            .iter()
            .any(|(_, e)| matches!(e, SessionEvent::ExecutionTakenOver { server, from } if server == "lab-b" && from == "lab-a"));
        assert_eq!(
            taken,
            i % 2 == 0,
            "{session}: taken over from lab-a by lab-b"
        );
    }
    let handed = seeswitch_server::execution::read_session(&log, &Schema::seeswitch(), "handover")
        .unwrap()
        .expect("a record");
    assert_eq!(handed.finished().map(|f| f.0), Some(SessionOutcome::Done));
    assert_eq!(
        handed.server(),
        "lab-a",
        "handed over by the server that stopped"
    );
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
            .arg(format!("sled:{}", sled.display())),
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
    // A bare directory is a new log store: sled -> JetStream -> the log store.
    let returned = LogStore::open(&back, LogOptions::default()).unwrap();
    assert_eq!(returned.read_all(0, usize::MAX).unwrap(), log);
    let restored = LogStore::open(&restored, LogOptions::default()).unwrap();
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
