//! The executor: drives a [`Robot`] through an Execution session. It streams what the robot
//! senses and tracks the references the server sends back. On an anomaly it holds the robot
//! until a teacher's answer reaches the stream (a teacher answers through Teaching, e.g. with
//! [`crate::Supervisor`]; a robot's credential cannot).

use seeswitch_proto::v1::{
    execute_request::Msg, execution_client::ExecutionClient, AnswerKind, DecisionKind, Directive,
    ExecuteOpen, ExecuteRequest, Observation,
};
use tonic::{Request, Status, Streaming};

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

/// How a teacher answers an anomaly (paper Sec. III-C, "Anomaly event").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Refine: the view is fine; go on, and let the rollout grow the training set.
    Approve,
    /// Branch: stop here; the teacher will demonstrate a recovery.
    Branch,
    /// A false alarm: go on; nothing joins the training set.
    Dismiss,
}

impl Answer {
    /// The answer a directive carries, if it carries one.
    pub fn of(d: &Directive) -> Option<Answer> {
        match AnswerKind::try_from(d.answer) {
            Ok(AnswerKind::Approve) => Some(Answer::Approve),
            Ok(AnswerKind::Branch) => Some(Answer::Branch),
            Ok(AnswerKind::Dismiss) => Some(Answer::Dismiss),
            _ => None,
        }
    }
}

/// What happened in one session.
#[derive(Debug, Clone, Default)]
pub struct ExecutionReport {
    /// Observations sent.
    pub steps: usize,
    /// (task time, part left, part entered) for each switch.
    pub switches: Vec<(u32, String, String)>,
    /// The last anomaly raised, if any: (anomaly id, task time, part, score, threshold).
    pub anomaly: Option<(String, u32, String, f32, f32)>,
    /// Anomalies raised in the session.
    pub anomalies: usize,
    /// From asking for the session to its first directive, µs: what the robot waits before
    /// it moves.
    pub first_directive_us: Option<u64>,
    /// The teacher's answer to it, and who gave it.
    pub answer: Option<Answer>,
    /// The teacher principal who answered.
    pub answered_by: String,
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
    /// Times the connection dropped and the session was resumed.
    pub resumed: usize,
    /// When the session was asked for, until its first directive arrives.
    opened: Option<std::time::Instant>,
}

/// A connected executor acting as one robot principal.
pub struct Executor {
    /// The server first connected to, then the fallbacks; `at` is the one in use.
    clients: Vec<ExecutionClient<crate::Connection>>,
    at: usize,
    period: Option<std::time::Duration>,
    reconnect: Reconnect,
    /// How long to hold for a teacher's answer; `None`: as long as it takes.
    answer_timeout: Option<std::time::Duration>,
}

/// How the executor retries after its connection drops mid-session.
#[derive(Debug, Clone, Copy)]
pub struct Reconnect {
    /// Attempts per drop before giving up.
    pub attempts: u32,
    /// Wait before the first attempt; doubled after each failed one, up to [`MAX_BACKOFF`].
    pub backoff: std::time::Duration,
}

/// The longest wait between two attempts to resume: a session whose server died is taken
/// over by another within seconds, and its robot should not sleep through that.
pub const MAX_BACKOFF: std::time::Duration = std::time::Duration::from_secs(2);

impl Default for Reconnect {
    /// 16 attempts from 100 ms, about 25 s in all: longer than a takeover after a server
    /// dies (its presence lapses in 10 s, the others look every 3.3 s).
    fn default() -> Self {
        Reconnect {
            attempts: 16,
            backoff: std::time::Duration::from_millis(100),
        }
    }
}

/// One open execution stream: what we send, what the server answers.
struct Stream {
    tx: tokio::sync::mpsc::Sender<ExecuteRequest>,
    directives: Streaming<Directive>,
}

fn request(msg: Msg) -> ExecuteRequest {
    ExecuteRequest { msg: Some(msg) }
}

/// A failure of the connection rather than an answer of the server: only the transport
/// attaches a source error to a status (statuses the server sends carry none).
fn dropped(status: &Status) -> bool {
    std::error::Error::source(status).is_some()
        || matches!(
            status.code(),
            tonic::Code::Unavailable | tonic::Code::Cancelled
        )
}

/// How the wait for a teacher's answer ended.
enum Waited {
    /// The answer, in its directive.
    Answer(Box<Directive>),
    /// The server ended the stream without one.
    Ended,
}

/// What became of one observation sent.
enum Reply {
    Directive(Box<Directive>),
    /// The server ended the stream without answering.
    Ended,
    /// The connection dropped.
    Dropped(Status),
}

impl Executor {
    /// Connects to `endpoint` as its principal (e.g. `robot:panda-1`).
    pub async fn connect(endpoint: &crate::Endpoint) -> Result<Self, ClientError> {
        let channel = crate::connect(endpoint).await?;
        Ok(Executor {
            clients: vec![ExecutionClient::new(channel).max_encoding_message_size(16 << 20)],
            at: 0,
            period: None,
            reconnect: Reconnect::default(),
            answer_timeout: None,
        })
    }

    /// Adds another server over the same log (`endpoint`, as the same principal) to resume
    /// on when the one in use drops: each failed resume tries the next server, so a session
    /// whose server died is resumed where another took it over.
    pub fn fallback(mut self, endpoint: &crate::Endpoint) -> Result<Self, ClientError> {
        let channel = crate::connect_lazy(endpoint)?;
        self.clients
            .push(ExecutionClient::new(channel).max_encoding_message_size(16 << 20));
        Ok(self)
    }

    /// Streams observations at `hz` at most (the robot's control rate); unpaced by default.
    pub fn rate(mut self, hz: f64) -> Self {
        self.period = (hz > 0.0).then(|| std::time::Duration::from_secs_f64(1.0 / hz));
        self
    }

    /// Gives up on a teacher's answer after `wait` ([`ClientError::NoAnswer`]); by default
    /// the robot holds as long as it takes.
    pub fn answer_timeout(mut self, wait: std::time::Duration) -> Self {
        self.answer_timeout = Some(wait);
        self
    }

    /// How to retry a dropped connection.
    pub fn reconnect(mut self, policy: Reconnect) -> Self {
        self.reconnect = policy;
        self
    }

    /// Opens a stream with `open` as its first message.
    async fn start(&mut self, open: ExecuteOpen) -> Result<Stream, Status> {
        let (tx, rx) = tokio::sync::mpsc::channel::<ExecuteRequest>(4);
        tx.send(request(Msg::Open(open)))
            .await
            .map_err(|_| Status::cancelled("request stream closed"))?;
        let req = Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
        let directives = self.clients[self.at].execute(req).await?.into_inner();
        Ok(Stream { tx, directives })
    }

    /// Re-opens `session` after a drop: the server's first directive says where it stands.
    async fn resume(&mut self, open: &ExecuteOpen) -> Result<(Stream, Directive), ClientError> {
        let mut wait = self.reconnect.backoff;
        let mut last = None;
        for attempt in 1..=self.reconnect.attempts {
            tokio::time::sleep(wait).await;
            wait = (wait * 2).min(MAX_BACKOFF.max(self.reconnect.backoff));
            let reopen = ExecuteOpen {
                resume: true,
                ..open.clone()
            };
            let status = match self.start(reopen).await {
                Ok(mut stream) => match stream.directives.message().await {
                    Ok(Some(d)) if d.resumed => return Ok((stream, d)),
                    Ok(_) => Status::internal("the server did not confirm the resume"),
                    Err(s) => s,
                },
                Err(s) => s,
            };
            if !dropped(&status) {
                return Err(status.into());
            }
            self.at = (self.at + 1) % self.clients.len();
            tracing::warn!(session = open.session, attempt, %status, "resuming failed; retrying");
            last = Some(status);
        }
        Err(last
            .map(ClientError::from)
            .unwrap_or_else(|| ClientError::Invalid("no reconnect attempts configured".into())))
    }

    async fn exchange(stream: &mut Stream, obs: Observation) -> Result<Reply, ClientError> {
        // If the request stream is gone, the answer below is the server's status or the drop.
        let _ = stream.tx.send(request(Msg::Observation(obs))).await;
        Ok(match stream.directives.message().await {
            Ok(Some(d)) => Reply::Directive(Box::new(d)),
            Ok(None) => Reply::Ended,
            Err(s) if dropped(&s) => Reply::Dropped(s),
            Err(s) => return Err(s.into()),
        })
    }

    /// Holds while the session waits on a teacher and records the answer in `report`: the
    /// answer's directive to track next, or `None` when the session ends (Branch, or the
    /// server ended it).
    async fn await_answer(
        &mut self,
        stream: &mut Stream,
        open: &ExecuteOpen,
        report: &mut ExecutionReport,
    ) -> Result<Option<Directive>, ClientError> {
        let d = match self.wait(stream, open, report).await? {
            Waited::Answer(d) => *d,
            Waited::Ended => return Ok(None),
        };
        let answer = Answer::of(&d).expect("wait returns answers");
        report.answer = Some(answer);
        report.answered_by = d.answered_by.clone();
        Ok((answer != Answer::Branch).then_some(d))
    }

    /// Reads directives until one carries a teacher's answer, resuming the session if the
    /// connection drops meanwhile.
    async fn wait(
        &mut self,
        stream: &mut Stream,
        open: &ExecuteOpen,
        report: &mut ExecutionReport,
    ) -> Result<Waited, ClientError> {
        let started = tokio::time::Instant::now();
        loop {
            let next = stream.directives.message();
            let next = match self.answer_timeout {
                None => next.await,
                Some(wait) => match tokio::time::timeout_at(started + wait, next).await {
                    Ok(next) => next,
                    Err(_) => return Err(ClientError::NoAnswer { waited: wait }),
                },
            };
            match next {
                Ok(Some(d)) if Answer::of(&d).is_some() => return Ok(Waited::Answer(Box::new(d))),
                Ok(Some(_)) => continue,
                Ok(None) => return Ok(Waited::Ended),
                Err(s) if dropped(&s) => {
                    tracing::warn!(session = open.session, status = %s, "connection dropped while waiting on a teacher; resuming");
                    let (resumed, d) = self.resume(open).await?;
                    *stream = resumed;
                    report.resumed += 1;
                    if Answer::of(&d).is_some() {
                        // A teacher answered while the robot was away.
                        return Ok(Waited::Answer(Box::new(d)));
                    }
                }
                Err(s) => return Err(s.into()),
            }
        }
    }

    /// Runs one session: at most `max_steps` observations. A dropped connection is resumed
    /// (same session, the server's next seq), so the stored rollout has every step once. An
    /// anomaly holds the robot until a teacher answers it.
    pub async fn run<R: Robot>(
        &mut self,
        open: ExecuteOpen,
        robot: &mut R,
        max_steps: usize,
    ) -> Result<ExecutionReport, ClientError> {
        let opened = std::time::Instant::now();
        let mut s = Session {
            stream: self.start(open.clone()).await?,
            open: &open,
            report: ExecutionReport::default(),
        };
        s.report.opened = Some(opened);
        let robot_err = |e: R::Error| ClientError::Robot(Box::new(e));
        let mut finished = false;
        let mut seq = 0u64;
        let mut next_tick = tokio::time::Instant::now();
        while seq < max_steps as u64 {
            if let Some(period) = self.period {
                tokio::time::sleep_until(next_tick).await;
                next_tick += period;
            }
            let sensed = robot.sense().map_err(robot_err)?;
            let sent = std::time::Instant::now();
            let step = match Self::exchange(&mut s.stream, observation(seq, sensed)).await? {
                Reply::Directive(d) => self.directed(&mut s, *d, seq, sent).await?,
                Reply::Ended => break,
                Reply::Dropped(status) => self.resume_dropped(&mut s, &status, seq).await?,
            };
            match step {
                Step::Track {
                    seq: next,
                    directive,
                } => {
                    seq = next;
                    track(robot, &directive).map_err(robot_err)?;
                }
                Step::Stop { finished: ended } => {
                    finished = ended;
                    break;
                }
            }
        }
        s.close(finished).await
    }

    /// The server's directive for observation `seq` (sent at `sent`), recorded in the
    /// report: its reference to track next, else (done, or an anomaly no one lets the robot
    /// go on from) the end of the session.
    async fn directed(
        &mut self,
        s: &mut Session<'_>,
        d: Directive,
        seq: u64,
        sent: std::time::Instant,
    ) -> Result<Step, ClientError> {
        let report = &mut s.report;
        report.steps += 1;
        report.round_trip_us.push(sent.elapsed().as_micros() as u64);
        if let Some(opened) = report.opened.take() {
            report.first_directive_us = Some(opened.elapsed().as_micros() as u64);
        }
        report.graph_version = d.graph_version;
        let left = std::mem::replace(&mut report.final_part, d.active_part.clone());
        let decision = d.decision.clone().unwrap_or_default();
        report.decision_us.push(decision.latency_us);
        if decision.kind == DecisionKind::Switch as i32 && !decision.to_part.is_empty() {
            report.switches.push((d.t, left, decision.to_part.clone()));
        }
        if !d.anomaly.is_empty() {
            report.anomalies += 1;
            report.anomaly = Some((
                d.anomaly.clone(),
                d.t,
                d.active_part.clone(),
                decision.anomaly_score,
                decision.threshold,
            ));
            return self.answered(s).await;
        }
        if d.done {
            report.done = true;
            return Ok(Step::Stop { finished: true });
        }
        Ok(Step::Track {
            seq: seq + 1,
            directive: Box::new(d),
        })
    }

    /// Resumes the session after its connection dropped (at observation `seq`): the server
    /// has every observation up to its `next_seq`, and the robot goes on from there (once a
    /// teacher has answered, if the session still waits on one).
    async fn resume_dropped(
        &mut self,
        s: &mut Session<'_>,
        status: &Status,
        seq: u64,
    ) -> Result<Step, ClientError> {
        tracing::warn!(session = s.open.session, seq, %status, "connection dropped; resuming the session");
        let (resumed, d) = self.resume(s.open).await?;
        s.stream = resumed;
        s.report.resumed += 1;
        if let Some(answer) = Answer::of(&d) {
            // A teacher answered while the robot was away: the resume carries the answer.
            s.report.answer = Some(answer);
            s.report.answered_by = d.answered_by.clone();
            if answer == Answer::Branch {
                return Ok(Step::Stop { finished: true });
            }
        } else if !d.anomaly.is_empty() {
            // It still waits on a teacher.
            return self.answered(s).await;
        }
        Ok(Step::Track {
            seq: d.next_seq,
            directive: Box::new(d),
        })
    }

    /// Holds for a teacher's answer: the answer's directive to track, or the end of the
    /// session (finished as it should when the teacher branched).
    async fn answered(&mut self, s: &mut Session<'_>) -> Result<Step, ClientError> {
        match self
            .await_answer(&mut s.stream, s.open, &mut s.report)
            .await?
        {
            Some(d) => Ok(Step::Track {
                seq: d.next_seq,
                directive: Box::new(d),
            }),
            None => Ok(Step::Stop {
                finished: s.report.answer == Some(Answer::Branch),
            }),
        }
    }
}

/// One session under way: its stream, how it was opened, and what happened so far.
struct Session<'o> {
    stream: Stream,
    open: &'o ExecuteOpen,
    report: ExecutionReport,
}

impl Session<'_> {
    /// Closes our side, which ends the session; the server answers with where the rollout
    /// went (and, where the session `finished` as it should, whether the task is done).
    async fn close(self, finished: bool) -> Result<ExecutionReport, ClientError> {
        let Session {
            stream, mut report, ..
        } = self;
        drop(stream.tx);
        let mut directives = stream.directives;
        while let Some(d) = directives.message().await? {
            if !d.rollout.is_empty() || d.active_part.is_empty() {
                report.rollout = d.rollout;
                report.done |= finished && d.done;
            }
        }
        Ok(report)
    }
}

/// What one exchange of a session came to.
enum Step {
    /// Track `directive`, then send observation `seq`.
    Track { seq: u64, directive: Box<Directive> },
    /// The session is over; `finished`: it ended as it should (done, or a teacher branched).
    Stop { finished: bool },
}

/// Observation `seq`: what the robot sensed.
fn observation(seq: u64, s: Sensed) -> Observation {
    Observation {
        seq,
        frame: s.frame,
        position: s.position.to_vec(),
        orientation: s.orientation.to_vec(),
        gripper: s.gripper,
    }
}

/// Commands the robot to the directive's reference, when it carries one.
fn track<R: Robot>(robot: &mut R, d: &Directive) -> Result<(), R::Error> {
    let (p, q) = (&d.reference_position, &d.reference_orientation);
    if p.len() == 3 && q.len() == 4 {
        robot.command([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], d.gripper)?;
    }
    Ok(())
}
