//! [`Sim`]: one running scene — physics at a fixed rate, stepped as fast as the CPU allows
//! (never sleeping to real time), Cartesian control, cameras, board variations and task
//! success.

use mujoco_rs::prelude::*;

use crate::camera::{differing_pixels, Cameras, RgbImage};
use crate::control::{IkController, Pose, RobotState, GRIPPER_MAX, HOME_JOINTS};
use crate::math::quat_axis_angle;
use crate::scene::{
    self, parked_xyz, BoardState, SceneConfig, Slot, BOARD_TOP, CABLE_LINKS, DOOR_OPEN_ANGLE,
    PEG_GROUP, PEG_HALF, PROBE_GROUP, PROBE_HALF,
};
use crate::task::{in_bowl, winding_turns, Task, WRAP_GOAL_TURNS};
use crate::SimError;

/// Physics steps per recorded sample: 500 Hz physics, 20 Hz samples (the reference rate).
pub const STEPS_PER_SAMPLE: usize = 25;

/// A movable object on the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Object {
    /// The peg.
    Peg,
    /// The probe.
    Probe,
}

/// Model indices looked up once.
#[derive(Debug, Clone)]
struct Ids {
    peg_body: usize,
    probe_body: usize,
    peg_qpos: usize,
    peg_dof: usize,
    probe_qpos: usize,
    probe_dof: usize,
    door_qpos: usize,
    door_dof: usize,
    probe_tip: i32,
    measure_point: i32,
    arm_actuators: [usize; 7],
    gripper_actuator: usize,
    finger_qpos: [usize; 2],
    cable: Option<CableIds>,
}

/// The cable's indices, when the scene has one.
#[derive(Debug, Clone)]
struct CableIds {
    links: Vec<usize>,
    qpos: Vec<usize>,
    dofs: Vec<usize>,
    plug: usize,
    plug_qpos: usize,
    plug_dof: usize,
}

/// A simulated task board with the FR3 arm.
pub struct Sim {
    // Field order is drop order: the renderers' GL objects go before the model.
    cameras: Cameras,
    data: MjData<Box<MjModel>>,
    ik: IkController,
    ids: Ids,
    config: SceneConfig,
    board: BoardState,
    home: Pose,
    target: Pose,
    gripper_cmd: f64,
    probe_touched: bool,
}

impl std::fmt::Debug for Sim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sim")
            .field("config", &self.config)
            .field("board", &self.board)
            .field("time", &self.time())
            .finish()
    }
}

fn id_of(
    model: &MjModel,
    kind: MjtObjBase,
    kind_name: &'static str,
    name: &str,
) -> Result<usize, SimError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::MissingElement {
            kind: kind_name,
            name: name.to_string(),
        })
}

/// Finds the scene's elements in its model by name.
struct Lookup<'m> {
    model: &'m MjModel,
}

impl Lookup<'_> {
    /// The id of the body named `n`.
    fn body(&self, n: &str) -> Result<usize, SimError> {
        id_of(self.model, MjtObjBase::mjOBJ_BODY, "body", n)
    }

    /// The id of the joint named `n`.
    fn joint(&self, n: &str) -> Result<usize, SimError> {
        id_of(self.model, MjtObjBase::mjOBJ_JOINT, "joint", n)
    }

    /// The id of the actuator named `n`.
    fn actuator(&self, n: &str) -> Result<usize, SimError> {
        id_of(self.model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", n)
    }

    /// The id of the geom named `n`.
    fn geom(&self, n: &str) -> Result<usize, SimError> {
        id_of(self.model, MjtObjBase::mjOBJ_GEOM, "geom", n)
    }

    /// The id of the camera named `n`.
    fn camera(&self, n: &str) -> Result<usize, SimError> {
        id_of(self.model, MjtObjBase::mjOBJ_CAMERA, "camera", n)
    }

    /// Joint `j`'s first qpos address.
    fn qadr(&self, j: usize) -> usize {
        self.model.jnt_qposadr()[j] as usize
    }

    /// Joint `j`'s first dof address.
    fn dadr(&self, j: usize) -> usize {
        self.model.jnt_dofadr()[j] as usize
    }

    /// The arm's IK controller (its seven joints and the TCP site), and its seven actuators.
    fn arm(&self) -> Result<(IkController, [usize; 7]), SimError> {
        let mut arm_joints = [0; 7];
        let mut arm_actuators = [0; 7];
        for i in 0..7 {
            arm_joints[i] = self.joint(&format!("fr3_joint{}", i + 1))?;
            arm_actuators[i] = self.actuator(&format!("fr3_joint{}", i + 1))?;
        }
        let ik = IkController {
            qpos_adr: arm_joints.map(|j| self.qadr(j)),
            dof_adr: arm_joints.map(|j| self.dadr(j)),
            ranges: arm_joints.map(|j| self.model.jnt_range()[j]),
            tcp_site: id_of(self.model, MjtObjBase::mjOBJ_SITE, "site", "tcp")?,
            nv: self.model.ffi().nv as usize,
        };
        Ok((ik, arm_actuators))
    }

    /// The cable's links, their joints and its plug.
    fn cable(&self) -> Result<CableIds, SimError> {
        let joints = (0..CABLE_LINKS)
            .map(|i| self.joint(&format!("cable{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(CableIds {
            links: (0..CABLE_LINKS)
                .map(|i| self.body(&format!("cable{i}")))
                .collect::<Result<_, _>>()?,
            qpos: joints.iter().map(|&j| self.qadr(j)).collect(),
            dofs: joints.iter().map(|&j| self.dadr(j)).collect(),
            plug: self.geom("cable_plug")?,
            plug_qpos: self.qadr(self.joint("cable_plug")?),
            plug_dof: self.dadr(self.joint("cable_plug")?),
        })
    }

    /// The board objects' and the gripper's indices, with the arm's actuators and the
    /// cable's indices found before.
    fn ids(&self, arm_actuators: [usize; 7], cable: Option<CableIds>) -> Result<Ids, SimError> {
        let (peg_j, probe_j, door_j) = (
            self.joint("peg_free")?,
            self.joint("probe_free")?,
            self.joint("door_hinge")?,
        );
        Ok(Ids {
            peg_body: self.body("peg")?,
            probe_body: self.body("probe")?,
            peg_qpos: self.qadr(peg_j),
            peg_dof: self.dadr(peg_j),
            probe_qpos: self.qadr(probe_j),
            probe_dof: self.dadr(probe_j),
            door_qpos: self.qadr(door_j),
            door_dof: self.dadr(door_j),
            probe_tip: self.geom("probe_tip")? as i32,
            measure_point: self.geom("measure_point")? as i32,
            arm_actuators,
            gripper_actuator: self.actuator("hand")?,
            finger_qpos: [
                self.qadr(self.joint("finger_joint1")?),
                self.qadr(self.joint("finger_joint2")?),
            ],
            cable,
        })
    }
}

impl Sim {
    /// Builds the scene of `config` (MJCF generated from it), places the board objects as
    /// its board state says and the robot at home, and opens the offscreen renderers.
    pub fn new(config: &SceneConfig) -> Result<Sim, SimError> {
        config.board.validate()?;
        let xml = scene::scene_xml(config)?;
        let model =
            MjModel::from_xml_string(&xml).map_err(|e| SimError::Model(format!("{e}: {e:?}")))?;
        let look = Lookup { model: &model };
        let (ik, arm_actuators) = look.arm()?;
        let cable = match config.cable {
            None => None,
            Some(_) => Some(look.cable()?),
        };
        let ids = look.ids(arm_actuators, cable)?;
        let cameras = Cameras::new(&model, look.camera("eye")?, look.camera("overview")?)?;
        let mut data = MjData::new(Box::new(model));
        let q = data.qpos_mut();
        for (i, &adr) in ik.qpos_adr.iter().enumerate() {
            q[adr] = HOME_JOINTS[i];
        }
        data.forward();
        let home = ik.tcp_pose(&data);
        let mut sim = Sim {
            cameras,
            data,
            ik,
            ids,
            config: config.clone(),
            board: config.board,
            home,
            target: home,
            gripper_cmd: GRIPPER_MAX,
            probe_touched: false,
        };
        sim.reset(&config.board)?;
        Ok(sim)
    }

    /// The config the scene was built from.
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The board state last set (objects may since have been moved by the robot).
    pub fn board(&self) -> BoardState {
        self.board
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// Everything back to the start: time 0, robot at home with the gripper open, the board
    /// as `board` says, settled.
    pub fn reset(&mut self, board: &BoardState) -> Result<(), SimError> {
        board.validate()?;
        self.data.reset();
        let q = self.data.qpos_mut();
        for (i, &adr) in self.ik.qpos_adr.iter().enumerate() {
            q[adr] = HOME_JOINTS[i];
        }
        for &adr in &self.ids.finger_qpos {
            q[adr] = GRIPPER_MAX / 2.0;
        }
        let ctrl = self.data.ctrl_mut();
        for (i, &a) in self.ids.arm_actuators.iter().enumerate() {
            ctrl[a] = HOME_JOINTS[i];
        }
        self.data.forward();
        self.target = self.ik.tcp_pose(&self.data);
        self.gripper_cmd = GRIPPER_MAX;
        self.place_board(board);
        self.settle();
        Ok(())
    }

    /// Sets the board (door, peg, probe) as `board` says, leaving the robot where it is —
    /// what the scripted user does between executions.
    pub fn set_variation(&mut self, board: &BoardState) -> Result<(), SimError> {
        board.validate()?;
        self.place_board(board);
        self.settle();
        Ok(())
    }

    /// Moves the peg to `slot` (or takes it away), the rest of the board unchanged.
    pub fn move_peg(&mut self, slot: Option<Slot>) -> Result<(), SimError> {
        let board = BoardState {
            peg: slot,
            ..self.board
        };
        self.set_variation(&board)
    }

    fn place_board(&mut self, board: &BoardState) {
        let top = BOARD_TOP;
        let place = |slot: Option<Slot>, half_z: f64, which: usize| match slot {
            Some(s) => [s.xy()[0], s.xy()[1], top + half_z],
            None => parked_xyz(which),
        };
        let peg = place(board.peg, PEG_HALF[2], 0);
        let probe = place(board.probe, PROBE_HALF[2], 1);
        let ids = self.ids.clone();
        let q = self.data.qpos_mut();
        for (adr, p) in [(ids.peg_qpos, peg), (ids.probe_qpos, probe)] {
            q[adr..adr + 7].copy_from_slice(&[p[0], p[1], p[2], 1.0, 0.0, 0.0, 0.0]);
        }
        q[ids.door_qpos] = if board.door_open {
            DOOR_OPEN_ANGLE
        } else {
            0.0
        };
        let v = self.data.qvel_mut();
        for adr in [ids.peg_dof, ids.probe_dof] {
            v[adr..adr + 6].fill(0.0);
        }
        v[ids.door_dof] = 0.0;
        if let (Some(cable), Some(start)) = (&ids.cable, self.config.cable) {
            // The first joint turns the whole chain to its heading, each later one bends it.
            let q = self.data.qpos_mut();
            for (i, &adr) in cable.qpos.iter().enumerate() {
                let angle = if i == 0 {
                    start.heading()
                } else {
                    start.bend()
                };
                let rot = quat_axis_angle([0.0, 0.0, 1.0], angle);
                q[adr..adr + 4].copy_from_slice(&rot);
            }
            let p = cable.plug_qpos;
            q[p..p + 4].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
            let v = self.data.qvel_mut();
            for &adr in cable.dofs.iter().chain([&cable.plug_dof]) {
                v[adr..adr + 3].fill(0.0);
            }
        }
        self.data.forward();
        self.board = *board;
        self.probe_touched = false;
    }

    /// A few physics steps holding the current command, so that placed objects come to rest.
    fn settle(&mut self) {
        let target = self.target;
        for _ in 0..100 {
            self.step(&target, self.gripper_cmd);
        }
    }

    /// The TCP pose at the home posture (hand pointing down): the orientation demonstrations use.
    pub fn home_pose(&self) -> Pose {
        self.home
    }

    /// One physics step towards the pose `target` with the gripper commanded to `gripper`
    /// (opening in m, clamped to 0…0.08).
    pub fn step(&mut self, target: &Pose, gripper: f64) {
        self.target = *target;
        self.gripper_cmd = gripper.clamp(0.0, GRIPPER_MAX);
        let cmd = self.ik.command(&self.data, target);
        let ctrl = self.data.ctrl_mut();
        for (i, &a) in self.ids.arm_actuators.iter().enumerate() {
            ctrl[a] = cmd[i];
        }
        // The hand actuator maps 0…255 to a tendon length of 0…0.04 (half the opening).
        ctrl[self.ids.gripper_actuator] = self.gripper_cmd / GRIPPER_MAX * 255.0;
        self.data.step();
        if !self.probe_touched {
            let (tip, point) = (self.ids.probe_tip, self.ids.measure_point);
            self.probe_touched = self.data.contact().iter().any(|c| {
                (c.geom1 == tip && c.geom2 == point) || (c.geom1 == point && c.geom2 == tip)
            });
        }
    }

    /// One sample period (1/20 s of physics) towards `target`.
    pub fn step_towards(&mut self, target: &Pose, gripper: f64) {
        for _ in 0..STEPS_PER_SAMPLE {
            self.step(target, gripper);
        }
    }

    /// Steps towards `target` until the TCP is within `tol` m (and 0.05 rad) of it, or
    /// `max_steps` physics steps have run; returns whether it got there.
    pub fn track(&mut self, target: &Pose, gripper: f64, max_steps: usize, tol: f64) -> bool {
        for _ in 0..max_steps {
            self.step(target, gripper);
            let (d, r) = self.ik.tcp_pose(&self.data).distance(target);
            if d < tol && r < 0.05 {
                return true;
            }
        }
        false
    }

    /// The robot's state now.
    pub fn state(&self) -> RobotState {
        let q = self.data.qpos();
        RobotState {
            time: self.data.time(),
            pose: self.ik.tcp_pose(&self.data),
            gripper: q[self.ids.finger_qpos[0]] + q[self.ids.finger_qpos[1]],
            joints: self.ik.joints(&self.data),
        }
    }

    /// The pose target and gripper command last given.
    pub fn command(&self) -> (Pose, f64) {
        (self.target, self.gripper_cmd)
    }

    /// The eye-in-hand camera's view (224×224 RGB).
    pub fn render_eye(&mut self) -> Result<RgbImage, SimError> {
        self.cameras.eye.render(&mut self.data)
    }

    /// The overview camera's view (320×240 RGB).
    pub fn render_overview(&mut self) -> Result<RgbImage, SimError> {
        self.cameras.overview.render(&mut self.data)
    }

    /// How many eye-in-hand pixels show `object`: the frame with the object's geom group
    /// drawn against the frame without it. (mujoco-rs's renderer keeps MuJoCo's
    /// segmentation flag private, so visibility is measured this way.)
    pub fn visible_pixels(&mut self, object: Object) -> Result<usize, SimError> {
        let group = match object {
            Object::Peg => PEG_GROUP,
            Object::Probe => PROBE_GROUP,
        };
        let with = self.cameras.eye.render(&mut self.data)?;
        self.cameras.eye.show_group(group, false);
        let without = self.cameras.eye.render(&mut self.data);
        self.cameras.eye.show_group(group, true);
        Ok(differing_pixels(&with, &without?))
    }

    /// Where an object's centre is (world frame).
    pub fn object_position(&self, object: Object) -> [f64; 3] {
        let body = match object {
            Object::Peg => self.ids.peg_body,
            Object::Probe => self.ids.probe_body,
        };
        self.data.xpos()[body]
    }

    /// The door's hinge angle (rad; 0 closed, π/2 open).
    pub fn door_angle(&self) -> f64 {
        self.data.qpos()[self.ids.door_qpos]
    }

    /// Whether the probe's tip has touched the measurement point since the board was last set.
    pub fn probe_touched(&self) -> bool {
        self.probe_touched
    }

    /// Where the cable's plug (its free end) is, or `None` when the scene has no cable.
    /// Where the cable's plug (its free end) is, or `None` when the scene has no cable.
    pub fn cable_end(&self) -> Option<[f64; 3]> {
        self.ids
            .cable
            .as_ref()
            .map(|c| self.data.geom_xpos()[c.plug])
    }

    /// The cable as a polyline: each link's joint from the socket on, then the plug; `None`
    /// when the scene has no cable.
    pub fn cable_points(&self) -> Option<Vec<[f64; 3]>> {
        let c = self.ids.cable.as_ref()?;
        let xpos = self.data.xpos();
        let mut points: Vec<[f64; 3]> = c.links.iter().map(|&b| xpos[b]).collect();
        points.push(self.data.geom_xpos()[c.plug]);
        Some(points)
    }

    /// Signed turns of cable wrapped around the post (counter-clockwise from above positive;
    /// see [`crate::task`]), or `None` when the scene has no cable.
    pub fn cable_turns(&self) -> Option<f64> {
        self.cable_points().map(|p| winding_turns(&p))
    }

    /// The paper's task-success criterion (Sec. IV-B) on the current state.
    pub fn task_success(&self, task: Task) -> bool {
        match task {
            Task::CableWrap => self
                .cable_turns()
                .is_some_and(|t| t.abs() >= WRAP_GOAL_TURNS),
            Task::PegPick => in_bowl(self.object_position(Object::Peg)),
            Task::ProbeMeasure => {
                self.probe_touched && in_bowl(self.object_position(Object::Probe))
            }
        }
    }
}
