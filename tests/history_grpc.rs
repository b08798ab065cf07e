//! The History service over real gRPC on loopback, on a real sled store.

mod common;

use common::Server;
use seeswitch_client::{ClientError, HistoryClient};
use seeswitch_store::{EventStore, ExpectedVersion, NewEvent};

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
    let server = Server::start().await;
    let store = server.store.clone();
    // The auditor's principal events come first: positions below are relative to them.
    let auditor = server.auditor();
    let base = store.head();
    for i in 0..5 {
        store
            .append(
                &format!("task-{}", i % 2),
                ExpectedVersion::Any,
                vec![ev(&format!("e{i}"))],
            )
            .unwrap();
    }
    let mut client = HistoryClient::connect(&auditor).await.unwrap();

    let (events, head) = client.read_all(base + 1, 3).await.unwrap();
    assert_eq!(head, base + 5);
    assert_eq!(
        events.iter().map(|e| e.position).collect::<Vec<_>>(),
        [base + 1, base + 2, base + 3]
    );
    assert_eq!(events[0].actor, "teacher:alice/kinesthetic");

    let back = client.read_stream("task-0", 2, true, 10).await.unwrap();
    assert_eq!(
        back.iter().map(|e| e.version).collect::<Vec<_>>(),
        [2, 1, 0]
    );

    // Catch up from 3, then live: appends made after subscribing arrive in order, once.
    let mut sub = client.subscribe("", base + 3).await.unwrap();
    let writer = {
        let store = store.clone();
        tokio::task::spawn_blocking(move || {
            for i in 5..40 {
                store
                    .append(
                        "task-live",
                        ExpectedVersion::Any,
                        vec![ev(&format!("e{i}"))],
                    )
                    .unwrap();
            }
        })
    };
    for want in base + 3..base + 40 {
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
    drop(sub);
    server.stop().await;
}

/// `History.Audit`: the task events as people read them — a teacher may read them, a robot
/// may not — up to the head, or live with `follow`; a filter that cannot match is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn audit_lines_name_who_did_what_follow_live_and_refuse_bad_filters() {
    use common::{header, samples};
    use seeswitch_client::TeachClient;
    use seeswitch_proto::v1::AuditRequest;

    let server = Server::start().await;
    let mut teach = TeachClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    teach
        .create_task("peg", "peg pick", 10, "c0")
        .await
        .unwrap();
    let mut history = HistoryClient::connect(&server.teacher("bob"))
        .await
        .unwrap();
    let of_peg = AuditRequest {
        task: "peg".into(),
        ..Default::default()
    };
    // Up to the head: the stream ends.
    let mut lines = history.audit(of_peg.clone()).await.unwrap();
    let created = lines
        .message()
        .await
        .unwrap()
        .expect("the task's first event");
    assert_eq!(
        (
            created.kind.as_str(),
            created.actor.as_str(),
            created.version
        ),
        ("TaskCreated", "teacher:alice", 1)
    );
    assert!(created.what.contains("peg pick"), "{}", created.what);
    assert!(lines.message().await.unwrap().is_none());

    // Live: a demonstration recorded after asking arrives, with its modality.
    let mut live = history
        .audit(AuditRequest {
            follow: true,
            kinds: vec!["DemonstrationRecorded".into()],
            ..of_peg.clone()
        })
        .await
        .unwrap();
    teach
        .record_demonstration(header("peg", "c1", "d0", "s0"), samples(20, 3))
        .await
        .unwrap();
    let demo = tokio::time::timeout(std::time::Duration::from_secs(30), live.message())
        .await
        .expect("the demonstration arrives live")
        .unwrap()
        .unwrap();
    assert_eq!(
        (demo.kind.as_str(), demo.modality.as_str(), demo.version),
        ("DemonstrationRecorded", "kinesthetic", 2)
    );

    let refused = |r: Result<_, ClientError>| match r {
        Err(ClientError::Status(s)) => (s.code(), s.message().to_string()),
        Ok(_) => panic!("accepted"),
        Err(e) => panic!("{e}"),
    };
    let (code, message) = refused(
        history
            .audit(AuditRequest {
                kinds: vec!["Demonstration".into()],
                ..Default::default()
            })
            .await,
    );
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(message.contains("DemonstrationRecorded"), "{message}");
    let (code, _) = refused(
        history
            .audit(AuditRequest {
                since_us: 10,
                until_us: 10,
                ..Default::default()
            })
            .await,
    );
    assert_eq!(code, tonic::Code::InvalidArgument);
    let (code, message) = refused(
        history
            .audit(AuditRequest {
                task: "pge".into(),
                ..Default::default()
            })
            .await,
    );
    assert_eq!(code, tonic::Code::NotFound, "a typo of a task: {message}");
    let mut robot = HistoryClient::connect(&server.robot("arm")).await.unwrap();
    let (code, _) = refused(robot.audit(of_peg).await);
    assert_eq!(code, tonic::Code::PermissionDenied);
    drop(live);
    server.stop().await;
}

/// `History.ReplaySession` and `ListSessions` on a server without execution: the list is
/// readable (empty here) by a teacher, not by a robot; a replay is UNAVAILABLE with what to do
/// instead, and a request that names no session or two versions is the caller's mistake.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replays_need_execution_and_a_session_and_lists_need_a_reading_role() {
    use seeswitch_proto::v1::ReplayRequest;

    let server = Server::start().await;
    let mut teacher = HistoryClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    let page = teacher.list_sessions("", "").await.unwrap();
    assert!(page.sessions.is_empty() && !page.more, "{page:?}");
    let mut robot = HistoryClient::connect(&server.robot("arm-1"))
        .await
        .unwrap();
    match robot.list_sessions("", "").await {
        Err(ClientError::Status(s)) => assert_eq!(s.code(), tonic::Code::PermissionDenied),
        other => panic!("a robot listed sessions: {other:?}"),
    }
    let code = |r: Result<_, ClientError>| match r {
        Err(ClientError::Status(s)) => (s.code(), s.message().to_string()),
        Ok(_) => panic!("a replay started without execution"),
        Err(e) => panic!("{e}"),
    };
    let request = ReplayRequest {
        session: "run-1".into(),
        ..Default::default()
    };
    let (status, message) = code(teacher.replay_session(request.clone()).await);
    assert_eq!(status, tonic::Code::Unavailable);
    assert!(message.contains("seeswitch replay --store"), "{message}");
    let unnamed = ReplayRequest::default();
    let (status, message) = code(teacher.replay_session(unnamed).await);
    assert_eq!(status, tonic::Code::InvalidArgument, "{message}");
    let twice = ReplayRequest {
        as_of_version: Some(3),
        as_of_time_us: Some(1),
        ..request
    };
    let (status, message) = code(teacher.replay_session(twice).await);
    assert_eq!(status, tonic::Code::InvalidArgument);
    assert!(message.contains("not both"), "{message}");
    server.stop().await;
}
