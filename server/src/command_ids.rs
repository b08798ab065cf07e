//! The event ids of a command, in every stream a command writes (a task's, `$principals`):
//! `<command id>/<n>` for its `n`-th event. The store treats appending the same ids again as
//! an idempotent retry, so a command retried under its id writes nothing twice; a client
//! that sends none gets a fresh id per call (and no idempotency).

use rand::RngCore;
use seeswitch_store::{Direction, EventStore, RecordedEvent, StoreError};

/// How far back a retry is looked for: commands are recent when retried.
pub const RETRY_LOOK_BACK: usize = 256;

/// The id of the `n`-th event of command `command_id`.
pub fn event_id(command_id: &str, n: usize) -> String {
    format!("{command_id}/{n}")
}

/// Whether `event_id` is one of command `command_id`'s.
pub fn is_event_of(event_id: &str, command_id: &str) -> bool {
    event_id
        .strip_prefix(command_id)
        .and_then(|rest| rest.strip_prefix('/'))
        .is_some_and(|n| n.parse::<usize>().is_ok())
}

/// A fresh command id, `<prefix>-<16 hex digits>`, for a call that named none.
pub fn fresh(prefix: &str) -> String {
    let mut nonce = [0u8; 8];
    rand::rngs::OsRng.fill_bytes(&mut nonce);
    let hex: String = nonce.iter().map(|b| format!("{b:02x}")).collect();
    format!("{prefix}-{hex}")
}

/// The events command `command_id` appended to `stream`, oldest first, if it is among the
/// stream's last [`RETRY_LOOK_BACK`] events holding `count` in all; empty when it is not.
pub fn recent_events_of(
    store: &dyn EventStore,
    stream: &str,
    count: u64,
    command_id: &str,
) -> Result<Vec<RecordedEvent>, StoreError> {
    if count == 0 {
        return Ok(Vec::new());
    }
    let back = store.read_stream(stream, count - 1, Direction::Backward, RETRY_LOOK_BACK)?;
    let first = event_id(command_id, 0);
    let Some(start) = back.iter().find(|e| e.event.id == first).map(|e| e.version) else {
        return Ok(Vec::new());
    };
    let mut mine: Vec<RecordedEvent> = back
        .into_iter()
        .filter(|e| e.version >= start && is_event_of(&e.event.id, command_id))
        .collect();
    mine.reverse();
    Ok(mine)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_commands_events_are_numbered_under_its_id_and_no_other() {
        assert_eq!(event_id("c1", 0), "c1/0");
        assert!(is_event_of("c1/0", "c1"));
        assert!(is_event_of("c1/12", "c1"));
        assert!(!is_event_of("c10/0", "c1"));
        assert!(!is_event_of("c1/x", "c1"));
        assert!(!is_event_of("c1", "c1"));
        let (a, b) = (fresh("principal"), fresh("principal"));
        assert!(a.starts_with("principal-") && a.len() == "principal-".len() + 16);
        assert_ne!(a, b);
    }
}
