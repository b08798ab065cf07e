//! Shorthands shared by the graph, codec and property tests.

use super::{
    AnomalyId, BranchIds, Command, DsId, GraphError, Modality, PartId, Recording, RecordingId,
    RecoveryDemonstration, TaskEvent, TaskGraph, TaskId,
};
use crate::digest::Digest;

pub(crate) fn part(s: &str) -> PartId {
    PartId::new(s).unwrap()
}

pub(crate) fn ds(s: &str) -> DsId {
    DsId::new(s).unwrap()
}

pub(crate) fn rec(s: &str) -> RecordingId {
    RecordingId::new(s).unwrap()
}

pub(crate) fn anomaly(s: &str) -> AnomalyId {
    AnomalyId::new(s).unwrap()
}

pub(crate) fn recording(id: &str, len: u32) -> Recording {
    Recording {
        id: rec(id),
        trajectory: Digest::of(id.as_bytes()),
        len,
        modality: Modality::Kinesthetic,
    }
}

/// Decides `cmd` on `g` and applies the events, as the service does.
pub(crate) fn run(g: &mut TaskGraph, cmd: Command) -> Result<Vec<TaskEvent>, GraphError> {
    let events = g.handle(cmd)?;
    for e in &events {
        g.apply(e).expect("handle returns applicable events");
    }
    Ok(events)
}

/// A created task with window `e` and root part `s0` replaying recording `d0` of `len` samples.
pub(crate) fn with_root(e: u32, len: u32) -> TaskGraph {
    let mut g = TaskGraph::new(TaskId::new("t1").unwrap());
    run(
        &mut g,
        Command::CreateTask {
            name: "peg pick".into(),
            e,
        },
    )
    .unwrap();
    run(
        &mut g,
        Command::RecordDemonstration {
            recording: recording("d0", len),
            part: part("s0"),
            recovery: None,
        },
    )
    .unwrap();
    g
}

pub(crate) fn raise(id: &str, on: &str, t: u32) -> Command {
    Command::RaiseAnomaly {
        anomaly: anomaly(id),
        part: part(on),
        t,
        score: 0.1,
        rollout: None,
    }
}

/// Confirms `id` with a recovery recording `r{new}` of `len` samples as part `new`, using
/// `ds`/`tail` if a DS must be inserted.
pub(crate) fn confirm(id: &str, new: &str, len: u32, ds_id: &str, tail: &str) -> Command {
    Command::ConfirmAnomaly {
        anomaly: anomaly(id),
        recovery: Some(RecoveryDemonstration {
            recording: recording(&format!("r{new}"), len),
            part: part(new),
            ids: BranchIds {
                ds: ds(ds_id),
                tail: part(tail),
            },
        }),
    }
}
