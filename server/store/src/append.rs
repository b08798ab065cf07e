//! Append planning shared by every backend (public, so that a backend in its own crate decides
//! by the same rules): validation, optimistic concurrency and idempotent
//! retries are decided here once, against a read-only view of the log, so that all backends
//! agree on them by construction.

use super::{AppendResult, ExpectedVersion, Limits, NewEvent, RecordedEvent, StoreError};
use seeswitch_digest::Digest;

/// What a backend must answer for an append to be planned.
pub trait LogView {
    /// Last version of `stream`, if any.
    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError>;
    /// Global position of the event with this id, if any.
    fn position_of_id(&self, id: &str) -> Result<Option<u64>, StoreError>;
    /// The event at `position` (which must exist in the view).
    fn event_at(&self, position: u64) -> Result<RecordedEvent, StoreError>;
    /// Whether a blob is stored.
    fn has_blob(&self, digest: &Digest) -> Result<bool, StoreError>;
}

/// The outcome of planning an append.
#[derive(Debug)]
pub enum Plan {
    /// An idempotent retry of an append that is already in the log: write nothing.
    AlreadyAppended(AppendResult),
    /// New events to write, positioned and versioned.
    Write(Vec<RecordedEvent>, AppendResult),
}

/// Longest stream name, event id or event type accepted.
const MAX_NAME_BYTES: usize = 256;

fn check_name(what: &str, s: &str) -> Result<(), StoreError> {
    if s.is_empty() || s.len() > MAX_NAME_BYTES || s.contains('\0') {
        return Err(StoreError::Invalid(format!(
            "{what} must be 1..={MAX_NAME_BYTES} bytes without NUL, got {s:?}"
        )));
    }
    Ok(())
}

/// Validates a stream name (also used by readers).
pub fn check_stream(stream: &str) -> Result<(), StoreError> {
    check_name("a stream name", stream)
}

fn same_content(a: &NewEvent, b: &NewEvent) -> bool {
    a.event_type == b.event_type
        && a.schema_version == b.schema_version
        && a.payload == b.payload
        && a.blob_refs == b.blob_refs
}

/// Decides what appending `events` to `stream` at `expected` means for the log in `view`,
/// whose next free position is `next_position`; `now_us` stamps new events.
///
/// The rules run in this order, each decided here once: the append's own shape
/// (`check_append`), an idempotent retry (`idempotent_retry`), the expected version
/// (`check_expected`), then the blobs it references (`check_blobs`).
pub fn plan(
    view: &impl LogView,
    limits: &Limits,
    stream: &str,
    expected: ExpectedVersion,
    events: Vec<NewEvent>,
    next_position: u64,
    now_us: i64,
) -> Result<Plan, StoreError> {
    check_append(limits, stream, &events)?;
    let actual = view.stream_version(stream)?;
    if let Some(result) = idempotent_retry(view, stream, expected, actual, &events)? {
        return Ok(Plan::AlreadyAppended(result));
    }
    check_expected(stream, expected, actual)?;
    check_blobs(view, &events)?;
    let first_version = actual.map_or(0, |v| v + 1);
    Ok(write(stream, events, next_position, first_version, now_us))
}

/// The checks that need no log: a valid stream name, one to `max_events_per_append`
/// events, each with a valid id and type, ids distinct, payloads within the limit.
pub fn check_append(limits: &Limits, stream: &str, events: &[NewEvent]) -> Result<(), StoreError> {
    check_stream(stream)?;
    if events.is_empty() {
        return Err(StoreError::Invalid(
            "an append needs at least one event".into(),
        ));
    }
    if events.len() > limits.max_events_per_append {
        return Err(StoreError::TooLarge {
            what: "the append's event count".into(),
            size: events.len(),
            limit: limits.max_events_per_append,
        });
    }
    let mut seen = std::collections::HashSet::new();
    for e in events {
        check_name("an event id", &e.id)?;
        check_name("an event type", &e.event_type)?;
        if !seen.insert(e.id.as_str()) {
            return Err(StoreError::Invalid(format!(
                "event id '{}' appears twice in one append",
                e.id
            )));
        }
        check_payload(limits, e)?;
    }
    Ok(())
}

/// Refuses a payload over `max_payload_bytes`.
fn check_payload(limits: &Limits, e: &NewEvent) -> Result<(), StoreError> {
    if e.payload.len() > limits.max_payload_bytes {
        return Err(StoreError::TooLarge {
            what: format!("the payload of event '{}'", e.id),
            size: e.payload.len(),
            limit: limits.max_payload_bytes,
        });
    }
    Ok(())
}

/// Optimistic concurrency: `stream`, at version `actual`, must be where `expected` says.
fn check_expected(
    stream: &str,
    expected: ExpectedVersion,
    actual: Option<u64>,
) -> Result<(), StoreError> {
    let matches = match expected {
        ExpectedVersion::Any => true,
        ExpectedVersion::NoStream => actual.is_none(),
        ExpectedVersion::Exact(v) => actual == Some(v),
    };
    if !matches {
        return Err(StoreError::WrongExpectedVersion {
            stream: stream.to_string(),
            expected,
            actual,
        });
    }
    Ok(())
}

/// Every blob an event references must already be stored.
fn check_blobs(view: &impl LogView, events: &[NewEvent]) -> Result<(), StoreError> {
    for e in events {
        for d in &e.blob_refs {
            if !view.has_blob(d)? {
                return Err(StoreError::MissingBlob {
                    event_id: e.id.clone(),
                    digest: *d,
                });
            }
        }
    }
    Ok(())
}

/// The write of `events` to `stream`: positioned from `next_position`, versioned from
/// `first_version`, stamped `now_us`.
fn write(
    stream: &str,
    events: Vec<NewEvent>,
    next_position: u64,
    first_version: u64,
    now_us: i64,
) -> Plan {
    let count = events.len() as u64;
    let recorded = events
        .into_iter()
        .enumerate()
        .map(|(i, event)| RecordedEvent {
            position: next_position + i as u64,
            stream: stream.to_string(),
            version: first_version + i as u64,
            recorded_at_us: now_us,
            event,
        })
        .collect();
    let result = AppendResult {
        first_position: next_position,
        last_version: first_version + count - 1,
        count,
    };
    Plan::Write(recorded, result)
}

/// `Some` when every id is already in the log as exactly this append (same stream, same
/// order, same content, at the expected place); an error when the ids were used otherwise.
fn idempotent_retry(
    view: &impl LogView,
    stream: &str,
    expected: ExpectedVersion,
    actual: Option<u64>,
    events: &[NewEvent],
) -> Result<Option<AppendResult>, StoreError> {
    let first = match view.position_of_id(&events[0].id)? {
        Some(p) => p,
        None => {
            // None of the other ids may exist either: a partial overlap is not a retry.
            for e in &events[1..] {
                if view.position_of_id(&e.id)?.is_some() {
                    return Err(conflict(
                        &e.id,
                        "it is already in the log but the first event of this append is not",
                    ));
                }
            }
            return Ok(None);
        }
    };
    let mut first_version = 0;
    for (i, e) in events.iter().enumerate() {
        let pos = view.position_of_id(&e.id)?;
        if pos != Some(first + i as u64) {
            return Err(conflict(
                &e.id,
                "the earlier append held these ids in another order or grouping",
            ));
        }
        let stored = view.event_at(first + i as u64)?;
        if stored.stream != stream {
            return Err(conflict(
                &e.id,
                &format!("it belongs to stream '{}'", stored.stream),
            ));
        }
        if !same_content(&stored.event, e) {
            return Err(conflict(
                &e.id,
                "type, schema, payload or blob references differ",
            ));
        }
        if i == 0 {
            first_version = stored.version;
        }
    }
    let before = first_version.checked_sub(1);
    let at_expected = match expected {
        ExpectedVersion::Any => true,
        ExpectedVersion::NoStream => before.is_none(),
        ExpectedVersion::Exact(v) => before == Some(v),
    };
    if !at_expected {
        return Err(StoreError::WrongExpectedVersion {
            stream: stream.to_string(),
            expected,
            actual,
        });
    }
    let count = events.len() as u64;
    Ok(Some(AppendResult {
        first_position: first,
        last_version: first_version + count - 1,
        count,
    }))
}

fn conflict(id: &str, reason: &str) -> StoreError {
    StoreError::IdempotencyConflict {
        id: id.to_string(),
        reason: reason.to_string(),
    }
}

/// Wall-clock microseconds, never below `floor` (timestamps never decrease along the log, so
/// "the graph as of time T" is one prefix of the log).
pub fn stamp(floor: i64) -> i64 {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0);
    now.max(floor)
}
