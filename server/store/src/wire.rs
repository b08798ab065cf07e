//! An event as a distributed log carries it: the stream and the [`NewEvent`], without the
//! position and version, which the log assigns by its order (a backend's replica derives
//! them as it reads), and without a time unless the event is copied from another log (a
//! migration), when it carries the time that log recorded. The body is the `StoredEvent`
//! envelope the sled store keeps, with those fields unset (0).
//!
//! Architecture Invariant: decoding never trusts the bytes: another writer of the same log
//! may be a different build, or not ours. Bad bytes are `Corrupt`, never a panic.

use prost::Message;
use seeswitch_digest::Digest;
use seeswitch_proto::v1::StoredEvent;

use super::{NewEvent, StoreError};

/// The message body for `event` of `stream`; `recorded_at_us` is 0 but for an event copied
/// from another log.
pub fn encode_event(stream: &str, event: &NewEvent, recorded_at_us: i64) -> Vec<u8> {
    StoredEvent {
        position: 0,
        stream: stream.to_string(),
        version: 0,
        id: event.id.clone(),
        event_type: event.event_type.clone(),
        schema_version: event.schema_version,
        recorded_at_us,
        actor: event.actor.clone(),
        correlation_id: event.correlation_id.clone(),
        payload: event.payload.clone(),
        blob_refs: event.blob_refs.iter().map(|d| d.0.to_vec()).collect(),
    }
    .encode_to_vec()
}

/// What a message body carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireEvent {
    /// The task stream.
    pub stream: String,
    /// The event.
    pub event: NewEvent,
    /// The time another log recorded it (a copied event), else 0.
    pub recorded_at_us: i64,
}

/// The event a message body carries; `location` names the message in errors.
pub fn decode_event(location: &str, bytes: &[u8]) -> Result<WireEvent, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        location: location.to_string(),
        reason,
    };
    let stored = StoredEvent::decode(bytes)
        .map_err(|e| corrupt(format!("the event does not decode: {e}")))?;
    let blob_refs = stored
        .blob_refs
        .iter()
        .map(|b| Digest::from_slice(b))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| corrupt(format!("bad blob reference: {e}")))?;
    let event = NewEvent {
        id: stored.id,
        event_type: stored.event_type,
        schema_version: stored.schema_version,
        actor: stored.actor,
        correlation_id: stored.correlation_id,
        payload: stored.payload,
        blob_refs,
    };
    Ok(WireEvent {
        stream: stored.stream,
        event,
        recorded_at_us: stored.recorded_at_us,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_comes_back_as_it_went() {
        let event = NewEvent {
            id: "e1".into(),
            event_type: "DemonstrationRecorded".into(),
            schema_version: 3,
            actor: "teacher:ana/kinesthetic".into(),
            correlation_id: "cmd-7".into(),
            payload: vec![1, 2, 3],
            blob_refs: vec![Digest::of(b"frame")],
        };
        let bytes = encode_event("task-1", &event, 17);
        assert_eq!(
            decode_event("m", &bytes).unwrap(),
            WireEvent {
                stream: "task-1".to_string(),
                event,
                recorded_at_us: 17
            }
        );
        assert!(matches!(
            decode_event("m", &[0xff, 0xff]),
            Err(StoreError::Corrupt { .. })
        ));
    }
}
