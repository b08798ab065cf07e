//! Execution over real gRPC on loopback with the real Switcher (DINOv2 through ONNX Runtime):
//! teach, execute, an unexpected scene raises an anomaly, the user branches and teaches a
//! recovery, the Switcher retrains in the background, then each scene takes its own branch.
//!
//! The robot here is kinematic (it reaches every reference) and its camera renders the
//! Switcher's synthetic task-board scenes, so the test needs no simulator; `seeswitch demo`
//! runs the same flow on the MuJoCo arm.

mod common;

use std::time::Duration;

use common::kinematic::*;
use seeswitch_client::{Answer, HistoryClient};
use seeswitch_proto::v1::{Directive, ExecuteOpen};
use seeswitch_server::principals::Role;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anomaly_branch_retrain_and_the_right_branch_for_each_scene() {
    let (server, mut teacher) = taught(40).await;
    let mut exec = executor(&server.robot("arm-1")).await;

    // The demonstrated scene: replayed to the end, no anomaly.
    let r = exec.run(open("run-1"), &mut robot(0), 200).await.unwrap();
    assert!(r.done, "{r:?}");
    assert!(r.anomaly.is_none(), "{r:?}");
    assert_eq!(
        (r.final_part.as_str(), r.rollout.as_str()),
        ("s0", "run-1-rollout")
    );

    // Another scene: the monitor flags it once the objects come into view; the robot holds
    // until a teacher, through Teaching, answers: Branch.
    let teacher_bob = answering(&server, Answer::Branch).await;
    let r = exec.run(open("run-2"), &mut robot(1), 200).await.unwrap();
    let (anomaly, t, part, score, threshold) =
        r.anomaly.clone().expect("the new scene is an anomaly");
    assert_eq!(part, "s0");
    assert!(
        (REVEAL..REVEAL + 4).contains(&t),
        "flagged at t={t}, objects appear at {REVEAL}"
    );
    assert!(score < threshold, "score {score} threshold {threshold}");
    assert!(!r.done);
    assert_eq!(r.answer, Some(Answer::Branch), "{r:?}");
    assert_eq!(r.answered_by, "teacher:bob");
    let answered = teacher_bob.stop().await.unwrap();
    assert_eq!(answered.len(), 1, "{answered:?}");
    assert_eq!(answered[0].anomaly.anomaly, anomaly);
    assert_eq!(answered[0].anomaly.robot, "robot:arm-1/arm-1");

    // The recovery, demonstrated from where the robot stands.
    let g = teach_recovery(&mut teacher, anomaly, t).await;
    assert_eq!(g.decision_states[0].successors, ["s0b", "s1"]);

    // Retraining happens in the background; wait for its event.
    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let mut sub = history.subscribe("peg", 0).await.unwrap();
    let first_retrained = tokio::time::timeout(Duration::from_secs(300), async {
        while let Some(e) = sub.message().await.unwrap() {
            if e.event_type == "SwitcherRetrained" {
                return e;
            }
        }
        panic!("stream ended")
    })
    .await
    .expect("the Switcher retrains within 5 minutes");
    assert_eq!(first_retrained.actor, "switcher");

    // Now each scene takes its own branch, without help.
    let a = exec.run(open("run-3"), &mut robot(0), 200).await.unwrap();
    assert!(a.done && a.anomaly.is_none(), "{a:?}");
    assert_eq!(a.final_part, "s0b");
    assert!(a.switches.is_empty(), "{a:?}");
    let b = exec.run(open("run-4"), &mut robot(1), 200).await.unwrap();
    assert!(b.done && b.anomaly.is_none(), "{b:?}");
    assert_eq!(b.final_part, "s1");
    assert_eq!(b.switches.len(), 1, "{b:?}");
    assert_eq!(
        (b.switches[0].1.as_str(), b.switches[0].2.as_str()),
        ("s0b", "s1")
    );

    // Refine: inside the DS window a teach pendant (a principal that is robot and teacher at
    // once) flags the view and then approves it in its own stream. The rollout
    // joins the training set, the Switcher retrains on more frames, and the graph's parts and
    // decision states stay as they were.
    use prost::Message;
    use seeswitch_proto::v1::{
        execute_request::Msg, ExecuteRequest, SwitcherRetrained, UserCommand, UserCommandKind,
    };
    let before = teacher
        .graph("peg", seeswitch_client::GraphAt::Latest)
        .await
        .unwrap();
    let req = |m| ExecuteRequest { msg: Some(m) };
    let obs = |seq: u64| observation(0, seq);
    let command = |kind: UserCommandKind| req(Msg::Command(UserCommand { kind: kind as i32 }));
    let flag_after = t as u64 + 2;
    // A session that flags the view inside the window and then approves it.
    let refine = |session: &str| {
        let mut requests = vec![req(Msg::Open(open(session)))];
        requests.extend((0..=flag_after).map(obs));
        requests.push(command(UserCommandKind::Anomaly));
        requests.push(command(UserCommandKind::Approve));
        requests.extend((flag_after + 1..45).map(obs));
        requests
    };
    let pendant = server.endpoint("robot:pendant", &[Role::Robot, Role::Teacher]);
    let answers = exchange(&pendant, refine("run-5")).await;
    let last = answers.last().unwrap().as_ref().unwrap();
    assert_eq!(last.rollout, "run-5-rollout", "{answers:?}");
    let retrained = tokio::time::timeout(Duration::from_secs(300), async {
        while let Some(e) = sub.message().await.unwrap() {
            if e.event_type == "SwitcherRetrained" {
                return e;
            }
        }
        panic!("stream ended")
    })
    .await
    .expect("the Switcher retrains after the Refine");
    let inputs = |e: &seeswitch_proto::v1::StoredEvent| {
        SwitcherRetrained::decode(&*e.payload).unwrap().inputs.len()
    };
    assert!(
        inputs(&retrained) > inputs(&first_retrained),
        "the training set grows: {} → {}",
        inputs(&first_retrained),
        inputs(&retrained)
    );
    let after = teacher
        .graph("peg", seeswitch_client::GraphAt::Latest)
        .await
        .unwrap();
    // The same parts and decision states; only the DS's classifier is new.
    let shape = |g: &seeswitch_proto::v1::Graph| {
        let dss = g
            .decision_states
            .iter()
            .map(|d| seeswitch_proto::v1::DecisionState {
                classifier: String::new(),
                ..d.clone()
            });
        (
            g.parts.iter().map(|p| p.id.clone()).collect::<Vec<_>>(),
            dss.collect::<Vec<_>>(),
        )
    };
    assert_eq!(shape(&before), shape(&after));
    assert_ne!(
        before.decision_states[0].classifier,
        after.decision_states[0].classifier
    );
    assert!(after.version > before.version);

    // A pause in the stream holds the robot; the record keeps it, and every session replays.
    let mut paused = vec![req(Msg::Open(open("run-7")))];
    paused.extend((0..6).map(obs));
    paused.push(command(UserCommandKind::Pause));
    paused.extend((6..9).map(obs));
    paused.push(command(UserCommandKind::Continue));
    paused.extend((9..45).map(obs));
    let answers = exchange(&server.robot("arm-1"), paused).await;
    assert!(answers.iter().all(Result::is_ok), "{answers:?}");
    every_session_replays(
        &server,
        &["run-1", "run-2", "run-3", "run-4", "run-5", "run-7"],
    )
    .await;

    // One more Refine, and the server stops at once: a stopping server waits for the
    // retraining it started, so its classifier is in the log when `stop` returns (without
    // `Background::drain` in `serve_with`, this count is one short).
    let retrainings = |store: &seeswitch_store_log::LogStore| {
        use seeswitch_store::{Direction, EventStore};
        let all = store
            .read_stream("peg", 0, Direction::Forward, usize::MAX)
            .unwrap();
        all.iter()
            .filter(|e| e.event.event_type == "SwitcherRetrained")
            .count()
    };
    let store = server.store.clone();
    let before_run = retrainings(&store);
    let answers = exchange(&pendant, refine("run-6")).await;
    assert_eq!(
        answers.last().unwrap().as_ref().unwrap().rollout,
        "run-6-rollout"
    );
    server.stop().await;
    assert_eq!(retrainings(&store), before_run + 1);
}

/// Replays `session` through `History.ReplaySession` (as of `as_of`, else its own version).
async fn replay(
    history: &mut HistoryClient,
    session: &str,
    as_of_version: Option<u64>,
) -> (
    Vec<seeswitch_proto::v1::ReplayedStep>,
    seeswitch_proto::v1::ReplaySummary,
) {
    use seeswitch_proto::v1::{replay_entry::Entry, ReplayRequest};
    let request = ReplayRequest {
        session: session.into(),
        as_of_version,
        as_of_time_us: None,
    };
    let mut entries = history.replay_session(request).await.unwrap();
    let mut steps = Vec::new();
    while let Some(e) = entries.message().await.unwrap() {
        match e.entry.unwrap() {
            Entry::Step(s) => steps.push(s),
            Entry::Summary(s) => return (steps, s),
        }
    }
    panic!("the replay of {session} ended without its summary")
}

/// Every session replays at its own version bit for bit; the changed-scene run that took the
/// recovery, replayed as of the version before the recovery was taught, meets the anomaly
/// again where run-2 met it.
async fn every_session_replays(server: &common::Server, sessions: &[&str]) {
    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let page = history.list_sessions("peg", "").await.unwrap();
    let listed: Vec<&str> = page.sessions.iter().map(|s| s.session.as_str()).collect();
    for s in sessions {
        assert!(listed.contains(s), "{s} not in {listed:?}");
    }
    let head = seeswitch_store::EventStore::head(&*server.store);
    let mut before_recovery = 0;
    for session in sessions {
        let (steps, summary) = replay(&mut history, session, None).await;
        assert!(
            summary.steps > 0 && summary.steps == steps.len() as u64,
            "{summary:?}"
        );
        assert_eq!(
            summary.identical_steps, summary.steps,
            "{session}: {summary:?}"
        );
        assert_eq!(
            (summary.changed_decisions, summary.max_score_diff),
            (0, 0.0)
        );
        assert!(!summary.course_changed, "{summary:?}");
        if *session == "run-2" {
            before_recovery = summary.recorded_version;
        }
    }
    let (_, own) = replay(&mut history, "run-4", None).await;
    assert_eq!(own.recorded_course.len(), 1, "{own:?}");
    assert!(
        own.recorded_course[0].starts_with("switch s0b→s1"),
        "{own:?}"
    );
    let (steps, then) = replay(&mut history, "run-4", Some(before_recovery)).await;
    assert_eq!(then.as_of_version, before_recovery);
    assert!(
        then.course_changed && then.changed_decisions > 0,
        "{then:?}"
    );
    let (_, run2) = replay(&mut history, "run-2", None).await;
    assert_eq!(then.replayed_course, run2.recorded_course, "{then:?}");
    let changed = steps.iter().filter(|s| s.changed).count() as u64;
    assert_eq!(changed, then.changed_decisions);
    // A replay writes nothing: no record, no anomaly, no rollout.
    assert_eq!(seeswitch_store::EventStore::head(&*server.store), head);

    // A session the log does not hold is named as such.
    let request = seeswitch_proto::v1::ReplayRequest {
        session: "no-such-run".into(),
        ..Default::default()
    };
    let Err(seeswitch_client::ClientError::Status(err)) = history.replay_session(request).await
    else {
        panic!("a replay of a session the log does not hold is refused");
    };
    assert_eq!(err.code(), tonic::Code::NotFound, "{err:?}");
    assert!(
        err.message().contains("no session 'no-such-run'"),
        "{err:?}"
    );
}

/// Streams `requests` into one session and collects what comes back (directives or errors).
async fn exchange(
    robot: &seeswitch_client::Endpoint,
    requests: Vec<seeswitch_proto::v1::ExecuteRequest>,
) -> Vec<Result<Directive, tonic::Status>> {
    let mut client = seeswitch_proto::v1::execution_client::ExecutionClient::new(
        seeswitch_client::connect(robot).await.unwrap(),
    );
    let mut out = Vec::new();
    match client.execute(tokio_stream::iter(requests)).await {
        Ok(r) => {
            let mut s = r.into_inner();
            loop {
                match s.message().await {
                    Ok(Some(d)) => out.push(Ok(d)),
                    Ok(None) => break,
                    Err(e) => {
                        out.push(Err(e));
                        break;
                    }
                }
            }
        }
        Err(e) => out.push(Err(e)),
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_execution_input_gets_a_clear_status_and_the_store_stays_consistent() {
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest, Observation};
    let (server, _teacher) = taught(20).await;
    let obs = |seq: u64, frame: Vec<u8>, x: f64| ExecuteRequest {
        msg: Some(Msg::Observation(Observation {
            seq,
            frame,
            position: vec![x, 0.0, 0.3],
            orientation: vec![0.0, 1.0, 0.0, 0.0],
            gripper: 0.0,
        })),
    };
    let open = |session: &str, task: &str| ExecuteRequest {
        msg: Some(Msg::Open(ExecuteOpen {
            task: task.into(),
            session: session.into(),
            ..Default::default()
        })),
    };

    // A session for a task that does not exist.
    let r = exchange(
        &server.robot("arm-2"),
        vec![open("s-unknown", "no-such-task")],
    )
    .await;
    assert_eq!(
        r[0].as_ref().unwrap_err().code(),
        tonic::Code::NotFound,
        "{r:?}"
    );
    // Observations before `open`.
    let r = exchange(
        &server.robot("arm-2"),
        vec![obs(0, frame(0, 0.0), x_at(0.0))],
    )
    .await;
    assert_eq!(
        r[0].as_ref().unwrap_err().code(),
        tonic::Code::InvalidArgument
    );
    // Out of order, a frame that is not an image, a NaN pose: each ends its session with a
    // status that names the problem (an error status ends a gRPC stream), and what the
    // session executed before it is stored once.
    let status = |r: &[Result<Directive, tonic::Status>]| {
        let s = r.last().unwrap().as_ref().unwrap_err();
        (s.code(), s.message().to_string())
    };
    let r = exchange(
        &server.robot("arm-2"),
        vec![
            open("s-order", "peg"),
            obs(0, frame(0, 0.0), x_at(0.0)),
            obs(5, frame(0, 1.0), x_at(1.0)),
        ],
    )
    .await;
    assert_eq!(r[0].as_ref().unwrap().seq, 0, "{r:?}");
    let (code, msg) = status(&r);
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(
        msg.contains("observation 5 arrived where 1 was due"),
        "{msg}"
    );
    let r = exchange(
        &server.robot("arm-2"),
        vec![
            open("s-frame", "peg"),
            obs(0, b"not an image".to_vec(), x_at(0.0)),
        ],
    )
    .await;
    let (code, msg) = status(&r);
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.contains("PNG or JPEG"), "{msg}");
    let mut nan = obs(0, frame(0, 0.0), x_at(0.0));
    if let Some(Msg::Observation(o)) = &mut nan.msg {
        o.position[1] = f64::NAN;
    }
    let r = exchange(&server.robot("arm-2"), vec![open("s-nan", "peg"), nan]).await;
    let (code, msg) = status(&r);
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.contains("observation 0"), "{msg}");
    // Pixels that do not decode behind a header that does, and another camera's size.
    let whole = frame(0, 0.0);
    let cut = whole[..whole.len() - 20].to_vec();
    let r = exchange(
        &server.robot("arm-2"),
        vec![open("s-cut", "peg"), obs(0, cut, x_at(0.0))],
    )
    .await;
    let (code, msg) = status(&r);
    assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
    assert!(msg.contains("do not decode"), "{msg}");
    let small =
        seeswitch_switcher::synth::png(&seeswitch_switcher::synth::render(64, 64, Some(77), &[]));
    let r = exchange(
        &server.robot("arm-2"),
        vec![open("s-size", "peg"), obs(0, small, x_at(0.0))],
    )
    .await;
    let (code, msg) = status(&r);
    assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
    assert!(msg.contains("64×64") && msg.contains("224×224"), "{msg}");

    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let events = history.read_stream("peg", 0, false, 1000).await.unwrap();
    assert_eq!(
        events
            .iter()
            .filter(|e| e.event_type == "RolloutRecorded")
            .count(),
        1
    );
    server.stop().await;
}

/// Answers are a teacher's act: a robot's APPROVE inside its own stream is refused and stores
/// nothing, its credential cannot call Teaching.AnswerAnomaly, and a teacher's answer through
/// Teaching reaches the waiting robot and is recorded as the teacher's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_teacher_answers_an_anomaly_and_the_answer_reaches_the_robot() {
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest, UserCommand, UserCommandKind};
    use seeswitch_store::{Direction, EventStore};
    let (server, _teacher) = taught(40).await;
    let req = |m| ExecuteRequest { msg: Some(m) };
    let mut requests = vec![req(Msg::Open(open("robot-approves")))];
    requests.extend((0..REVEAL as u64 + 6).map(|seq| observation(1, seq)));
    requests.push(req(Msg::Command(UserCommand {
        kind: UserCommandKind::Approve as i32,
    })));
    let got = exchange(&server.robot("arm-1"), requests).await;
    assert!(
        got.iter()
            .any(|d| d.as_ref().is_ok_and(|d| !d.anomaly.is_empty())),
        "the new scene raises an anomaly: {got:?}"
    );
    let refused = got.last().unwrap().as_ref().unwrap_err();
    assert_eq!(refused.code(), tonic::Code::PermissionDenied, "{refused:?}");
    assert!(refused.message().contains("AnswerAnomaly"), "{refused:?}");
    let events = |store: &seeswitch_store_log::LogStore| {
        store
            .read_stream("peg", 0, Direction::Forward, usize::MAX)
            .unwrap()
            .into_iter()
            .map(|e| (e.event.event_type, e.event.actor))
            .collect::<Vec<_>>()
    };
    let stored = events(&server.store);
    assert!(
        !stored
            .iter()
            .any(|(t, _)| t == "AnomalyDismissed" || t == "RolloutAggregated"),
        "a robot's answer stored {stored:?}"
    );

    // The robot's credential cannot answer through Teaching either.
    let mut as_robot = seeswitch_client::TeachClient::connect(&server.robot("arm-1"))
        .await
        .unwrap();
    let denied = as_robot
        .answer_anomaly(
            "peg",
            "robot-approves-a1",
            seeswitch_proto::v1::AnswerKind::Approve,
        )
        .await
        .unwrap_err();
    assert!(
        denied.to_string().contains("PermissionDenied")
            || denied.to_string().contains("permission"),
        "{denied}"
    );

    // A teacher answers through Teaching: the held robot goes on, and the Refine is hers.
    let bob = answering(&server, Answer::Approve).await;
    let r = executor(&server.robot("arm-1"))
        .await
        .run(open("teacher-approves"), &mut robot(1), 200)
        .await
        .unwrap();
    let answered = bob.stop().await.unwrap();
    assert!(r.anomaly.is_some(), "{r:?}");
    assert_eq!(
        (r.answer, r.answered_by.as_str()),
        (Some(Answer::Approve), "teacher:bob")
    );
    assert!(r.done, "approved, the robot finishes the task: {r:?}");
    assert_eq!(answered.len(), 1, "{answered:?}");
    let stored = events(&server.store);
    let by = |kind: &str| {
        stored
            .iter()
            .filter(|(t, _)| t == kind)
            .map(|(_, a)| a.as_str())
            .collect::<Vec<_>>()
    };
    assert_eq!(by("AnomalyDismissed"), ["teacher:bob"], "{stored:?}");
    assert_eq!(by("RolloutAggregated"), ["teacher:bob"], "{stored:?}");
    server.stop().await;
}
