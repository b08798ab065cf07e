//! Which recordings a LeRobot export writes, in what order: every recording the task's log
//! records — its initial demonstration, each recovery, each execution rollout — as one
//! episode each, in log order, with whose and when it was.

use seeswitch_migrations::Schema;

use super::LerobotError;
use crate::codec;
use seeswitch_domain::graph::{PartId, Recording, TaskEvent, TaskId};
use seeswitch_store::{Direction, EventStore};

/// How a recording came to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The task's initial demonstration (`DemonstrationRecorded`).
    Demonstration,
    /// A recovery demonstration that answered an anomaly with a Branch (`BranchAdded`).
    Recovery,
    /// An execution rollout (`RolloutRecorded`).
    Rollout,
}

impl Kind {
    /// Its name in the dataset: `demonstration`, `recovery`, `rollout`.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Demonstration => "demonstration",
            Kind::Recovery => "recovery",
            Kind::Rollout => "rollout",
        }
    }
}

/// One recording of the task, as its event recorded it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The recording: its id, trajectory blob, length and modality.
    pub recording: Recording,
    /// The part it was taught as, or executed on.
    pub part: PartId,
    /// Demonstration, recovery or rollout.
    pub kind: Kind,
    /// Who recorded it: the actor of its event (a teacher, a robot).
    pub actor: String,
    /// When its event was appended, µs since the Unix epoch.
    pub recorded_at_us: i64,
}

/// The task's name (as created) and every recording of it, in log order.
pub(super) fn task_episodes(
    store: &dyn EventStore,
    schema: &Schema,
    task: &TaskId,
) -> Result<(String, Vec<Episode>), LerobotError> {
    let mut name = String::new();
    let mut episodes = Vec::new();
    let mut from = 0;
    loop {
        let page = store.read_stream(task.as_str(), from, Direction::Forward, 512)?;
        if page.is_empty() {
            return Ok((name, episodes));
        }
        from += page.len() as u64;
        for r in &page {
            let e = &r.event;
            let event = codec::decode_stored(schema, &e.event_type, e.schema_version, &e.payload)?;
            let (recording, part, kind) = match event {
                TaskEvent::TaskCreated { name: n, .. } => {
                    name = n;
                    continue;
                }
                TaskEvent::DemonstrationRecorded { recording, part } => {
                    (recording, part, Kind::Demonstration)
                }
                TaskEvent::BranchAdded {
                    recording, part, ..
                } => (recording, part, Kind::Recovery),
                TaskEvent::RolloutRecorded { recording, part } => (recording, part, Kind::Rollout),
                _ => continue,
            };
            episodes.push(Episode {
                recording,
                part,
                kind,
                actor: e.actor.clone(),
                recorded_at_us: r.recorded_at_us,
            });
        }
    }
}
