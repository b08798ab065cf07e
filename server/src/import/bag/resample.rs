//! Resampling a recording's three streams onto the task's clock: one sample every 20 Hz
//! period over the time all three cover. Pure: stamps and values in, samples out.
//!
//! The rules, each for a reason:
//! * the frame is the newest at or before the tick — what the camera had seen by then (a
//!   frame is never blended or taken from the future);
//! * the pose is interpolated between the two poses around the tick (linear in position,
//!   spherical in orientation) — the arm moves continuously;
//! * the gripper is the newest state at or before the tick — a hand opens and closes in
//!   steps, and joint states may be published only on change;
//! * a hole of more than [`MAX_GAP_NS`] in the frames or poses is refused rather than filled:
//!   holding or blending across it would invent half a second of demonstration.

use super::messages::PoseReading;

/// The longest hole in the frames or poses the resampler bridges.
pub const MAX_GAP_NS: i64 = 500_000_000;

/// One resampled timestep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// When, ns since the epoch on the recording's clock.
    pub at_ns: i64,
    /// Which frame (its index among the image topic's messages).
    pub frame: usize,
    /// The pose.
    pub pose: PoseReading,
    /// The gripper.
    pub gripper: f64,
}

/// Why the streams cannot be resampled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResampleError {
    /// A stream has no messages.
    #[error("the {0} topic has no messages")]
    Empty(&'static str),
    /// The streams never overlap in time.
    #[error(
        "the topics never overlap in time (frames {frames:?}, poses {poses:?}, gripper \
         {gripper:?}, ns): were they recorded together, on one clock?"
    )]
    NoOverlap {
        /// First and last frame stamp.
        frames: (i64, i64),
        /// First and last pose stamp.
        poses: (i64, i64),
        /// First and last gripper stamp.
        gripper: (i64, i64),
    },
    /// A hole too long to bridge.
    #[error(
        "the {stream} topic has a hole of {gap_ms} ms at {at_s:.2} s into the recording (at \
         most {} ms is bridged): record it without the hole, or cut the recording there",
        MAX_GAP_NS / 1_000_000
    )]
    Gap {
        /// Which stream.
        stream: &'static str,
        /// The first tick that falls in the hole, s after the first sample.
        at_s: f64,
        /// The hole's length, ms.
        gap_ms: i64,
    },
    /// More samples than a recording may hold.
    #[error("{samples} samples at 20 Hz exceed the {max} a recording holds: split the recording")]
    TooLong {
        /// Samples it would make.
        samples: u64,
        /// The bound.
        max: usize,
    },
}

/// The recording's streams, each in stamp order (non-decreasing).
pub struct Streams<'a> {
    /// Frame stamps.
    pub frames: &'a [i64],
    /// Poses.
    pub poses: &'a [(i64, PoseReading)],
    /// Gripper states.
    pub gripper: &'a [(i64, f64)],
}

/// The ticks every `period_ns` over the time all streams cover, at most `max_samples`.
pub fn resample(
    streams: &Streams<'_>,
    period_ns: i64,
    max_samples: usize,
) -> Result<Vec<Tick>, ResampleError> {
    let span = |first: Option<&i64>, last: Option<&i64>, name| {
        Ok::<_, ResampleError>((
            *first.ok_or(ResampleError::Empty(name))?,
            *last.ok_or(ResampleError::Empty(name))?,
        ))
    };
    let frames = span(streams.frames.first(), streams.frames.last(), "image")?;
    let poses = span(
        streams.poses.first().map(|p| &p.0),
        streams.poses.last().map(|p| &p.0),
        "pose",
    )?;
    let gripper = span(
        streams.gripper.first().map(|g| &g.0),
        streams.gripper.last().map(|g| &g.0),
        "gripper",
    )?;
    let start = frames.0.max(poses.0).max(gripper.0);
    let end = frames.1.min(poses.1).min(gripper.1);
    if start > end {
        return Err(ResampleError::NoOverlap {
            frames,
            poses,
            gripper,
        });
    }
    let count = ((end - start) / period_ns) as u64 + 1;
    if count > max_samples as u64 {
        return Err(ResampleError::TooLong {
            samples: count,
            max: max_samples,
        });
    }
    (0..count as i64)
        .map(|k| tick(streams, start, start + k * period_ns))
        .collect()
}

/// The sample at `at_ns`, which lies within every stream's span (which start at `start`).
fn tick(streams: &Streams<'_>, start: i64, at_ns: i64) -> Result<Tick, ResampleError> {
    let gap = |stream, from: i64, to: i64| {
        if to - from > MAX_GAP_NS {
            Err(ResampleError::Gap {
                stream,
                at_s: (at_ns - start) as f64 / 1e9,
                gap_ms: (to - from) / 1_000_000,
            })
        } else {
            Ok(())
        }
    };
    let frame = newest_at(streams.frames.len(), |i| streams.frames[i], at_ns);
    if let Some(next) = streams.frames.get(frame + 1) {
        gap("image", streams.frames[frame], *next)?;
    }
    let before = newest_at(streams.poses.len(), |i| streams.poses[i].0, at_ns);
    let (t0, p0) = streams.poses[before];
    let pose = match streams.poses.get(before + 1) {
        Some(&(t1, p1)) if t1 > t0 => {
            gap("pose", t0, t1)?;
            interpolate(p0, p1, (at_ns - t0) as f64 / (t1 - t0) as f64)
        }
        _ => p0,
    };
    let held = newest_at(streams.gripper.len(), |i| streams.gripper[i].0, at_ns);
    Ok(Tick {
        at_ns,
        frame,
        pose,
        gripper: streams.gripper[held].1,
    })
}

/// The last index whose stamp is at or before `at_ns` (there is one: `at_ns` is within the
/// stream's span), among `len` stamps in order.
fn newest_at(len: usize, stamp: impl Fn(usize) -> i64, at_ns: i64) -> usize {
    let (mut lo, mut hi) = (0, len);
    while lo < hi {
        let mid = (lo + hi) / 2;
        if stamp(mid) <= at_ns {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo.saturating_sub(1)
}

/// The pose a fraction `f` (0..=1) of the way from `a` to `b`.
fn interpolate(a: PoseReading, b: PoseReading, f: f64) -> PoseReading {
    let mut position = [0.0; 3];
    for (i, p) in position.iter_mut().enumerate() {
        *p = a.position[i] + (b.position[i] - a.position[i]) * f;
    }
    PoseReading {
        position,
        orientation: slerp(a.orientation, b.orientation, f),
    }
}

/// Spherical interpolation of unit quaternions, along the shorter arc.
fn slerp(a: [f64; 4], b: [f64; 4], f: f64) -> [f64; 4] {
    let mut dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|x| -x)
    } else {
        b
    };
    let (wa, wb) = if dot > 0.9995 {
        // Nearly the same rotation: linear, then normalised below.
        (1.0 - f, f)
    } else {
        let theta = dot.clamp(-1.0, 1.0).acos();
        let s = theta.sin();
        (((1.0 - f) * theta).sin() / s, (f * theta).sin() / s)
    };
    let q: Vec<f64> = a.iter().zip(&b).map(|(x, y)| wa * x + wb * y).collect();
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: i64 = 1_000_000;
    const PERIOD: i64 = 50 * MS;

    fn pose(x: f64, yaw: f64) -> PoseReading {
        PoseReading {
            position: [x, 0.0, 0.5],
            orientation: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
        }
    }

    #[test]
    fn a_30_hz_camera_and_100_hz_poses_give_20_hz_samples_over_their_overlap() {
        let frames: Vec<i64> = (0..31).map(|i| 10 * MS + i * 1000 * MS / 30).collect();
        let poses: Vec<_> = (0..101)
            .map(|i| (i * 10 * MS, pose(i as f64 * 0.01, 0.0)))
            .collect();
        let gripper = vec![(0, 0.08), (500 * MS, 0.0), (1000 * MS, 0.0)];
        let s = Streams {
            frames: &frames,
            poses: &poses,
            gripper: &gripper,
        };
        let ticks = resample(&s, PERIOD, 1000).unwrap();
        // From the first frame (10 ms) to the last common stamp (1000 ms): 20 samples.
        assert_eq!(ticks.len(), 20);
        assert_eq!(ticks[0].at_ns, 10 * MS);
        assert_eq!(ticks[0].frame, 0);
        // 60 ms: the frame of 43.3 ms, not that of 76.7 ms.
        assert_eq!(ticks[1].frame, 1);
        assert!((ticks[1].pose.position[0] - 0.06).abs() < 1e-12);
        assert_eq!(ticks[9].gripper, 0.08); // 460 ms
        assert_eq!(ticks[10].gripper, 0.0); // 510 ms
    }

    #[test]
    fn holes_and_disjoint_streams_are_refused() {
        let frames = [0, 100 * MS, 900 * MS, 1000 * MS];
        let poses: Vec<_> = (0..=20).map(|i| (i * PERIOD, pose(0.0, 0.0))).collect();
        let gripper = [(0, 0.0), (1000 * MS, 0.0)];
        let s = Streams {
            frames: &frames,
            poses: &poses,
            gripper: &gripper,
        };
        assert!(matches!(
            resample(&s, PERIOD, 1000),
            Err(ResampleError::Gap {
                stream: "image",
                gap_ms: 800,
                ..
            })
        ));
        let later = [(2000 * MS, 0.0)];
        let s = Streams {
            gripper: &later,
            ..s
        };
        assert!(matches!(
            resample(&s, PERIOD, 1000),
            Err(ResampleError::NoOverlap { .. })
        ));
        let s = Streams { frames: &[], ..s };
        assert_eq!(
            resample(&s, PERIOD, 1000),
            Err(ResampleError::Empty("image"))
        );
    }

    #[test]
    fn a_recording_longer_than_the_bound_is_refused_before_allocating() {
        let frames = [0, i64::MAX / 2];
        let poses = [(0, pose(0.0, 0.0)), (i64::MAX / 2, pose(0.0, 0.0))];
        let gripper = [(0, 0.0), (i64::MAX / 2, 0.0)];
        let s = Streams {
            frames: &frames,
            poses: &poses,
            gripper: &gripper,
        };
        assert!(matches!(
            resample(&s, PERIOD, 100_000),
            Err(ResampleError::TooLong { .. })
        ));
    }

    proptest! {
        /// Interpolated orientations stay unit quaternions between the two they join, and
        /// positions between theirs.
        #[test]
        fn interpolation_stays_between_its_ends(
            x0 in -1.0..1.0f64, x1 in -1.0..1.0f64,
            yaw0 in -3.0..3.0f64, dyaw in -0.5..0.5f64, f in 0.0..=1.0f64,
        ) {
            let (a, b) = (pose(x0, yaw0), pose(x1, yaw0 + dyaw));
            let p = interpolate(a, b, f);
            let norm = p.orientation.iter().map(|v| v * v).sum::<f64>().sqrt();
            prop_assert!((norm - 1.0).abs() < 1e-9);
            prop_assert!(p.position[0] >= x0.min(x1) - 1e-12 && p.position[0] <= x0.max(x1) + 1e-12);
            let yaw = 2.0 * p.orientation[3].atan2(p.orientation[0]);
            let want = yaw0 + dyaw * f;
            let diff = (yaw - want + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            prop_assert!(diff.abs() < 1e-6, "yaw {yaw} want {want}");
        }

        /// Every tick's frame is the newest at or before it, and ticks are one period apart.
        #[test]
        fn each_tick_takes_the_newest_frame_not_after_it(
            gaps in proptest::collection::vec(1..400i64, 1..60),
        ) {
            let mut frames = vec![0i64];
            for g in &gaps {
                frames.push(frames.last().unwrap() + g * MS);
            }
            let end = *frames.last().unwrap();
            let poses: Vec<_> = (0..=end / PERIOD + 1)
                .map(|k| (k * PERIOD, pose(k as f64 * 0.01, 0.0)))
                .collect();
            let gripper = [(0, 0.0), (end, 1.0)];
            let s = Streams { frames: &frames, poses: &poses, gripper: &gripper };
            let ticks = resample(&s, PERIOD, 100_000).unwrap();
            prop_assert_eq!(ticks.len() as i64, end / PERIOD + 1);
            for (k, t) in ticks.iter().enumerate() {
                prop_assert_eq!(t.at_ns, k as i64 * PERIOD);
                prop_assert!(frames[t.frame] <= t.at_ns);
                prop_assert!(frames.get(t.frame + 1).is_none_or(|n| *n > t.at_ns));
            }
        }
    }
}
