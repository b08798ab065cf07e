//! Execution sessions under real-world trouble, over real gRPC on loopback with the real
//! Switcher: a connection that drops mid-execution, and several robots executing (and two
//! teachers branching) the same task at once.

mod common;

use common::kinematic::*;
use common::proxy::Proxy;
use prost::Message;
use seeswitch_client::{Answer, Endpoint, HistoryClient, Robot, Sensed, Supervisor, TeachClient};
use seeswitch_proto::v1::{self as pb, AnomalyRequest, RecordingHeader};
use seeswitch_store::BlobStore;

/// The kinematic robot, whose network drops when it senses for the n-th time (n in `cut_at`).
struct Flaky<'a> {
    inner: Kinematic,
    proxy: &'a Proxy,
    senses: usize,
    cut_at: Vec<usize>,
}

impl Robot for Flaky<'_> {
    type Error = std::convert::Infallible;
    fn sense(&mut self) -> Result<Sensed, Self::Error> {
        self.senses += 1;
        if self.cut_at.contains(&self.senses) {
            self.proxy.cut();
        }
        self.inner.sense()
    }
    fn command(&mut self, p: [f64; 3], q: [f64; 4], g: f64) -> Result<(), Self::Error> {
        self.inner.command(p, q, g)
    }
}

/// Every event of `stream`, in order.
async fn events(history: &mut HistoryClient, stream: &str) -> Vec<pb::StoredEvent> {
    history.read_stream(stream, 0, false, 10_000).await.unwrap()
}

fn types(events: &[pb::StoredEvent]) -> Vec<&str> {
    events.iter().map(|e| e.event_type.as_str()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_connection_resumes_the_session_with_nothing_lost_or_twice() {
    let (server, _teacher) = taught(30).await;
    let proxy = Proxy::start(&server.addr).await;
    // The robot's own token, through the proxy.
    let token = server.token("robot:arm-1", &[seeswitch_server::principals::Role::Robot]);
    let mut exec = executor(&Endpoint::new(proxy.addr.clone(), token)).await;
    let mut robot = Flaky {
        inner: robot(0),
        proxy: &proxy,
        senses: 0,
        cut_at: vec![8, 19],
    };
    let r = exec.run(open("flaky"), &mut robot, 200).await.unwrap();
    assert!(r.done, "{r:?}");
    assert_eq!(r.resumed, 2, "{r:?}");
    assert_eq!(r.rollout, "flaky-rollout");

    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let all = events(&mut history, "$session-flaky").await;
    // Every observation the server took is recorded once, in seq order, across both drops.
    let seqs: Vec<u64> = all
        .iter()
        .filter(|e| e.event_type == "StepsRecorded")
        .flat_map(|e| pb::StepsRecorded::decode(&*e.payload).unwrap().steps)
        .map(|s| s.seq)
        .collect();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());
    let record: Vec<_> = all
        .into_iter()
        .filter(|e| e.event_type != "StepsRecorded")
        .collect();
    assert_eq!(
        types(&record),
        [
            "ExecutionStarted",
            "ExecutionResumed",
            "ExecutionResumed",
            "ExecutionFinished"
        ]
    );
    let resumed: Vec<u64> = record[1..3]
        .iter()
        .map(|e| pb::ExecutionResumed::decode(&*e.payload).unwrap().next_seq)
        .collect();
    assert!(resumed[0] < resumed[1], "{resumed:?}");
    let finished = pb::ExecutionFinished::decode(&*record[3].payload).unwrap();
    assert_eq!(finished.outcome, pb::ExecutionOutcome::Done as i32);
    assert_eq!(finished.rollout.as_deref(), Some("flaky-rollout"));
    assert_eq!(
        seqs.len() as u64,
        finished.steps,
        "every step the server took"
    );

    // The rollout is stored once, with every timestep of the 30-sample task exactly once.
    let task = events(&mut history, "peg").await;
    let rollouts: Vec<pb::RolloutRecorded> = task
        .iter()
        .filter(|e| e.event_type == "RolloutRecorded")
        .map(|e| pb::RolloutRecorded::decode(&*e.payload).unwrap())
        .collect();
    assert_eq!(rollouts.len(), 1);
    let recording = rollouts[0].recording.clone().unwrap();
    assert_eq!(
        (recording.id.as_str(), recording.len),
        ("flaky-rollout", 30)
    );
    let digest = seeswitch_digest::Digest::from_slice(&recording.trajectory).unwrap();
    let blob = server
        .store
        .get_blob(&digest)
        .unwrap()
        .expect("the rollout's trajectory is stored");
    let ts: Vec<u32> = pb::Trajectory::decode(&*blob)
        .unwrap()
        .samples
        .iter()
        .map(|s| s.t)
        .collect();
    assert_eq!(ts, (0..30).collect::<Vec<u32>>());

    // The session as MCAP: every observation's frame and pose once, across both drops, on
    // one clock (when the server received each), in log-time order.
    let mut file = std::io::Cursor::new(Vec::new());
    let n = seeswitch_server::export::session_to_mcap(
        &*server.store,
        &*server.store,
        "flaky",
        &mut file,
    )
    .unwrap();
    assert_eq!(n.frames, seqs.len() as u64);
    let bytes = file.into_inner();
    let mut per_topic = std::collections::BTreeMap::<String, Vec<u64>>::new();
    let mut in_file_order = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        in_file_order.push(m.log_time);
        per_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push(m.log_time);
    }
    assert!(in_file_order.windows(2).all(|w| w[0] <= w[1]));
    for topic in [
        "/eye_in_hand/image",
        "/robot/pose",
        "/tf",
        "/seeswitch/decisions",
    ] {
        assert_eq!(per_topic[topic].len(), seqs.len(), "{topic}");
    }
    // Started, resumed twice, finished.
    assert_eq!(per_topic["/seeswitch/session"].len(), 4);
    let session = &per_topic["/seeswitch/session"];
    let images = &per_topic["/eye_in_hand/image"];
    assert!(images.windows(2).all(|w| w[0] < w[1]));
    assert!(session[0] <= images[0] && images[images.len() - 1] <= session[3]);

    // A finished session cannot be resumed, and its id cannot be reused.
    let again = exec
        .run(
            pb::ExecuteOpen {
                resume: true,
                ..open("flaky")
            },
            &mut robot.inner,
            5,
        )
        .await
        .unwrap_err();
    assert!(again.to_string().contains("already finished"), "{again}");
    let reused = exec
        .run(open("flaky"), &mut robot.inner, 5)
        .await
        .unwrap_err();
    assert!(reused.to_string().contains("already exists"), "{reused}");
    drop(proxy);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_robots_at_once_and_two_teachers_branching_the_same_task() {
    let (server, _teacher) = taught(30).await;
    // Robots 0 and 1 see the demonstrated scene; 2 and 3 a new one, and a teacher watching
    // every robot answers their anomalies with Branch through Teaching.
    let branch_new_scenes = |w: &pb::WaitingAnomaly| match w.session.as_str() {
        "crowd-0" | "crowd-1" => Answer::Approve,
        _ => Answer::Branch,
    };
    let supervisor = Supervisor::start(&server.teacher("watcher"), "peg", branch_new_scenes)
        .await
        .unwrap();
    let runs = (0..4).map(|i| {
        let robot_endpoint = server.robot(&format!("arm-{i}"));
        tokio::spawn(async move {
            let mut exec = executor(&robot_endpoint).await;
            let scene = if i < 2 { 0 } else { 1 };
            let open = pb::ExecuteOpen {
                robot: format!("arm-{i}"),
                ..open(&format!("crowd-{i}"))
            };
            exec.run(open, &mut robot(scene), 200).await.unwrap()
        })
    });
    let reports = futures_join(runs.collect()).await;
    let answered = supervisor.stop().await.unwrap();
    assert_eq!(answered.len(), 2, "{answered:?}");
    for (i, r) in reports.iter().enumerate() {
        assert_eq!(r.rollout, format!("crowd-{i}-rollout"), "robot {i}: {r:?}");
        if i < 2 {
            assert!(r.done && r.anomaly.is_none(), "robot {i}: {r:?}");
        } else {
            assert!(r.anomaly.is_some() && !r.done, "robot {i}: {r:?}");
        }
    }

    // Both teachers confirm their robot's anomaly, then both record a recovery against the
    // graph version they saw. One wins; the other is told its version is stale, re-reads the
    // graph and retries, and its recovery joins the DS the first one inserted.
    let teach = |i: usize| {
        let teacher_endpoint = server.teacher(&format!("t{i}"));
        let (anomaly, t, ..) = reports[i].anomaly.clone().unwrap();
        tokio::spawn(async move {
            let mut teacher = TeachClient::connect(&teacher_endpoint).await.unwrap();
            teacher
                .confirm_anomaly(AnomalyRequest {
                    task: "peg".into(),
                    command_id: format!("confirm-{i}"),
                    anomaly: anomaly.clone(),
                    expected_version: 0,
                })
                .await
                .unwrap();
            let mut conflicts = 0;
            loop {
                let seen = teacher
                    .graph("peg", seeswitch_client::GraphAt::Latest)
                    .await
                    .unwrap()
                    .version;
                let header = RecordingHeader {
                    expected_version: seen,
                    anomaly: anomaly.clone(),
                    new_ds: "d1".into(),
                    tail: "s0b".into(),
                    ..header(&format!("recover-{i}"), &format!("r{i}"), &format!("s{i}"))
                };
                match teacher
                    .record_demonstration(header, samples(1, t, 20))
                    .await
                {
                    Ok(_) => return conflicts,
                    Err(seeswitch_client::ClientError::Status(s))
                        if s.code() == tonic::Code::Aborted =>
                    {
                        assert!(s.message().contains("version"), "{}", s.message());
                        conflicts += 1;
                        assert!(conflicts < 10, "never got through");
                    }
                    Err(e) => panic!("teacher {i}: {e}"),
                }
            }
        })
    };
    let conflicts = futures_join(vec![teach(2), teach(3)]).await;
    tracing::info!(?conflicts, "teachers done");

    let mut teacher = TeachClient::connect(&server.teacher("reader"))
        .await
        .unwrap();
    let g = teacher
        .graph("peg", seeswitch_client::GraphAt::Latest)
        .await
        .unwrap();
    assert_eq!(g.decision_states.len(), 1, "{g:?}");
    let mut successors = g.decision_states[0].successors.clone();
    successors.sort();
    assert_eq!(successors, ["s0b", "s2", "s3"]);

    // Every rollout stored once, every session recorded once.
    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let task = events(&mut history, "peg").await;
    let mut rollouts: Vec<String> = task
        .iter()
        .filter(|e| e.event_type == "RolloutRecorded")
        .map(|e| {
            pb::RolloutRecorded::decode(&*e.payload)
                .unwrap()
                .recording
                .unwrap()
                .id
        })
        .collect();
    rollouts.sort();
    assert_eq!(
        rollouts,
        (0..4)
            .map(|i| format!("crowd-{i}-rollout"))
            .collect::<Vec<_>>()
    );
    for i in 0..4 {
        let record = events(&mut history, &format!("$session-crowd-{i}")).await;
        assert_eq!(
            types(&record).first().copied(),
            Some("ExecutionStarted"),
            "robot {i}"
        );
        assert_eq!(
            types(&record).last().copied(),
            Some("ExecutionFinished"),
            "robot {i}"
        );
    }
    // The sessions' records are not tasks.
    let tasks = teacher.list_tasks().await.unwrap();
    assert_eq!(tasks.len(), 1, "{tasks:?}");
    server.stop().await;
}

/// Awaits every task, in order.
async fn futures_join<T>(tasks: Vec<tokio::task::JoinHandle<T>>) -> Vec<T> {
    let mut out = Vec::with_capacity(tasks.len());
    for t in tasks {
        out.push(t.await.unwrap());
    }
    out
}

/// A client that cancels its call (closes its side and drops the stream) has its session
/// parked like any dropped connection, not ended as stopped: it can resume it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_call_parks_the_session_for_a_resume() {
    use pb::{execute_request::Msg, ExecuteRequest};
    let (server, _teacher) = taught(30).await;
    let robot = server.robot("arm-1");
    let connect = || async {
        pb::execution_client::ExecutionClient::new(seeswitch_client::connect(&robot).await.unwrap())
    };
    let req = |m| ExecuteRequest { msg: Some(m) };
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(req(Msg::Open(open("cancelled")))).await.unwrap();
    let mut directives = connect()
        .await
        .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    for seq in 0..3 {
        tx.send(observation(0, seq)).await.unwrap();
        directives.message().await.unwrap().unwrap();
    }
    drop(tx);
    drop(directives);

    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let resume = pb::ExecuteOpen {
        resume: true,
        ..open("cancelled")
    };
    tx.send(req(Msg::Open(resume))).await.unwrap();
    let mut directives = connect()
        .await
        .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect("the cancelled session is parked, so it resumes")
        .into_inner();
    let first = directives.message().await.unwrap().unwrap();
    assert!(first.resumed && first.next_seq == 3, "{first:?}");
    drop(tx);
    while directives.message().await.unwrap().is_some() {}
    server.stop().await;
}
