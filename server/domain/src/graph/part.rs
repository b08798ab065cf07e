//! Skill parts: the edges of the task graph (paper Sec. III-A, `s_i`).

use std::ops::Range;

use super::{PartId, RecordingId};

/// A view of samples `[start, end)` of one demonstration, placed on the shared task
/// timeline at `offset` (`K_i`). A split makes two views of the same recording, so the
/// demonstration's frames are never copied or altered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkillPart {
    /// Stable id: after a split the first half keeps it.
    pub id: PartId,
    /// The demonstration (rollout 0) this part replays.
    pub recording: RecordingId,
    /// First sample of `recording` in this part.
    pub start: u32,
    /// One past the last sample of `recording` in this part.
    pub end: u32,
    /// `K`: task time of sample `start`.
    pub offset: u32,
    /// Aggregated execution rollouts (DAggr): extra Switcher training data for this part.
    pub rollouts: Vec<RecordingId>,
}

impl SkillPart {
    /// Number of samples (`N_i`); never zero.
    pub fn len(&self) -> u32 {
        self.end - self.start
    }

    /// Always false: a part has at least one sample. Provided for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        self.start == self.end
    }

    /// Task times this part covers: `offset .. offset + len`.
    pub fn task_span(&self) -> Range<u32> {
        self.offset..self.offset + self.len()
    }

    /// The recording's sample index replayed at task time `t`, if the part covers `t`
    /// (`π_i(t) = p^{t-K}` in the paper).
    pub fn sample_at(&self, t: u32) -> Option<u32> {
        self.task_span()
            .contains(&t)
            .then(|| self.start + (t - self.offset))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_task_time_to_samples() {
        let p = SkillPart {
            id: PartId::new("p").unwrap(),
            recording: RecordingId::new("r").unwrap(),
            start: 5,
            end: 9,
            offset: 100,
            rollouts: vec![],
        };
        assert_eq!(p.len(), 4);
        assert!(!p.is_empty());
        assert_eq!(p.task_span(), 100..104);
        assert_eq!(p.sample_at(100), Some(5));
        assert_eq!(p.sample_at(103), Some(8));
        assert_eq!(p.sample_at(104), None);
        assert_eq!(p.sample_at(99), None);
    }
}
