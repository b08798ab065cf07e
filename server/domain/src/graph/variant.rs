//! Skill variants: complete paths through the task graph (paper Sec. III-A).

use super::{PartId, RecordingId, TaskGraph};

/// One path from the task's start (the root part) to a part that ends the task.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SkillVariant {
    /// The parts, in execution order.
    pub parts: Vec<PartId>,
}

/// What a variant replays at one task time: sample `sample` of `recording`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TracePoint {
    /// Task time.
    pub t: u32,
    /// The demonstration replayed.
    pub recording: RecordingId,
    /// Sample index within it.
    pub sample: u32,
}

impl TaskGraph {
    /// Every skill variant, depth first, successors in insertion order (so the original
    /// behaviour, which continues through each DS's first successor, comes first).
    pub fn variants(&self) -> Vec<SkillVariant> {
        let mut out = Vec::new();
        if let Some(root) = &self.root {
            let mut path = vec![root.clone()];
            self.extend_variants(&mut path, &mut out);
        }
        out
    }

    fn extend_variants(&self, path: &mut Vec<PartId>, out: &mut Vec<SkillVariant>) {
        let Some(last) = path.last() else {
            return;
        };
        match self.ds_at_end_of(last) {
            None => out.push(SkillVariant {
                parts: path.clone(),
            }),
            Some(d) => {
                for next in d.successors.clone() {
                    path.push(next);
                    self.extend_variants(path, out);
                    path.pop();
                }
            }
        }
    }

    /// The reference a variant replays, timestep by timestep; unknown parts contribute
    /// nothing. Two variants with equal traces behave identically under replay.
    pub fn trace(&self, variant: &SkillVariant) -> Vec<TracePoint> {
        variant
            .parts
            .iter()
            .filter_map(|id| self.parts.get(id))
            .flat_map(|p| {
                p.task_span().map(move |t| TracePoint {
                    t,
                    recording: p.recording.clone(),
                    sample: p.start + (t - p.offset),
                })
            })
            .collect()
    }
}
