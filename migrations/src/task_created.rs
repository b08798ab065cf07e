//! `TaskCreated` v1 → v2: v2 added `context_window` (the DS window length `e`). Tasks created
//! before it used the paper's default, `e = 10`, so that is what their v1 events mean.

use prost::Message;

use super::{MigrationError, Upcaster};

/// The DS context-window length every v1 task used.
pub const V1_CONTEXT_WINDOW: u32 = 10;

/// `TaskCreated` as first written.
#[derive(Clone, PartialEq, Message)]
pub struct TaskCreatedV1 {
    /// Task name.
    #[prost(string, tag = "1")]
    pub name: String,
}

/// `TaskCreated` v2; must stay wire-compatible with `seeswitch.v1.TaskCreated` in
/// `proto/seeswitch/v1/events.proto` (the server's codec test checks it).
#[derive(Clone, PartialEq, Message)]
pub struct TaskCreatedV2 {
    /// Task name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// DS context-window length `e`.
    #[prost(uint32, tag = "2")]
    pub context_window: u32,
}

/// The upcaster.
pub struct V1ToV2;

impl Upcaster for V1ToV2 {
    fn event_type(&self) -> &'static str {
        "TaskCreated"
    }
    fn from_version(&self) -> u32 {
        1
    }
    fn upcast(&self, payload: &[u8]) -> Result<Vec<u8>, MigrationError> {
        let v1 = TaskCreatedV1::decode(payload).map_err(|e| MigrationError::Undecodable {
            event_type: "TaskCreated".into(),
            version: 1,
            reason: e.to_string(),
        })?;
        Ok(TaskCreatedV2 {
            name: v1.name,
            context_window: V1_CONTEXT_WINDOW,
        }
        .encode_to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Schema;

    #[test]
    fn v1_bytes_read_as_v2() {
        let stored = TaskCreatedV1 {
            name: "peg pick".into(),
        }
        .encode_to_vec();
        let lifted = Schema::seeswitch()
            .upcast("TaskCreated", 1, &stored)
            .unwrap();
        let v2 = TaskCreatedV2::decode(&*lifted).unwrap();
        assert_eq!(
            v2,
            TaskCreatedV2 {
                name: "peg pick".into(),
                context_window: 10
            }
        );
        // The stored bytes themselves are untouched.
        assert_eq!(TaskCreatedV1::decode(&*stored).unwrap().name, "peg pick");
    }
}
