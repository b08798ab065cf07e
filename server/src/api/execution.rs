//! The Execution service: one Algorithm-1 session per bidirectional stream.
//!
//! Invariant: the session's rollout is stored when the stream ends for any reason — task done,
//! Branch, client closed, connection dropped — so no execution data is lost; its event ids
//! derive from the session id, so a retried session id writes nothing twice.

use std::sync::Arc;

use seeswitch_proto::v1::{
    execute_request::Msg, execution_server, Decision, DecisionKind, Directive, ExecuteRequest,
    UserCommandKind,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::convert::{actor_of, command_id, task_id};
use super::{blocking, AppState, Background};
use crate::execution::record::Outcome;
use crate::execution::{Engine, ExecError, Observed, Session, StepOutcome, RESUME_GRACE};
use crate::graph::{DsId, TaskId};
use crate::metrics::Metrics;
use crate::policy::{PolicyConfig, Verdict};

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

fn exec_status(e: ExecError) -> Status {
    match e {
        ExecError::Policy(p) => Status::failed_precondition(p.to_string()),
        ExecError::Projection(p) => super::projection_status(p),
        ExecError::Task(t) => super::task_status(t),
        ExecError::Frame { .. } | ExecError::Pose { .. } | ExecError::OutOfOrder { .. } => {
            Status::invalid_argument(e.to_string())
        }
        ExecError::Store(s) => super::store_status(s),
        ExecError::SessionExists(_) => Status::already_exists(e.to_string()),
        ExecError::SessionFinished { .. } => Status::failed_precondition(e.to_string()),
        ExecError::NoSuchSession(_) => Status::not_found(e.to_string()),
        ExecError::SessionBusy(_) => Status::aborted(e.to_string()),
        ExecError::SessionMismatch { .. } => Status::permission_denied(e.to_string()),
        ExecError::Retrain(_) | ExecError::Switcher(_) | ExecError::Codec(_) => {
            Status::internal(e.to_string())
        }
    }
}

fn directive(seq: u64, s: &Session, o: &StepOutcome) -> Directive {
    let d = &o.directive;
    let kind = match &o.verdict {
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
            ds: o.ds.as_ref().map(ToString::to_string).unwrap_or_default(),
            labels: o.labels.clone(),
            scores: o.scores.clone(),
            anomaly_score: o.anomaly_score,
            threshold: o.threshold,
            latency_us: o.latency_us,
        }),
        done: d.done,
        graph_version: s.graph_version(),
        anomaly: o
            .anomaly
            .as_ref()
            .map(ToString::to_string)
            .unwrap_or_default(),
        rollout: String::new(),
        resumed: false,
        next_seq: seq + 1,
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
        ..Directive::default()
    }
}

/// How long a resume waits for the dropped stream's side to notice the drop and park the
/// session (HTTP/2 notices a reset connection quickly; a silent one takes a keep-alive).
const RESUME_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// Takes the parked session back, waiting while its old stream is still attached.
async fn resume_session(
    engine: &Arc<Engine>,
    task: &TaskId,
    session: &str,
    robot: &str,
) -> Result<Session, Status> {
    let deadline = tokio::time::Instant::now() + RESUME_WAIT;
    loop {
        let (e, t, sid, r) = (
            engine.clone(),
            task.clone(),
            session.to_string(),
            robot.to_string(),
        );
        match blocking(move || Ok(e.resume(&t, &sid, &r))).await? {
            Ok(s) => return Ok(s),
            Err(ExecError::SessionBusy(_)) if tokio::time::Instant::now() < deadline => {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
            Err(e) => return Err(exec_status(e)),
        }
    }
}

/// Parks a session whose stream dropped; finishes it as abandoned if its robot does not
/// resume within [`RESUME_GRACE`] (or the server shuts down first).
fn park(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    background: Background,
    task: TaskId,
    session: Session,
    mut closing: tokio::sync::watch::Receiver<bool>,
) {
    let id = session.id().to_string();
    let generation = engine.park(session);
    background.clone().spawn(async move {
        let outcome = tokio::select! {
            _ = tokio::time::sleep(RESUME_GRACE) => Outcome::Abandoned,
            _ = closing.wait_for(|c| *c) => Outcome::Shutdown,
        };
        let Some(session) = engine.abandon(&id, generation) else {
            return; // resumed
        };
        let why = "the connection dropped and the robot did not resume";
        if let Err(status) = finish(engine, metrics, &background, task, session, outcome, why).await
        {
            tracing::error!(session = id, %status, "storing an abandoned session failed");
        }
    });
}

/// Stores the session's rollout and record, and starts the retraining it calls for, in the
/// background.
async fn finish(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    background: &Background,
    task: TaskId,
    session: Session,
    outcome: Outcome,
    reason: &str,
) -> Result<String, Status> {
    let e = engine.clone();
    let reason = reason.to_string();
    let (rollout, retrain) =
        blocking(move || e.finish(session, outcome, &reason).map_err(exec_status)).await?;
    schedule_retraining(engine, metrics, background, task, retrain);
    Ok(rollout.map(|r| r.to_string()).unwrap_or_default())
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

#[tonic::async_trait]
impl execution_server::Execution for ExecutionService {
    type ExecuteStream = ReceiverStream<Result<Directive, Status>>;

    async fn execute(
        &self,
        req: Request<Streaming<ExecuteRequest>>,
    ) -> Result<Response<Self::ExecuteStream>, Status> {
        let engine = self.state.engine.clone().ok_or_else(|| {
            Status::unavailable(
                "this server runs without the Switcher's model: run .ci/setup.sh, then restart it",
            )
        })?;
        let actor = actor_of(&req)?;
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
        let task = task_id(open.task)?;
        let session_id = command_id(open.session)?;
        let robot = if open.robot.is_empty() {
            actor
        } else {
            format!("{actor}/{}", open.robot)
        };
        let mut config = PolicyConfig::default();
        if open.epsilon > 0.0 {
            config.epsilon = open.epsilon;
        }
        let version = (open.graph_version > 0).then_some(open.graph_version);
        let (tx, rx) = tokio::sync::mpsc::channel(DIRECTIVE_BUFFER);
        let mut session = if open.resume {
            let s = resume_session(&engine, &task, &session_id, &robot).await?;
            // Cannot fail: the receiver is returned below, and the buffer is empty.
            let _ = tx.try_send(Ok(resumed(&s)));
            s
        } else {
            let (e, t, sid) = (engine.clone(), task.clone(), session_id.clone());
            blocking(move || {
                let s = e
                    .open(&t, version, &sid, &robot, config)
                    .map_err(exec_status)?;
                if let Err(err) = e.warm_up(&s) {
                    let why = err.to_string();
                    let _ = e.finish(s, Outcome::Failed, &why);
                    return Err(exec_status(err));
                }
                Ok(s)
            })
            .await?
        };

        let closing_rx = self.state.closing.subscribe();
        let mut closing = closing_rx.clone();
        let metrics = self.state.metrics.clone();
        let background = self.state.background.clone();
        let active = metrics.session();
        self.state.background.spawn(async move {
            let _active = active;
            let mut failure = None;
            let mut outcome = Outcome::Stopped;
            loop {
                let next = tokio::select! {
                    next = inbound.message() => next,
                    // The server is shutting down: store the rollout so far and end the session.
                    _ = closing.wait_for(|c| *c) => {
                        outcome = Outcome::Shutdown;
                        break;
                    }
                };
                let msg = match next {
                    Ok(Some(m)) => m.msg,
                    Ok(None) => break,
                    Err(status) if !session.done() => {
                        tracing::warn!(session = session.id(), %status, "stream dropped; the session waits for its robot to resume");
                        park(engine, metrics, background, task, session, closing_rx);
                        return;
                    }
                    Err(_) => break,
                };
                match msg {
                    Some(Msg::Observation(o)) => {
                        let seq = o.seq;
                        let obs = match observed(o) {
                            Ok(obs) => obs,
                            Err(s) => {
                                failure = Some(s);
                                break;
                            }
                        };
                        let e = engine.clone();
                        let stepped = tokio::task::spawn_blocking(move || {
                            let r = e.observe(&mut session, obs);
                            (session, r)
                        })
                        .await;
                        let Ok((s, r)) = stepped else {
                            // The session went down with the panic; nothing more to store.
                            let _ = tx
                                .send(Err(Status::internal("the session's step panicked")))
                                .await;
                            return;
                        };
                        session = s;
                        match r {
                            Ok(out) => {
                                metrics.decision_latency.observe_us(out.latency_us);
                                let d = directive(seq, &session, &out);
                                let done = d.done;
                                if done {
                                    outcome = Outcome::Done;
                                }
                                if tx.send(Ok(d)).await.is_err() && !done {
                                    // The robot stopped listening: treat it as a drop.
                                    park(engine, metrics, background, task, session, closing_rx);
                                    return;
                                }
                                if done {
                                    break;
                                }
                            }
                            Err(e) => {
                                // An error status ends a gRPC stream: the session ends with
                                // it, and what was executed is stored below.
                                failure = Some(exec_status(e));
                                break;
                            }
                        }
                    }
                    Some(Msg::Command(c)) => match UserCommandKind::try_from(c.kind) {
                        Ok(UserCommandKind::Approve) => engine.approve(&mut session),
                        Ok(UserCommandKind::Pause) => engine.set_paused(&mut session, true),
                        Ok(UserCommandKind::Continue) => engine.set_paused(&mut session, false),
                        Ok(UserCommandKind::Branch) => {
                            outcome = Outcome::Branched;
                            break;
                        }
                        Ok(UserCommandKind::Anomaly) => {
                            let e = engine.clone();
                            let r = tokio::task::spawn_blocking(move || {
                                let r = e.flag(&mut session);
                                (session, r)
                            })
                            .await;
                            let Ok((s, r)) = r else { return };
                            session = s;
                            if let Err(e) = r {
                                failure = Some(exec_status(e));
                                break;
                            }
                        }
                        _ => {
                            failure = Some(Status::invalid_argument("unknown user command"));
                            break;
                        }
                    },
                    _ => {
                        failure = Some(Status::invalid_argument(
                            "only one `open` per stream; then observations and commands",
                        ));
                        break;
                    }
                }
            }
            let done = session.done();
            let last_t = session.graph_version();
            let reason = failure.as_ref().map(|f| f.message().to_string());
            if reason.is_some() {
                outcome = Outcome::Failed;
            } else if done {
                outcome = Outcome::Done;
            }
            let reason = reason.unwrap_or_default();
            match finish(engine, metrics, &background, task, session, outcome, &reason).await {
                Ok(rollout) => {
                    if let Some(f) = failure {
                        let _ = tx.send(Err(f)).await;
                    } else {
                        // The last word: where the rollout went.
                        let _ = tx
                            .send(Ok(Directive {
                                done,
                                graph_version: last_t,
                                rollout,
                                ..Directive::default()
                            }))
                            .await;
                    }
                }
                Err(s) => {
                    let _ = tx.send(Err(s)).await;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}
