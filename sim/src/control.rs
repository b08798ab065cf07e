//! Cartesian control of the arm: a 7-D pose target (position + unit quaternion, base frame)
//! tracked by damped-least-squares differential IK on the FR3's joint position actuators,
//! with a null-space pull towards the home posture so the redundant joint does not drift.

use mujoco_rs::prelude::traits::ModelType;
use mujoco_rs::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use crate::math::{mat_to_quat, quat_conj, quat_mul, quat_normalize, quat_to_rotvec, solve_spd};

/// A pose in the robot's base frame: position (m) and unit quaternion (w x y z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position x y z.
    pub pos: [f64; 3],
    /// Orientation as a unit quaternion w x y z.
    pub quat: [f64; 4],
}

impl Pose {
    /// A pose from position and (normalised) quaternion.
    pub fn new(pos: [f64; 3], quat: [f64; 4]) -> Pose {
        Pose {
            pos,
            quat: quat_normalize(quat),
        }
    }

    /// `[x, y, z, qw, qx, qy, qz]`, the layout of the paper's `p ∈ R^7`.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.pos[0],
            self.pos[1],
            self.pos[2],
            self.quat[0],
            self.quat[1],
            self.quat[2],
            self.quat[3],
        ]
    }

    /// The inverse of [`Pose::to_array`].
    pub fn from_array(p: [f64; 7]) -> Pose {
        Pose::new([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]])
    }

    /// Position distance (m) and rotation angle (rad) between two poses.
    pub fn distance(&self, other: &Pose) -> (f64, f64) {
        let d = (0..3)
            .map(|i| (self.pos[i] - other.pos[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let r = quat_to_rotvec(quat_mul(other.quat, quat_conj(self.quat)));
        (d, (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt())
    }
}

/// What the robot reports at one moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Simulated time (s).
    pub time: f64,
    /// End-effector (TCP) pose in the base frame.
    pub pose: Pose,
    /// Gripper opening (m, 0 closed … 0.08 open).
    pub gripper: f64,
    /// The seven arm joint positions (rad).
    pub joints: [f64; 7],
}

/// Largest opening of the FR3 gripper (m).
pub const GRIPPER_MAX: f64 = 0.08;

/// Home joint configuration (the Menagerie keyframe: 0 0 0 -π/2 0 π/2 -π/4): hand pointing
/// down over the table.
pub const HOME_JOINTS: [f64; 7] = [0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, -FRAC_PI_4];

/// Damping of the least-squares solve: keeps steps bounded near singularities.
const DAMPING: f64 = 0.05;
/// Largest position error fed to one IK step (m) and rotation error (rad): a far target is
/// approached at a bounded rate instead of with a violent jump.
const MAX_POS_ERR: f64 = 0.03;
const MAX_ROT_ERR: f64 = 0.2;
/// Gain of the null-space pull towards the home posture.
const NULL_GAIN: f64 = 0.05;

/// Indices the controller needs, looked up once from the model.
#[derive(Debug, Clone)]
pub(crate) struct IkController {
    pub(crate) qpos_adr: [usize; 7],
    pub(crate) dof_adr: [usize; 7],
    pub(crate) ranges: [[f64; 2]; 7],
    pub(crate) tcp_site: usize,
    pub(crate) nv: usize,
}

impl IkController {
    /// The TCP pose from the data's current kinematics.
    pub(crate) fn tcp_pose<M: ModelType>(&self, data: &MjData<M>) -> Pose {
        let p = data.site_xpos()[self.tcp_site];
        let m = data.site_xmat()[self.tcp_site];
        Pose {
            pos: p,
            quat: mat_to_quat(&m),
        }
    }

    /// The arm joint positions.
    pub(crate) fn joints<M: ModelType>(&self, data: &MjData<M>) -> [f64; 7] {
        let q = data.qpos();
        std::array::from_fn(|i| q[self.qpos_adr[i]])
    }

    /// Joint position commands that move the TCP towards `target`: one damped-least-squares
    /// step `dq = Jᵀ(JJᵀ + λ²I)⁻¹ e` plus the projected pull to home, added to the current
    /// joints (the position servos then close the gap).
    pub(crate) fn command<M: ModelType>(&self, data: &MjData<M>, target: &Pose) -> [f64; 7] {
        let cur = self.tcp_pose(data);
        let mut e = [0.0; 6];
        let mut dp: [f64; 3] = std::array::from_fn(|i| target.pos[i] - cur.pos[i]);
        let n = (dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]).sqrt();
        if n > MAX_POS_ERR {
            dp = dp.map(|v| v * MAX_POS_ERR / n);
        }
        let mut dr = quat_to_rotvec(quat_mul(target.quat, quat_conj(cur.quat)));
        let r = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
        if r > MAX_ROT_ERR {
            dr = dr.map(|v| v * MAX_ROT_ERR / r);
        }
        e[..3].copy_from_slice(&dp);
        e[3..].copy_from_slice(&dr);
        let (jp, jr) = data.jac_site(true, true, self.tcp_site);
        // J: 6×7, the arm's columns of the site Jacobian (row-major 3×nv blocks).
        let mut j = [[0.0; 7]; 6];
        for (c, &dof) in self.dof_adr.iter().enumerate() {
            for r in 0..3 {
                j[r][c] = jp[r * self.nv + dof];
                j[r + 3][c] = jr[r * self.nv + dof];
            }
        }
        let mut a = [0.0; 36];
        for r in 0..6 {
            for c in 0..6 {
                a[r * 6 + c] = (0..7).map(|k| j[r][k] * j[c][k]).sum::<f64>()
                    + if r == c { DAMPING * DAMPING } else { 0.0 };
            }
        }
        let q = self.joints(data);
        let Some(x) = solve_spd(&a, &e, 6) else {
            return q;
        };
        let mut dq: [f64; 7] = std::array::from_fn(|k| (0..6).map(|r| j[r][k] * x[r]).sum());
        // Null space: dq0 - J⁺ J dq0 with J⁺ = Jᵀ A⁻¹.
        let dq0: [f64; 7] = std::array::from_fn(|k| NULL_GAIN * (HOME_JOINTS[k] - q[k]));
        let jdq0: Vec<f64> = (0..6)
            .map(|r| (0..7).map(|k| j[r][k] * dq0[k]).sum())
            .collect();
        if let Some(y) = solve_spd(&a, &jdq0, 6) {
            for k in 0..7 {
                dq[k] += dq0[k] - (0..6).map(|r| j[r][k] * y[r]).sum::<f64>();
            }
        }
        std::array::from_fn(|k| (q[k] + dq[k]).clamp(self.ranges[k][0], self.ranges[k][1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_array_round_trip_and_distance() {
        let p = Pose::new([0.1, 0.2, 0.3], [0.0, 2.0, 0.0, 0.0]);
        assert_eq!(p.to_array(), [0.1, 0.2, 0.3, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(Pose::from_array(p.to_array()), p);
        let q = Pose::new([0.1, 0.2, 0.4], [0.0, 1.0, 0.0, 0.0]);
        let (d, r) = p.distance(&q);
        assert!((d - 0.1).abs() < 1e-12 && r < 1e-12);
    }
}
