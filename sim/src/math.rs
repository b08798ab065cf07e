//! Small rigid-body helpers (quaternions w x y z, 3-vectors, a dense solve) for the controller
//! and the scene generator: a 6×6 solve and a few rotations do not warrant a linear-algebra crate.

/// Hamilton product `a ⊗ b` of two quaternions (w x y z).
pub(crate) fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Conjugate (the inverse of a unit quaternion).
pub(crate) fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// `q / |q|`; the identity for a zero quaternion.
pub(crate) fn quat_normalize(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n < 1e-12 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }
}

/// Rotation of `angle` radians about the unit `axis`.
pub(crate) fn quat_axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let (s, c) = (angle / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// Rotation vector (axis × angle, |angle| ≤ π) of a unit quaternion: the orientation error the
/// controller drives to zero.
pub(crate) fn quat_to_rotvec(q: [f64; 4]) -> [f64; 3] {
    // q and -q are the same rotation; take the short way round.
    let q = if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(q[0]);
    [q[1] / s * angle, q[2] / s * angle, q[3] / s * angle]
}

/// Spherical linear interpolation from `a` to `b` at `u ∈ [0, 1]`.
pub(crate) fn quat_slerp(a: [f64; 4], b: [f64; 4], u: f64) -> [f64; 4] {
    let mut dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let b = if dot < 0.0 {
        dot = -dot;
        [-b[0], -b[1], -b[2], -b[3]]
    } else {
        b
    };
    if dot > 0.9995 {
        return quat_normalize(std::array::from_fn(|i| a[i] + u * (b[i] - a[i])));
    }
    let theta = dot.acos();
    let (sa, sb) = (((1.0 - u) * theta).sin(), (u * theta).sin());
    let st = theta.sin();
    quat_normalize(std::array::from_fn(|i| (sa * a[i] + sb * b[i]) / st))
}

/// Rotation matrix (row-major, as MuJoCo's `xmat`) to a unit quaternion.
pub(crate) fn mat_to_quat(m: &[f64; 9]) -> [f64; 4] {
    let tr = m[0] + m[4] + m[8];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            s / 4.0,
            (m[7] - m[5]) / s,
            (m[2] - m[6]) / s,
            (m[3] - m[1]) / s,
        ]
    } else if m[0] > m[4] && m[0] > m[8] {
        let s = (1.0 + m[0] - m[4] - m[8]).sqrt() * 2.0;
        [
            (m[7] - m[5]) / s,
            s / 4.0,
            (m[1] + m[3]) / s,
            (m[2] + m[6]) / s,
        ]
    } else if m[4] > m[8] {
        let s = (1.0 + m[4] - m[0] - m[8]).sqrt() * 2.0;
        [
            (m[2] - m[6]) / s,
            (m[1] + m[3]) / s,
            s / 4.0,
            (m[5] + m[7]) / s,
        ]
    } else {
        let s = (1.0 + m[8] - m[0] - m[4]).sqrt() * 2.0;
        [
            (m[3] - m[1]) / s,
            (m[2] + m[6]) / s,
            (m[5] + m[7]) / s,
            s / 4.0,
        ]
    };
    let q = quat_normalize(q);
    // One sign for the same rotation, so poses compare and record the same way.
    if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

/// Solves `a x = b` for a small dense symmetric positive-definite `a` (n×n, row-major) by
/// Cholesky; `None` when `a` is not positive definite.
pub(crate) fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotvec_of_a_quarter_turn_about_z() {
        let q = quat_axis_angle([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2);
        let v = quat_to_rotvec(q);
        assert!((v[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12 && v[0].abs() < 1e-12);
        let back = quat_mul(q, quat_conj(q));
        assert!((back[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn matrix_round_trip_and_solve() {
        let q = quat_normalize([0.3, -0.5, 0.7, 0.1]);
        let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
        let m = [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ];
        let r = mat_to_quat(&m);
        let d = quat_to_rotvec(quat_mul(r, quat_conj(q)));
        assert!(d.iter().all(|v| v.abs() < 1e-9));
        let x = solve_spd(&[4.0, 1.0, 1.0, 3.0], &[1.0, 2.0], 2).unwrap();
        assert!((4.0 * x[0] + x[1] - 1.0).abs() < 1e-12 && (x[0] + 3.0 * x[1] - 2.0).abs() < 1e-12);
    }
}
