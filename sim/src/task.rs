//! The tasks and their success criteria (paper Sec. IV-B): peg pick — the peg ends in the
//! bowl; probe measure — the probe's tip touched the measurement point, and the probe ends in
//! the bowl; cable wrap — at least two complete loops of cable around the post, whatever the
//! cable's initial configuration.

use serde::{Deserialize, Serialize};

use crate::scene::{BOARD_TOP, BOWL, BOWL_HEIGHT, BOWL_RADIUS, POST, POST_HEIGHT, POST_RADIUS};

/// Complete loops of cable around the post that cable wrap needs.
pub const WRAP_GOAL_TURNS: f64 = 2.0;
/// How far from the post's surface cable still counts as wrapped around it (m): loops lie
/// close to the post, a cable merely lying somewhere around it does not.
pub const WRAP_REACH: f64 = 0.03;

/// A task on the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Task {
    /// Grasp the peg (from either location) and drop it into the bowl.
    PegPick,
    /// Touch the measurement point with the probe (opening the door if it blocks access),
    /// then place the probe into the bowl.
    ProbeMeasure,
    /// Wrap the cable around the post: at least [`WRAP_GOAL_TURNS`] complete loops.
    CableWrap,
}

impl Task {
    /// The task's name as used in file names.
    pub fn name(self) -> &'static str {
        match self {
            Task::PegPick => "peg_pick",
            Task::ProbeMeasure => "probe_measure",
            Task::CableWrap => "cable_wrap",
        }
    }
}

/// Whether an object's centre lies inside the bowl (within its wall, below its rim).
pub(crate) fn in_bowl(pos: [f64; 3]) -> bool {
    let r = ((pos[0] - BOWL[0]).powi(2) + (pos[1] - BOWL[1]).powi(2)).sqrt();
    r < BOWL_RADIUS && pos[2] > 0.0 && pos[2] < BOWL_HEIGHT + 0.03
}

/// Signed turns (counter-clockwise positive, seen from above) that the polyline `points` —
/// the cable's joints from its socket to its plug — winds around the post's axis: the sum of
/// the angles each piece sweeps about the axis, over the pieces whose both ends lie beside
/// the post (within [`WRAP_REACH`] of its surface, below its top). A piece above the top is
/// not around the post: it would slip off.
pub(crate) fn winding_turns(points: &[[f64; 3]]) -> f64 {
    let top = BOARD_TOP + POST_HEIGHT;
    let beside = |p: &[f64; 3]| {
        let r = ((p[0] - POST[0]).powi(2) + (p[1] - POST[1]).powi(2)).sqrt();
        r < POST_RADIUS + WRAP_REACH && p[2] < top
    };
    let angle = |p: &[f64; 3]| (p[1] - POST[1]).atan2(p[0] - POST[0]);
    let swept: f64 = points
        .windows(2)
        .filter(|w| beside(&w[0]) && beside(&w[1]))
        .map(|w| {
            let d = angle(&w[1]) - angle(&w[0]);
            // The short way round: one link never sweeps half a turn beside the post.
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        })
        .sum();
    swept / std::f64::consts::TAU
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A helix of `turns` about the post at radius `r`, `n` points per turn, rising from `z0`.
    fn helix(turns: f64, r: f64, z0: f64, n: usize) -> Vec<[f64; 3]> {
        let count = (turns * n as f64).round() as usize;
        (0..=count)
            .map(|k| {
                let a = -(k as f64) / n as f64 * std::f64::consts::TAU;
                [
                    POST[0] + r * a.cos(),
                    POST[1] + r * a.sin(),
                    z0 + 0.002 * k as f64 / n as f64,
                ]
            })
            .collect()
    }

    #[test]
    fn loops_beside_the_post_count_and_others_do_not() {
        let close = POST_RADIUS + 0.005;
        let low = BOARD_TOP + 0.01;
        // Clockwise loops are negative turns.
        assert!((winding_turns(&helix(2.5, close, low, 8)) + 2.5).abs() < 1e-9);
        // Loops above the post's top, or far from it, are not wrapped.
        assert_eq!(
            winding_turns(&helix(3.0, close, BOARD_TOP + POST_HEIGHT + 0.01, 7)),
            0.0
        );
        assert_eq!(winding_turns(&helix(3.0, 0.08, low, 12)), 0.0);
        // A straight cable passing the post sweeps less than half a turn.
        let line: Vec<_> = (0..20)
            .map(|k| [POST[0] - 0.1 + 0.01 * k as f64, POST[1] + 0.02, low])
            .collect();
        assert!(winding_turns(&line).abs() < 0.5);
        // Unwinding cancels winding.
        let mut back = helix(1.0, close, low, 8);
        let mut rev = back.clone();
        rev.reverse();
        back.extend(rev);
        assert!(winding_turns(&back).abs() < 1e-9);
    }
}
