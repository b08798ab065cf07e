//! Client-chosen identifiers. Clients pick ids so that a retried command names the same
//! objects, and the store can recognise the retry.

use std::fmt;
use std::sync::Arc;

/// Longest id accepted, in bytes: ids travel in every event and log line.
pub const MAX_ID_LEN: usize = 128;

/// Most characters of a client's text an error message quotes.
pub const QUOTED_CHARS: usize = 64;

/// `value` as an error message quotes it: whole when short, else its first
/// `QUOTED_CHARS` characters and its length (a message must fit a gRPC status header,
/// and a person needs only enough to recognise it).
pub fn quoted(value: &str) -> String {
    match value.char_indices().nth(QUOTED_CHARS) {
        None => format!("{value:?}"),
        Some((cut, _)) => format!("{:?}… ({} bytes)", &value[..cut], value.len()),
    }
}

/// An id string that cannot name anything.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{kind} id {} is invalid: {reason}", quoted(value))]
pub struct InvalidId {
    /// What the id was meant to name ("part", "decision state", ...).
    pub kind: &'static str,
    /// The rejected text.
    pub value: String,
    /// Why, in words.
    pub reason: &'static str,
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $kind:literal) => {
        $(#[$doc])*
        // Shared text: graphs are cloned for every projection snapshot and ids are copied
        // into several maps by `apply`, so a clone is a reference count, not an allocation.
        #[derive(Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub struct $name(Arc<str>);

        impl $name {
            /// What this id names, as used in error messages.
            pub const KIND: &'static str = $kind;

            /// Checks `value`: non-empty, at most [`MAX_ID_LEN`] bytes, no whitespace or
            /// control characters (ids are printed unquoted in messages and logs).
            pub fn new(value: impl Into<String>) -> Result<Self, InvalidId> {
                let value = value.into();
                let reason = if value.is_empty() {
                    Some("it is empty")
                } else if value.len() > MAX_ID_LEN {
                    Some("it is longer than 128 bytes")
                } else if value.chars().any(|c| c.is_whitespace() || c.is_control()) {
                    Some("it contains whitespace or control characters")
                } else {
                    None
                };
                match reason {
                    Some(reason) => Err(InvalidId { kind: $kind, value, reason }),
                    None => Ok(Self(Arc::from(value))),
                }
            }

            /// The id text.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}({:?})", stringify!($name), self.0)
            }
        }
    };
}

id_type!(
    /// Names a task: the event stream whose events build one [`TaskGraph`](super::TaskGraph).
    TaskId,
    "task"
);
id_type!(
    /// Names a recording (one demonstration or one rollout) whose trajectory is a blob.
    RecordingId,
    "recording"
);
id_type!(
    /// Names a skill part; stable across splits (the first half keeps it).
    PartId,
    "part"
);
id_type!(
    /// Names a decision state.
    DsId,
    "decision state"
);
id_type!(
    /// Names an anomaly raised during execution.
    AnomalyId,
    "anomaly"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_reject_what_cannot_be_printed_plainly() {
        assert_eq!(PartId::new("s0").unwrap().as_str(), "s0");
        assert!(PartId::new("").is_err());
        assert!(DsId::new("a b").is_err());
        assert!(TaskId::new("x".repeat(129)).is_err());
        let err = AnomalyId::new("a\n").unwrap_err();
        assert_eq!(err.kind, "anomaly");
        assert!(err.to_string().contains("whitespace"));
    }

    #[test]
    fn a_long_value_is_quoted_short_with_its_length() {
        let err = TaskId::new("x".repeat(100_000)).unwrap_err();
        let message = err.to_string();
        assert!(message.len() < 200, "{message}");
        assert!(message.contains("(100000 bytes)"), "{message}");
        assert_eq!(quoted("peg"), "\"peg\"");
        // Cut on a character boundary.
        assert!(quoted(&"é".repeat(100)).contains("(200 bytes)"));
    }
}
