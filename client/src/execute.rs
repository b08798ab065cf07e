//! The executor: drives a [`Robot`] through an Execution session. It streams what the robot
//! senses, tracks the references the server sends back, and puts anomalies to a [`User`].

use seeswitch_proto::v1::{
    execute_request::Msg, execution_client::ExecutionClient, DecisionKind, Directive, ExecuteOpen,
    ExecuteRequest, Observation, UserCommand, UserCommandKind,
};
use tonic::Request;

use crate::ClientError;

/// What a robot senses at one instant.
#[derive(Debug, Clone)]
pub struct Sensed {
    /// Eye-in-hand frame, encoded PNG or JPEG.
    pub frame: Vec<u8>,
    /// End-effector position x y z (m), base frame.
    pub position: [f64; 3],
    /// End-effector orientation, unit quaternion w x y z.
    pub orientation: [f64; 4],
    /// Gripper state (0 open .. 1 closed).
    pub gripper: f64,
}

/// A robot the executor can drive: the MuJoCo arm, or a real Franka behind the same calls.
pub trait Robot {
    /// The robot's error type.
    type Error: std::error::Error + Send + Sync + 'static;
    /// Reads the camera and the robot's state.
    fn sense(&mut self) -> Result<Sensed, Self::Error>;
    /// Tracks `position`/`orientation` and `gripper` for one control period.
    fn command(
        &mut self,
        position: [f64; 3],
        orientation: [f64; 4],
        gripper: f64,
    ) -> Result<(), Self::Error>;
}

/// How the user answers an anomaly (paper Sec. III-C, "Anomaly event").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Refine: the view is fine; go on, and let the rollout grow the training set.
    Approve,
    /// Branch: stop here; the user will demonstrate a recovery.
    Branch,
}

/// The person (or script) supervising execution, through any input modality.
pub trait User {
    /// Called once per anomaly the server raises.
    fn on_anomaly(&mut self, directive: &Directive) -> Answer;
}

/// What happened in one session.
#[derive(Debug, Clone, Default)]
pub struct ExecutionReport {
    /// Observations sent.
    pub steps: usize,
    /// (task time, part left, part entered) for each switch.
    pub switches: Vec<(u32, String, String)>,
    /// The anomaly raised, if any: (anomaly id, task time, part, score, threshold).
    pub anomaly: Option<(String, u32, String, f32, f32)>,
    /// The user's answer to it.
    pub answer: Option<Answer>,
    /// The part active at the end.
    pub final_part: String,
    /// Whether the task was completed.
    pub done: bool,
    /// The recording id the session's rollout was stored under.
    pub rollout: String,
    /// Server-side decision latency of each step, µs.
    pub decision_us: Vec<u64>,
    /// Round-trip time of each step (send observation → directive), µs.
    pub round_trip_us: Vec<u64>,
    /// The graph version executed.
    pub graph_version: u64,
}

/// A connected executor acting as one robot principal.
pub struct Executor {
    client: ExecutionClient<crate::Connection>,
}

impl Executor {
    /// Connects to `endpoint` as its principal (e.g. `robot:panda-1`).
    pub async fn connect(endpoint: &crate::Endpoint) -> Result<Self, ClientError> {
        let channel = crate::connect(endpoint).await?;
        Ok(Executor {
            client: ExecutionClient::new(channel).max_encoding_message_size(16 << 20),
        })
    }

    /// Runs one session: at most `max_steps` observations.
    pub async fn run<R: Robot>(
        &mut self,
        open: ExecuteOpen,
        robot: &mut R,
        user: &mut dyn User,
        max_steps: usize,
    ) -> Result<ExecutionReport, ClientError> {
        let (tx, rx) = tokio::sync::mpsc::channel::<ExecuteRequest>(4);
        let send = |msg| ExecuteRequest { msg: Some(msg) };
        tx.send(send(Msg::Open(open))).await.map_err(|_| closed())?;
        let req = Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
        let mut directives = self.client.execute(req).await?.into_inner();
        let mut report = ExecutionReport::default();
        let robot_err = |e: R::Error| ClientError::Robot(Box::new(e));
        let mut finished = false;
        for seq in 0..max_steps as u64 {
            let s = robot.sense().map_err(robot_err)?;
            let sent = std::time::Instant::now();
            let obs = Observation {
                seq,
                frame: s.frame,
                position: s.position.to_vec(),
                orientation: s.orientation.to_vec(),
                gripper: s.gripper,
            };
            tx.send(send(Msg::Observation(obs)))
                .await
                .map_err(|_| closed())?;
            let Some(d) = directives.message().await? else {
                break;
            };
            report.steps += 1;
            report.round_trip_us.push(sent.elapsed().as_micros() as u64);
            report.graph_version = d.graph_version;
            let left = std::mem::replace(&mut report.final_part, d.active_part.clone());
            let decision = d.decision.clone().unwrap_or_default();
            report.decision_us.push(decision.latency_us);
            if decision.kind == DecisionKind::Switch as i32 && !decision.to_part.is_empty() {
                report.switches.push((d.t, left, decision.to_part.clone()));
            }
            if !d.anomaly.is_empty() {
                report.anomaly = Some((
                    d.anomaly.clone(),
                    d.t,
                    d.active_part.clone(),
                    decision.anomaly_score,
                    decision.threshold,
                ));
                let answer = user.on_anomaly(&d);
                report.answer = Some(answer);
                let kind = match answer {
                    Answer::Approve => UserCommandKind::Approve,
                    Answer::Branch => UserCommandKind::Branch,
                };
                tx.send(send(Msg::Command(UserCommand { kind: kind as i32 })))
                    .await
                    .map_err(|_| closed())?;
                if answer == Answer::Branch {
                    finished = true;
                    break;
                }
            }
            if d.done {
                report.done = true;
                finished = true;
                break;
            }
            let (p, q) = (d.reference_position, d.reference_orientation);
            if p.len() == 3 && q.len() == 4 {
                robot
                    .command([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], d.gripper)
                    .map_err(robot_err)?;
            }
        }
        // Closing our side ends the session; the server answers with where the rollout went.
        drop(tx);
        while let Some(d) = directives.message().await? {
            if !d.rollout.is_empty() || d.active_part.is_empty() {
                report.rollout = d.rollout;
                report.done |= finished && d.done;
            }
        }
        Ok(report)
    }
}

fn closed() -> ClientError {
    ClientError::Invalid("the server closed the execution stream".into())
}
