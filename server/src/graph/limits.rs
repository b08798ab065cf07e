//! The ranges a value taught or sensed must lie in, decided here once and checked where
//! values enter (commands, samples, observations). Values stored before a limit existed are
//! never re-checked: limits apply to what is decided, not to what is replayed.

/// Every position coordinate lies within ± this many metres of the robot's base frame: a
/// workspace box of a few metres, larger than any arm's reach.
pub const WORKSPACE_HALF_EXTENT_M: f64 = 3.0;
/// The gripper value's range: normalised (0 open .. 1 closed) or a width in metres (a
/// Franka hand opens to 0.08 m), both inside it, with 1 cm of a sensor's noise either side
/// (a closed hand's width reads a little below 0).
pub const GRIPPER_RANGE: std::ops::RangeInclusive<f64> = -0.01..=1.01;
/// The longest DS context window `e`, timesteps (the paper uses 10; at 20 Hz this is 25 s).
pub const MAX_CONTEXT_WINDOW: u32 = 500;

/// Whether a gripper value is finite and in [`GRIPPER_RANGE`].
pub fn gripper_in_range(value: f64) -> bool {
    GRIPPER_RANGE.contains(&value)
}

/// Whether a position coordinate is finite and inside the workspace box.
pub fn in_workspace(coordinate: f64) -> bool {
    coordinate.abs() <= WORKSPACE_HALF_EXTENT_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_refuse_the_nonfinite_and_the_far() {
        assert!(gripper_in_range(0.0) && gripper_in_range(0.08) && gripper_in_range(1.0));
        assert!(gripper_in_range(-0.00015), "a closed hand's noise");
        assert!(!gripper_in_range(-0.05) && !gripper_in_range(1.5) && !gripper_in_range(f64::NAN));
        assert!(in_workspace(-2.9) && in_workspace(0.4));
        assert!(!in_workspace(3.5) && !in_workspace(f64::INFINITY) && !in_workspace(f64::NAN));
    }
}
