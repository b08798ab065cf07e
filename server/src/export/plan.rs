//! What an export writes, in the order it writes it: every step, record event and anomaly of
//! a session — or of every session of a task, with the task's events and the samples of its
//! demonstrations — each at its time on the one clock (see the module above).

use std::sync::Arc;

use seeswitch_migrations::Schema;

use super::ExportError;
use crate::codec;
use crate::execution::{list_sessions, read_session};
use seeswitch_domain::graph::{AnomalyId, PartId, Sample, TaskEvent, TaskId};
use seeswitch_domain::session::{SessionEvent, SessionRecord, Step};
use seeswitch_store::{BlobStore, Direction, EventStore, RecordedEvent};

/// One sample of a demonstration on the exported clock: 50 ms (the recordings' 20 Hz).
pub const SAMPLE_PERIOD_NS: u64 = 50_000_000;

/// An anomaly a session raised, as the task's stream holds it.
#[derive(Debug, Clone)]
pub(super) struct Anomaly {
    pub(super) anomaly: AnomalyId,
    pub(super) part: PartId,
    pub(super) t: u32,
    pub(super) score: f32,
}

/// One thing the export writes.
#[derive(Debug, Clone)]
pub(super) enum Item {
    /// An observation and its decision: frame, pose, transform, gripper, step, decision log.
    Step(Box<Step>),
    /// A fact of the session's record other than its steps.
    Event(SessionEvent),
    /// An anomaly the session raised.
    Anomaly(Anomaly),
    /// A sample of a demonstration (or recovery): frame, pose, gripper.
    Taught(Sample),
    /// A task event, as a line.
    TaskEvent(String),
}

/// An item at its time, ns since the Unix epoch, and whose it is (a session, a recording,
/// a principal): the name its log lines carry.
#[derive(Debug, Clone)]
pub(super) struct Planned {
    pub(super) ns: u64,
    pub(super) item: Item,
    pub(super) source: Arc<str>,
}

/// The session's steps and events, with `anomalies`, in time order (ties in record order).
pub(super) fn session_plan(record: &SessionRecord, anomalies: Vec<Planned>) -> Vec<Planned> {
    let mut plan = anomalies;
    plan.extend(session_items(record));
    plan.sort_by_key(|p| p.ns);
    plan
}

/// The session's steps and record events, in record order.
fn session_items(record: &SessionRecord) -> Vec<Planned> {
    let source: Arc<str> = record.session.as_str().into();
    let mut items = Vec::new();
    for (us, event) in &record.events {
        let ns = us * 1000;
        let at = |ns, item| Planned {
            ns,
            item,
            source: source.clone(),
        };
        match event {
            SessionEvent::StepsRecorded { steps } => items.extend(
                steps
                    .iter()
                    .map(|s| at(step_ns(s, ns), Item::Step(Box::new(s.clone())))),
            ),
            _ => items.push(at(ns, Item::Event(event.clone()))),
        }
    }
    items
}

/// Every event of `task` as a line, every sample of its demonstrations and recoveries (the
/// last at the event's time, each before it one period earlier), and every step and record
/// event of its sessions, in time order.
pub(super) fn task_plan(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    schema: &Schema,
    task: &TaskId,
) -> Result<Vec<Planned>, ExportError> {
    let mut plan = Vec::new();
    let mut from = 0;
    loop {
        let page = store.read_stream(task.as_str(), from, Direction::Forward, 512)?;
        if page.is_empty() {
            break;
        }
        from += page.len() as u64;
        for r in &page {
            plan.extend(task_items(blobs, schema, r)?);
        }
    }
    for info in list_sessions(store, Some(task.as_str()), "", usize::MAX)? {
        if let Some(record) = read_session(store, schema, &info.session)? {
            plan.extend(session_items(&record));
        }
    }
    plan.sort_by_key(|p| p.ns);
    Ok(plan)
}

/// A task event's line, and the samples of the recording it teaches, if it teaches one.
fn task_items(
    blobs: &dyn BlobStore,
    schema: &Schema,
    r: &RecordedEvent,
) -> Result<Vec<Planned>, ExportError> {
    let e = &r.event;
    let event = codec::decode_stored(schema, &e.event_type, e.schema_version, &e.payload)?;
    let ns = r.recorded_at_us.max(0) as u64 * 1000;
    let line = format!("{}: {}", e.actor, event.describe());
    let mut items = vec![Planned {
        ns,
        item: Item::TaskEvent(line),
        source: e.actor.as_str().into(),
    }];
    let (TaskEvent::DemonstrationRecorded { recording, .. }
    | TaskEvent::BranchAdded { recording, .. }) = &event
    else {
        return Ok(items);
    };
    let bytes = blobs
        .get_blob(&recording.trajectory)?
        .ok_or(ExportError::MissingBlob(recording.trajectory))?;
    let samples = codec::decode_trajectory(&bytes)?;
    let source: Arc<str> = recording.id.as_str().into();
    let last = samples.len() as u64;
    items.extend(samples.into_iter().enumerate().map(|(i, s)| Planned {
        ns: ns.saturating_sub((last - 1 - i as u64) * SAMPLE_PERIOD_NS),
        item: Item::Taught(s),
        source: source.clone(),
    }));
    Ok(items)
}

/// When the server received the step's observation; in an older record, the time its chunk
/// was appended (`chunk_ns`).
fn step_ns(s: &Step, chunk_ns: u64) -> u64 {
    if s.received_us > 0 {
        s.received_us * 1000
    } else {
        chunk_ns
    }
}

/// The anomalies the session raised: task events correlated with it, at their log times.
pub(super) fn session_anomalies(
    store: &dyn EventStore,
    schema: &Schema,
    task: &TaskId,
    session: &str,
) -> Result<Vec<Planned>, ExportError> {
    let mut found = Vec::new();
    let source: Arc<str> = session.into();
    let mut from = 0;
    loop {
        let page = store.read_stream(task.as_str(), from, Direction::Forward, 512)?;
        if page.is_empty() {
            return Ok(found);
        }
        from += page.len() as u64;
        for r in page.iter().filter(|r| r.event.correlation_id == session) {
            let event = codec::decode_stored(
                schema,
                &r.event.event_type,
                r.event.schema_version,
                &r.event.payload,
            )?;
            if let TaskEvent::AnomalyRaised {
                anomaly,
                part,
                t,
                score,
                ..
            } = event
            {
                found.push(Planned {
                    ns: r.recorded_at_us.max(0) as u64 * 1000,
                    item: Item::Anomaly(Anomaly {
                        anomaly,
                        part,
                        t,
                        score,
                    }),
                    source: source.clone(),
                });
            }
        }
    }
}
