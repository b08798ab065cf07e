//! Shorthands shared by the graph's tests and other crates' (feature `testkit`): ids from
//! strings, recordings, a graph with a root part, and a proptest strategy for events.
#![allow(missing_docs)]

use proptest::prelude::*;

use super::{
    AnomalyId, BranchIds, Command, DsId, GraphError, Modality, PartId, Recording, RecordingId,
    RecoveryDemonstration, TaskEvent, TaskGraph, TaskId,
};
use seeswitch_digest::Digest;

pub fn part(s: &str) -> PartId {
    PartId::new(s).unwrap()
}

pub fn ds(s: &str) -> DsId {
    DsId::new(s).unwrap()
}

pub fn rec(s: &str) -> RecordingId {
    RecordingId::new(s).unwrap()
}

pub fn anomaly(s: &str) -> AnomalyId {
    AnomalyId::new(s).unwrap()
}

pub fn recording(id: &str, len: u32) -> Recording {
    Recording {
        id: rec(id),
        trajectory: Digest::of(id.as_bytes()),
        len,
        modality: Modality::Kinesthetic,
    }
}

/// Decides `cmd` on `g` and applies the events, as the service does.
pub fn run(g: &mut TaskGraph, cmd: Command) -> Result<Vec<TaskEvent>, GraphError> {
    let events = g.handle(cmd)?;
    for e in &events {
        g.apply(e).expect("handle returns applicable events");
    }
    Ok(events)
}

/// A created task with window `e` and root part `s0` replaying recording `d0` of `len` samples.
pub fn with_root(context_window: u32, len: u32) -> TaskGraph {
    let mut g = TaskGraph::new(TaskId::new("t1").unwrap());
    run(
        &mut g,
        Command::CreateTask {
            name: "peg pick".into(),
            context_window,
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

pub fn raise(id: &str, on: &str, t: u32) -> Command {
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
pub fn confirm(id: &str, new: &str, len: u32, ds_id: &str, tail: &str) -> Command {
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

/// Events with ids drawn from small pools, so that many name existing objects.
pub fn arbitrary_event() -> impl Strategy<Value = TaskEvent> {
    let id = || 0..4usize;
    let time = || prop_oneof![0..120u32, Just(u32::MAX), Just(u32::MAX - 3)];
    let len = || prop_oneof![0..50u32, Just(u32::MAX)];
    let p = |i: usize| part(["s0", "s0b", "n1", "zz"][i]);
    let d = |i: usize| ds(["d1", "d2", "d3", "d4"][i]);
    let a = |i: usize| anomaly(["a1", "a2", "a3", "a4"][i]);
    let r = |i: usize| ["d0", "ro", "rn1", "new"][i];
    prop_oneof![
        (".{0,3}", 0..3u32).prop_map(|(name, e)| TaskEvent::TaskCreated {
            name,
            context_window: e
        }),
        (id(), id(), len()).prop_map(move |(ri, pi, l)| TaskEvent::DemonstrationRecorded {
            recording: recording(r(ri), l),
            part: p(pi)
        }),
        (id(), id(), len()).prop_map(move |(ri, pi, l)| TaskEvent::RolloutRecorded {
            recording: recording(r(ri), l),
            part: p(pi)
        }),
        (id(), id(), time(), any::<f32>(), proptest::option::of(id())).prop_map(
            move |(ai, pi, t, score, ri)| TaskEvent::AnomalyRaised {
                anomaly: a(ai),
                part: p(pi),
                t,
                score,
                rollout: ri.map(|i| rec(r(i))),
            }
        ),
        id().prop_map(move |ai| TaskEvent::AnomalyConfirmed { anomaly: a(ai) }),
        id().prop_map(move |ai| TaskEvent::AnomalyDismissed { anomaly: a(ai) }),
        (id(), time(), id(), id()).prop_map(move |(di, t, si, ti)| {
            TaskEvent::DecisionStateInserted {
                ds: d(di),
                t,
                split: p(si),
                tail: p(ti),
            }
        }),
        (id(), id(), id(), len(), id(), time()).prop_map(move |(di, pi, ri, l, ai, offset)| {
            TaskEvent::BranchAdded {
                ds: d(di),
                part: p(pi),
                recording: recording(r(ri), l),
                anomaly: a(ai),
                offset,
            }
        }),
        (proptest::option::of(id()), id(), id()).prop_map(move |(di, pi, ri)| {
            TaskEvent::RolloutAggregated {
                ds: di.map(d),
                part: p(pi),
                recording: rec(r(ri)),
            }
        }),
    ]
}
