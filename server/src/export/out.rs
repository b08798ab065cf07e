//! The MCAP file an export writes: its schemas and channels, and each item as the messages
//! it makes, in zstd chunks.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use prost::Message;
use prost_types::Timestamp;
use seeswitch_proto::foxglove::{self as fg, log::Level};

use super::plan::{Item, Planned};
use super::{text, ExportError};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Pose, Sample};
use seeswitch_domain::session::{CameraIntrinsics, SessionEvent, Step};
use seeswitch_store::BlobStore;

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Exported {
    /// Frames written (one per recorded observation and per demonstration sample).
    pub frames: u64,
    /// Messages written on all topics.
    pub messages: u64,
}

/// The robot's base frame, its end effector's, and the eye-in-hand camera's.
const BASE: &str = "base";
const END_EFFECTOR: &str = "end_effector";
const CAMERA: &str = "eye_in_hand";

/// The topics of an export.
#[derive(Clone, Copy)]
struct Channels {
    image: u16,
    /// The camera's intrinsics, once per session that gave them.
    calibration: u16,
    pose: u16,
    tf: u16,
    gripper: u16,
    steps: u16,
    decisions: u16,
    session: u16,
    anomalies: u16,
    /// A task's demonstrations and recoveries, and its events.
    taught_image: u16,
    taught_pose: u16,
    taught_gripper: u16,
    task: u16,
}

/// An MCAP file being written.
pub(super) struct McapOut<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: Channels,
    sequence: u32,
    /// The camera's place on the end effector is written once, with the first frame.
    camera_mounted: bool,
    exported: Exported,
}

/// The eye-in-hand camera's intrinsics as Foxglove's calibration: no distortion, `K` the
/// pinhole matrix, `R` the identity, `P` = `K` with a zero fourth column.
fn calibration(ns: u64, c: &CameraIntrinsics) -> fg::CameraCalibration {
    fg::CameraCalibration {
        timestamp: stamp(ns),
        frame_id: CAMERA.into(),
        width: c.width,
        height: c.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// `pose` (`w x y z` quaternion) as Foxglove's pose in the base frame.
fn pose_in_base(ns: u64, pose: Pose) -> fg::PoseInFrame {
    let [x, y, z] = pose.position;
    let [w, qx, qy, qz] = pose.orientation;
    fg::PoseInFrame {
        timestamp: stamp(ns),
        frame_id: BASE.into(),
        pose: Some(fg::Pose {
            position: Some(fg::Vector3 { x, y, z }),
            orientation: Some(fg::Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w,
            }),
        }),
    }
}

fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp {
        seconds: (ns / 1_000_000_000) as i64,
        nanos: (ns % 1_000_000_000) as i32,
    })
}

impl<W: Write + Seek> McapOut<W> {
    /// Starts the file: `metadata`, then every schema and channel.
    pub(super) fn create(out: W, metadata: BTreeMap<String, String>) -> Result<Self, ExportError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(out)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "seeswitch.export".into(),
            metadata,
        })?;
        let none = BTreeMap::new();
        let mut channel = |topic: &str, name: &str, descriptors: &[u8]| {
            let id = writer.add_schema(name, "protobuf", descriptors)?;
            writer.add_channel(id, topic, "protobuf", &none)
        };
        let (fox, ours) = (
            seeswitch_proto::FOXGLOVE_DESCRIPTOR_SET,
            seeswitch_proto::FILE_DESCRIPTOR_SET,
        );
        let channels = Channels {
            image: channel("/eye_in_hand/image", "foxglove.CompressedImage", fox)?,
            calibration: channel(
                "/eye_in_hand/calibration",
                "foxglove.CameraCalibration",
                fox,
            )?,
            pose: channel("/robot/pose", "foxglove.PoseInFrame", fox)?,
            tf: channel("/tf", "foxglove.FrameTransforms", fox)?,
            gripper: channel("/robot/gripper", "foxglove.JointStates", fox)?,
            steps: channel("/seeswitch/steps", "seeswitch.v1.SessionStep", ours)?,
            decisions: channel("/seeswitch/decisions", "foxglove.Log", fox)?,
            session: channel("/seeswitch/session", "foxglove.Log", fox)?,
            anomalies: channel("/seeswitch/anomalies", "foxglove.Log", fox)?,
            taught_image: channel("/teaching/image", "foxglove.CompressedImage", fox)?,
            taught_pose: channel("/teaching/pose", "foxglove.PoseInFrame", fox)?,
            taught_gripper: channel("/teaching/gripper", "foxglove.JointStates", fox)?,
            task: channel("/seeswitch/task", "foxglove.Log", fox)?,
        };
        Ok(McapOut {
            writer,
            channels,
            sequence: 0,
            camera_mounted: false,
            exported: Exported::default(),
        })
    }

    /// Writes `message` on `channel` at `ns`.
    fn write(&mut self, channel: u16, ns: u64, message: &impl Message) -> Result<(), ExportError> {
        self.sequence += 1;
        self.exported.messages += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.writer
            .write_to_known_channel(&header, &message.encode_to_vec())?;
        Ok(())
    }

    /// A line of `name` at `ns` on `channel`.
    fn log(
        &mut self,
        channel: u16,
        ns: u64,
        level: Level,
        name: &str,
        line: String,
    ) -> Result<(), ExportError> {
        let log = fg::Log {
            timestamp: stamp(ns),
            level: level as i32,
            message: line,
            name: name.to_string(),
            file: String::new(),
            line: 0,
        };
        self.write(channel, ns, &log)
    }

    /// Writes what `p` makes.
    pub(super) fn put(&mut self, blobs: &dyn BlobStore, p: &Planned) -> Result<(), ExportError> {
        let (ns, source) = (p.ns, &*p.source);
        match &p.item {
            Item::Step(s) => self.put_step(blobs, ns, s, source),
            Item::Taught(s) => self.put_taught(blobs, ns, s),
            Item::Event(e) => {
                if let SessionEvent::ExecutionStarted {
                    camera: Some(c), ..
                } = e
                {
                    self.write(self.channels.calibration, ns, &calibration(ns, c))?;
                }
                let ch = self.channels.session;
                self.log(ch, ns, Level::Info, source, text::event_line(e))
            }
            Item::TaskEvent(line) => {
                let ch = self.channels.task;
                self.log(ch, ns, Level::Info, source, line.clone())
            }
            Item::Anomaly(a) => {
                let line = format!(
                    "anomaly {} raised on {} at t={} (score {:.3})",
                    a.anomaly, a.part, a.t, a.score
                );
                let ch = self.channels.anomalies;
                self.log(ch, ns, Level::Warning, source, line)
            }
        }
    }

    /// One observation: its frame, the arm's pose and transform, the gripper, the step whole
    /// and its decision as a line.
    fn put_step(
        &mut self,
        blobs: &dyn BlobStore,
        ns: u64,
        s: &Step,
        session: &str,
    ) -> Result<(), ExportError> {
        self.put_frame(blobs, self.channels.image, ns, s.frame)?;
        self.put_pose(ns, s.pose)?;
        self.put_gripper(self.channels.gripper, ns, s.gripper)?;
        let step = crate::codec::session::step_to_pb(s.clone());
        self.write(self.channels.steps, ns, &step)?;
        let (line, raised) = text::step_line(s);
        let level = if raised { Level::Warning } else { Level::Info };
        self.log(self.channels.decisions, ns, level, session, line)
    }

    /// One sample of a demonstration: its frame, pose and gripper, on the teaching topics.
    fn put_taught(
        &mut self,
        blobs: &dyn BlobStore,
        ns: u64,
        s: &Sample,
    ) -> Result<(), ExportError> {
        self.put_frame(blobs, self.channels.taught_image, ns, s.frame)?;
        let pose = pose_in_base(ns, s.pose);
        self.write(self.channels.taught_pose, ns, &pose)?;
        self.put_gripper(self.channels.taught_gripper, ns, s.gripper)
    }

    /// The frame `digest`, read from the blob store now, on `channel`.
    fn put_frame(
        &mut self,
        blobs: &dyn BlobStore,
        channel: u16,
        ns: u64,
        digest: Digest,
    ) -> Result<(), ExportError> {
        let frame = blobs
            .get_blob(&digest)?
            .ok_or(ExportError::MissingBlob(digest))?;
        let format = if frame.starts_with(b"\x89PNG") {
            "png"
        } else {
            "jpeg"
        };
        let image = fg::CompressedImage {
            timestamp: stamp(ns),
            frame_id: CAMERA.into(),
            data: frame,
            format: format.into(),
        };
        self.write(channel, ns, &image)?;
        self.exported.frames += 1;
        Ok(())
    }

    /// The gripper's state on `channel`.
    fn put_gripper(&mut self, channel: u16, ns: u64, gripper: f64) -> Result<(), ExportError> {
        let joints = fg::JointStates {
            timestamp: stamp(ns),
            joints: vec![fg::JointState {
                name: "gripper".into(),
                position: gripper,
            }],
        };
        self.write(channel, ns, &joints)
    }

    /// The arm's pose in the base frame, and the same as the transform base → end effector
    /// (with, the first time, end effector → camera).
    fn put_pose(&mut self, ns: u64, pose: Pose) -> Result<(), ExportError> {
        let in_base = pose_in_base(ns, pose);
        self.write(self.channels.pose, ns, &in_base)?;
        let (translation, rotation) = in_base
            .pose
            .map(|p| (p.position, p.orientation))
            .unwrap_or_default();
        let mut transforms = vec![fg::FrameTransform {
            timestamp: stamp(ns),
            parent_frame_id: BASE.into(),
            child_frame_id: END_EFFECTOR.into(),
            translation,
            rotation,
        }];
        if !self.camera_mounted {
            // The camera rides on the end effector; its offset is not recorded, so identity.
            transforms.push(fg::FrameTransform {
                timestamp: stamp(ns),
                parent_frame_id: END_EFFECTOR.into(),
                child_frame_id: CAMERA.into(),
                translation: Some(fg::Vector3::default()),
                rotation: Some(fg::Quaternion {
                    w: 1.0,
                    ..Default::default()
                }),
            });
            self.camera_mounted = true;
        }
        self.write(self.channels.tf, ns, &fg::FrameTransforms { transforms })
    }

    /// Ends the file; what was written.
    pub(super) fn finish(mut self) -> Result<Exported, ExportError> {
        self.writer.finish()?;
        Ok(self.exported)
    }
}
