//! The Execution service: one Algorithm-1 session per bidirectional stream.
//!
//! Invariant: the session's rollout is stored when the stream ends for any reason — task done,
//! Branch, client closed, connection dropped — so no execution data is lost; its event ids
//! derive from the session id, so a retried session id writes nothing twice.

use std::sync::Arc;

use seeswitch_proto::v1::{
    execute_request::Msg, execution_server, AnswerKind as ProtoAnswer, Decision, DecisionKind,
    Directive, ExecuteOpen, ExecuteRequest, UserCommandKind,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::auth::authorize_in_stream;
use super::convert::{command_id, principal_of, task_id};
use super::{blocking, AppState, Background};
use crate::execution::{
    Abandon, AnswerKind, Engine, ExecError, Observed, Restored, Session, StepOutcome, TeacherAnswer,
};
use crate::metrics::Metrics;
use crate::principals::Principal;
use seeswitch_domain::graph::{AnomalyId, DsId, TaskId};
use seeswitch_domain::policy::{PolicyConfig, Verdict};
use seeswitch_domain::session::{SessionOutcome, UserCommand};

/// Directives buffered per session before the server waits for the robot to read them.
const DIRECTIVE_BUFFER: usize = 16;

/// Serves `seeswitch.v1.Execution`.
pub struct ExecutionService {
    state: AppState,
}

impl ExecutionService {
    /// The service over `state`.
    pub fn new(state: AppState) -> Self {
        ExecutionService { state }
    }
}

pub(super) fn exec_status(e: ExecError) -> Status {
    match e {
        ExecError::Policy(p) => Status::failed_precondition(p.to_string()),
        ExecError::Projection(p) => super::projection_status(p),
        ExecError::Task(t) => super::task_status(t),
        ExecError::Frame { .. }
        | ExecError::Pose { .. }
        | ExecError::Gripper { .. }
        | ExecError::FrameSize { .. }
        | ExecError::OutOfOrder { .. } => Status::invalid_argument(e.to_string()),
        ExecError::Store(s) => super::store_status(s),
        ExecError::SessionExists(_) => Status::already_exists(e.to_string()),
        ExecError::SessionFinished { .. } => Status::failed_precondition(e.to_string()),
        ExecError::NoSuchSession(_) | ExecError::NotRecorded(_) => Status::not_found(e.to_string()),
        ExecError::MissingFrame { .. } => Status::data_loss(e.to_string()),
        ExecError::SessionBusy(_) => Status::aborted(e.to_string()),
        // Retried by robots: the server it lives on answers, or its successor soon will.
        ExecError::LivesElsewhere { .. } | ExecError::SessionMoved { .. } => {
            Status::unavailable(e.to_string())
        }
        ExecError::SessionMismatch { .. } => Status::permission_denied(e.to_string()),
        ExecError::Retrain(_) | ExecError::Switcher(_) | ExecError::Codec(_) => {
            Status::internal(e.to_string())
        }
    }
}

fn directive(seq: u64, s: &Session, o: &StepOutcome) -> Directive {
    let d = &o.tracking;
    let j = &o.judgement;
    let kind = match &j.verdict {
        Verdict::Continue => DecisionKind::Continue,
        Verdict::Switch(_) => DecisionKind::Switch,
        Verdict::Anomaly => DecisionKind::Anomaly,
    };
    Directive {
        seq,
        active_part: d.active.to_string(),
        t: d.t,
        reference_position: d.reference.position.to_vec(),
        reference_orientation: d.reference.orientation.to_vec(),
        gripper: d.gripper,
        decision: Some(Decision {
            kind: kind as i32,
            to_part: d
                .switched_from
                .as_ref()
                .map(|_| d.active.to_string())
                .unwrap_or_default(),
            ds: j.ds.as_ref().map(ToString::to_string).unwrap_or_default(),
            labels: j.labels.clone(),
            scores: j.scores.clone(),
            anomaly_score: j.anomaly_score,
            threshold: j.threshold,
            latency_us: o.latency_us,
        }),
        done: d.done,
        graph_version: s.graph_version(),
        anomaly: j
            .anomaly
            .as_ref()
            .map(ToString::to_string)
            .unwrap_or_default(),
        rollout: String::new(),
        resumed: false,
        next_seq: seq + 1,
        answer: ProtoAnswer::Unspecified as i32,
        answered_by: String::new(),
    }
}

fn observed(o: seeswitch_proto::v1::Observation) -> Result<Observed, Status> {
    let pose = crate::codec::pose_from_wire(o.position, o.orientation)
        .map_err(|what| Status::invalid_argument(format!("observation {}: {what}", o.seq)))?;
    Ok(Observed {
        seq: o.seq,
        frame: o.frame,
        pose,
        gripper: o.gripper,
    })
}

/// The first directive of a resumed session: where it stands, and the seq it expects next.
fn resumed(s: &Session) -> Directive {
    let (part, t, pose, gripper) = s.reference();
    Directive {
        seq: s.next_seq(),
        active_part: part.to_string(),
        t,
        reference_position: pose.position.to_vec(),
        reference_orientation: pose.orientation.to_vec(),
        gripper,
        done: s.done(),
        graph_version: s.graph_version(),
        resumed: true,
        next_seq: s.next_seq(),
        // Still waiting on a teacher: the robot holds until the answer comes.
        anomaly: s
            .pending_anomaly()
            .map(ToString::to_string)
            .unwrap_or_default(),
        ..Directive::default()
    }
}

/// How long a resume waits for the dropped stream's side to notice the drop and park the
/// session (HTTP/2 notices a reset connection quickly; a silent one takes a keep-alive).
const RESUME_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// The first directive of a resumed session that a teacher answered while its robot was
/// away: where it stands, and the answer.
fn resumed_answered(s: &Session, a: &TeacherAnswer) -> Directive {
    Directive {
        resumed: true,
        ..answered(s, a)
    }
}

/// Takes the parked session back, waiting while its old stream is still attached; answers to
/// its anomalies go to `answers` from then on.
async fn resume_session(
    engine: &Arc<Engine>,
    (task, session, robot): (&TaskId, &str, &str),
    answers: &tokio::sync::mpsc::Sender<TeacherAnswer>,
) -> Result<Session, Status> {
    let deadline = tokio::time::Instant::now() + RESUME_WAIT;
    loop {
        let (e, t, sid, r, to) = (
            engine.clone(),
            task.clone(),
            session.to_string(),
            robot.to_string(),
            answers.clone(),
        );
        match blocking(move || Ok(e.resume(&t, &sid, &r, to))).await? {
            Ok(s) => return Ok(s),
            Err(ExecError::SessionBusy(_)) if tokio::time::Instant::now() < deadline => {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
            Err(e) => return Err(exec_status(e)),
        }
    }
}

/// What a parked session's wait for its robot needs.
struct Parked {
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    background: Background,
    closing: tokio::sync::watch::Receiver<bool>,
}

impl Parked {
    fn of(state: &AppState, engine: Arc<Engine>) -> Self {
        Parked {
            engine,
            metrics: state.metrics.clone(),
            background: state.background.clone(),
            closing: state.closing.subscribe(),
        }
    }

    /// Finishes session `id` of `task`, parked since `generation`, as abandoned if its robot
    /// does not resume within the engine's grace: as branched if a teacher answered Branch
    /// meanwhile; left open for the next server if the server stops while it waits on a
    /// teacher, else ended as shutdown.
    fn await_robot(self, id: String, task: TaskId, generation: u32) {
        let Parked {
            engine,
            metrics,
            background,
            mut closing,
        } = self;
        background.clone().spawn(async move {
            let mut outcome = tokio::select! {
                _ = tokio::time::sleep(engine.resume_grace()) => SessionOutcome::Abandoned,
                _ = closing.wait_for(|c| *c) => SessionOutcome::Shutdown,
            };
            let session = loop {
                match engine.abandon(&id, generation) {
                    Abandon::Taken(session) => break *session,
                    Abandon::Gone => return, // resumed, or finished
                    Abandon::Busy => tokio::time::sleep(std::time::Duration::from_millis(50)).await,
                }
            };
            let others = engine.fleet().has_others();
            if outcome == SessionOutcome::Shutdown && (session.waits_on_teacher() || others) {
                // Its record stays open: the next server parks it again.
                tracing::info!(
                    session = id,
                    "the server stops; the parked session waits on its teacher for the next server"
                );
                return;
            }
            if session.branched() {
                outcome = SessionOutcome::Branched;
            }
            let why = "the connection dropped and the robot did not resume";
            if let Err(status) =
                finish(engine, metrics, &background, task, session, outcome, why).await
            {
                tracing::error!(session = id, %status, "storing an abandoned session failed");
            }
        });
    }
}

/// Waits for the robots of sessions a takeover parked ([`Engine::recover`],
/// [`Engine::take_over`]), and finds
/// the nearest taught frames of their anomalies in the background.
pub fn await_restored(state: &AppState, engine: &Arc<Engine>, restored: Vec<Restored>) {
    for r in restored {
        let (e, shown) = (engine.clone(), r.clone());
        if r.waits_on_teacher {
            state.background.spawn_blocking(move || {
                if let Err(err) = e.show_restored(&shown) {
                    tracing::warn!(session = shown.session, error = %err, "no nearest frames for a restored session's anomaly");
                }
            });
        }
        Parked::of(state, engine.clone()).await_robot(r.session, r.task, r.generation);
    }
}

/// Answers waiting in a stream's channel now.
fn untaken(answers: &mut tokio::sync::mpsc::Receiver<TeacherAnswer>) -> Vec<TeacherAnswer> {
    let mut untaken = Vec::new();
    while let Ok(a) = answers.try_recv() {
        untaken.push(a);
    }
    untaken
}

/// Parks a session whose stream dropped (its steps recorded, the answers its stream held
/// applied), applies those that reached the stream while it parked, and waits for its robot.
async fn park(
    parked: Parked,
    task: TaskId,
    session: Session,
    mut answers: tokio::sync::mpsc::Receiver<TeacherAnswer>,
) {
    let id = session.id().to_string();
    let generation = parked.engine.park(session);
    // Parked, the session takes its answers directly: the stream's channel holds all it
    // will ever hold.
    let late = untaken(&mut answers);
    if !late.is_empty() {
        let (engine, sid) = (parked.engine.clone(), id.clone());
        let _ = tokio::task::spawn_blocking(move || engine.answer_parked(&sid, late)).await;
    }
    parked.await_robot(id, task, generation);
}

/// Stores the session's rollout and record, and starts the retraining it calls for, in the
/// background.
async fn finish(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    background: &Background,
    task: TaskId,
    session: Session,
    outcome: SessionOutcome,
    reason: &str,
) -> Result<String, Status> {
    let e = engine.clone();
    let reason = reason.to_string();
    let (rollout, retrain) =
        blocking(move || e.finish(session, outcome, &reason).map_err(exec_status)).await?;
    schedule_retraining(engine.clone(), metrics, background, task.clone(), retrain);
    schedule_monitors(engine, background, task);
    Ok(rollout.map(|r| r.to_string()).unwrap_or_default())
}

/// Builds the monitors `task`'s latest graph lacks on a blocking thread, so its next session
/// opens without embedding; failures are logged (the session then builds what it needs).
pub(super) fn schedule_monitors(engine: Arc<Engine>, background: &Background, task: TaskId) {
    background.spawn_blocking(move || {
        if let Err(e) = engine.prepare_monitors(&task) {
            tracing::warn!(task = %task, error = %e, "building monitors ahead failed");
        }
    });
}

/// Retrains each DS on a blocking thread; failures are logged, never surfaced to execution.
pub(super) fn schedule_retraining(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    background: &Background,
    task: TaskId,
    dss: Vec<DsId>,
) {
    for ds in dss {
        let (engine, metrics, task) = (engine.clone(), metrics.clone(), task.clone());
        background.spawn_blocking(move || {
            let started = std::time::Instant::now();
            if let Err(e) = engine.retrain(&task, &ds) {
                tracing::error!(task = %task, ds = %ds, error = %e, "retraining failed");
            }
            metrics
                .retraining
                .observe_us(started.elapsed().as_micros() as u64);
        });
    }
}

/// How long a half-closed stream's receiving side is watched: a cancelling client resets
/// the call right after closing its side.
const CANCEL_WAIT: std::time::Duration = std::time::Duration::from_millis(250);

/// Answers a stream holds before a teacher's call is refused (one per anomaly it raised).
const ANSWER_BUFFER: usize = 4;

/// What one step of a stream's loop leads to.
enum Flow {
    /// Go on reading.
    Go,
    /// End the session: how, and the status to end the stream with, if any.
    End(SessionOutcome, Option<Status>),
    /// The robot is gone: park the session for a resume.
    Park,
    /// The server stops while the session waits on a teacher: its record stays open, and the
    /// next server over the log parks it again for its robot ([`Engine::recover`]).
    Leave,
}

/// What woke a stream's loop.
enum Event {
    /// The robot sent a message, closed its side, or dropped.
    Inbound(Result<Option<ExecuteRequest>, Status>),
    /// A teacher answered.
    Answer(TeacherAnswer),
    /// The steps held must go into the record now.
    Flush,
    /// The server is shutting down.
    Closing,
}

/// One attached session and the stream it is attached to.
struct Run {
    engine: Arc<Engine>,
    /// `None` only while a step runs on a blocking thread, or after that step panicked.
    session: Option<Session>,
    principal: Principal,
    tx: tokio::sync::mpsc::Sender<Result<Directive, Status>>,
    /// Where teachers' answers to this session's anomalies arrive.
    answers: (
        tokio::sync::mpsc::Sender<TeacherAnswer>,
        tokio::sync::mpsc::Receiver<TeacherAnswer>,
    ),
    /// The anomaly registered for teachers from this stream.
    registered: Option<AnomalyId>,
    metrics: Arc<Metrics>,
}

impl Run {
    fn session(&mut self) -> &mut Session {
        self.session
            .as_mut()
            .expect("the session is back once its step has returned")
    }

    /// Puts the session's pending anomaly before teachers, once per stream.
    fn register_waiting(&mut self) {
        let Some(w) = self.session.as_ref().and_then(|s| s.waiting()) else {
            return;
        };
        if self.registered.as_ref() == Some(&w.anomaly) {
            return;
        }
        let w = w.clone();
        self.registered = Some(w.anomaly.clone());
        self.engine.answers().wait(w, Some(self.answers.0.clone()));
    }

    async fn on_observation(&mut self, o: seeswitch_proto::v1::Observation) -> Flow {
        let seq = o.seq;
        let obs = match observed(o) {
            Ok(obs) => obs,
            Err(s) => return Flow::End(SessionOutcome::Failed, Some(s)),
        };
        let r = self
            .with_session(move |e, s| e.observe(s, obs).map_err(exec_status))
            .await;
        let out = match r {
            Ok(out) => out,
            // An error status ends a gRPC stream: the session ends with it, and what was
            // executed is stored.
            Err(status) => return Flow::End(SessionOutcome::Failed, Some(status)),
        };
        self.metrics.decision_latency.observe_us(out.latency_us);
        self.register_waiting();
        let d = directive(seq, self.session(), &out);
        let done = d.done;
        if self.tx.send(Ok(d)).await.is_err() && !done {
            return Flow::Park; // the robot stopped listening: treat it as a drop
        }
        if done {
            return Flow::End(SessionOutcome::Done, None);
        }
        Flow::Go
    }

    /// Runs `step` on the session on a blocking thread (it embeds, reads and appends).
    async fn with_session<T: Send + 'static>(
        &mut self,
        step: impl FnOnce(&Engine, &mut Session) -> Result<T, Status> + Send + 'static,
    ) -> Result<T, Status> {
        let engine = self.engine.clone();
        let Some(mut session) = self.session.take() else {
            return Err(Status::internal("the session's step panicked"));
        };
        let joined = tokio::task::spawn_blocking(move || {
            let r = step(&engine, &mut session);
            (session, r)
        })
        .await;
        match joined {
            Ok((session, r)) => {
                self.session = Some(session);
                r
            }
            // The session went down with the panic; nothing more to store.
            Err(_) => Err(Status::internal("the session's step panicked")),
        }
    }

    async fn on_command(&mut self, c: seeswitch_proto::v1::UserCommand) -> Flow {
        let kind = match UserCommandKind::try_from(c.kind) {
            Ok(k) if k != UserCommandKind::Unspecified => k,
            _ => {
                let why = "unknown user command: send ANOMALY, PAUSE or CONTINUE (a teacher: APPROVE, BRANCH)";
                return Flow::End(SessionOutcome::Failed, Some(Status::invalid_argument(why)));
            }
        };
        if let Err(status) = authorize_in_stream(&self.principal, kind) {
            return Flow::End(SessionOutcome::Failed, Some(status));
        }
        let by = self.principal.name.clone();
        let pending = self.session().pending_anomaly().cloned();
        match (kind, pending) {
            // A teacher's answer given in the stream itself: the same as through Teaching.
            (UserCommandKind::Approve | UserCommandKind::Branch, Some(anomaly)) => {
                let answer = TeacherAnswer {
                    anomaly,
                    kind: match kind {
                        UserCommandKind::Approve => AnswerKind::Approve,
                        _ => AnswerKind::Branch,
                    },
                    teacher: by,
                };
                let r = self
                    .with_session(move |e, s| e.apply_answer(s, &answer).map_err(exec_status))
                    .await;
                match r {
                    Ok(true) => return Flow::End(SessionOutcome::Branched, None),
                    Ok(false) => {}
                    Err(status) => return Flow::End(SessionOutcome::Failed, Some(status)),
                }
            }
            (UserCommandKind::Branch, None) => return Flow::End(SessionOutcome::Branched, None),
            (UserCommandKind::Unspecified, _) => unreachable!("refused above"),
            (kind, _) => {
                let command = match kind {
                    UserCommandKind::Pause => UserCommand::Pause,
                    UserCommandKind::Continue => UserCommand::Continue,
                    UserCommandKind::Anomaly => UserCommand::Flag,
                    _ => UserCommand::Approve,
                };
                let r = self
                    .with_session(move |e, s| e.command(s, command, &by).map_err(exec_status))
                    .await;
                match r {
                    Ok(Some(_flagged)) => self.register_waiting(),
                    Ok(None) => {}
                    Err(status) => return Flow::End(SessionOutcome::Failed, Some(status)),
                }
            }
        }
        Flow::Go
    }

    /// The robot closed its side of the stream: a stop, unless its receiving side goes too
    /// within [`CANCEL_WAIT`] (a cancelled call, a client gone), which parks the session for
    /// a resume like any other drop.
    async fn half_closed(&mut self) -> Flow {
        if self.session().done() {
            return Flow::End(SessionOutcome::Stopped, None);
        }
        match tokio::time::timeout(CANCEL_WAIT, self.tx.closed()).await {
            Ok(()) => {
                tracing::warn!(
                    session = self.session().id(),
                    "the robot cancelled its stream; the session waits for it to resume"
                );
                Flow::Park
            }
            Err(_) => Flow::End(SessionOutcome::Stopped, None),
        }
    }

    /// A teacher's answer: applied, then told to the robot in a directive of its own.
    async fn on_answer(&mut self, answer: TeacherAnswer) -> Flow {
        let a = answer.clone();
        let r = self
            .with_session(move |e, s| e.apply_answer(s, &a).map_err(exec_status))
            .await;
        let ends = match r {
            Ok(ends) => ends,
            Err(status) => return Flow::End(SessionOutcome::Failed, Some(status)),
        };
        self.registered = None;
        let d = answered(self.session(), &answer);
        if self.tx.send(Ok(d)).await.is_err() && !ends {
            return Flow::Park;
        }
        if ends {
            return Flow::End(SessionOutcome::Branched, None);
        }
        Flow::Go
    }
}

/// The directive that tells the robot a teacher's answer: it answers no observation.
fn answered(s: &Session, a: &TeacherAnswer) -> Directive {
    let kind = match a.kind {
        AnswerKind::Approve => ProtoAnswer::Approve,
        AnswerKind::Branch => ProtoAnswer::Branch,
        AnswerKind::Dismiss => ProtoAnswer::Dismiss,
    };
    Directive {
        resumed: false,
        anomaly: a.anomaly.to_string(),
        answer: kind as i32,
        answered_by: a.teacher.clone(),
        ..resumed(s)
    }
}

/// Drives one attached session until its stream ends, then stores what it executed.
async fn drive(
    mut run: Run,
    mut inbound: Streaming<ExecuteRequest>,
    task: TaskId,
    background: Background,
    closing_rx: tokio::sync::watch::Receiver<bool>,
) {
    let mut closing = closing_rx.clone();
    let (outcome, failure) = loop {
        let due = run.session.as_ref().and_then(Session::flush_due);
        let flush_at = tokio::time::Instant::from_std(due.unwrap_or_else(std::time::Instant::now));
        let event = tokio::select! {
            next = inbound.message() => Event::Inbound(next),
            Some(answer) = run.answers.1.recv() => Event::Answer(answer),
            _ = closing.wait_for(|c| *c) => Event::Closing,
            _ = tokio::time::sleep_until(flush_at), if due.is_some() => Event::Flush,
        };
        let flow = match event {
            Event::Inbound(Ok(Some(ExecuteRequest {
                msg: Some(Msg::Observation(o)),
            }))) => run.on_observation(o).await,
            Event::Inbound(Ok(Some(ExecuteRequest {
                msg: Some(Msg::Command(c)),
            }))) => run.on_command(c).await,
            Event::Inbound(Ok(Some(_))) => Flow::End(
                SessionOutcome::Failed,
                Some(Status::invalid_argument(
                    "only one `open` per stream; then observations and commands",
                )),
            ),
            Event::Inbound(Ok(None)) => run.half_closed().await,
            Event::Inbound(Err(status)) if !run.session().done() => {
                tracing::warn!(session = run.session().id(), %status, "stream dropped; the session waits for its robot to resume");
                Flow::Park
            }
            Event::Inbound(Err(_)) => Flow::End(SessionOutcome::Stopped, None),
            Event::Answer(answer) => run.on_answer(answer).await,
            Event::Flush => match run
                .with_session(|e, s| e.flush(s).map_err(exec_status))
                .await
            {
                Ok(()) => Flow::Go,
                Err(status) => Flow::End(SessionOutcome::Failed, Some(status)),
            },
            // Left open for the next server, or for another server of the log to take over.
            Event::Closing
                if run.session().waits_on_teacher() || run.engine.fleet().has_others() =>
            {
                Flow::Leave
            }
            // The server is shutting down: store the rollout so far and end the session.
            Event::Closing => Flow::End(SessionOutcome::Shutdown, None),
        };
        match flow {
            Flow::Go => continue,
            Flow::End(outcome, failure) => break (outcome, failure),
            Flow::Leave => return leave(run).await,
            Flow::Park => {
                // What the robot did so far is in the record before the session waits, and
                // so are the answers that reached its stream and were not taken yet.
                let held = untaken(&mut run.answers.1);
                let recorded = run
                    .with_session(move |e, s| {
                        e.flush(s)
                            .and_then(|()| {
                                held.into_iter().try_for_each(|a| e.tell_on_resume(s, a))
                            })
                            .map_err(exec_status)
                    })
                    .await;
                if let Err(status) = recorded {
                    tracing::error!(%status, "recording a dropped session's steps failed");
                }
                let Run {
                    engine,
                    session: Some(session),
                    answers: (_, answers),
                    metrics,
                    ..
                } = run
                else {
                    return;
                };
                let parked = Parked {
                    engine,
                    metrics,
                    background,
                    closing: closing_rx,
                };
                park(parked, task, session, answers).await;
                return;
            }
        }
    };
    end(run, task, &background, outcome, failure).await;
}

/// Leaves a session to the next server (its steps recorded) — one waiting on a teacher, or any
/// where other servers serve the log — and tells the robot to resume it there.
async fn leave(mut run: Run) {
    if let Err(status) = run
        .with_session(|e, s| e.flush(s).map_err(exec_status))
        .await
    {
        tracing::error!(%status, "recording the steps of a session left to the next server failed");
    }
    tracing::info!(
        session = run.session().id(),
        "the server stops; the session is left for the next server"
    );
    let why = match run.engine.fleet().has_others() {
        true => {
            "this server is stopping; another server of the log takes this session over: \
                 resume it there"
        }
        false => {
            "the server is restarting; this session still waits on its teacher: resume it \
                  once the server is back"
        }
    };
    let _ = run.tx.send(Err(Status::unavailable(why))).await;
}

/// Stores the session's rollout and record, then tells the robot where it went.
async fn end(
    run: Run,
    task: TaskId,
    background: &Background,
    mut outcome: SessionOutcome,
    failure: Option<Status>,
) {
    let Run {
        engine,
        session,
        tx,
        metrics,
        ..
    } = run;
    let Some(session) = session else {
        let _ = tx
            .send(Err(failure.unwrap_or_else(|| {
                Status::internal("the session's step panicked")
            })))
            .await;
        return;
    };
    let (done, version) = (session.done(), session.graph_version());
    if failure.is_some() {
        outcome = SessionOutcome::Failed;
    } else if done {
        outcome = SessionOutcome::Done;
    }
    let reason = failure
        .as_ref()
        .map(|f| f.message().to_string())
        .unwrap_or_default();
    match finish(engine, metrics, background, task, session, outcome, &reason).await {
        Ok(_) if failure.is_some() => {
            let _ = tx.send(Err(failure.expect("checked"))).await;
        }
        Ok(rollout) => {
            // The last word: where the rollout went.
            let last = Directive {
                done,
                graph_version: version,
                rollout,
                ..Directive::default()
            };
            let _ = tx.send(Ok(last)).await;
        }
        Err(s) => {
            let _ = tx.send(Err(s)).await;
        }
    }
}

/// The session a stream's `open` asks for: resumed after a drop (its answers going to
/// `answers` from then on), or opened and warmed up.
async fn open_session(
    engine: &Arc<Engine>,
    open: &ExecuteOpen,
    (task, session_id, robot): (&TaskId, &str, String),
    answers: &tokio::sync::mpsc::Sender<TeacherAnswer>,
) -> Result<(Session, Option<Directive>), Status> {
    if open.resume {
        let mut s = resume_session(engine, (task, session_id, &robot), answers).await?;
        let first = match s.take_told() {
            Some(answer) => resumed_answered(&s, &answer),
            None => resumed(&s),
        };
        return Ok((s, Some(first)));
    }
    let mut config = PolicyConfig::default();
    if open.epsilon > 0.0 {
        config.epsilon = open.epsilon;
    }
    let version = (open.graph_version > 0).then_some(open.graph_version);
    let camera = open
        .camera
        .as_ref()
        .map(crate::codec::session::camera_from_pb);
    if let Some(c) = &camera {
        c.check().map_err(Status::invalid_argument)?;
    }
    let (e, t, sid) = (engine.clone(), task.clone(), session_id.to_string());
    let s = blocking(move || {
        let s = e
            .open(&t, version, &sid, (&robot, camera), config)
            .map_err(exec_status)?;
        if let Err(err) = e.warm_up(&s) {
            let why = err.to_string();
            let _ = e.finish(s, SessionOutcome::Failed, &why);
            return Err(exec_status(err));
        }
        Ok(s)
    })
    .await?;
    Ok((s, None))
}

#[tonic::async_trait]
impl execution_server::Execution for ExecutionService {
    type ExecuteStream = ReceiverStream<Result<Directive, Status>>;

    async fn execute(
        &self,
        req: Request<Streaming<ExecuteRequest>>,
    ) -> Result<Response<Self::ExecuteStream>, Status> {
        let engine = self.state.engine.clone().ok_or_else(|| {
            Status::unavailable(
                "this server was started without execution (--no-execution, or [switcher] \
                 execution = false): restart it with the Switcher's model",
            )
        })?;
        let principal = principal_of(&req)?;
        let mut inbound = req.into_inner();
        let open = match inbound.message().await? {
            Some(ExecuteRequest {
                msg: Some(Msg::Open(o)),
            }) => o,
            _ => {
                return Err(Status::invalid_argument(
                    "an execution stream starts with `open`",
                ))
            }
        };
        let task = task_id(open.task.clone())?;
        let session_id = command_id(open.session.clone())?;
        let robot = if open.robot.is_empty() {
            principal.name.clone()
        } else {
            format!("{}/{}", principal.name, open.robot)
        };
        let answers = tokio::sync::mpsc::channel(ANSWER_BUFFER);
        let (session, first) =
            open_session(&engine, &open, (&task, &session_id, robot), &answers.0).await?;
        let (tx, rx) = tokio::sync::mpsc::channel(DIRECTIVE_BUFFER);
        if let Some(d) = first {
            // Cannot fail: the receiver is returned below, and the buffer is empty.
            let _ = tx.try_send(Ok(d));
        }
        // A teacher answered Branch while the robot was away: told so, the session ends.
        let branched = session.branched();
        // A resumed session's anomaly waits before teachers still, its answer routed to
        // this stream by the resume.
        let registered = session.pending_anomaly().cloned();
        let run = Run {
            engine,
            session: Some(session),
            principal,
            tx,
            answers,
            registered,
            metrics: self.state.metrics.clone(),
        };
        let active = self.state.metrics.session();
        let (background, closing) = (
            self.state.background.clone(),
            self.state.closing.subscribe(),
        );
        self.state.background.spawn(async move {
            let _active = active;
            if branched {
                end(run, task, &background, SessionOutcome::Branched, None).await;
                return;
            }
            drive(run, inbound, task, background, closing).await;
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}
