//! `Teaching.AnswerAnomaly` and `Teaching.WatchAnomalies`: a teacher's side of the one
//! mechanism of [`crate::execution::Answers`] — see what robots wait on, answer it, and the
//! answer reaches the robot's stream.

use std::sync::Arc;

use seeswitch_proto::v1::{
    AnswerAnomalyRequest, AnswerAnomalyResponse, AnswerKind as ProtoAnswer, WaitingAnomaly as Pb,
    WatchAnomaliesRequest,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::Status;

use super::convert::{parse_id, task_id};
use super::AppState;
use crate::execution::{AnswerError, AnswerKind, Engine, WaitingAnomaly};
use seeswitch_domain::graph::{AnomalyId, TaskId};

/// Waiting anomalies a watcher may have unread before the server waits for it.
const WATCH_BUFFER: usize = 16;

fn engine(state: &AppState) -> Result<Arc<Engine>, Status> {
    state.engine.clone().ok_or_else(|| {
        Status::unavailable("this server runs without execution: no session waits on anything")
    })
}

fn to_pb(w: &WaitingAnomaly) -> Pb {
    Pb {
        task: w.task.to_string(),
        session: w.session.clone(),
        robot: w.robot.clone(),
        anomaly: w.anomaly.to_string(),
        part: w.part.to_string(),
        t: w.t,
        score: w.score,
        threshold: w.threshold,
        raised_at_us: w.raised_at_us,
        frame: w.frame.map(|d| d.to_string()).unwrap_or_default(),
        nearest: w
            .nearest
            .iter()
            .map(|n| seeswitch_proto::v1::NearestFrame {
                part: n.part.to_string(),
                frame: n.frame.map(|d| d.to_string()).unwrap_or_default(),
                score: n.score,
                threshold: n.threshold,
            })
            .collect(),
        robot_away: w.robot_away,
    }
}

/// Delivers a teacher's answer to the session waiting on the anomaly (recorded at once when
/// the session is parked for its robot).
pub async fn answer(
    state: &AppState,
    teacher: &str,
    req: AnswerAnomalyRequest,
) -> Result<AnswerAnomalyResponse, Status> {
    let engine = engine(state)?;
    let task = task_id(req.task)?;
    let anomaly = parse_id("anomaly", req.anomaly, AnomalyId::new)?;
    let kind = match ProtoAnswer::try_from(req.kind) {
        Ok(ProtoAnswer::Approve) => AnswerKind::Approve,
        Ok(ProtoAnswer::Branch) => AnswerKind::Branch,
        Ok(ProtoAnswer::Dismiss) => AnswerKind::Dismiss,
        _ => return Err(Status::invalid_argument(
            "kind: answer APPROVE (Refine), BRANCH (teach a recovery) or DISMISS (a false alarm)",
        )),
    };
    let teacher = teacher.to_string();
    let waiting = super::blocking(move || {
        engine
            .answer(&task, &anomaly, kind, &teacher)
            .map_err(|e| match e {
                AnswerError::NotWaiting { .. } => match engine.waits_elsewhere(&task, &anomaly) {
                    Some((session, server, address)) => Status::failed_precondition(format!(
                        "anomaly '{anomaly}' waits on session '{session}', which lives on \
                         server '{server}' (at {address}): answer it there"
                    )),
                    None => Status::failed_precondition(e.to_string()),
                },
                AnswerError::NotRecorded { .. } => Status::unavailable(e.to_string()),
            })
    })
    .await?;
    Ok(AnswerAnomalyResponse {
        session: waiting.session,
        robot: waiting.robot,
    })
}

/// Streams the anomalies sessions wait on (of one task, if named): those waiting now, then
/// each as it is raised, until the watcher goes or the server stops.
pub(super) fn watch(
    state: &AppState,
    req: WatchAnomaliesRequest,
) -> Result<ReceiverStream<Result<Pb, Status>>, Status> {
    let engine = engine(state)?;
    let task: Option<TaskId> = match req.task.is_empty() {
        true => None,
        false => Some(task_id(req.task)?),
    };
    let (tx, rx) = tokio::sync::mpsc::channel(WATCH_BUFFER);
    let mut closing = state.closing.subscribe();
    let mut changes = engine.answers().changes();
    tokio::spawn(async move {
        let mut seen = 0u64;
        loop {
            for w in engine.answers().waiting(task.as_ref()) {
                if w.order > seen {
                    seen = w.order;
                    if tx.send(Ok(to_pb(&w))).await.is_err() {
                        return;
                    }
                }
            }
            tokio::select! {
                changed = changes.changed() => if changed.is_err() { return },
                _ = closing.wait_for(|c| *c) => return,
                _ = tx.closed() => return,
            }
        }
    });
    Ok(ReceiverStream::new(rx))
}
