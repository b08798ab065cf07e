//! Robot poses: position plus unit-quaternion orientation (`p ∈ R^7`, paper Sec. III-A).

/// How far a quaternion's norm may stray from 1 before it is rejected; recorders write
/// single-precision floats, so exact unit norm cannot be asked for.
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// An end-effector pose in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position x, y, z in metres.
    pub position: [f64; 3],
    /// Orientation as a unit quaternion, `w x y z`.
    pub orientation: [f64; 4],
}

/// Why a pose is unusable as a replay reference.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A coordinate is NaN or infinite.
    #[error("{field} is not finite ({value})")]
    NonFinite {
        /// Which coordinate, e.g. `"position[2]"`.
        field: String,
        /// Its value.
        value: f64,
    },
    /// A position coordinate outside the workspace box.
    #[error("{field} is {value} m, outside the workspace (±{limit} m of the base frame): send positions in metres, base frame")]
    OutsideWorkspace {
        /// Which coordinate, e.g. `"position[0]"`.
        field: String,
        /// Its value.
        value: f64,
        /// The workspace's half-extent.
        limit: f64,
    },
    /// The orientation is not a unit quaternion.
    #[error("quaternion norm is {norm:.6}, expected 1 ± {UNIT_QUATERNION_TOLERANCE}")]
    NotUnit {
        /// The norm found.
        norm: f64,
    },
}

impl Pose {
    /// Euclidean norm of the orientation quaternion.
    pub fn quaternion_norm(&self) -> f64 {
        self.orientation.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    /// Checks the pose against the default [`super::limits::Limits`]: finite, a unit
    /// quaternion, inside the workspace.
    pub fn validate(&self) -> Result<(), PoseError> {
        super::limits::Limits::default().check_pose(self)
    }

    /// Finite coordinates and a unit quaternion (what every pose must be, whatever the
    /// workspace).
    pub fn validate_shape(&self) -> Result<(), PoseError> {
        let named = self
            .position
            .iter()
            .enumerate()
            .map(|(i, v)| (format!("position[{i}]"), *v))
            .chain(
                self.orientation
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (format!("orientation[{i}]"), *v)),
            );
        for (field, value) in named {
            if !value.is_finite() {
                return Err(PoseError::NonFinite { field, value });
            }
        }
        let norm = self.quaternion_norm();
        if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
            return Err(PoseError::NotUnit { norm });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_checks_finiteness_and_unit_norm() {
        let ok = Pose {
            position: [0.1, 0.2, 0.3],
            orientation: [1.0, 0.0, 0.0, 0.0],
        };
        assert_eq!(ok.validate(), Ok(()));
        let nan = Pose {
            position: [0.0, f64::NAN, 0.0],
            ..ok
        };
        assert!(
            matches!(nan.validate(), Err(PoseError::NonFinite { field, .. }) if field == "position[1]")
        );
        let long = Pose {
            orientation: [1.0, 1.0, 0.0, 0.0],
            ..ok
        };
        let err = long.validate().unwrap_err();
        assert!(err.to_string().contains("1.414214"), "{err}");
        let far = Pose {
            position: [0.1, 12.0, 0.3],
            ..ok
        };
        assert!(
            matches!(far.validate(), Err(PoseError::OutsideWorkspace { field, .. }) if field == "position[1]")
        );
    }
}
