//! The names of streams: one per task, and the system's, which start with `$` and are never
//! tasks.
//!
//! Architecture Invariant: a stream whose name starts with `$` is the system's
//! ([`is_system_stream`]); task ids cannot start with `$`, so the two never meet.

/// The stream holding every principal event.
pub const PRINCIPALS_STREAM: &str = "$principals";

/// Prefix of every session stream.
pub const SESSION_STREAM_PREFIX: &str = "$session-";

/// Whether `stream` is a system stream (not a task).
pub fn is_system_stream(stream: &str) -> bool {
    stream.starts_with('$')
}

/// The stream holding the record of session `session`.
pub fn session_stream(session: &str) -> String {
    format!("{SESSION_STREAM_PREFIX}{session}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn principals_and_sessions_are_system_streams_and_tasks_are_not() {
        assert!(is_system_stream(PRINCIPALS_STREAM));
        assert!(is_system_stream(&session_stream("run-1")));
        assert!(!is_system_stream("peg"));
    }
}
