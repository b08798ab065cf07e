//! Domain values as wire messages, and wire values checked into domain ones.

use seeswitch_proto::v1 as pb;
use tonic::{Request, Status};

use crate::codec;
use seeswitch_domain::graph::{GraphDiff, TaskGraph};

/// The actor of a call: the principal the auth layer authenticated (`api::auth`). Anything
/// the client says about itself (metadata, request fields) is ignored.
pub fn actor_of<T>(req: &Request<T>) -> Result<String, Status> {
    req.extensions()
        .get::<crate::principals::Principal>()
        .map(|p| p.name.clone())
        .ok_or_else(|| Status::unauthenticated("this call was not authenticated"))
}

/// The authenticated principal of the call, roles included (for checks inside a stream).
pub fn principal_of<T>(req: &Request<T>) -> Result<crate::principals::Principal, Status> {
    req.extensions()
        .get::<crate::principals::Principal>()
        .cloned()
        .ok_or_else(|| Status::unauthenticated("this call was not authenticated"))
}

/// Parses a domain id from a request field, naming the field when it is invalid.
pub fn parse_id<T>(
    field: &str,
    value: String,
    new: fn(String) -> Result<T, seeswitch_domain::graph::InvalidId>,
) -> Result<T, Status> {
    new(value).map_err(|e| Status::invalid_argument(format!("{field}: {e}")))
}

/// Parses the task id of a request; system streams (`$…`, e.g. the principals) are not tasks.
pub fn task_id(value: String) -> Result<seeswitch_domain::graph::TaskId, Status> {
    if crate::principals::is_system_stream(&value) {
        return Err(Status::invalid_argument(format!(
            "task: {} names a system stream; task ids may not start with '$'",
            seeswitch_domain::graph::quoted(&value)
        )));
    }
    parse_id("task", value, seeswitch_domain::graph::TaskId::new)
}

/// Checks a client-chosen command id (the idempotency key of a call).
pub fn command_id(id: String) -> Result<String, Status> {
    if id.is_empty() || id.len() > 128 || id.contains('/') {
        return Err(Status::invalid_argument(
            "command_id must be 1..=128 characters without '/': a fresh id per call (a UUID), reused only to retry it",
        ));
    }
    Ok(id)
}

/// A graph as sent to clients.
pub fn graph_to_pb(g: &TaskGraph) -> pb::Graph {
    pb::Graph {
        task: g.task().to_string(),
        name: g.name().to_string(),
        context_window: g.context_window(),
        version: g.version(),
        root: g.root().map(|r| r.to_string()).unwrap_or_default(),
        parts: g
            .parts()
            .values()
            .map(|p| pb::SkillPart {
                id: p.id.to_string(),
                recording: p.recording.to_string(),
                start: p.start,
                end: p.end,
                offset: p.offset,
                rollouts: p.rollouts.iter().map(|r| r.to_string()).collect(),
            })
            .collect(),
        decision_states: g
            .decision_states()
            .values()
            .map(|d| pb::DecisionState {
                id: d.id.to_string(),
                t: d.t,
                window: d.window,
                incoming: d.incoming.to_string(),
                successors: d.successors.iter().map(|s| s.to_string()).collect(),
                classifier: g
                    .classifier(&d.id)
                    .map(|r| r.classifier.to_string())
                    .unwrap_or_default(),
            })
            .collect(),
        variants: g
            .variants()
            .into_iter()
            .map(|v| pb::SkillVariant {
                parts: v.parts.iter().map(|p| p.to_string()).collect(),
            })
            .collect(),
        pending_anomalies: g
            .pending_anomalies()
            .map(|a| pb::PendingAnomaly {
                id: a.id.to_string(),
                part: a.part.to_string(),
                t: a.t,
                score: a.score,
            })
            .collect(),
        recordings: g
            .recordings()
            .values()
            .cloned()
            .map(codec::recording_to_pb)
            .collect(),
    }
}

/// A diff as sent to clients: one line per change, with who made it.
pub fn diff_to_pb(d: &GraphDiff) -> pb::GraphDiff {
    fn by(c: &Option<seeswitch_domain::graph::EventMeta>) -> Option<pb::ChangeBy> {
        c.as_ref().map(|m| pb::ChangeBy {
            version: m.version,
            actor: m.actor.clone(),
            modality: m.modality.map(|x| x.name().to_string()).unwrap_or_default(),
            recorded_at_us: m.recorded_at_us,
        })
    }
    let mut changes = Vec::new();
    let mut push = |kind: &str, what: String, b: Option<pb::ChangeBy>| {
        changes.push(pb::Change {
            kind: kind.into(),
            what,
            by: b,
        })
    };
    for c in &d.parts_added {
        push("part_added", c.what.to_string(), by(&c.by));
    }
    for c in &d.decision_states_added {
        push("decision_state_added", c.what.to_string(), by(&c.by));
    }
    for c in &d.successors_changed {
        let list = |v: &[seeswitch_domain::graph::PartId]| {
            v.iter()
                .map(|p| p.to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        push(
            "successors_changed",
            format!(
                "{}: {{{}}} -> {{{}}}",
                c.what.ds,
                list(&c.what.before),
                list(&c.what.after)
            ),
            by(&c.by),
        );
    }
    for c in &d.parts_split {
        let w = &c.what;
        push(
            "part_split",
            format!("{}: {:?} -> {:?}", w.part, w.before, w.after),
            by(&c.by),
        );
    }
    for c in &d.rollouts_aggregated {
        push(
            "rollout_aggregated",
            format!("{} <- {}", c.what.part, c.what.recording),
            by(&c.by),
        );
    }
    pb::GraphDiff { changes }
}
