//! Teaching over real gRPC on loopback: teach, branch twice, diff two versions, read the graph
//! as of the first version; and bad input refused with the right status, storing nothing.

mod common;

use common::{raise, samples, Server};
use seeswitch_client::{ClientError, GraphAt, TeachClient};
use seeswitch_proto::v1::{AnomalyRequest, RecordingHeader, TeachingModality};
use seeswitch_store::EventStore;
use tonic::Code;

fn header(command: &str, recording: &str, part: &str) -> RecordingHeader {
    common::header("peg", command, recording, part)
}

fn recovery(
    command: &str,
    recording: &str,
    part: &str,
    anomaly: &str,
    ds: &str,
    tail: &str,
) -> RecordingHeader {
    RecordingHeader {
        anomaly: anomaly.into(),
        new_ds: ds.into(),
        tail: tail.into(),
        modality: TeachingModality::Joystick as i32,
        ..header(command, recording, part)
    }
}

fn code(r: Result<impl std::fmt::Debug, ClientError>) -> (Code, String) {
    match r {
        Err(ClientError::Status(s)) => (s.code(), s.message().to_string()),
        other => panic!("expected an error status, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teach_branch_twice_diff_and_time_travel() {
    let server = Server::start().await;
    let mut alice = TeachClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    let mut bob = TeachClient::connect(&server.teacher("bob")).await.unwrap();

    let g = alice
        .create_task("peg", "peg pick", 0, "c-create")
        .await
        .unwrap();
    assert_eq!((g.version, g.context_window), (1, 10));
    let g = alice
        .record_demonstration(header("c-demo", "d0", "s0"), samples(100, 1))
        .await
        .unwrap();
    let first_version = g.version;
    assert_eq!(g.root, "s0");
    assert_eq!(g.variants.len(), 1);

    // Branch 1: anomaly at t=40 on s0, confirmed, recovery demonstrated → new DS.
    alice
        .raise_anomaly(raise("c-a1", "a1", "s0", 40))
        .await
        .unwrap();
    alice
        .confirm_anomaly(AnomalyRequest {
            task: "peg".into(),
            command_id: "c-a1c".into(),
            expected_version: 0,
            anomaly: "a1".into(),
        })
        .await
        .unwrap();
    let g = alice
        .record_demonstration(
            recovery("c-r1", "r1", "s1", "a1", "d1", "s0b"),
            samples(50, 7),
        )
        .await
        .unwrap();
    assert_eq!(g.decision_states.len(), 1);
    assert_eq!(g.decision_states[0].successors, ["s0b", "s1"]);
    assert_eq!(g.variants.len(), 2);

    // Branch 2, by bob: a second anomaly inside that DS's window → one more successor there.
    bob.raise_anomaly(raise("c-a2", "a2", "s0b", 44))
        .await
        .unwrap();
    bob.confirm_anomaly(AnomalyRequest {
        task: "peg".into(),
        command_id: "c-a2c".into(),
        expected_version: 0,
        anomaly: "a2".into(),
    })
    .await
    .unwrap();
    let g = bob
        .record_demonstration(
            recovery("c-r2", "r2", "s2", "a2", "unused", "unused"),
            samples(30, 9),
        )
        .await
        .unwrap();
    assert_eq!(g.decision_states.len(), 1);
    assert_eq!(g.decision_states[0].successors, ["s0b", "s1", "s2"]);
    let last_version = g.version;

    // A retry of a command that already landed returns its result and writes nothing.
    let head = server.store.head();
    let again = bob
        .record_demonstration(
            recovery("c-r2", "r2", "s2", "a2", "unused", "unused"),
            samples(30, 9),
        )
        .await
        .unwrap();
    assert_eq!(again.version, last_version);
    assert_eq!(server.store.head(), head);

    // Diff between the first demonstrated version and now: attributed to alice and bob.
    let d = alice
        .diff("peg", first_version, last_version)
        .await
        .unwrap();
    let added: Vec<_> = d
        .changes
        .iter()
        .filter(|c| c.kind == "part_added")
        .collect();
    assert_eq!(added.len(), 3, "{d:?}");
    assert!(d.changes.iter().any(
        |c| c.kind == "decision_state_added" && c.by.as_ref().unwrap().actor == "teacher:alice"
    ));
    assert!(added.iter().any(|c| c.what == "s2"
        && c.by.as_ref().unwrap().actor == "teacher:bob"
        && c.by.as_ref().unwrap().modality == "joystick"));

    // Time travel: the graph as of the first demonstration is exactly what it was then.
    let then = alice
        .graph("peg", GraphAt::Version(first_version))
        .await
        .unwrap();
    assert_eq!(then.parts.len(), 1);
    assert_eq!(then.parts[0].end, 100, "s0 unsplit as of then");
    assert!(then.decision_states.is_empty());
    let now = alice.graph("peg", GraphAt::Latest).await.unwrap();
    assert_eq!(now.version, last_version);
    let list = alice.list_tasks().await.unwrap();
    assert_eq!(list.len(), 1);
    assert_eq!(list[0].version, last_version);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_refused_with_the_right_status_and_stores_nothing() {
    let server = Server::start().await;
    let mut c = TeachClient::connect(&server.teacher("carol"))
        .await
        .unwrap();
    c.create_task("peg", "peg pick", 10, "c0").await.unwrap();
    c.record_demonstration(header("c1", "d0", "s0"), samples(20, 1))
        .await
        .unwrap();
    let head = server.store.head();

    let mut nan = samples(5, 2);
    nan[3].position[1] = f64::NAN;
    let (k, m) = code(c.record_demonstration(header("x1", "dx", "sx"), nan).await);
    assert_eq!(k, Code::InvalidArgument, "{m}");

    let mut skew = samples(5, 2);
    skew[2].orientation = vec![0.0, 0.9, 0.0, 0.0];
    let (k, m) = code(c.record_rollout(header("x2", "rx", "s0"), skew).await);
    assert_eq!(k, Code::InvalidArgument);
    assert!(m.contains("quaternion") || m.contains("norm"), "{m}");

    let mut gif = samples(5, 2);
    gif[1].frame = b"GIF89a not a frame".to_vec();
    let (k, m) = code(c.record_rollout(header("x3", "rx", "s0"), gif).await);
    assert_eq!(k, Code::InvalidArgument);
    assert!(m.contains("sample 1") && m.contains("PNG or JPEG"), "{m}");

    let mut three = samples(5, 2);
    three[0].orientation.pop();
    let (k, m) = code(c.record_rollout(header("x4", "rx", "s0"), three).await);
    assert_eq!(k, Code::InvalidArgument);
    assert!(m.contains("w x y z"), "{m}");

    // Pixels that do not decode behind a header that does: refused at the boundary, so no
    // task is poisoned for its executions.
    let mut cut = samples(5, 2);
    let whole = cut[2].frame.clone();
    cut[2].frame = whole[..whole.len() - 20].to_vec();
    let (k, m) = code(c.record_rollout(header("x11", "rx", "s0"), cut).await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    assert!(m.contains("sample 2") && m.contains("do not decode"), "{m}");
    // A few kB that inflate to 4 Mpx: refused from the header, before any decoding.
    let mut bomb = samples(5, 2);
    bomb[0].frame =
        seeswitch_switcher::frame::encode_png(2048, 2048, 1, &vec![0; 2048 * 2048]).unwrap();
    let (k, m) = code(c.record_rollout(header("x12", "rx", "s0"), bomb).await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    assert!(m.contains("pixels"), "{m}");
    // Out of the workspace, a gripper out of range, a window no DS needs.
    let mut far = samples(5, 2);
    far[1].position[0] = 40.0;
    let (k, m) = code(c.record_rollout(header("x13", "rx", "s0"), far).await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    assert!(m.contains("workspace"), "{m}");
    let mut grip = samples(5, 2);
    grip[3].gripper = 7.0;
    let (k, m) = code(c.record_rollout(header("x14", "rx", "s0"), grip).await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    let (k, m) = code(c.create_task("wide", "x", 100_000, "x15").await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    // A 100 k-character id is refused with a message that still fits a status.
    let (k, m) = code(c.create_task(&"t".repeat(100_000), "x", 10, "x16").await);
    assert_eq!(k, Code::InvalidArgument, "{m}");
    assert!(m.len() < 300 && m.contains("100000 bytes"), "{}", m.len());

    let (k, _) = code(c.raise_anomaly(raise("x5", "a", "s0", 500)).await);
    assert_eq!(k, Code::OutOfRange, "an offset beyond the part's length");
    let (k, _) = code(c.raise_anomaly(raise("x6", "a", "no-such-part", 5)).await);
    assert_eq!(k, Code::NotFound);
    let mut unknown = raise("x7", "a", "s0", 5);
    unknown.task = "no-such-task".into();
    let (k, m) = code(c.raise_anomaly(unknown).await);
    assert_eq!(k, Code::NotFound, "{m}");
    let mut stale = raise("x8", "a", "s0", 5);
    stale.expected_version = 1;
    let (k, m) = code(c.raise_anomaly(stale).await);
    assert_eq!(k, Code::Aborted, "{m}");
    assert!(m.contains("re-read"), "{m}");
    let (k, _) = code(c.graph("peg", GraphAt::Version(99)).await);
    assert_eq!(k, Code::OutOfRange);
    let (k, _) = code(c.create_task("peg", "again", 10, "x9").await);
    assert_eq!(k, Code::AlreadyExists);
    let (k, _) = code(c.create_task("has space", "x", 10, "x10").await);
    assert_eq!(k, Code::InvalidArgument);

    assert_eq!(
        server.store.head(),
        head,
        "nothing was appended by refused calls"
    );
    server.stop().await;
}

/// Sends and receives raw bytes: a client that does not speak our messages.
#[derive(Clone, Default)]
struct RawCodec;

impl tonic::codec::Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> RawCodec {
        RawCodec
    }
    fn decoder(&mut self) -> RawCodec {
        RawCodec
    }
}

impl tonic::codec::Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Vec<u8>,
        buf: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        prost::bytes::BufMut::put_slice(buf, &item);
        Ok(())
    }
}

impl tonic::codec::Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(
        &mut self,
        buf: &mut tonic::codec::DecodeBuf<'_>,
    ) -> Result<Option<Vec<u8>>, tonic::Status> {
        let n = prost::bytes::Buf::remaining(buf);
        Ok(Some(prost::bytes::Buf::copy_to_bytes(buf, n).to_vec()))
    }
}

#[tokio::test]
async fn a_malformed_message_is_invalid_argument_and_stores_nothing() {
    let server = Server::start().await;
    let channel = seeswitch_client::connect(&server.teacher("alice"))
        .await
        .unwrap();
    let head = server.store.head();
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    // Field 1 (task) claims 127 bytes and carries one.
    let path =
        tonic::codegen::http::uri::PathAndQuery::from_static("/seeswitch.v1.Tasks/CreateTask");
    let refused = grpc
        .unary(tonic::Request::new(vec![0x0a, 0x7f, b'p']), path, RawCodec)
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument, "{refused:?}");
    assert!(
        refused.message().contains("CreateTaskRequest"),
        "{refused:?}"
    );
    assert_eq!(server.store.head(), head, "a refused call stores nothing");
    server.stop().await;
}

/// Health needs no token, but idle `Health.Watch` streams cannot pile up without bound: the
/// unauthenticated callers share one principal's allowance of open calls.
#[tokio::test]
async fn unauthenticated_watch_streams_are_bounded() {
    let server = Server::start().await;
    let channel = tonic::transport::Channel::from_shared(server.addr.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    let watch =
        || tonic::codegen::http::uri::PathAndQuery::from_static("/grpc.health.v1.Health/Watch");
    let mut held = Vec::new();
    let refused = loop {
        grpc.ready().await.unwrap();
        match grpc
            .server_streaming(tonic::Request::new(Vec::new()), watch(), RawCodec)
            .await
        {
            Ok(stream) => held.push(stream),
            Err(status) => break status,
        }
        assert!(held.len() <= 64, "more than 64 idle watchers were let in");
    };
    assert_eq!(refused.code(), Code::ResourceExhausted, "{refused:?}");
    assert_eq!(held.len(), 64);
    drop(held);
    server.stop().await;
}
