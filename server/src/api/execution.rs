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
use super::{blocking, AppState};
use crate::execution::{Engine, ExecError, Observed, Session, StepOutcome};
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
        ExecError::Retrain(_) | ExecError::Switcher(_) => Status::internal(e.to_string()),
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

/// Stores the session's rollout and starts the retraining it calls for, in the background.
async fn finish(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    task: TaskId,
    session: Session,
) -> Result<String, Status> {
    let e = engine.clone();
    let (rollout, retrain) = blocking(move || e.finish(session).map_err(exec_status)).await?;
    schedule_retraining(engine, metrics, task, retrain);
    Ok(rollout.map(|r| r.to_string()).unwrap_or_default())
}

/// Retrains each DS on a blocking thread; failures are logged, never surfaced to execution.
pub(super) fn schedule_retraining(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    task: TaskId,
    dss: Vec<DsId>,
) {
    for ds in dss {
        let (engine, metrics, task) = (engine.clone(), metrics.clone(), task.clone());
        tokio::task::spawn_blocking(move || {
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
        let (e, t, sid) = (engine.clone(), task.clone(), session_id.clone());
        let mut session = blocking(move || {
            let s = e
                .open(&t, version, &sid, &robot, config)
                .map_err(exec_status)?;
            e.warm_up(&s).map_err(exec_status)?;
            Ok(s)
        })
        .await?;

        let (tx, rx) = tokio::sync::mpsc::channel(DIRECTIVE_BUFFER);
        let mut closing = self.state.closing.subscribe();
        let metrics = self.state.metrics.clone();
        let active = metrics.session();
        tokio::spawn(async move {
            let _active = active;
            let mut failure = None;
            loop {
                let next = tokio::select! {
                    next = inbound.message() => next,
                    // The server is shutting down: store the rollout so far and end the session.
                    _ = closing.wait_for(|c| *c) => break,
                };
                let msg = match next {
                    Ok(Some(m)) => m.msg,
                    Ok(None) => break,
                    Err(status) => {
                        tracing::warn!(session = session.id(), %status, "stream dropped; storing what was executed");
                        break;
                    }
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
                                if tx.send(Ok(d)).await.is_err() || done {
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
                        Ok(UserCommandKind::Branch) => break,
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
            match finish(engine, metrics, task, session).await {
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
