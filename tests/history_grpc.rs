//! The History service over real gRPC on loopback, on a real sled store.

use std::sync::Arc;

use seeswitch_client::{ClientError, HistoryClient};
use seeswitch_server::store::{EventStore, ExpectedVersion, NewEvent, SledStore, StoreOptions};

fn ev(id: &str) -> NewEvent {
    NewEvent {
        id: id.into(),
        event_type: "TaskCreated".into(),
        schema_version: 2,
        actor: "teacher:alice/kinesthetic".into(),
        correlation_id: "c1".into(),
        payload: vec![],
        blob_refs: vec![],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn read_subscribe_and_errors_over_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(SledStore::open(dir.path(), StoreOptions::default()).unwrap());
    for i in 0..5 {
        store.append(&format!("task-{}", i % 2), ExpectedVersion::Any, vec![ev(&format!("e{i}"))]).unwrap();
    }
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(seeswitch_server::api::serve(store.clone(), listener, async {
        let _ = stopped.await;
    }));
    let mut client = HistoryClient::connect(format!("http://{addr}")).await.unwrap();

    let (events, head) = client.read_all(1, 3).await.unwrap();
    assert_eq!(head, 5);
    assert_eq!(events.iter().map(|e| e.position).collect::<Vec<_>>(), [1, 2, 3]);
    assert_eq!(events[0].actor, "teacher:alice/kinesthetic");

    let back = client.read_stream("task-0", 2, true, 10).await.unwrap();
    assert_eq!(back.iter().map(|e| e.version).collect::<Vec<_>>(), [2, 1, 0]);

    // Catch up from 3, then live: appends made after subscribing arrive in order, once.
    let mut sub = client.subscribe("", 3).await.unwrap();
    let writer = {
        let store = store.clone();
        tokio::task::spawn_blocking(move || {
            for i in 5..40 {
                store.append("task-live", ExpectedVersion::Any, vec![ev(&format!("e{i}"))]).unwrap();
            }
        })
    };
    for want in 3..40u64 {
        let e = sub.message().await.unwrap().expect("stream open");
        assert_eq!(e.position, want);
    }
    writer.await.unwrap();

    match client.read_stream("no-such-task", 0, false, 1).await {
        Err(ClientError::Status(s)) => {
            assert_eq!(s.code(), tonic::Code::NotFound);
            assert!(s.message().contains("no-such-task"), "{}", s.message());
        }
        other => panic!("expected NOT_FOUND, got {other:?}"),
    }
    match client.read_stream("", 0, false, 1).await {
        Err(ClientError::Status(s)) => assert_eq!(s.code(), tonic::Code::InvalidArgument),
        other => panic!("expected INVALID_ARGUMENT, got {other:?}"),
    }
    stop.send(()).unwrap();
    drop(sub);
    server.await.unwrap().unwrap();
}
