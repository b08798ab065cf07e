//! What an export writes, in the order it writes it: every step, record event and anomaly of
//! a session, each at its time on the one clock (see the module above).

use seeswitch_migrations::Schema;

use super::ExportError;
use crate::codec;
use seeswitch_domain::graph::{AnomalyId, PartId, TaskEvent, TaskId};
use seeswitch_domain::session::{SessionEvent, SessionRecord, Step};
use seeswitch_store::{Direction, EventStore};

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
}

/// An item at its time, ns since the Unix epoch.
#[derive(Debug, Clone)]
pub(super) struct Planned {
    pub(super) ns: u64,
    pub(super) item: Item,
}

/// The session's steps and events, with `anomalies`, in time order (ties in record order).
pub(super) fn session_plan(record: &SessionRecord, anomalies: Vec<Planned>) -> Vec<Planned> {
    let mut plan = anomalies;
    for (us, event) in &record.events {
        let ns = us * 1000;
        match event {
            SessionEvent::StepsRecorded { steps } => {
                plan.extend(steps.iter().map(|s| Planned {
                    ns: step_ns(s, ns),
                    item: Item::Step(Box::new(s.clone())),
                }));
            }
            _ => plan.push(Planned {
                ns,
                item: Item::Event(event.clone()),
            }),
        }
    }
    plan.sort_by_key(|p| p.ns);
    plan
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
                });
            }
        }
    }
}
