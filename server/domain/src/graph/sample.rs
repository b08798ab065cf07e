//! One timestep of a recording: pose, gripper and the digest of the eye-in-hand frame.

use super::{GraphError, Pose};
use seeswitch_digest::Digest;

/// One recorded timestep (paper Sec. III-A: `p^t`, `g^t`, `z^t`); the frame itself is a blob.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Timestep index within the recording: equals the sample's position (0, 1, 2, ...).
    pub t: u32,
    /// End-effector pose.
    pub pose: Pose,
    /// Gripper state (0 open .. 1 closed, or a width in metres): in
    /// the range of [`super::limits::Limits`].
    pub gripper: f64,
    /// Digest of the encoded eye-in-hand frame in the blob store.
    pub frame: Digest,
}

/// Checks a trajectory before it becomes a recording: non-empty, every pose finite with a
/// unit quaternion, finite gripper, and `t` numbering the samples 0, 1, 2, ... without gaps
/// (the domain addresses samples by index, so `t` must agree with it).
pub fn validate_samples(samples: &[Sample]) -> Result<(), GraphError> {
    validate_samples_within(samples, &super::limits::Limits::default())
}

/// [`validate_samples`] against `limits` (a deployment's workspace and gripper range).
pub fn validate_samples_within(
    samples: &[Sample],
    limits: &super::limits::Limits,
) -> Result<(), GraphError> {
    if samples.is_empty() {
        return Err(GraphError::EmptyTrajectory);
    }
    for (i, s) in samples.iter().enumerate() {
        if s.t as usize != i {
            return Err(GraphError::SampleOutOfOrder { sample: i, t: s.t });
        }
        limits
            .check_pose(&s.pose)
            .map_err(|source| GraphError::BadPose { sample: i, source })?;
        if !limits.gripper_in_range(s.gripper) {
            return Err(GraphError::NonFiniteGripper {
                sample: i,
                value: s.gripper,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::PoseError;

    fn sample(t: u32) -> Sample {
        Sample {
            t,
            pose: Pose {
                position: [0.0; 3],
                orientation: [1.0, 0.0, 0.0, 0.0],
            },
            gripper: 0.0,
            frame: Digest::of(&t.to_le_bytes()),
        }
    }

    #[test]
    fn accepts_a_clean_trajectory() {
        assert_eq!(validate_samples(&[sample(0), sample(1), sample(2)]), Ok(()));
    }

    #[test]
    fn names_the_faulty_sample() {
        assert_eq!(validate_samples(&[]), Err(GraphError::EmptyTrajectory));
        assert_eq!(
            validate_samples(&[sample(0), sample(2)]),
            Err(GraphError::SampleOutOfOrder { sample: 1, t: 2 })
        );
        assert_eq!(
            validate_samples(&[sample(1)]),
            Err(GraphError::SampleOutOfOrder { sample: 0, t: 1 })
        );
        let mut bad = sample(1);
        bad.pose.orientation = [0.5, 0.0, 0.0, 0.0];
        let err = validate_samples(&[sample(0), bad]).unwrap_err();
        assert_eq!(
            err,
            GraphError::BadPose {
                sample: 1,
                source: PoseError::NotUnit { norm: 0.5 }
            }
        );
        assert_eq!(
            err.to_string(),
            "sample 1: quaternion norm is 0.500000, expected 1 ± 0.001"
        );
        let mut grip = sample(0);
        grip.gripper = f64::INFINITY;
        assert!(matches!(
            validate_samples(&[grip.clone()]),
            Err(GraphError::NonFiniteGripper { sample: 0, .. })
        ));
        grip.gripper = 4.0;
        assert!(matches!(
            validate_samples(&[grip]),
            Err(GraphError::NonFiniteGripper { sample: 0, .. })
        ));
    }
}
