//! Execution over real gRPC on loopback with the real Switcher (DINOv2 through ONNX Runtime):
//! teach, execute, an unexpected scene raises an anomaly, the user branches and teaches a
//! recovery, the Switcher retrains in the background, then each scene takes its own branch.
//!
//! The robot here is kinematic (it reaches every reference) and its camera renders the
//! Switcher's synthetic task-board scenes, so the test needs no simulator; `seeswitch demo`
//! runs the same flow on the MuJoCo arm.

mod common;

use std::time::Duration;

use common::Server;
use seeswitch_client::{Answer, Executor, HistoryClient, Robot, Sensed, TeachClient, User};
use seeswitch_proto::v1::{
    AnomalyRequest, Directive, ExecuteOpen, RecordingHeader, Sample, TeachingModality,
};
use seeswitch_server::switcher::synth::{board_scene, png, render};

/// Objects come into view at this task time: before it every scene looks alike.
const REVEAL: u32 = 12;

fn frame(scene: usize, t: f32) -> Vec<u8> {
    let class = if t < REVEAL as f32 { 0 } else { scene };
    png(&render(224, 224, Some(77), &board_scene(5, class, t)))
}

fn x_at(t: f64) -> f64 {
    0.4 + 0.002 * t
}

/// A robot that reaches every reference; it sees scene `scene` of the board.
struct Kinematic {
    scene: usize,
    position: [f64; 3],
    gripper: f64,
}

impl Robot for Kinematic {
    type Error = std::convert::Infallible;
    fn sense(&mut self) -> Result<Sensed, Self::Error> {
        let t = (self.position[0] - 0.4) / 0.002;
        Ok(Sensed {
            frame: frame(self.scene, t as f32),
            position: self.position,
            orientation: [0.0, 1.0, 0.0, 0.0],
            gripper: self.gripper,
        })
    }
    fn command(
        &mut self,
        position: [f64; 3],
        _q: [f64; 4],
        gripper: f64,
    ) -> Result<(), Self::Error> {
        self.position = position;
        self.gripper = gripper;
        Ok(())
    }
}

struct Scripted(Answer);

impl User for Scripted {
    fn on_anomaly(&mut self, _d: &Directive) -> Answer {
        self.0
    }
}

fn samples(scene: usize, from: u32, n: u32) -> Vec<Sample> {
    (0..n)
        .map(|i| {
            let t = (from + i) as f64;
            Sample {
                t: i,
                position: vec![x_at(t), 0.0, 0.3],
                orientation: vec![0.0, 1.0, 0.0, 0.0],
                gripper: 0.0,
                frame: frame(scene, t as f32),
            }
        })
        .collect()
}

fn header(command: &str, recording: &str, part: &str) -> RecordingHeader {
    RecordingHeader {
        task: "peg".into(),
        command_id: command.into(),
        recording: recording.into(),
        modality: TeachingModality::Scripted as i32,
        part: part.into(),
        ..Default::default()
    }
}

fn open(session: &str) -> ExecuteOpen {
    ExecuteOpen {
        task: "peg".into(),
        robot: "arm-1".into(),
        session: session.into(),
        ..Default::default()
    }
}

fn robot(scene: usize) -> Kinematic {
    Kinematic {
        scene,
        position: [x_at(0.0), 0.0, 0.3],
        gripper: 0.0,
    }
}

/// A server with the Switcher, and task "peg" taught with a demonstration of `len` samples
/// of scene 0.
async fn taught(len: u32) -> (Server, TeachClient) {
    let server = Server::start_with_switcher().await;
    let mut teacher = TeachClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    teacher
        .create_task("peg", "peg pick", 10, "c0")
        .await
        .unwrap();
    teacher
        .record_demonstration(header("c1", "d0", "s0"), samples(0, 0, len))
        .await
        .unwrap();
    (server, teacher)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anomaly_branch_retrain_and_the_right_branch_for_each_scene() {
    let (server, mut teacher) = taught(40).await;
    let mut exec = Executor::connect(&server.robot("arm-1")).await.unwrap();

    // The demonstrated scene: replayed to the end, no anomaly.
    let r = exec
        .run(
            open("run-1"),
            &mut robot(0),
            &mut Scripted(Answer::Approve),
            200,
        )
        .await
        .unwrap();
    assert!(r.done, "{r:?}");
    assert!(r.anomaly.is_none(), "{r:?}");
    assert_eq!(
        (r.final_part.as_str(), r.rollout.as_str()),
        ("s0", "run-1-rollout")
    );

    // Another scene: the monitor flags it once the objects come into view; the user branches.
    let r = exec
        .run(
            open("run-2"),
            &mut robot(1),
            &mut Scripted(Answer::Branch),
            200,
        )
        .await
        .unwrap();
    let (anomaly, t, part, score, threshold) =
        r.anomaly.clone().expect("the new scene is an anomaly");
    assert_eq!(part, "s0");
    assert!(
        (REVEAL..REVEAL + 4).contains(&t),
        "flagged at t={t}, objects appear at {REVEAL}"
    );
    assert!(score < threshold, "score {score} threshold {threshold}");
    assert!(!r.done);

    // The recovery, demonstrated from where the robot stands.
    teacher
        .confirm_anomaly(AnomalyRequest {
            task: "peg".into(),
            command_id: "c2".into(),
            anomaly: anomaly.clone(),
            expected_version: 0,
        })
        .await
        .unwrap();
    let rec = RecordingHeader {
        anomaly,
        new_ds: "d1".into(),
        tail: "s0b".into(),
        ..header("c3", "r1", "s1")
    };
    let g = teacher
        .record_demonstration(rec, samples(1, t, 30))
        .await
        .unwrap();
    assert_eq!(g.decision_states[0].successors, ["s0b", "s1"]);

    // Retraining happens in the background; wait for its event.
    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let mut sub = history.subscribe("peg", 0).await.unwrap();
    let retrained = tokio::time::timeout(Duration::from_secs(300), async {
        while let Some(e) = sub.message().await.unwrap() {
            if e.event_type == "SwitcherRetrained" {
                return e;
            }
        }
        panic!("stream ended")
    })
    .await
    .expect("the Switcher retrains within 5 minutes");
    assert_eq!(retrained.actor, "switcher");

    // Now each scene takes its own branch, without help.
    let a = exec
        .run(
            open("run-3"),
            &mut robot(0),
            &mut Scripted(Answer::Branch),
            200,
        )
        .await
        .unwrap();
    assert!(a.done && a.anomaly.is_none(), "{a:?}");
    assert_eq!(a.final_part, "s0b");
    assert!(a.switches.is_empty(), "{a:?}");
    let b = exec
        .run(
            open("run-4"),
            &mut robot(1),
            &mut Scripted(Answer::Branch),
            200,
        )
        .await
        .unwrap();
    assert!(b.done && b.anomaly.is_none(), "{b:?}");
    assert_eq!(b.final_part, "s1");
    assert_eq!(b.switches.len(), 1, "{b:?}");
    assert_eq!(
        (b.switches[0].1.as_str(), b.switches[0].2.as_str()),
        ("s0b", "s1")
    );
    server.stop().await;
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
