//! Decision states: the branching nodes of the task graph (paper Sec. III-A, `d`).

use std::ops::RangeInclusive;

use super::{DsId, PartId};

/// The paper's default DS context-window length `e`, in timesteps.
pub const DEFAULT_WINDOW: u32 = 10;

/// A branching point at task time `t` (`t_d`), reached along exactly one incoming part.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecisionState {
    /// Client-chosen id.
    pub id: DsId,
    /// `t_d`: task time where the incoming part ends and the successors begin.
    pub t: u32,
    /// `e`: the context window is `t .. t + e` inclusive.
    pub window: u32,
    /// The one part that leads here.
    pub incoming: PartId,
    /// `M^U_d`, in insertion order: the first is the continuation of the split part.
    pub successors: Vec<PartId>,
}

impl DecisionState {
    /// `W_d = {t_d, ..., t_d + e}`: task times whose observations inform this decision.
    pub fn context_window(&self) -> RangeInclusive<u32> {
        self.t..=self.t.saturating_add(self.window)
    }
}
