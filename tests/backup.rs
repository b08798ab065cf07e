//! A live backup while 4 teachers append over gRPC, taken through `Admin.Backup`; restored by
//! `seeswitch store restore` (which verifies it); every task replays to the same graph as the
//! source at the backup's position.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use common::{header, samples, seeswitch, Server};
use seeswitch_client::TeachClient;
use seeswitch_proto::v1 as pb;
use seeswitch_server::api::{graph_to_pb, ServeOptions};
use seeswitch_server::principals::Role;
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_store::{Direction, EventStore};
use seeswitch_store_log::{LogOptions, LogStore};

const WRITERS: usize = 4;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_live_backup_restores_verifies_and_replays_to_the_same_graphs() {
    let backups = tempfile::tempdir().unwrap();
    let options = ServeOptions {
        backup_dir: Some(backups.path().to_path_buf()),
        ..ServeOptions::default()
    };
    let server = Server::start_with(false, options).await;
    let stop = Arc::new(AtomicBool::new(false));
    let mut writers = Vec::new();
    for w in 0..WRITERS {
        let mut c = TeachClient::connect(&server.teacher(&format!("w{w}")))
            .await
            .unwrap();
        let stop = stop.clone();
        writers.push(tokio::spawn(async move {
            let task = format!("task-{w}");
            c.create_task(&task, "backup load", 0, &format!("c-create-{w}"))
                .await
                .unwrap();
            c.record_demonstration(
                header(&task, &format!("c-demo-{w}"), "d0", "s0"),
                samples(30, w as u8),
            )
            .await
            .unwrap();
            let mut n = 0u32;
            // Rollouts with fresh frames (new blobs) until the backup is done, and a few more.
            while !stop.load(Ordering::Relaxed) || n < 8 {
                let seed = (w as u32 * 50 + n) as u8;
                c.record_rollout(
                    header(&task, &format!("c-r{w}-{n}"), &format!("r{n}"), "s0"),
                    samples(20, seed),
                )
                .await
                .unwrap();
                n += 1;
            }
            n
        }));
    }
    // Let every writer get going (its task and a few rollouts), then back up while they append.
    let started = |w: usize| {
        let v = server.store.stream_version(&format!("task-{w}")).unwrap();
        v.is_some_and(|v| v >= 4)
    };
    while !(0..WRITERS).all(started) {
        // Event ids are global: a writer that failed would otherwise leave this loop waiting.
        assert!(writers.iter().all(|h| !h.is_finished()), "a writer failed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let admin = server.endpoint("admin:ops", &[Role::Admin]);
    let mut client =
        pb::admin_client::AdminClient::new(seeswitch_client::connect(&admin).await.unwrap());
    let r = client
        .backup(pb::BackupRequest {
            name: "live-1".into(),
        })
        .await
        .unwrap()
        .into_inner();
    stop.store(true, Ordering::Relaxed);
    let rollouts: u32 = futures_sum(writers).await;
    assert!(rollouts >= 8 * WRITERS as u32);
    assert!(
        server.store.head() > r.position,
        "writers appended after the backup's position ({} ≤ {})",
        server.store.head(),
        r.position
    );
    assert!(r.blobs > 0);
    // Refusals: a bad name, a taken one.
    for (name, code) in [
        ("../escape", tonic::Code::InvalidArgument),
        ("live-1", tonic::Code::AlreadyExists),
    ] {
        let s = client
            .backup(pb::BackupRequest { name: name.into() })
            .await
            .unwrap_err();
        assert_eq!(s.code(), code, "{name}");
    }

    let restored_dir = server.dir().join("restored");
    let out = seeswitch(&[
        "store",
        "restore",
        "--from",
        &r.path,
        "--to",
        restored_dir.to_str().unwrap(),
    ]);
    assert!(out.contains("OK: no faults"), "{out}");

    let restored: Arc<dyn EventStore> =
        Arc::new(LogStore::open(&restored_dir, LogOptions::default()).unwrap());
    assert_eq!(restored.head(), r.position);
    let source: Arc<dyn EventStore> = server.store.clone();
    assert_eq!(
        restored.read_all(0, 100_000).unwrap(),
        source.read_all(0, r.position as usize).unwrap()
    );
    let (at_source, at_restored) = (
        Projection::new(source.clone(), 0),
        Projection::new(restored.clone(), 0),
    );
    let mut compared = 0;
    for (task, _) in restored.streams().unwrap() {
        if task.starts_with('$') {
            continue;
        }
        // The task's version at the backup's position: its events below that position.
        let version = source
            .read_stream(&task, 0, Direction::Forward, 100_000)
            .unwrap()
            .iter()
            .filter(|e| e.position < r.position)
            .count() as u64;
        let want = at_source.graph(&task, AsOf::Version(version)).unwrap();
        let got = at_restored.graph(&task, AsOf::Latest).unwrap();
        assert_eq!(graph_to_pb(&got), graph_to_pb(&want), "{task}");
        // Time travel too: timestamps were kept.
        let mid = restored
            .read_stream(&task, version / 2, Direction::Forward, 1)
            .unwrap()[0]
            .recorded_at_us;
        assert_eq!(
            graph_to_pb(&at_restored.graph(&task, AsOf::Time(mid)).unwrap()),
            graph_to_pb(&at_source.graph(&task, AsOf::Time(mid)).unwrap())
        );
        compared += 1;
    }
    assert_eq!(compared, WRITERS);
    server.stop().await;
}

async fn futures_sum(handles: Vec<tokio::task::JoinHandle<u32>>) -> u32 {
    let mut total = 0;
    for h in handles {
        total += h.await.unwrap();
    }
    total
}
