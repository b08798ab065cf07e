//! The scene: a task board in front of the Menagerie FR3 arm, as one MJCF text generated from
//! a [`SceneConfig`]. The arm comes from set-up's copy of franky-sim's `fr3.xml` (with its
//! two-finger gripper), into which the eye-in-hand camera, a TCP site and gravity
//! compensation are spliced; the board, door, peg, probe, bowl, post, distractors, lights and
//! the overview camera are written here.
//!
//! World frame: the robot's base at the origin, the table top at z = 0, +x away from the robot.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::math::{mat_to_quat, quat_axis_angle, quat_mul, quat_normalize};
use crate::variation::{Appearance, DistractorShape, VariationConfig};
use crate::SimError;

/// Board location `l_A` (x, y): where the peg stands in the paper's nominal peg-pick task.
pub const SLOT_A: [f64; 2] = [0.44, -0.12];
/// Board location `l_B` (x, y): the peg's alternative location, and the probe's holder.
pub const SLOT_B: [f64; 2] = [0.44, 0.12];
/// The probe measurement point (x, y), under the door when it is closed.
pub const MEASURE_POINT: [f64; 2] = [0.56, 0.0];
/// Centre of the bowl on the table (x, y).
pub const BOWL: [f64; 2] = [0.28, 0.32];
/// The post to wrap the cable around (x, y).
pub const POST: [f64; 2] = [0.62, -0.17];
/// Radius of the post.
pub const POST_RADIUS: f64 = 0.01;
/// Height of the post above the board's top.
pub const POST_HEIGHT: f64 = 0.08;
/// Where the cable leaves the board (x, y): its fixed end, a socket beside the post.
pub const CABLE_SOCKET: [f64; 2] = [0.64, -0.225];
/// Number of rigid links of the cable.
pub const CABLE_LINKS: usize = 28;
/// Length of one link (m): the cable is `CABLE_LINKS` × this long, plus its plug.
pub const CABLE_LINK_LEN: f64 = 0.015;
/// Radius of the cable.
pub const CABLE_RADIUS: f64 = 0.004;
/// Half sizes of the plug at the cable's free end (along the cable, across, up): what the
/// gripper takes hold of.
pub const PLUG_HALF: [f64; 3] = [0.012, 0.012, 0.03];
/// Height of the board's top surface.
pub const BOARD_TOP: f64 = 0.03;
/// Inner radius of the bowl.
pub const BOWL_RADIUS: f64 = 0.065;
/// Height of the bowl's rim above the table.
pub const BOWL_HEIGHT: f64 = 0.05;
/// Peg half sizes (a square post standing upright).
pub const PEG_HALF: [f64; 3] = [0.012, 0.012, 0.03];
/// Probe half sizes (an upright stick; its lowest centimetre is the tip).
pub const PROBE_HALF: [f64; 3] = [0.011, 0.011, 0.045];
/// Door half sizes (a flat lid) and the hinge's offset from the lid's centre.
pub const DOOR_HALF: [f64; 3] = [0.045, 0.045, 0.006];
/// Door hinge angle when open (radians, about +z).
pub const DOOR_OPEN_ANGLE: f64 = std::f64::consts::FRAC_PI_2;
/// Eye-in-hand image size (square), as the Switcher consumes it.
pub const EYE_SIZE: usize = 224;
/// The eye-in-hand camera's vertical field of view, degrees (square pixels: the same
/// horizontally at [`EYE_SIZE`] × [`EYE_SIZE`]).
pub const EYE_FOVY_DEG: f64 = 58.0;
/// Overview image size (width, height).
pub const OVERVIEW_SIZE: (usize, usize) = (320, 240);
/// Geom group of the peg's geoms (rendered; toggled for visibility checks).
pub const PEG_GROUP: usize = 4;
/// Geom group of the probe's geoms.
pub const PROBE_GROUP: usize = 5;

/// A board location.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Slot {
    /// `l_A`.
    A,
    /// `l_B`.
    B,
}

impl Slot {
    /// The location's (x, y).
    pub fn xy(self) -> [f64; 2] {
        match self {
            Slot::A => SLOT_A,
            Slot::B => SLOT_B,
        }
    }
}

/// The task-board state a variation sets: what the Switcher must tell apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct BoardState {
    /// The door over the measurement point is open.
    pub door_open: bool,
    /// Where the peg stands, or `None` when it is absent.
    pub peg: Option<Slot>,
    /// Where the probe stands, or `None` when it is absent.
    pub probe: Option<Slot>,
}

impl Default for BoardState {
    /// The nominal start: door closed, peg at `l_A`, probe at `l_B`.
    fn default() -> Self {
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: Some(Slot::B),
        }
    }
}

impl BoardState {
    /// Fails when two objects would stand on one location.
    pub fn validate(&self) -> Result<(), SimError> {
        match (self.peg, self.probe) {
            (Some(a), Some(b)) if a == b => Err(SimError::Conflict(format!(
                "the peg and the probe cannot both stand at {a:?}; move one of them"
            ))),
            _ => Ok(()),
        }
    }

    /// A short name, e.g. `door-closed_peg-A_probe-B` (used for dataset folders).
    pub fn name(&self) -> String {
        let loc = |s: Option<Slot>| match s {
            Some(Slot::A) => "A",
            Some(Slot::B) => "B",
            None => "none",
        };
        format!(
            "door-{}_peg-{}_probe-{}",
            if self.door_open { "open" } else { "closed" },
            loc(self.peg),
            loc(self.probe)
        )
    }
}

/// How the cable lies on the board when the scene starts: the cable-wrap task's varied
/// initial state (the paper's "initial cable-end configuration"). Both keep clear of the
/// door, `l_A` and `l_B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CableStart {
    /// Straight past the post, then along the board's far edge behind the closed door in a
    /// gentle curve: the plug lies in the far left corner, beyond `l_B`.
    Across,
    /// Towards the robot, then curving left between `l_A` and the door: the plug lies
    /// between `l_B` and the door.
    Hooked,
}

impl CableStart {
    /// Heading of the cable from its socket (rad about +z, 0 = +x).
    pub fn heading(self) -> f64 {
        // Across runs behind the door, not across its lid: the lid rests 6 mm above the
        // board on a rigid hinge, so an 8 mm cable under it is pinched and drags it along.
        match self {
            CableStart::Across => 0.47 * std::f64::consts::PI,
            CableStart::Hooked => 0.95 * std::f64::consts::PI,
        }
    }

    /// Bend at each joint after the first (rad about +z; negative: clockwise from above).
    pub fn bend(self) -> f64 {
        match self {
            CableStart::Across => 0.01,
            CableStart::Hooked => -0.08,
        }
    }
}

/// Everything that decides a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    /// Seed of the appearance variation and of nothing else.
    pub seed: u64,
    /// The initial task-board state.
    pub board: BoardState,
    /// Which appearance factors the seed varies.
    pub variation: VariationConfig,
    /// Folder holding `fr3.xml` and `assets/`; `None`: `$SEESWITCH_FR3_DIR`, else set-up's
    /// `.deps/fr3` in this repository.
    pub fr3_dir: Option<PathBuf>,
    /// The cable and how it starts; `None`: no cable (its links cost physics time, so only
    /// the cable-wrap task's scenes have one).
    #[serde(default)]
    pub cable: Option<CableStart>,
}

impl Default for SceneConfig {
    /// Seed 0, the nominal board, no appearance variation, set-up's FR3 files, no cable.
    fn default() -> Self {
        SceneConfig {
            seed: 0,
            board: BoardState::default(),
            variation: VariationConfig::default(),
            fr3_dir: None,
            cable: None,
        }
    }
}

/// The folder with the FR3 model: the config's, else `$SEESWITCH_FR3_DIR`, else `.deps/fr3`.
pub fn fr3_dir(config: &SceneConfig) -> PathBuf {
    if let Some(d) = &config.fr3_dir {
        return d.clone();
    }
    if let Some(d) = std::env::var_os("SEESWITCH_FR3_DIR") {
        return PathBuf::from(d);
    }
    // The crate's own location at build time: the binary and the tests of this checkout use
    // the files that this checkout's set-up fetched.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(".deps")
        .join("fr3")
}

/// Where a parked (absent) object rests: on the floor under the table, out of every view.
pub(crate) fn parked_xyz(which: usize) -> [f64; 3] {
    [0.1 + 0.15 * which as f64, -0.5, FLOOR_Z + 0.05]
}

/// The floor (under the table).
const FLOOR_Z: f64 = -0.75;

fn rgb(c: [f64; 3]) -> String {
    format!("{:.4} {:.4} {:.4} 1", c[0], c[1], c[2])
}

/// The eye-in-hand camera's orientation in the hand frame: looking along the hand's +z (the
/// approach direction) from beside the fingers, tilted towards the grasp point, then the
/// seeded mounting jitter.
fn eye_camera_quat(rotation: [f64; 3]) -> [f64; 4] {
    // Columns: camera x = -hand y, camera y = -hand x, camera z = -hand z (MuJoCo cameras
    // look along their -z).
    let base = mat_to_quat(&[0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    let tilt = quat_axis_angle([0.0, 1.0, 0.0], -0.36);
    let angle = (rotation[0].powi(2) + rotation[1].powi(2) + rotation[2].powi(2)).sqrt();
    let jitter = if angle > 1e-12 {
        quat_axis_angle(rotation.map(|v| v / angle), angle)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    quat_normalize(quat_mul(quat_mul(tilt, base), jitter))
}

/// Builds the scene's MJCF from the config: reads `fr3.xml` from [`fr3_dir`].
pub fn scene_xml(config: &SceneConfig) -> Result<String, SimError> {
    let dir = fr3_dir(config);
    let path = dir.join("fr3.xml");
    let fr3 = std::fs::read_to_string(&path).map_err(|e| SimError::MissingFr3 {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let appearance = Appearance::draw(config.seed, &config.variation);
    splice(&fr3, &dir, &appearance, config.cable.is_some())
}

/// Replaces the one occurrence of `anchor` in `xml` by `with`; an error names the anchor, so a
/// changed `fr3.xml` fails loudly rather than giving a scene without its camera.
fn replace_once(xml: &mut String, anchor: &str, with: &str) -> Result<(), SimError> {
    let at = xml
        .find(anchor)
        .ok_or_else(|| SimError::Fr3Layout(anchor.to_string()))?;
    xml.replace_range(at..at + anchor.len(), with);
    Ok(())
}

fn splice(fr3: &str, dir: &Path, a: &Appearance, cable: bool) -> Result<String, SimError> {
    let mut xml = fr3.to_string();
    let meshdir = dir.join("assets");
    replace_once(
        &mut xml,
        "meshdir=\"assets\"",
        &format!("meshdir=\"{}\"", meshdir.display()),
    )?;
    // Elliptic cones and a high impratio keep a pinched object from slipping; 500 Hz physics.
    replace_once(
        &mut xml,
        "<option integrator=\"implicitfast\"/>",
        &format!("<option integrator=\"implicitfast\" timestep=\"{PHYSICS_DT}\" cone=\"elliptic\" impratio=\"10\"{}/>\n{}", if cable { CABLE_OPTIONS } else { "" }, visual_xml(a)),
    )?;
    // The keyframe names 9 qpos values; the scene has more (door, peg, probe), so it would
    // not load. The home pose is set in code instead.
    let (k0, k1) = (
        xml.find("<keyframe>")
            .ok_or_else(|| SimError::Fr3Layout("<keyframe>".into()))?,
        xml.find("</keyframe>")
            .ok_or_else(|| SimError::Fr3Layout("</keyframe>".into()))?,
    );
    xml.replace_range(k0..k1 + "</keyframe>".len(), "");
    // franky-sim put the gripper under the arm's joint defaults, so each finger inherits a
    // 1.1 N friction loss that the Menagerie hand's weak (100 N/m) servo cannot beat: the
    // fingers stall half open. Drop the friction, and stiffen the servo 20× with the same
    // 0…255 → 0…0.04 m mapping (about 24 N of grip on a 24 mm peg, as a Franka hand holds).
    replace_once(
        &mut xml,
        "<joint axis=\"0 1 0\" type=\"slide\" range=\"0 0.04\"/>",
        "<joint axis=\"0 1 0\" type=\"slide\" range=\"0 0.04\" frictionloss=\"0\" damping=\"5\" armature=\"0.01\"/>",
    )?;
    replace_once(
        &mut xml,
        "gainprm=\"0.01568627451 0 0\" biasprm=\"0 -100 -10\"",
        "gainprm=\"0.3137254902 0 0\" biasprm=\"0 -2000 -100\"",
    )?;
    // Gravity compensation on every arm body: the position actuators then track without sag.
    xml = xml.replace("<body name=\"", "<body gravcomp=\"1\" name=\"");
    let hand_tag = "<body gravcomp=\"1\" name=\"hand\"";
    let at = xml
        .find(hand_tag)
        .ok_or_else(|| SimError::Fr3Layout(hand_tag.into()))?;
    let end = at
        + xml[at..]
            .find('>')
            .ok_or_else(|| SimError::Fr3Layout(hand_tag.into()))?
        + 1;
    let q = eye_camera_quat(a.eye_rotation);
    let o = a.eye_offset;
    let hand_extra = format!(
        "\n<camera name=\"eye\" pos=\"{:.5} {:.5} {:.5}\" quat=\"{:.6} {:.6} {:.6} {:.6}\" fovy=\"{EYE_FOVY_DEG}\"/>\
         \n<site name=\"tcp\" pos=\"0 0 {TCP_OFFSET}\" size=\"0.004\" group=\"4\"/>\
         \n<geom name=\"eye_housing\" type=\"box\" size=\"0.012 0.045 0.012\" pos=\"0.07 0 0.025\" rgba=\"0.1 0.1 0.1 1\" group=\"2\" contype=\"0\" conaffinity=\"0\"/>",
        0.07 + o[0],
        o[1],
        0.04 + o[2],
        q[0],
        q[1],
        q[2],
        q[3]
    );
    xml.insert_str(end, &hand_extra);
    replace_once(&mut xml, "</asset>", &format!("{}</asset>", assets_xml(a)))?;
    replace_once(
        &mut xml,
        "</worldbody>",
        &format!(
            "{}{}</worldbody>",
            world_xml(a),
            if cable { cable_xml(a) } else { String::new() }
        ),
    )?;
    Ok(xml)
}

/// Physics time step (s): 500 Hz.
pub const PHYSICS_DT: f64 = 0.002;
/// The TCP (between the fingertips) along the hand's z axis, as Franka's default TCP.
pub const TCP_OFFSET: f64 = 0.1034;

fn visual_xml(a: &Appearance) -> String {
    format!(
        "<visual>\n<global offwidth=\"640\" offheight=\"480\"/>\n\
         <quality shadowsize=\"1024\" offsamples=\"0\"/>\n\
         <headlight ambient=\"{0:.3} {0:.3} {0:.3}\" diffuse=\"0.4 0.4 0.4\" specular=\"0 0 0\"/>\n\
         <map znear=\"0.01\"/>\n</visual>",
        a.ambient
    )
}

fn assets_xml(a: &Appearance) -> String {
    format!(
        "<texture name=\"table_tex\" type=\"2d\" builtin=\"checker\" width=\"256\" height=\"256\" rgb1=\"{:.3} {:.3} {:.3}\" rgb2=\"{:.3} {:.3} {:.3}\"/>\n\
         <material name=\"table_mat\" texture=\"table_tex\" texrepeat=\"8 8\" reflectance=\"0\"/>\n\
         <texture name=\"floor_tex\" type=\"2d\" builtin=\"flat\" width=\"16\" height=\"16\" rgb1=\"0.3 0.3 0.32\"/>\n\
         <material name=\"floor_mat\" texture=\"floor_tex\"/>\n",
        a.table_rgb[0][0], a.table_rgb[0][1], a.table_rgb[0][2], a.table_rgb[1][0], a.table_rgb[1][1], a.table_rgb[1][2]
    )
}

/// The board's world: the key light, floor, table, board and overview camera, the slots
/// and the measurement point, the door, peg, probe, bowl and post, and the distractors.
fn world_xml(a: &Appearance) -> String {
    let mut w = String::new();
    write_board(&mut w, a);
    write_door(&mut w, a);
    write_peg_and_probe(&mut w, a);
    write_bowl(&mut w, a);
    write_post(&mut w);
    write_distractors(&mut w, a);
    w.push('\n');
    w
}

/// The key light, floor, table, board and overview camera, the two slots' rings and the
/// measurement point.
fn write_board(w: &mut String, a: &Appearance) {
    let (mx, my) = (MEASURE_POINT[0], MEASURE_POINT[1]);
    let d = a.light_dir;
    let top = BOARD_TOP;
    // The key light casts no shadow: on Mesa's llvmpipe a shadow pass made each 224×224 frame
    // about 6× slower (≈14 ms without, 80–120 ms with, on this project's 2-core machines).
    // `write!` into a String cannot fail.
    let _ = write!(
        w,
        "\n<light name=\"key\" directional=\"true\" pos=\"0.4 0 1.5\" dir=\"{d0:.4} {d1:.4} {d2:.4}\" diffuse=\"{l:.3} {l:.3} {l:.3}\" castshadow=\"false\"/>\
         \n<geom name=\"floor\" type=\"plane\" pos=\"0 0 {FLOOR_Z}\" size=\"3 3 0.1\" material=\"floor_mat\"/>\
         \n<geom name=\"table\" type=\"box\" pos=\"0.35 0 -0.02\" size=\"0.55 0.6 0.02\" material=\"table_mat\"/>\
         \n<geom name=\"board\" type=\"box\" pos=\"0.50 0 {h:.4}\" size=\"0.16 0.24 {h:.4}\" rgba=\"{board}\"/>\
         \n<camera name=\"overview\" pos=\"1.25 0 0.85\" xyaxes=\"0 1 0 -0.729 0 0.685\" fovy=\"45\"/>",
        d0 = d[0],
        d1 = d[1],
        d2 = d[2],
        l = a.light_diffuse,
        h = top / 2.0,
        board = rgb(a.board_rgb),
    );
    for (name, s) in [("slot_a", SLOT_A), ("slot_b", SLOT_B)] {
        let _ = write!(
            w,
            "\n<geom name=\"{name}\" type=\"cylinder\" pos=\"{:.4} {:.4} {:.4}\" size=\"0.022 0.0005\" rgba=\"0.9 0.9 0.9 1\" contype=\"0\" conaffinity=\"0\"/>",
            s[0],
            s[1],
            top + 0.0005
        );
    }
    // The measurement point: a thin red pad the probe tip must touch.
    let _ = write!(
        w,
        "\n<geom name=\"measure_point\" type=\"cylinder\" pos=\"{mx:.4} {my:.4} {:.4}\" size=\"0.014 0.001\" rgba=\"0.85 0.08 0.08 1\"/>",
        top + 0.001
    );
}

/// The door over the measurement point, on its hinge.
fn write_door(w: &mut String, a: &Appearance) {
    let top = BOARD_TOP;
    let (mx, my) = (MEASURE_POINT[0], MEASURE_POINT[1]);
    let [dx, dy, dz] = DOOR_HALF;
    // The door: a lid over the point on a vertical hinge at its far-left corner; opening
    // swings it away from the robot (+x), off the point. Damping and friction keep it where
    // it was pushed.
    let _ = write!(
        w,
        "\n<body name=\"door\" pos=\"{:.4} {:.4} {:.4}\">\
         \n  <joint name=\"door_hinge\" type=\"hinge\" axis=\"0 0 1\" range=\"0 {DOOR_OPEN_ANGLE:.4}\" damping=\"0.5\" frictionloss=\"0.05\"/>\
         \n  <geom name=\"door_lid\" type=\"box\" pos=\"{:.4} {:.4} 0\" size=\"{dx} {dy} {dz}\" rgba=\"{}\" mass=\"0.1\"/>\
         \n  <geom name=\"door_pin\" type=\"cylinder\" size=\"0.006 {:.4}\" pos=\"0 0 0\" rgba=\"0.3 0.3 0.3 1\" contype=\"0\" conaffinity=\"0\"/>\
         \n</body>",
        mx + dx,
        my + dy,
        top + 0.006 + dz,
        -dx,
        -dy,
        rgb(a.door_rgb),
        dz + 0.002
    );
}

/// The peg (at `l_A`) and the probe (at `l_B`) as free bodies, placed by the variation
/// (parked under the table if absent).
fn write_peg_and_probe(w: &mut String, a: &Appearance) {
    let top = BOARD_TOP;
    let [px, py, pz] = PEG_HALF;
    let _ = write!(
        w,
        "\n<body name=\"peg\" pos=\"{:.4} {:.4} {:.4}\">\
         \n  <freejoint name=\"peg_free\"/>\
         \n  <geom name=\"peg\" type=\"box\" size=\"{px} {py} {pz}\" rgba=\"{}\" mass=\"0.03\" friction=\"1.5 0.02 0.002\" condim=\"4\" group=\"{PEG_GROUP}\"/>\
         \n</body>",
        SLOT_A[0],
        SLOT_A[1],
        top + pz,
        rgb(a.peg_rgb)
    );
    let [qx, qy, qz] = PROBE_HALF;
    let _ = write!(
        w,
        "\n<body name=\"probe\" pos=\"{:.4} {:.4} {:.4}\">\
         \n  <freejoint name=\"probe_free\"/>\
         \n  <geom name=\"probe_body\" type=\"box\" pos=\"0 0 0.005\" size=\"{qx} {qy} {:.4}\" rgba=\"{}\" mass=\"0.03\" friction=\"1.5 0.02 0.002\" condim=\"4\" group=\"{PROBE_GROUP}\"/>\
         \n  <geom name=\"probe_tip\" type=\"box\" pos=\"0 0 {:.4}\" size=\"{qx} {qy} 0.005\" rgba=\"0.1 0.1 0.1 1\" mass=\"0.005\" friction=\"1.5 0.02 0.002\" condim=\"4\" group=\"{PROBE_GROUP}\"/>\
         \n</body>",
        SLOT_B[0],
        SLOT_B[1],
        top + qz,
        qz - 0.005,
        rgb(a.probe_rgb),
        -qz + 0.005
    );
}

/// The bowl: a floor disk and a ring of wall segments.
fn write_bowl(w: &mut String, a: &Appearance) {
    let _ = write!(
        w,
        "\n<body name=\"bowl\" pos=\"{:.4} {:.4} 0\">\n  <geom name=\"bowl_floor\" type=\"cylinder\" pos=\"0 0 0.003\" size=\"{:.4} 0.003\" rgba=\"{}\"/>",
        BOWL[0],
        BOWL[1],
        BOWL_RADIUS + 0.008,
        rgb(a.bowl_rgb)
    );
    let n = 12;
    for i in 0..n {
        let th = i as f64 * std::f64::consts::TAU / n as f64;
        let r = BOWL_RADIUS + 0.004;
        let half_len = r * (std::f64::consts::PI / n as f64).tan() + 0.002;
        let _ = write!(
            w,
            "\n  <geom name=\"bowl_wall{i}\" type=\"box\" pos=\"{:.4} {:.4} {:.4}\" euler=\"0 0 {th:.4}\" size=\"0.004 {half_len:.4} {:.4}\" rgba=\"{}\"/>",
            r * th.cos(),
            r * th.sin(),
            BOWL_HEIGHT / 2.0,
            BOWL_HEIGHT / 2.0,
            rgb(a.bowl_rgb)
        );
    }
    w.push_str("\n</body>");
}

/// The post to wrap the cable around.
fn write_post(w: &mut String) {
    let top = BOARD_TOP;
    let _ = write!(
        w,
        "\n<geom name=\"post\" type=\"cylinder\" pos=\"{:.4} {:.4} {:.4}\" size=\"{POST_RADIUS} {:.4}\" rgba=\"0.2 0.6 0.3 1\"/>",
        POST[0],
        POST[1],
        top + POST_HEIGHT / 2.0,
        POST_HEIGHT / 2.0
    );
}

/// The distractor objects, on the board or on the table.
fn write_distractors(w: &mut String, a: &Appearance) {
    let top = BOARD_TOP;
    for (i, dis) in a.distractors.iter().enumerate() {
        let on_board = (0.34..0.66).contains(&dis.xy[0]) && (-0.24..0.24).contains(&dis.xy[1]);
        let base = if on_board { top } else { 0.0 };
        let (ty, size, half_h) = match dis.shape {
            DistractorShape::Box(h) => {
                ("box", format!("{:.4} {:.4} {:.4}", h[0], h[1], h[2]), h[2])
            }
            DistractorShape::Cylinder(r, h) => ("cylinder", format!("{r:.4} {h:.4}"), h),
            DistractorShape::Sphere(r) => ("sphere", format!("{r:.4}"), r),
        };
        let _ = write!(
            w,
            "\n<geom name=\"distractor{i}\" type=\"{ty}\" pos=\"{:.4} {:.4} {:.4}\" size=\"{size}\" rgba=\"{:.3} {:.3} {:.3} 1\" contype=\"0\" conaffinity=\"0\"/>",
            dis.xy[0],
            dis.xy[1],
            base + half_h,
            dis.rgba[0],
            dis.rgba[1],
            dis.rgba[2]
        );
    }
}

/// Solver options of a scene with the cable: with ~110 degrees of freedom in one chain, dense
/// constraint Jacobians make a step about 2.5× cheaper than the sparse ones MuJoCo picks.
/// (Scenes without a cable keep their options, so they step exactly as before.)
const CABLE_OPTIONS: &str = " jacobian=\"dense\"";

/// Mass of one cable link (kg): a light cable, under 30 g in all.
const CABLE_LINK_MASS: f64 = 0.001;

/// Sliding friction of the cable's jacket on the board and the post (a PVC jacket on smooth
/// surfaces). Without the links' `priority`, MuJoCo would take the larger of the two geoms'
/// coefficients, the board's and the post's default 1: wound cable then holds by the capstan
/// effect (tension × e^(μ·angle), 535× per turn at μ = 1), so the part still lying between
/// the socket and the post cannot be drawn in and the wrap runs out of cable after about a
/// turn. At 0.3 (6.6× per turn) winding still draws that cable in round the first loops.
const CABLE_FRICTION: f64 = 0.3;

/// The cable: a chain of capsule links on ball joints from the socket, ending in the plug,
/// lying straight along +x until [`crate::Sim`] lays it out as its [`CableStart`] says. The
/// links touch the world but not each other: that saves most of the contacts, and loops
/// around the post count as wrapped without resting on one another.
fn cable_xml(a: &Appearance) -> String {
    let mut w = String::new();
    let [sx, sy] = CABLE_SOCKET;
    let z = BOARD_TOP + CABLE_RADIUS;
    let colour = rgb(a.cable_rgb);
    let _ = write!(
        w,
        "\n<geom name=\"cable_socket\" type=\"box\" pos=\"{sx:.4} {sy:.4} {:.4}\" size=\"0.012 0.012 0.008\" rgba=\"0.12 0.12 0.12 1\" contype=\"0\" conaffinity=\"0\"/>",
        BOARD_TOP + 0.008
    );
    for i in 0..CABLE_LINKS {
        let pos = if i == 0 {
            format!("{sx:.4} {sy:.4} {z:.4}")
        } else {
            format!("{CABLE_LINK_LEN} 0 0")
        };
        // Armature and damping keep the light links stable at 500 Hz; no stiffness: a
        // limp cable, as a user's charging cable. Priority: the cable's own friction
        // decides its contacts (see CABLE_FRICTION).
        let _ = write!(
            w,
            "\n<body name=\"cable{i}\" pos=\"{pos}\">\
             \n  <joint name=\"cable{i}\" type=\"ball\" damping=\"0.00005\" armature=\"0.000001\"/>\
             \n  <geom name=\"cable{i}\" type=\"capsule\" fromto=\"0 0 0 {CABLE_LINK_LEN} 0 0\" size=\"{CABLE_RADIUS}\" mass=\"{CABLE_LINK_MASS}\" rgba=\"{colour}\" contype=\"2\" conaffinity=\"1\" priority=\"1\" friction=\"{CABLE_FRICTION} 0.005 0.0001\"/>"
        );
    }
    let [hx, hy, hz] = PLUG_HALF;
    // The plug stands upright on the last link's end, on a ball joint there: the cable pulls
    // it through that point and cannot twist it out of the fingers. Its foot rests on the
    // surface the cable lies on.
    let _ = write!(
        w,
        "\n<body name=\"cable_plug\" pos=\"{CABLE_LINK_LEN} 0 0\">\
         \n  <joint name=\"cable_plug\" type=\"ball\" damping=\"0.00005\" armature=\"0.000001\"/>\
         \n  <geom name=\"cable_plug\" type=\"box\" pos=\"{hx:.4} 0 {:.4}\" size=\"{hx} {hy} {hz}\" mass=\"0.03\" rgba=\"0.1 0.1 0.1 1\" contype=\"2\" conaffinity=\"1\" friction=\"1.5 0.02 0.002\" condim=\"4\"/>\
         \n</body>",
        hz - CABLE_RADIUS
    );
    for _ in 0..CABLE_LINKS {
        w.push_str("\n</body>");
    }
    w.push('\n');
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn board_state_names_and_conflicts() {
        let s = BoardState {
            door_open: true,
            peg: None,
            probe: Some(Slot::B),
        };
        assert_eq!(s.name(), "door-open_peg-none_probe-B");
        assert!(BoardState {
            door_open: false,
            peg: Some(Slot::B),
            probe: Some(Slot::B)
        }
        .validate()
        .is_err());
        assert!(BoardState::default().validate().is_ok());
    }

    #[test]
    fn only_a_cable_scene_has_the_cable_and_it_changes_nothing_else() {
        let plain = scene_xml(&SceneConfig::default()).expect("run .ci/setup.sh first");
        assert!(!plain.contains("name=\"cable"));
        let with = scene_xml(&SceneConfig {
            cable: Some(CableStart::Hooked),
            ..SceneConfig::default()
        })
        .unwrap();
        let cable = cable_xml(&Appearance::nominal());
        assert_eq!(cable.matches("type=\"ball\"").count(), CABLE_LINKS + 1);
        assert_eq!(
            with.replacen(&cable, "", 1).replacen(CABLE_OPTIONS, "", 1),
            plain
        );
    }

    #[test]
    fn missing_fr3_names_the_setup() {
        let config = SceneConfig {
            fr3_dir: Some("/nonexistent/fr3".into()),
            ..SceneConfig::default()
        };
        let e = scene_xml(&config).unwrap_err().to_string();
        assert!(e.contains(".ci/setup.sh"), "{e}");
    }
}
