//! A kinematic robot for the execution tests: it reaches every reference exactly, and its
//! camera renders the Switcher's synthetic task-board scenes (no simulator needed).

use seeswitch_client::{Answer, Endpoint, Executor, Robot, Sensed, Supervisor, TeachClient};
use seeswitch_proto::v1::{ExecuteOpen, RecordingHeader, Sample, TeachingModality};
use seeswitch_switcher::synth::{board_scene, png, render};

use super::Server;

/// Objects come into view at this task time: before it every scene looks alike.
pub const REVEAL: u32 = 12;

/// The camera's view of `scene` at task time `t`.
pub fn frame(scene: usize, t: f32) -> Vec<u8> {
    let class = if t < REVEAL as f32 { 0 } else { scene };
    png(&render(224, 224, Some(77), &board_scene(5, class, t)))
}

/// The demonstrated x position at task time `t`.
pub fn x_at(t: f64) -> f64 {
    0.4 + 0.002 * t
}

/// Observation `seq` of a robot standing where the demonstration was at task time `seq`,
/// seeing `scene`: what a kinematic robot streams when every directive advances.
pub fn observation(scene: usize, seq: u64) -> seeswitch_proto::v1::ExecuteRequest {
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest, Observation};
    ExecuteRequest {
        msg: Some(Msg::Observation(Observation {
            seq,
            frame: frame(scene, seq as f32),
            position: vec![x_at(seq as f64), 0.0, 0.3],
            orientation: vec![0.0, 1.0, 0.0, 0.0],
            gripper: 0.0,
        })),
    }
}

/// A robot that reaches every reference; it sees scene `scene` of the board.
pub struct Kinematic {
    /// The scene the camera sees.
    pub scene: usize,
    /// Where the robot is.
    pub position: [f64; 3],
    /// Its gripper.
    pub gripper: f64,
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

/// A robot's executor that holds at most a minute for a teacher (a test never hangs).
pub async fn executor(endpoint: &Endpoint) -> Executor {
    Executor::connect(endpoint)
        .await
        .unwrap()
        .answer_timeout(std::time::Duration::from_secs(60))
}

/// Teacher `bob`, answering every anomaly of every task with `answer` through Teaching.
pub async fn answering(server: &Server, answer: Answer) -> Supervisor {
    Supervisor::start(&server.teacher("bob"), "", move |_: &_| answer)
        .await
        .unwrap()
}

/// `n` demonstration samples of `scene` from task time `from`.
pub fn samples(scene: usize, from: u32, n: u32) -> Vec<Sample> {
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

/// A header for task "peg".
pub fn header(command: &str, recording: &str, part: &str) -> RecordingHeader {
    RecordingHeader {
        task: "peg".into(),
        command_id: command.into(),
        recording: recording.into(),
        modality: TeachingModality::Scripted as i32,
        part: part.into(),
        ..Default::default()
    }
}

/// A teacher confirms `anomaly`, raised at task time `t` on task "peg", and demonstrates the
/// recovery from where the robot stands: part `s1` (30 samples of scene 1) in a new DS `d1`
/// whose other successor is the tail `s0b` (command ids `c2`, `c3`). The graph it makes.
pub async fn teach_recovery(
    teacher: &mut TeachClient,
    anomaly: String,
    t: u32,
) -> seeswitch_proto::v1::Graph {
    teacher
        .confirm_anomaly(seeswitch_proto::v1::AnomalyRequest {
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
    teacher
        .record_demonstration(rec, samples(1, t, 30))
        .await
        .unwrap()
}

/// Opens session `session` of task "peg" as robot arm-1.
pub fn open(session: &str) -> ExecuteOpen {
    ExecuteOpen {
        task: "peg".into(),
        robot: "arm-1".into(),
        session: session.into(),
        // Its 224 × 224 frames through a 60° lens.
        camera: Some(seeswitch_proto::v1::CameraIntrinsics {
            width: 224,
            height: 224,
            fx: 194.0,
            fy: 194.0,
            cx: 112.0,
            cy: 112.0,
        }),
        ..Default::default()
    }
}

/// A kinematic robot at home, seeing `scene`.
pub fn robot(scene: usize) -> Kinematic {
    Kinematic {
        scene,
        position: [x_at(0.0), 0.0, 0.3],
        gripper: 0.0,
    }
}

/// A server with the Switcher, and task "peg" taught with a demonstration of `len` samples
/// of scene 0.
pub async fn taught(len: u32) -> (Server, TeachClient) {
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

/// Task "peg", taught with a 40-sample demonstration of scene 0, as `teacher`.
pub async fn teach_peg(teacher: &Endpoint) {
    let mut teach = TeachClient::connect(teacher).await.unwrap();
    teach
        .create_task("peg", "peg pick", 10, "c0")
        .await
        .unwrap();
    teach
        .record_demonstration(header("c1", "d0", "s0"), samples(0, 0, 40))
        .await
        .unwrap();
}

/// An execution stream left open: what the robot sends on, what the server answers.
pub type OpenSession = (
    tokio::sync::mpsc::Sender<seeswitch_proto::v1::ExecuteRequest>,
    tonic::Streaming<seeswitch_proto::v1::Directive>,
);

/// Opens session `session` (see [`open`]) as the robot `endpoint` names and streams `steps`
/// observations of scene 0, each answered by the directive of its step; returns the stream
/// still open, for the test to end as it likes (a kill -9 of the server, a clean stop).
pub async fn execute_steps(endpoint: &Endpoint, session: &str, steps: u64) -> OpenSession {
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest};
    let mut client = seeswitch_proto::v1::execution_client::ExecutionClient::new(
        seeswitch_client::connect(endpoint).await.unwrap(),
    );
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(ExecuteRequest {
        msg: Some(Msg::Open(open(session))),
    })
    .await
    .unwrap();
    let mut directives = client
        .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    for seq in 0..steps {
        tx.send(observation(0, seq)).await.unwrap();
        let d = directives.message().await.unwrap().expect("a directive");
        assert_eq!(d.seq, seq);
    }
    (tx, directives)
}

/// Resumes session `session` as the robot `endpoint` names, retrying while no server has it
/// yet (UNAVAILABLE: its server died and the takeover is under way) for up to `within`; the
/// resume must go on at observation `next_seq`. Then streams scene 0 from there until the
/// server ends the session; returns the observations it answered after the resume.
pub async fn resume_to_end(
    endpoint: &Endpoint,
    session: &str,
    next_seq: u64,
    within: std::time::Duration,
) -> u64 {
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest};
    let started = std::time::Instant::now();
    let (tx, mut directives) = loop {
        let mut client = seeswitch_proto::v1::execution_client::ExecutionClient::new(
            seeswitch_client::connect(endpoint).await.unwrap(),
        );
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let resume = ExecuteOpen {
            resume: true,
            ..open(session)
        };
        tx.send(ExecuteRequest {
            msg: Some(Msg::Open(resume)),
        })
        .await
        .unwrap();
        let answered = client
            .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await;
        match answered {
            Ok(stream) => break (tx, stream.into_inner()),
            Err(s) if s.code() == tonic::Code::Unavailable && started.elapsed() < within => {
                tokio::time::sleep(std::time::Duration::from_millis(250)).await;
            }
            Err(s) => panic!("resuming {session}: {s:?}"),
        }
    };
    let first = directives
        .message()
        .await
        .unwrap()
        .expect("the resume's directive");
    assert!(first.resumed, "{first:?}");
    assert_eq!(
        first.next_seq, next_seq,
        "the resume goes on where the record ends"
    );
    let mut answered = 0;
    for seq in next_seq..next_seq + 1000 {
        if tx.send(observation(0, seq)).await.is_err() {
            break;
        }
        match directives.message().await.unwrap() {
            // The last word, after the last step: where the rollout went.
            Some(d) if d.decision.is_none() => break,
            Some(d) => assert_eq!(d.seq, seq),
            None => break,
        }
        answered += 1;
    }
    answered
}
