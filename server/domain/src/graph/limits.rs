//! The ranges a value taught or sensed must lie in, decided here once and checked where
//! values enter (commands, samples, observations). [`Limits`] holds the ones a deployment may
//! set (`serve`'s `[limits]`); the defaults are sane for a lab arm. Values stored before a
//! limit existed are never re-checked: limits apply to what is decided, not to what is
//! replayed.

use super::{GraphError, Pose, PoseError, Sample};

/// The longest DS context window `e`, timesteps (the paper uses 10; at 20 Hz this is 25 s).
pub const MAX_CONTEXT_WINDOW: u32 = 500;

/// Ranges of what robots and teachers send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Every position coordinate lies within ± this many metres of the robot's base frame.
    pub workspace_half_extent_m: f64,
    /// The smallest gripper value (normalised 0 open .. 1 closed, or a width in metres).
    pub gripper_min: f64,
    /// The largest gripper value.
    pub gripper_max: f64,
}

impl Default for Limits {
    /// A workspace box of ±3 m, larger than any arm's reach; the gripper 0..1 (a Franka hand
    /// opens to 0.08 m) with 1 cm of a sensor's noise either side (a closed hand's width
    /// reads a little below 0).
    fn default() -> Self {
        Limits {
            workspace_half_extent_m: 3.0,
            gripper_min: -0.01,
            gripper_max: 1.01,
        }
    }
}

impl Limits {
    /// Refuses limits that admit nothing (a person's config error, said as such).
    pub fn check(&self) -> Result<(), String> {
        if !(self.workspace_half_extent_m.is_finite() && self.workspace_half_extent_m > 0.0) {
            return Err(format!(
                "the workspace half-extent must be a positive number of metres, not {}",
                self.workspace_half_extent_m
            ));
        }
        if !(self.gripper_min.is_finite()
            && self.gripper_max.is_finite()
            && self.gripper_min < self.gripper_max)
        {
            return Err(format!(
                "the gripper range {}..{} is empty: give gripper_min < gripper_max",
                self.gripper_min, self.gripper_max
            ));
        }
        Ok(())
    }

    /// Whether a gripper value is finite and in range.
    pub fn gripper_in_range(&self, value: f64) -> bool {
        (self.gripper_min..=self.gripper_max).contains(&value)
    }

    /// Whether a position coordinate is finite and inside the workspace box.
    pub fn in_workspace(&self, coordinate: f64) -> bool {
        coordinate.abs() <= self.workspace_half_extent_m
    }

    /// Checks a pose: finite, a unit quaternion, inside the workspace.
    pub fn check_pose(&self, pose: &Pose) -> Result<(), PoseError> {
        pose.validate_shape()?;
        for (i, value) in pose.position.iter().enumerate() {
            if !self.in_workspace(*value) {
                return Err(PoseError::OutsideWorkspace {
                    field: format!("position[{i}]"),
                    value: *value,
                    limit: self.workspace_half_extent_m,
                });
            }
        }
        Ok(())
    }

    /// Checks a trajectory before it becomes a recording (see [`super::validate_samples`]).
    pub fn check_samples(&self, samples: &[Sample]) -> Result<(), GraphError> {
        super::sample::validate_samples_within(samples, self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_refuse_the_nonfinite_and_the_far() {
        let l = Limits::default();
        assert!(l.gripper_in_range(0.0) && l.gripper_in_range(0.08) && l.gripper_in_range(1.0));
        assert!(l.gripper_in_range(-0.00015), "a closed hand's noise");
        assert!(
            !l.gripper_in_range(-0.05) && !l.gripper_in_range(1.5) && !l.gripper_in_range(f64::NAN)
        );
        assert!(l.in_workspace(-2.9) && l.in_workspace(0.4));
        assert!(
            !l.in_workspace(3.5) && !l.in_workspace(f64::INFINITY) && !l.in_workspace(f64::NAN)
        );
        let narrow = Limits {
            workspace_half_extent_m: 1.0,
            ..l
        };
        assert!(!narrow.in_workspace(1.5));
        assert!(Limits {
            gripper_min: 1.0,
            gripper_max: 0.0,
            ..l
        }
        .check()
        .is_err());
        assert!(Limits {
            workspace_half_extent_m: 0.0,
            ..l
        }
        .check()
        .is_err());
        assert!(l.check().is_ok());
    }
}
