//! `History.ReplaySession`: a recorded session decided again, streamed step by step; and
//! `History.ListSessions`, the sessions there are to replay.
//!
//! The replay runs on a blocking thread (it embeds a frame per step, as execution does) and
//! sends each step as it is decided into a small bounded channel: a slow reader makes it wait;
//! a reader gone, or the server stopping, ends it.

use std::sync::Arc;

use prost::Message;
use seeswitch_proto::v1::{
    replay_entry, ListSessionsRequest, ListSessionsResponse, ReplayEntry, ReplayRequest,
    SessionInfo as PbInfo,
};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::StreamExt;
use tonic::Status;

use super::execution::exec_status;
use crate::codec::session::{replay_summary_to_pb, replayed_step_to_pb};
use crate::execution::Engine;
use crate::projection::AsOf;

/// Most sessions one `ListSessions` page holds (each well under 1 KiB).
const MAX_SESSIONS: usize = 1000;

/// One page of the sessions `r` asks for.
pub(super) fn list_sessions(
    store: &dyn seeswitch_store::EventStore,
    r: ListSessionsRequest,
) -> Result<ListSessionsResponse, Status> {
    let max = match r.max as usize {
        0 => MAX_SESSIONS,
        n => n.min(MAX_SESSIONS),
    };
    let task = (!r.task.is_empty()).then_some(r.task.as_str());
    // One more than the page, to tell whether more follow.
    let mut found =
        crate::execution::list_sessions(store, task, &r.after, max + 1).map_err(exec_status)?;
    let more = found.len() > max;
    found.truncate(max);
    let sessions = found
        .into_iter()
        .map(|i| PbInfo {
            session: i.session,
            task: i.task.to_string(),
            robot: i.robot,
            graph_version: i.graph_version,
            started_us: i.started_us,
            outcome: i
                .outcome
                .map_or(0, |o| crate::codec::session::outcome_to_pb(o) as i32),
        })
        .collect();
    Ok(ListSessionsResponse { sessions, more })
}

/// Entries buffered per replay before it waits for the client.
const REPLAY_BUFFER: usize = 32;
/// KiB of entries buffered per replay (at least one entry) before it waits: a step carries
/// its DS's labels and scores twice, so its size grows with the successors.
const REPLAY_KIB: u32 = 256;

/// The stream of a replay.
pub type ReplayStream =
    std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<ReplayEntry, Status>> + Send>>;

/// The graph version a request asks to decide with; both ways at once is the caller's mistake.
fn as_of(r: &ReplayRequest) -> Result<Option<AsOf>, Status> {
    match (r.as_of_version, r.as_of_time_us) {
        (Some(_), Some(_)) => Err(Status::invalid_argument(
            "give as_of_version or as_of_time_us, not both",
        )),
        (Some(v), None) => Ok(Some(AsOf::Version(v))),
        (None, Some(t)) => Ok(Some(AsOf::Time(t))),
        (None, None) => Ok(None),
    }
}

/// Starts replaying the session `r` names on `engine`, until `closing` turns true.
pub(super) async fn replay_session(
    engine: Option<Arc<Engine>>,
    r: ReplayRequest,
    closing: tokio::sync::watch::Receiver<bool>,
) -> Result<ReplayStream, Status> {
    if r.session.is_empty() {
        return Err(Status::invalid_argument("name the session to replay"));
    }
    let as_of = as_of(&r)?;
    let engine = engine.ok_or_else(|| {
        Status::unavailable(
            "this server runs without execution (--no-execution), and a replay needs the \
             Switcher: replay on a server with execution, or offline with `seeswitch replay --store`",
        )
    })?;
    let (e, session) = (engine.clone(), r.session.clone());
    let record = super::blocking(move || e.recorded_session(&session).map_err(exec_status)).await?;
    // Bounded in entries and in bytes: each buffered entry holds permits for its size (KiB)
    // until it leaves for the connection; a slow client makes the replay wait.
    let (tx, rx) = tokio::sync::mpsc::channel(REPLAY_BUFFER);
    let budget = Arc::new(tokio::sync::Semaphore::new(REPLAY_KIB as usize));
    let runtime = tokio::runtime::Handle::current();
    tokio::task::spawn_blocking(move || {
        let send = |item: Result<ReplayEntry, Status>| {
            let kib = item
                .as_ref()
                .map_or(1, |e| (e.encoded_len() >> 10).max(1) as u32);
            let permit = runtime.block_on(budget.clone().acquire_many_owned(kib.min(REPLAY_KIB)));
            permit.is_ok_and(|p| tx.blocking_send((item, p)).is_ok())
        };
        let replayed = engine.replay(&record, as_of, |step| {
            let entry = replay_entry::Entry::Step(replayed_step_to_pb(step));
            !*closing.borrow() && send(Ok(ReplayEntry { entry: Some(entry) }))
        });
        send(
            replayed
                .map(|s| ReplayEntry {
                    entry: Some(replay_entry::Entry::Summary(replay_summary_to_pb(s))),
                })
                .map_err(exec_status),
        );
    });
    let stream = ReceiverStream::new(rx).map(|(item, _permit)| item);
    Ok(Box::pin(stream))
}
