//! Event-schema versions and upcasters.
//!
//! Every event type has a current schema version. Events stored under an older version are
//! read through a chain of upcasters, each lifting one version to the next, until they reach
//! the current one.
//!
//! Architecture Invariant: stored bytes are never rewritten; upcasting happens on every read.
//! Architecture Invariant: an upcaster is pure (same bytes in, same bytes out), so replaying an
//! old log rebuilds exactly the same state every time.

use std::borrow::Cow;
use std::collections::BTreeMap;

mod task_created;

/// Why an event could not be brought to the current schema.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MigrationError {
    /// No such event type is known.
    #[error("unknown event type '{0}': written by a newer version of seeswitch?")]
    UnknownType(String),
    /// The stored version is newer than this build knows.
    #[error("{event_type} schema version {found} is newer than this build's {current}: upgrade seeswitch")]
    FromTheFuture {
        /// The type.
        event_type: String,
        /// The stored version.
        found: u32,
        /// The newest version this build knows.
        current: u32,
    },
    /// A version with no upcaster to the next one.
    #[error("{event_type} has no upcaster from schema version {from}")]
    NoPath {
        /// The type.
        event_type: String,
        /// The version with no way forward.
        from: u32,
    },
    /// The stored payload does not decode as its declared version.
    #[error("{event_type} v{version} payload does not decode: {reason}")]
    Undecodable {
        /// The type.
        event_type: String,
        /// The declared version.
        version: u32,
        /// The decoder's complaint.
        reason: String,
    },
}

/// Lifts the payload of one event type from one schema version to the next.
pub trait Upcaster: Send + Sync {
    /// The event type it applies to.
    fn event_type(&self) -> &'static str;
    /// The version it reads; it writes `reads_version() + 1`.
    fn reads_version(&self) -> u32;
    /// The payload at `reads_version() + 1`.
    fn upcast(&self, payload: &[u8]) -> Result<Vec<u8>, MigrationError>;
}

/// The schema: current version per event type and the upcasters between versions.
pub struct Schema {
    current: BTreeMap<&'static str, u32>,
    upcasters: BTreeMap<(&'static str, u32), Box<dyn Upcaster>>,
}

/// Every event type of See & Switch with its current schema version.
pub const CURRENT: &[(&str, u32)] = &[
    ("TaskCreated", 2),
    ("DemonstrationRecorded", 1),
    ("RolloutRecorded", 1),
    ("AnomalyRaised", 1),
    ("AnomalyConfirmed", 1),
    ("AnomalyDismissed", 1),
    ("DecisionStateInserted", 1),
    ("BranchAdded", 1),
    ("RolloutAggregated", 1),
    ("SwitcherRetrained", 1),
    ("ExecutionStarted", 1),
    ("ExecutionResumed", 1),
    ("ExecutionTakenOver", 1),
    ("SwitchDecided", 1),
    ("ExecutionFinished", 1),
    ("StepsRecorded", 1),
    ("AnomalyAnswered", 1),
    ("UserCommanded", 1),
    ("PrincipalAdded", 1),
    ("RoleGranted", 1),
    ("RoleRevoked", 1),
    ("TokenIssued", 1),
    ("TokenRevoked", 1),
    ("PrincipalRevoked", 1),
];

impl Schema {
    /// The schema of this build, with all its upcasters.
    pub fn seeswitch() -> Self {
        let mut s = Schema {
            current: CURRENT.iter().copied().collect(),
            upcasters: BTreeMap::new(),
        };
        s.register(Box::new(task_created::V1ToV2));
        s
    }

    fn register(&mut self, u: Box<dyn Upcaster>) {
        self.upcasters
            .insert((u.event_type(), u.reads_version()), u);
    }

    /// The version new events of `event_type` are written with.
    pub fn current_version(&self, event_type: &str) -> Result<u32, MigrationError> {
        self.current
            .get(event_type)
            .copied()
            .ok_or_else(|| MigrationError::UnknownType(event_type.to_string()))
    }

    /// `payload`, stored as `event_type` at `version`, lifted to the current version.
    /// Borrows when nothing needs lifting (the common case costs nothing).
    pub fn upcast<'a>(
        &self,
        event_type: &str,
        version: u32,
        payload: &'a [u8],
    ) -> Result<Cow<'a, [u8]>, MigrationError> {
        let current = self.current_version(event_type)?;
        if version > current {
            return Err(MigrationError::FromTheFuture {
                event_type: event_type.to_string(),
                found: version,
                current,
            });
        }
        let mut bytes = Cow::Borrowed(payload);
        for v in version..current {
            let key = self.current.get_key_value(event_type).map(|(k, _)| (*k, v));
            let u =
                key.and_then(|k| self.upcasters.get(&k))
                    .ok_or_else(|| MigrationError::NoPath {
                        event_type: event_type.to_string(),
                        from: v,
                    })?;
            bytes = Cow::Owned(u.upcast(&bytes)?);
        }
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_versions_need_no_work() {
        let s = Schema::seeswitch();
        let out = s.upcast("BranchAdded", 1, b"\x0a\x01x").unwrap();
        assert!(matches!(out, Cow::Borrowed(_)));
    }

    #[test]
    fn errors_name_the_problem() {
        let s = Schema::seeswitch();
        assert_eq!(
            s.upcast("Nope", 1, b""),
            Err(MigrationError::UnknownType("Nope".into()))
        );
        assert!(matches!(
            s.upcast("TaskCreated", 3, b""),
            Err(MigrationError::FromTheFuture { .. })
        ));
        assert!(matches!(
            s.upcast("BranchAdded", 0, b""),
            Err(MigrationError::NoPath { .. })
        ));
        assert!(matches!(
            s.upcast("TaskCreated", 1, b"\xff\xff"),
            Err(MigrationError::Undecodable { .. })
        ));
    }

    #[test]
    fn every_version_below_current_has_a_path() {
        let s = Schema::seeswitch();
        for (t, current) in CURRENT {
            // Version 1 is the first of every type; each later one must be reachable from it.
            if *current > 1 {
                for v in 1..*current {
                    assert!(s.upcasters.contains_key(&(*t, v)), "{t} v{v}");
                }
            }
        }
    }
}
