//! The messages a demonstration is made of, in either encoding a recording comes in: ROS 2
//! (`ros2msg` schemas, CDR messages) or Foxglove's protobuf schemas. Each decodes to what the
//! importer needs: a stamp and a frame, a pose, or a gripper state.

use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use prost::Message;
use seeswitch_proto::foxglove as fg;
use seeswitch_switcher::frame::{MAX_PIXELS, MAX_SIDE, MIN_SIDE};

use super::cdr::{self, CdrError};

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stream {
    /// The eye-in-hand camera.
    Image,
    /// The end effector's pose in the base frame.
    Pose,
    /// The gripper.
    Gripper,
}

impl Stream {
    /// As a person names it.
    pub fn name(self) -> &'static str {
        match self {
            Stream::Image => "image",
            Stream::Pose => "pose",
            Stream::Gripper => "gripper",
        }
    }

    /// The command-line flag that picks its topic.
    pub fn flag(self) -> &'static str {
        match self {
            Stream::Image => "--image-topic",
            Stream::Pose => "--pose-topic",
            Stream::Gripper => "--gripper-topic",
        }
    }
}

/// A schema the importer reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Schema {
    /// `sensor_msgs/msg/CompressedImage`, CDR.
    RosCompressedImage,
    /// `sensor_msgs/msg/Image`, CDR.
    RosImage,
    /// `geometry_msgs/msg/PoseStamped`, CDR.
    RosPoseStamped,
    /// `sensor_msgs/msg/JointState`, CDR.
    RosJointState,
    /// `foxglove.CompressedImage`, protobuf.
    FoxgloveCompressedImage,
    /// `foxglove.RawImage`, protobuf.
    FoxgloveRawImage,
    /// `foxglove.PoseInFrame`, protobuf.
    FoxglovePoseInFrame,
    /// `foxglove.JointStates`, protobuf.
    FoxgloveJointStates,
}

/// The schemas the importer reads, by name, as a message lists them.
pub const KNOWN_SCHEMAS: &str = "sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image, \
     geometry_msgs/msg/PoseStamped, sensor_msgs/msg/JointState (CDR); foxglove.CompressedImage, \
     foxglove.RawImage, foxglove.PoseInFrame, foxglove.JointStates (protobuf)";

impl Schema {
    /// The schema of a channel whose schema is `name` and whose messages are encoded as
    /// `message_encoding`; `None` when the importer does not read it.
    pub fn of(name: &str, message_encoding: &str) -> Option<Schema> {
        // rosbag2 names a type either way: `sensor_msgs/msg/Image` or `sensor_msgs/Image`.
        let ros = name.replacen("/msg/", "/", 1);
        match (message_encoding, ros.as_str()) {
            ("cdr", "sensor_msgs/CompressedImage") => Some(Schema::RosCompressedImage),
            ("cdr", "sensor_msgs/Image") => Some(Schema::RosImage),
            ("cdr", "geometry_msgs/PoseStamped") => Some(Schema::RosPoseStamped),
            ("cdr", "sensor_msgs/JointState") => Some(Schema::RosJointState),
            ("protobuf", "foxglove.CompressedImage") => Some(Schema::FoxgloveCompressedImage),
            ("protobuf", "foxglove.RawImage") => Some(Schema::FoxgloveRawImage),
            ("protobuf", "foxglove.PoseInFrame") => Some(Schema::FoxglovePoseInFrame),
            ("protobuf", "foxglove.JointStates") => Some(Schema::FoxgloveJointStates),
            _ => None,
        }
    }

    /// What its topic carries.
    pub fn stream(self) -> Stream {
        match self {
            Schema::RosCompressedImage
            | Schema::RosImage
            | Schema::FoxgloveCompressedImage
            | Schema::FoxgloveRawImage => Stream::Image,
            Schema::RosPoseStamped | Schema::FoxglovePoseInFrame => Stream::Pose,
            Schema::RosJointState | Schema::FoxgloveJointStates => Stream::Gripper,
        }
    }
}

/// Why a message does not decode to what its schema promises.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Not valid CDR for its ROS 2 type.
    #[error("not a valid CDR message of its type: {0}")]
    Cdr(#[from] CdrError),
    /// Not valid protobuf for its Foxglove type.
    #[error("not a valid protobuf message of its type: {0}")]
    Protobuf(String),
    /// A message without the part the importer needs.
    #[error("{0}")]
    Missing(&'static str),
    /// Raw pixels the importer cannot turn into a frame.
    #[error("raw image: {0}")]
    RawImage(String),
    /// No joint of a joint state is the gripper's.
    #[error(
        "no gripper joint among {names:?}: name the gripper's joints with --gripper-joint \
         (their positions are summed, e.g. a Franka hand's two fingers give its width)"
    )]
    NoGripperJoint {
        /// The joints the message has.
        names: Vec<String>,
    },
}

/// A pose as the importer reads it: position (m) and a quaternion w x y z (not yet checked).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseReading {
    /// x y z.
    pub position: [f64; 3],
    /// w x y z.
    pub orientation: [f64; 4],
}

/// Which joints of a joint state make the gripper's value.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GripperJoints {
    /// A joint named `gripper` (as this project's own recordings have), else the sum of the
    /// joints whose names contain `finger` (a Franka hand: its width).
    Auto,
    /// The sum of these joints' positions.
    Named(Vec<String>),
}

/// The stamp a message carries itself (ns since the epoch; 0 when it has none).
pub fn stamp(schema: Schema, data: &[u8]) -> Result<i64, DecodeError> {
    Ok(match schema {
        Schema::RosCompressedImage | Schema::RosImage => {
            cdr::header(&mut cdr::CdrReader::new(data)?)?.stamp_ns
        }
        Schema::RosPoseStamped | Schema::FoxglovePoseInFrame => pose(schema, data)?.0,
        Schema::RosJointState | Schema::FoxgloveJointStates => joints(schema, data)?.0,
        Schema::FoxgloveCompressedImage => {
            fox_stamp(decode::<fg::CompressedImage>(data)?.timestamp)
        }
        Schema::FoxgloveRawImage => fox_stamp(decode::<fg::RawImage>(data)?.timestamp),
    })
}

/// A frame message's stamp and its image as PNG or JPEG (compressed images as they are; raw
/// pixels encoded as PNG).
pub fn frame(schema: Schema, data: &[u8]) -> Result<(i64, Vec<u8>), DecodeError> {
    match schema {
        Schema::RosCompressedImage => {
            let m = cdr::compressed_image(data)?;
            Ok((m.header.stamp_ns, m.data.to_vec()))
        }
        Schema::FoxgloveCompressedImage => {
            let m = decode::<fg::CompressedImage>(data)?;
            Ok((fox_stamp(m.timestamp), m.data))
        }
        Schema::RosImage => {
            let m = cdr::image(data)?;
            let raw = Raw {
                width: m.width,
                height: m.height,
                step: m.step,
                encoding: m.encoding,
                data: m.data,
            };
            Ok((m.header.stamp_ns, raw.to_png()?))
        }
        Schema::FoxgloveRawImage => {
            let m = decode::<fg::RawImage>(data)?;
            let raw = Raw {
                width: m.width,
                height: m.height,
                step: m.step,
                encoding: &m.encoding,
                data: &m.data,
            };
            Ok((fox_stamp(m.timestamp), raw.to_png()?))
        }
        _ => Err(DecodeError::Missing("not an image")),
    }
}

/// A pose message's stamp and pose.
pub fn pose(schema: Schema, data: &[u8]) -> Result<(i64, PoseReading), DecodeError> {
    match schema {
        Schema::RosPoseStamped => {
            let m = cdr::pose_stamped(data)?;
            let [x, y, z, w] = m.orientation_xyzw;
            let reading = PoseReading {
                position: m.position,
                orientation: [w, x, y, z],
            };
            Ok((m.header.stamp_ns, reading))
        }
        Schema::FoxglovePoseInFrame => {
            let m = decode::<fg::PoseInFrame>(data)?;
            let p = m
                .pose
                .ok_or(DecodeError::Missing("a PoseInFrame without its pose"))?;
            let v = p.position.unwrap_or_default();
            let q = p
                .orientation
                .ok_or(DecodeError::Missing("a pose without its orientation"))?;
            let reading = PoseReading {
                position: [v.x, v.y, v.z],
                orientation: [q.w, q.x, q.y, q.z],
            };
            Ok((fox_stamp(m.timestamp), reading))
        }
        _ => Err(DecodeError::Missing("not a pose")),
    }
}

/// A joint-state message's stamp and the gripper's value: the sum of `which` joints.
pub fn gripper(
    schema: Schema,
    data: &[u8],
    which: &GripperJoints,
) -> Result<(i64, f64), DecodeError> {
    let (stamp, named) = joints(schema, data)?;
    let picked: Vec<f64> = match which {
        GripperJoints::Named(names) => names
            .iter()
            .filter_map(|n| named.iter().find(|(j, _)| j == n).map(|(_, p)| *p))
            .collect(),
        GripperJoints::Auto => match named.iter().find(|(j, _)| j == "gripper") {
            Some((_, p)) => vec![*p],
            None => named
                .iter()
                .filter(|(j, _)| j.contains("finger"))
                .map(|(_, p)| *p)
                .collect(),
        },
    };
    let wanted = match which {
        GripperJoints::Named(names) => names.len(),
        GripperJoints::Auto => picked.len().max(1),
    };
    if picked.len() != wanted {
        return Err(DecodeError::NoGripperJoint {
            names: named.into_iter().map(|(j, _)| j).collect(),
        });
    }
    Ok((stamp, picked.iter().sum()))
}

/// A joint-state message's stamp and its joints' names and positions.
fn joints(schema: Schema, data: &[u8]) -> Result<(i64, Vec<(String, f64)>), DecodeError> {
    match schema {
        Schema::RosJointState => {
            let m = cdr::joint_state(data)?;
            if m.position.len() != m.name.len() {
                return Err(DecodeError::Missing(
                    "a joint state with a different number of names and positions",
                ));
            }
            let named = m.name.iter().map(|n| n.to_string()).zip(m.position);
            Ok((m.header.stamp_ns, named.collect()))
        }
        Schema::FoxgloveJointStates => {
            let m = decode::<fg::JointStates>(data)?;
            let named = m.joints.into_iter().map(|j| (j.name, j.position));
            Ok((fox_stamp(m.timestamp), named.collect()))
        }
        _ => Err(DecodeError::Missing("not a joint state")),
    }
}

fn decode<M: Message + Default>(data: &[u8]) -> Result<M, DecodeError> {
    M::decode(data).map_err(|e| DecodeError::Protobuf(e.to_string()))
}

/// A protobuf timestamp in ns since the epoch (0 when absent).
fn fox_stamp(t: Option<prost_types::Timestamp>) -> i64 {
    t.map_or(0, |t| {
        t.seconds
            .saturating_mul(1_000_000_000)
            .saturating_add(i64::from(t.nanos))
    })
}

/// Raw pixels, as a ROS 2 `Image` or a Foxglove `RawImage` carries them.
struct Raw<'a> {
    width: u32,
    height: u32,
    step: u32,
    encoding: &'a str,
    data: &'a [u8],
}

impl Raw<'_> {
    /// The pixels as PNG (8-bit RGB or gray), after checking sizes before any allocation.
    fn to_png(&self) -> Result<Vec<u8>, DecodeError> {
        let bad = |why: String| DecodeError::RawImage(why);
        let (channels, order): (usize, &[usize]) = match self.encoding {
            "rgb8" => (3, &[0, 1, 2]),
            "bgr8" => (3, &[2, 1, 0]),
            "rgba8" => (4, &[0, 1, 2]),
            "bgra8" => (4, &[2, 1, 0]),
            "mono8" | "8UC1" => (1, &[0]),
            other => {
                return Err(bad(format!(
                    "encoding {other:?} is not 8-bit colour or gray (rgb8, bgr8, rgba8, bgra8, \
                     mono8)"
                )))
            }
        };
        let (w, h) = (self.width, self.height);
        if w < MIN_SIDE || h < MIN_SIDE || w > MAX_SIDE || h > MAX_SIDE {
            return Err(bad(format!(
                "{w}×{h}: each side must be {MIN_SIDE}..={MAX_SIDE} pixels"
            )));
        }
        if u64::from(w) * u64::from(h) > MAX_PIXELS {
            return Err(bad(format!("{w}×{h} exceeds {MAX_PIXELS} pixels")));
        }
        let row = w as usize * channels;
        let step = self.step as usize;
        let needed = step * (h as usize - 1) + row;
        if step < row || self.data.len() < needed {
            return Err(bad(format!(
                "{w}×{h} {} needs rows of {row} bytes at a step of at least that ({step} given) \
                 and {needed} bytes ({} given)",
                self.encoding,
                self.data.len()
            )));
        }
        let mut pixels = Vec::with_capacity(w as usize * h as usize * order.len());
        for y in 0..h as usize {
            for px in self.data[y * step..y * step + row].chunks_exact(channels) {
                pixels.extend(order.iter().map(|&c| px[c]));
            }
        }
        let colour = if order.len() == 3 {
            ExtendedColorType::Rgb8
        } else {
            ExtendedColorType::L8
        };
        let mut png = Vec::new();
        PngEncoder::new(&mut png)
            .write_image(&pixels, w, h, colour)
            .map_err(|e| bad(e.to_string()))?;
        Ok(png)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_are_known_by_either_ros_spelling_and_only_with_their_encoding() {
        assert_eq!(
            Schema::of("sensor_msgs/msg/Image", "cdr"),
            Some(Schema::RosImage)
        );
        assert_eq!(
            Schema::of("sensor_msgs/Image", "cdr"),
            Some(Schema::RosImage)
        );
        assert_eq!(Schema::of("sensor_msgs/msg/Image", "json"), None);
        assert_eq!(Schema::of("foxglove.CompressedImage", "json"), None);
        assert_eq!(
            Schema::of("foxglove.JointStates", "protobuf").map(Schema::stream),
            Some(Stream::Gripper)
        );
    }

    fn joint_states(joints: &[(&str, f64)]) -> Vec<u8> {
        fg::JointStates {
            timestamp: Some(prost_types::Timestamp {
                seconds: 2,
                nanos: 5,
            }),
            joints: joints
                .iter()
                .map(|(n, p)| fg::JointState {
                    name: n.to_string(),
                    position: *p,
                })
                .collect(),
        }
        .encode_to_vec()
    }

    #[test]
    fn the_gripper_is_its_own_joint_or_the_fingers_summed_or_the_named_joints() {
        let s = Schema::FoxgloveJointStates;
        let ours = joint_states(&[("gripper", 0.7)]);
        assert_eq!(
            gripper(s, &ours, &GripperJoints::Auto).unwrap(),
            (2_000_000_005, 0.7)
        );
        let franka = joint_states(&[("fr3_finger_joint1", 0.02), ("fr3_finger_joint2", 0.02)]);
        assert_eq!(gripper(s, &franka, &GripperJoints::Auto).unwrap().1, 0.04);
        let named = GripperJoints::Named(vec!["fr3_finger_joint1".into()]);
        assert_eq!(gripper(s, &franka, &named).unwrap().1, 0.02);
        let arm = joint_states(&[("fr3_joint1", 0.3)]);
        assert!(matches!(
            gripper(s, &arm, &GripperJoints::Auto),
            Err(DecodeError::NoGripperJoint { names }) if names == ["fr3_joint1"]
        ));
        let missing = GripperJoints::Named(vec!["hand".into()]);
        assert!(gripper(s, &franka, &missing).is_err());
    }

    #[test]
    fn raw_pixels_become_png_in_rgb_order_and_bad_sizes_are_refused() {
        let (w, h) = (16u32, 16u32);
        // bgr8 with 2 bytes of row padding: blue everywhere.
        let step = w * 3 + 2;
        let mut data = vec![0u8; (step * h) as usize];
        for y in 0..h as usize {
            for x in 0..w as usize {
                data[y * step as usize + x * 3] = 255;
            }
        }
        let raw = Raw {
            width: w,
            height: h,
            step,
            encoding: "bgr8",
            data: &data,
        };
        let png = raw.to_png().unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(3, 5).0, [0, 0, 255]);
        let short = Raw {
            data: &data[..100],
            ..raw
        };
        assert!(short.to_png().is_err());
        let huge = Raw {
            width: 1 << 20,
            ..raw
        };
        assert!(huge.to_png().is_err());
        let depth = Raw {
            encoding: "16UC1",
            ..raw
        };
        assert!(depth.to_png().is_err());
    }
}
