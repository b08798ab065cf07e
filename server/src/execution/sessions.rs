//! The sessions the log holds, one line each — what `seeswitch replay --all-sessions` and
//! `History.ListSessions` list — read from each record's first and last events only.

use seeswitch_domain::graph::TaskId;
use seeswitch_domain::session::{SessionEvent, SessionOutcome, SESSION_STREAM_PREFIX};
use seeswitch_migrations::Schema;
use seeswitch_store::{Direction, EventStore, RecordedEvent};

use super::ExecError;
use crate::codec::session::decode_stored_session;

/// One recorded session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// The session id.
    pub session: String,
    /// The task it executed.
    pub task: TaskId,
    /// The executing principal and robot.
    pub robot: String,
    /// The graph version it executed.
    pub graph_version: u64,
    /// When it started, µs since the Unix epoch.
    pub started_us: i64,
    /// How it ended; `None` while it runs (or until a server closes it after a crash).
    pub outcome: Option<SessionOutcome>,
}

/// The sessions of `task` (every task's if `None`) whose ids sort after `after`, at most
/// `max`, in id order.
pub fn list_sessions(
    store: &dyn EventStore,
    task: Option<&str>,
    after: &str,
    max: usize,
) -> Result<Vec<SessionInfo>, ExecError> {
    let schema = Schema::seeswitch();
    let mut out = Vec::new();
    for (stream, last) in store.streams()? {
        let Some(session) = stream.strip_prefix(SESSION_STREAM_PREFIX) else {
            continue;
        };
        if session <= after {
            continue;
        }
        let Some(info) = session_info(store, &schema, &stream, last)? else {
            continue;
        };
        if task.is_none_or(|t| info.task.as_str() == t) {
            out.push(info);
            if out.len() == max {
                break;
            }
        }
    }
    Ok(out)
}

/// The line of the session whose record is `stream` (last event at version `last`).
fn session_info(
    store: &dyn EventStore,
    schema: &Schema,
    stream: &str,
    last: u64,
) -> Result<Option<SessionInfo>, ExecError> {
    let decode = |r: &RecordedEvent| {
        decode_stored_session(
            schema,
            &r.event.event_type,
            r.event.schema_version,
            &r.event.payload,
        )
    };
    let Some(first) = store.read_stream(stream, 0, Direction::Forward, 1)?.pop() else {
        return Ok(None);
    };
    let SessionEvent::ExecutionStarted {
        task,
        robot,
        graph_version,
        ..
    } = decode(&first)?
    else {
        return Ok(None);
    };
    let outcome = match store
        .read_stream(stream, last, Direction::Forward, 1)?
        .pop()
    {
        Some(r) if r.event.event_type == "ExecutionFinished" => match decode(&r)? {
            SessionEvent::ExecutionFinished { outcome, .. } => Some(outcome),
            _ => None,
        },
        _ => None,
    };
    Ok(Some(SessionInfo {
        session: stream[SESSION_STREAM_PREFIX.len()..].to_string(),
        task,
        robot,
        graph_version,
        started_us: first.recorded_at_us,
        outcome,
    }))
}
