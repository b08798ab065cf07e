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
use crate::scene::{Slot, BOARD_TOP, BOWL, DOOR_HALF, MEASURE_POINT};
use crate::simulator::{Sim, STEPS_PER_SAMPLE};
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
        self.begin(sim);
        let top = BOARD_TOP;
        let [x, y] = slot.xy();
        self.pick(sim, [x, y], top + 0.035)?;
        self.drop_in_bowl(sim)?;
        Ok(self.finish())
    }

    /// Probe measure: from wherever the robot is, open the door if it is closed, pick the
    /// probe at `slot`, touch the measurement point with its tip, and place it in the bowl.
    pub fn probe_measure(&mut self, sim: &mut Sim, slot: Slot) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim);
        if sim.door_angle() < 0.5 {
            self.open_door(sim)?;
        }
        let top = BOARD_TOP;
        let [x, y] = slot.xy();
        self.pick(sim, [x, y], top + 0.07)?;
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

    /// Look over the board: from wherever the robot is, move to [`INSPECT`] and dwell there
    /// for 1 s, where the eye-in-hand camera sees the door and both locations (the frames a
    /// decision state's context window holds).
    pub fn look_over_board(&mut self, sim: &mut Sim) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim);
        self.move_to(sim, INSPECT, FAST, 1.0)?;
        self.hold(sim, 1.0)?;
        Ok(self.finish())
    }

    /// Back to the home pose (the end of a variant with nothing to do).
    pub fn return_home(&mut self, sim: &mut Sim) -> Result<Vec<SimSample>, SimError> {
        self.begin(sim);
        self.move_to(sim, sim.home_pose().pos, FAST, 1.0)?;
        Ok(self.finish())
    }

    /// Starts a demonstration at the robot's current state.
    fn begin(&mut self, sim: &Sim) {
        // From the measured pose, not the last command: after a recovery hand-over the two
        // may differ; the first segment turns the hand down on the way.
        self.cursor = sim.state().pose;
        self.gripper = sim.command().1;
        self.samples.clear();
        self.steps = 0;
        self.t0 = sim.time();
    }

    fn finish(&mut self) -> Vec<SimSample> {
        std::mem::take(&mut self.samples)
    }

    /// Over the point `xy`, down to TCP height `z`, close on the object, lift.
    fn pick(&mut self, sim: &mut Sim, xy: [f64; 2], z: f64) -> Result<(), SimError> {
        let top = BOARD_TOP;
        self.gripper = GRIPPER_MAX;
        self.move_to(sim, [xy[0], xy[1], top + 0.18], FAST, 1.0)?;
        self.move_to(sim, [xy[0], xy[1], z + 0.04], FAST, 0.3)?;
        self.move_to(sim, [xy[0], xy[1], z], SLOW, 0.3)?;
        self.gripper = 0.0;
        self.hold(sim, 0.7)?;
        self.move_to(sim, [xy[0], xy[1], top + 0.20], SLOW, 0.3)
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
        let pace = if self.noise.pace > 0.0 {
            1.0 + self.rng.gen_range(-self.noise.pace..self.noise.pace)
        } else {
            1.0
        };
        let duration = (dist / speed).max(rot / 0.8).max(0.3) * pace;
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
            let pos = [
                start.pos[0] + s * (goal[0] - start.pos[0]) + wobble,
                start.pos[1] + s * (goal[1] - start.pos[1]) - wobble,
                start.pos[2] + s * (goal[2] - start.pos[2]),
            ];
            self.step(sim, &Pose::new(pos, quat_slerp(start.quat, down, s)))?;
        }
        self.cursor = Pose::new(goal, down);
        // A short dwell, as a person pauses at a waypoint; lets the servos catch up.
        self.hold(sim, 0.15)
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
            let frame = sim.render_eye()?;
            let s = sim.state();
            self.samples.push(SimSample {
                t: s.time - self.t0,
                pose: s.pose.to_array(),
                gripper: s.gripper,
                frame,
            });
        }
        Ok(())
    }
}
