//! The tasks and their success criteria (paper Sec. IV-B): peg pick — the peg ends in the
//! bowl; probe measure — the probe's tip touched the measurement point, and the probe ends in
//! the bowl.

use serde::{Deserialize, Serialize};

use crate::scene::{BOWL, BOWL_HEIGHT, BOWL_RADIUS};

/// A task on the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Task {
    /// Grasp the peg (from either location) and drop it into the bowl.
    PegPick,
    /// Touch the measurement point with the probe (opening the door if it blocks access),
    /// then place the probe into the bowl.
    ProbeMeasure,
}

impl Task {
    /// The task's name as used in file names.
    pub fn name(self) -> &'static str {
        match self {
            Task::PegPick => "peg_pick",
            Task::ProbeMeasure => "probe_measure",
        }
    }
}

/// Whether an object's centre lies inside the bowl (within its wall, below its rim).
pub(crate) fn in_bowl(pos: [f64; 3]) -> bool {
    let r = ((pos[0] - BOWL[0]).powi(2) + (pos[1] - BOWL[1]).powi(2)).sqrt();
    r < BOWL_RADIUS && pos[2] > 0.0 && pos[2] < BOWL_HEIGHT + 0.03
}
