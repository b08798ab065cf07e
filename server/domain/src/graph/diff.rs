//! What changed between two versions of a task graph, and, from the event log, who changed it.

use std::ops::Range;

use super::{DsId, GraphError, Modality, PartId, RecordingId, TaskEvent, TaskGraph};

/// Who appended an event and when. The store keeps this beside each event; it is not part of
/// the domain event, so this plain copy is what the domain sees of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EventMeta {
    /// Stream version of the event.
    pub version: u64,
    /// The principal that appended it (robot or user).
    pub actor: String,
    /// The input modality it came through, if a person taught it.
    pub modality: Option<Modality>,
    /// When the store accepted it, in microseconds since the Unix epoch (as `StoredEvent`).
    pub recorded_at_us: i64,
}

/// One change, attributed to an event when known.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change<T> {
    /// What changed.
    pub what: T,
    /// The event that made it; `None` from [`diff`], which compares states only.
    pub by: Option<EventMeta>,
}

/// A DS whose permitted successors differ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SuccessorChange {
    /// The DS.
    pub ds: DsId,
    /// `M^U_d` before.
    pub before: Vec<PartId>,
    /// `M^U_d` after.
    pub after: Vec<PartId>,
}

/// A part whose sample range changed: it was split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RangeChange {
    /// The part (it kept its id).
    pub part: PartId,
    /// Sample range before.
    pub before: Range<u32>,
    /// Sample range after.
    pub after: Range<u32>,
}

/// A rollout that joined a part's training set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Aggregation {
    /// The part.
    pub part: PartId,
    /// The rollout.
    pub recording: RecordingId,
}

/// The structural difference between two versions of one task graph.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct GraphDiff {
    /// New parts (tails of splits and recovery demonstrations).
    pub parts_added: Vec<Change<PartId>>,
    /// New decision states.
    pub decision_states_added: Vec<Change<DsId>>,
    /// Existing DSs whose successor sets changed.
    pub successors_changed: Vec<Change<SuccessorChange>>,
    /// Existing parts shortened by a split.
    pub parts_split: Vec<Change<RangeChange>>,
    /// Rollouts aggregated into existing parts (Refine).
    pub rollouts_aggregated: Vec<Change<Aggregation>>,
}

impl GraphDiff {
    /// True when nothing structural changed.
    pub fn is_empty(&self) -> bool {
        self.parts_added.is_empty()
            && self.decision_states_added.is_empty()
            && self.successors_changed.is_empty()
            && self.parts_split.is_empty()
            && self.rollouts_aggregated.is_empty()
    }

    fn attribute(mut self, meta: &EventMeta) -> Self {
        let by = Some(meta.clone());
        self.parts_added.iter_mut().for_each(|c| c.by = by.clone());
        self.decision_states_added
            .iter_mut()
            .for_each(|c| c.by = by.clone());
        self.successors_changed
            .iter_mut()
            .for_each(|c| c.by = by.clone());
        self.parts_split.iter_mut().for_each(|c| c.by = by.clone());
        self.rollouts_aggregated
            .iter_mut()
            .for_each(|c| c.by = by.clone());
        self
    }

    fn append(&mut self, other: GraphDiff) {
        self.parts_added.extend(other.parts_added);
        self.decision_states_added
            .extend(other.decision_states_added);
        self.successors_changed.extend(other.successors_changed);
        self.parts_split.extend(other.parts_split);
        self.rollouts_aggregated.extend(other.rollouts_aggregated);
    }
}

fn unattributed<T>(what: T) -> Change<T> {
    Change { what, by: None }
}

/// What `b` has that `a` had not, for two versions of the same task (`a` older).
pub fn diff(a: &TaskGraph, b: &TaskGraph) -> GraphDiff {
    let mut out = GraphDiff::default();
    for (id, part) in &b.parts {
        match a.parts.get(id) {
            None => out.parts_added.push(unattributed(id.clone())),
            Some(old) => {
                if (old.start, old.end) != (part.start, part.end) {
                    out.parts_split.push(unattributed(RangeChange {
                        part: id.clone(),
                        before: old.start..old.end,
                        after: part.start..part.end,
                    }));
                }
                for r in part.rollouts.iter().filter(|r| !old.rollouts.contains(r)) {
                    out.rollouts_aggregated.push(unattributed(Aggregation {
                        part: id.clone(),
                        recording: r.clone(),
                    }));
                }
            }
        }
    }
    for (id, d) in &b.decision_states {
        match a.decision_states.get(id) {
            None => out.decision_states_added.push(unattributed(id.clone())),
            Some(old) if old.successors != d.successors => {
                out.successors_changed.push(unattributed(SuccessorChange {
                    ds: id.clone(),
                    before: old.successors.clone(),
                    after: d.successors.clone(),
                }))
            }
            Some(_) => {}
        }
    }
    out
}

/// The changes `events` make to `base`, each attributed to its event, in log order.
pub fn diff_events(
    base: &TaskGraph,
    events: &[(EventMeta, TaskEvent)],
) -> Result<GraphDiff, GraphError> {
    let mut out = GraphDiff::default();
    let mut g = base.clone();
    for (meta, event) in events {
        let before = g.clone();
        g.apply(event)?;
        out.append(diff(&before, &g).attribute(meta));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::testkit::*;
    use crate::graph::Command;

    #[test]
    fn a_branch_shows_as_split_new_ds_and_new_parts() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        let before = g.clone();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        let d = diff(&before, &g);
        let added: Vec<_> = d.parts_added.iter().map(|c| c.what.clone()).collect();
        assert_eq!(added, [part("n1"), part("s0b")]);
        assert_eq!(d.decision_states_added, [unattributed(ds("d1"))]);
        assert_eq!(
            d.parts_split,
            [unattributed(RangeChange {
                part: part("s0"),
                before: 0..100,
                after: 0..40
            })]
        );
        assert!(diff(&g, &g).is_empty());
    }

    #[test]
    fn events_are_attributed_to_who_sent_them() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        run(&mut g, raise("a2", "s0b", 42)).unwrap();
        let base = g.clone();
        let events = g.handle(confirm("a2", "n2", 5, "x", "y")).unwrap();
        let meta = |v| EventMeta {
            version: v,
            actor: "robot-1".into(),
            modality: Some(Modality::Joystick),
            recorded_at_us: 1_000 * v as i64,
        };
        let logged: Vec<_> = events
            .into_iter()
            .enumerate()
            .map(|(i, e)| (meta(10 + i as u64), e))
            .collect();
        let d = diff_events(&base, &logged).unwrap();
        assert_eq!(
            d.parts_added,
            [Change {
                what: part("n2"),
                by: Some(meta(11))
            }]
        );
        assert_eq!(
            d.successors_changed,
            [Change {
                what: SuccessorChange {
                    ds: ds("d1"),
                    before: vec![part("s0b"), part("n1")],
                    after: vec![part("s0b"), part("n1"), part("n2")],
                },
                by: Some(meta(11)),
            }]
        );
        let mut refine = g.clone();
        run(
            &mut refine,
            Command::RecordRollout {
                recording: recording("ro", 9),
                part: part("s0"),
            },
        )
        .unwrap();
        let agg = TaskEvent::RolloutAggregated {
            ds: None,
            part: part("s0"),
            recording: rec("ro"),
        };
        let d = diff_events(&refine, &[(meta(20), agg.clone())]).unwrap();
        assert_eq!(d.rollouts_aggregated.len(), 1);
        let bad = diff_events(&refine, &[(meta(20), agg.clone()), (meta(21), agg)]);
        assert!(matches!(bad, Err(GraphError::AlreadyAggregated { .. })));
    }
}
