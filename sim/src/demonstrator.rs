//! Scripted demonstrators that act like a user teaching: they move the arm along
//! minimum-jerk segments between task waypoints at a human pace, with seeded human-like
//! noise (waypoint scatter, pace, a slow tremor), and record 20 Hz samples — pose, gripper,
//! eye-in-hand frame — like the reference recordings. Each starts from wherever the robot
//! is, so the same scripts serve as recovery demonstrations ("from here, go to `l_B` and
//! pick").

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::RgbImage;
use crate::control::{Pose, GRIPPER_MAX};
use crate::math::quat_slerp;
use crate::scene::{Slot, BOARD_TOP, BOWL, DOOR_HALF, MEASURE_POINT, PLUG_HALF, POST};
use crate::simulator::{Sim, STEPS_PER_SAMPLE};
use crate::task::WRAP_GOAL_TURNS;
use crate::SimError;

/// One recorded sample, as the paper's recordings hold them (Sec. III-A).
#[derive(Debug, Clone, PartialEq)]
pub struct SimSample {
    /// Time since the recording started (s).
    pub t: f64,
    /// TCP pose: x y z, qw qx qy qz (base frame).
    pub pose: [f64; 7],
    /// Gripper opening (m).
    pub gripper: f64,
    /// Eye-in-hand frame, 224×224 RGB.
    pub frame: RgbImage,
}

/// How human the demonstrations look.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseConfig {
    /// Scatter of free-space waypoints (m, uniform ±); grasp and touch points get a third.
    pub waypoint: f64,
    /// Relative scatter of each segment's duration (uniform ±).
    pub pace: f64,
    /// Amplitude of a slow sideways tremor during motion (m).
    pub tremor: f64,
}

impl Default for NoiseConfig {
    /// A few millimetres of scatter, ±15 % pace, 1.5 mm tremor.
    fn default() -> Self {
        NoiseConfig {
            waypoint: 0.004,
            pace: 0.15,
            tremor: 0.0015,
        }
    }
}

impl NoiseConfig {
    /// No noise at all.
    pub fn none() -> Self {
        NoiseConfig {
            waypoint: 0.0,
            pace: 0.0,
            tremor: 0.0,
        }
    }
}

/// The inspection pose's TCP position: over the board, high enough to see all of it.
pub const INSPECT: [f64; 3] = [0.50, 0.08, 0.38];

/// Hand speed in free space (m/s) and near contact.
const FAST: f64 = 0.25;
const SLOW: f64 = 0.08;

/// TCP height while carrying the cable round the post: the hand's housing clears the post's
/// top, and the cable, hanging from the fingers, meets the post below it.
const WRAP_Z: f64 = BOARD_TOP + 0.06;
/// TCP height while carrying the cable's plug to the post.
const CARRY_Z: f64 = BOARD_TOP + 0.08;
/// Radius of the hand's circle around the post's axis: the fingers clear the post.
const ORBIT_RADIUS: f64 = 0.045;
/// Hand speed along that circle (m/s).
const ORBIT_SPEED: f64 = 0.12;
/// Turns wrapped beyond the goal: loops settle a little when the plug is let go.
const WRAP_MARGIN: f64 = 0.3;
/// The hand goes round the post half a turn at a time, looking how much is wrapped after
/// each, at most this many times.
const MAX_HALF_TURNS: usize = 12;

/// The point at `angle` (rad about +z, 0 = +x) on the circle of `radius` around the post's
/// axis, at height `z`.
fn around_post(angle: f64, radius: f64, z: f64) -> [f64; 3] {
    [
        POST[0] + radius * angle.cos(),
        POST[1] + radius * angle.sin(),
        z,
    ]
}

/// A scripted teacher.
#[derive(Debug)]
pub struct Demonstrator {
    rng: ChaCha8Rng,
    noise: NoiseConfig,
    record: bool,
    samples: Vec<SimSample>,
    cursor: Pose,
    gripper: f64,
    steps: usize,
    t0: f64,
}

impl Demonstrator {
    /// A teacher whose noise is drawn from `seed`; it records samples (with frames).
    pub fn new(seed: u64, noise: NoiseConfig) -> Demonstrator {
        Demonstrator {
            rng: ChaCha8Rng::seed_from_u64(seed),
            noise,
            record: true,
            samples: Vec::new(),
            cursor: Pose::new([0.0; 3], [1.0, 0.0, 0.0, 0.0]),
            gripper: GRIPPER_MAX,
            steps: 0,
            t0: 0.0,
        }
    }

    /// Turns recording on or off (off: no frames are rendered, the demonstration returns no
    /// samples; for checking the scripts fast).
    pub fn recording(mut self, on: bool) -> Demonstrator {
        self.record = on;
        self
    }

    /// Peg pick: from wherever the robot is, grasp the peg at `slot` and drop it into the bowl.
    pub fn peg_pick(&mut self, sim: &mut Sim, slot: Slot) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim)?;
        let top = BOARD_TOP;
        let [x, y] = slot.xy();
        self.pick(sim, [x, y], top + 0.035, top + 0.20)?;
        self.drop_in_bowl(sim)?;
        Ok(self.finish())
    }

    /// Probe measure: from wherever the robot is, open the door if it is closed, pick the
    /// probe at `slot`, touch the measurement point with its tip, and place it in the bowl.
    pub fn probe_measure(&mut self, sim: &mut Sim, slot: Slot) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim)?;
        if sim.door_angle() < 0.5 {
            self.open_door(sim)?;
        }
        let top = BOARD_TOP;
        let [x, y] = slot.xy();
        self.pick(sim, [x, y], top + 0.07, top + 0.20)?;
        let [mx, my] = MEASURE_POINT;
        self.move_to(sim, [mx, my, top + 0.20], FAST, 1.0)?;
        self.move_to(sim, [mx, my, top + 0.10], FAST, 0.3)?;
        // The tip hangs 7 cm below the TCP: press it 3 mm onto the pad.
        self.move_to(sim, [mx, my, top + 0.069], SLOW, 0.3)?;
        self.hold(sim, 0.5)?;
        self.move_to(sim, [mx, my, top + 0.20], SLOW, 0.3)?;
        self.drop_in_bowl(sim)?;
        Ok(self.finish())
    }

    /// Cable wrap: from wherever the robot and the cable are, take the cable's plug (unless
    /// the hand holds it already), carry it round the post until [`WRAP_GOAL_TURNS`] loops and
    /// a margin lie around it, lay it down and let go. Loops wrapped before count, and the
    /// wrap goes on in their sense, so a recovery demonstration finishes a half-done wrap.
    pub fn cable_wrap(&mut self, sim: &mut Sim) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim)?;
        let failed = |reason: String| SimError::DemoFailed {
            task: "cable wrap".into(),
            reason,
        };
        let Some(plug) = sim.cable_end() else {
            return Err(failed(
                "the scene has no cable: build it with `SceneConfig::cable`".into(),
            ));
        };
        let tcp = sim.state().pose.pos;
        let near = (0..3)
            .map(|i| (plug[i] - tcp[i]).powi(2))
            .sum::<f64>()
            .sqrt()
            < 0.03;
        if !(near && self.gripper < 0.5 * GRIPPER_MAX) {
            // Lifted a little only: the cable lies in curves, and lifting the plug high pulls
            // it taut. Then round the door's near edge, not over it: cable dragged against
            // the edge wedges under the lid. A plug beyond the door's far edge has its cable
            // behind the door: it goes straight back along it.
            self.pick(sim, [plug[0], plug[1]], plug[2] + 0.005, CARRY_Z)?;
            if plug[1] > MEASURE_POINT[1] && plug[0] < MEASURE_POINT[0] + DOOR_HALF[0] {
                let [mx, my] = MEASURE_POINT;
                self.move_to(
                    sim,
                    [mx - DOOR_HALF[0] - 0.05, my - 0.03, CARRY_Z],
                    FAST,
                    1.0,
                )?;
            }
        }
        let sense = if sim.cable_turns().unwrap_or(0.0) < 0.0 {
            -1.0
        } else {
            1.0
        };
        let here = self.cursor.pos;
        let mut to = (here[1] - POST[1]).atan2(here[0] - POST[0]);
        let over = around_post(to, ORBIT_RADIUS, CARRY_Z);
        self.move_to(sim, over, FAST, 0.3)?;
        self.move_to(sim, around_post(to, ORBIT_RADIUS, WRAP_Z), SLOW, 0.3)?;
        for _ in 0..MAX_HALF_TURNS {
            if sim.cable_turns().unwrap_or(0.0) * sense >= WRAP_GOAL_TURNS + WRAP_MARGIN {
                break;
            }
            let from = to;
            to += sense * std::f64::consts::PI;
            self.orbit(sim, from, to)?;
        }
        // Lay the plug down outside the loops, let go, lift the hand clear.
        let rest = BOARD_TOP + PLUG_HALF[2] + 0.01;
        self.move_to(sim, around_post(to, ORBIT_RADIUS + 0.03, rest), SLOW, 0.3)?;
        self.gripper = GRIPPER_MAX;
        self.hold(sim, 0.5)?;
        let up = around_post(to, ORBIT_RADIUS + 0.03, BOARD_TOP + 0.15);
        self.move_to(sim, up, SLOW, 0.5)?;
        self.hold(sim, 0.5)?;
        match sim.cable_turns() {
            Some(t) if t.abs() >= WRAP_GOAL_TURNS => Ok(self.finish()),
            t => Err(failed(format!(
                "the cable ended {:.2} turns around the post",
                t.unwrap_or(0.0).abs()
            ))),
        }
    }

    /// Look over the board: from wherever the robot is, move to [`INSPECT`] and dwell there
    /// for 1 s, where the eye-in-hand camera sees the door and both locations (the frames a
    /// decision state's context window holds).
    pub fn look_over_board(&mut self, sim: &mut Sim) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim)?;
        self.move_to(sim, INSPECT, FAST, 1.0)?;
        self.hold(sim, 1.0)?;
        Ok(self.finish())
    }

    /// Back to the home pose (the end of a variant with nothing to do).
    pub fn return_home(&mut self, sim: &mut Sim) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim)?;
        self.move_to(sim, sim.home_pose().pos, FAST, 1.0)?;
        Ok(self.finish())
    }

    /// Starts a demonstration at the robot's current state, whose view is its first sample:
    /// a recovery taught from where the robot stands then holds, at its offset, the very
    /// view that raised the anomaly (what the Switcher must tell apart from the old branch).
    fn begin(&mut self, sim: &mut Sim) -> Result<(), SimError> {
        // From the measured pose, not the last command: after a recovery hand-over the two
        // may differ; the first segment turns the hand down on the way.
        self.cursor = sim.state().pose;
        self.gripper = sim.command().1;
        self.samples.clear();
        self.steps = 0;
        self.t0 = sim.time();
        if self.record {
            self.sample(sim)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Vec<SimSample> {
        std::mem::take(&mut self.samples)
    }

    /// Over the point `xy`, down to TCP height `z`, close on the object, lift to TCP height
    /// `lift`.
    fn pick(&mut self, sim: &mut Sim, xy: [f64; 2], z: f64, lift: f64) -> Result<(), SimError> {
        let top = BOARD_TOP;
        self.gripper = GRIPPER_MAX;
        self.move_to(sim, [xy[0], xy[1], top + 0.18], FAST, 1.0)?;
        self.move_to(sim, [xy[0], xy[1], z + 0.04], FAST, 0.3)?;
        self.move_to(sim, [xy[0], xy[1], z], SLOW, 0.3)?;
        self.gripper = 0.0;
        self.hold(sim, 0.7)?;
        self.move_to(sim, [xy[0], xy[1], lift], SLOW, 0.3)
    }

    /// Over the bowl, lower, open, retreat; then let the object come to rest.
    fn drop_in_bowl(&mut self, sim: &mut Sim) -> Result<(), SimError> {
        self.move_to(sim, [BOWL[0], BOWL[1], 0.22], FAST, 1.0)?;
        self.move_to(sim, [BOWL[0], BOWL[1], 0.15], SLOW, 0.3)?;
        self.gripper = GRIPPER_MAX;
        self.hold(sim, 0.6)?;
        self.move_to(sim, [BOWL[0], BOWL[1], 0.25], FAST, 0.5)?;
        self.hold(sim, 0.8)
    }

    /// Closed fingers pushed along the door's near edge, swinging it about its hinge off the
    /// measurement point.
    fn open_door(&mut self, sim: &mut Sim) -> Result<(), SimError> {
        let top = BOARD_TOP;
        let [mx, my] = MEASURE_POINT;
        let y = my - 0.03;
        let x0 = mx - DOOR_HALF[0] - 0.04;
        self.gripper = 0.0;
        self.move_to(sim, [x0, y, top + 0.12], FAST, 1.0)?;
        // Fingertips end 8 mm below the TCP: this puts them level with the lid.
        self.move_to(sim, [x0, y, top + 0.016], SLOW, 0.3)?;
        self.move_to(sim, [mx + DOOR_HALF[0] + 0.01, y, top + 0.016], SLOW, 0.0)?;
        self.move_to(sim, [mx + DOOR_HALF[0] + 0.01, y, top + 0.12], FAST, 0.5)?;
        if sim.door_angle() < 1.0 {
            return Err(SimError::DemoFailed {
                task: "probe measure".into(),
                reason: format!("the door opened only to {:.2} rad", sim.door_angle()),
            });
        }
        Ok(())
    }

    /// A minimum-jerk segment from the cursor to `goal` (hand down) at about `speed`; the
    /// goal is scattered by `scatter` × the waypoint noise.
    fn move_to(
        &mut self,
        sim: &mut Sim,
        goal: [f64; 3],
        speed: f64,
        scatter: f64,
    ) -> Result<(), SimError> {
        let w = self.noise.waypoint * scatter;
        let goal = if w > 0.0 {
            [
                goal[0] + self.rng.gen_range(-w..w),
                goal[1] + self.rng.gen_range(-w..w),
                goal[2] + self.rng.gen_range(-w..w) * 0.5,
            ]
        } else {
            goal
        };
        let start = self.cursor;
        let down = sim.home_pose().quat;
        let dist = (0..3)
            .map(|i| (goal[i] - start.pos[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let (_, rot) = start.distance(&Pose::new(start.pos, down));
        let duration = (dist / speed).max(rot / 0.8).max(0.3) * self.pace();
        let from = start.pos;
        self.follow(sim, duration, |s| {
            std::array::from_fn(|i| from[i] + s * (goal[i] - from[i]))
        })?;
        self.cursor = Pose::new(goal, down);
        // A short dwell, as a person pauses at a waypoint; lets the servos catch up.
        self.hold(sim, 0.15)
    }

    /// Carries the hand round the post, hand down, from `from` to `to` (rad about +z) on a
    /// circle of about [`ORBIT_RADIUS`] at [`WRAP_Z`], in one smooth movement.
    fn orbit(&mut self, sim: &mut Sim, from: f64, to: f64) -> Result<(), SimError> {
        let w = self.noise.waypoint * 0.3;
        let radius = ORBIT_RADIUS
            + if w > 0.0 {
                self.rng.gen_range(-w..w)
            } else {
                0.0
            };
        let duration = ((to - from).abs() * radius / ORBIT_SPEED).max(0.3) * self.pace();
        self.follow(sim, duration, |s| {
            around_post(from + s * (to - from), radius, WRAP_Z)
        })?;
        self.cursor = Pose::new(around_post(to, radius, WRAP_Z), sim.home_pose().quat);
        Ok(())
    }

    /// A segment's duration factor: 1 ± the pace noise.
    fn pace(&mut self) -> f64 {
        if self.noise.pace > 0.0 {
            1.0 + self.rng.gen_range(-self.noise.pace..self.noise.pace)
        } else {
            1.0
        }
    }

    /// Steps for `duration` along `path` (position at progress 0…1, taken on a minimum-jerk
    /// profile) plus a slow sideways tremor, turning the hand from the cursor's orientation
    /// to pointing down on the way.
    fn follow(
        &mut self,
        sim: &mut Sim,
        duration: f64,
        path: impl Fn(f64) -> [f64; 3],
    ) -> Result<(), SimError> {
        let (start, down) = (self.cursor.quat, sim.home_pose().quat);
        let (phase, freq) = (
            self.rng.gen_range(0.0..std::f64::consts::TAU),
            self.rng.gen_range(0.8..1.6),
        );
        let steps = (duration / crate::scene::PHYSICS_DT).ceil() as usize;
        for k in 1..=steps {
            let u = k as f64 / steps as f64;
            let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
            let wobble = self.noise.tremor
                * (std::f64::consts::PI * u).sin()
                * (std::f64::consts::TAU * freq * u * duration + phase).sin();
            let p = path(s);
            let pos = [p[0] + wobble, p[1] - wobble, p[2]];
            self.step(sim, &Pose::new(pos, quat_slerp(start, down, s)))?;
        }
        Ok(())
    }

    /// Holds the cursor (and the current gripper command) for `seconds`.
    fn hold(&mut self, sim: &mut Sim, seconds: f64) -> Result<(), SimError> {
        let target = self.cursor;
        for _ in 0..(seconds / crate::scene::PHYSICS_DT).round() as usize {
            self.step(sim, &target)?;
        }
        Ok(())
    }

    /// One physics step, and a sample every 1/20 s.
    fn step(&mut self, sim: &mut Sim, target: &Pose) -> Result<(), SimError> {
        sim.step(target, self.gripper);
        self.steps += 1;
        if self.record && self.steps.is_multiple_of(STEPS_PER_SAMPLE) {
            self.sample(sim)?;
        }
        Ok(())
    }

    /// Records the robot's state and view now.
    fn sample(&mut self, sim: &mut Sim) -> Result<(), SimError> {
        let frame = sim.render_eye()?;
        let s = sim.state();
        self.samples.push(SimSample {
            t: s.time - self.t0,
            pose: s.pose.to_array(),
            gripper: s.gripper,
            frame,
        });
        Ok(())
    }
}
