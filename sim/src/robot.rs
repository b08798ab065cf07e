//! The MuJoCo arm as a [`Robot`] the client's executor drives: what the demo, `seeswitch
//! robot sim` and `bench exec` run (feature `robot`).

use image::ImageEncoder;
use seeswitch_client::{Robot, Sensed};
use seeswitch_proto::v1::Sample;

use crate::{RgbImage, Sim, SimError, SimSample};

/// Encodes a simulator frame as PNG (what the robot streams).
pub fn png(img: &RgbImage) -> Result<Vec<u8>, SimError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| SimError::Render(format!("encoding a frame as PNG: {e}")))?;
    Ok(out)
}

/// A scripted demonstration as the samples a teacher streams.
pub fn samples(recorded: &[SimSample]) -> Result<Vec<Sample>, SimError> {
    recorded
        .iter()
        .enumerate()
        .map(|(i, s)| {
            Ok(Sample {
                t: i as u32,
                position: s.pose[..3].to_vec(),
                orientation: s.pose[3..].to_vec(),
                // The gripper as the robot reports it (the FR3's opening, m).
                gripper: s.gripper,
                frame: png(&s.frame)?,
            })
        })
        .collect()
}

/// The simulated FR3: senses by rendering its eye-in-hand camera, commands by one control
/// period of Cartesian tracking. Keeps the first `keep` frames it rendered, for reports.
pub struct SimRobot<'a> {
    sim: &'a mut Sim,
    keep: usize,
    /// Frames rendered so far (at most `keep`).
    pub frames: Vec<RgbImage>,
    /// The same frames, PNG-encoded as they were streamed.
    pub encoded: Vec<Vec<u8>>,
}

impl<'a> SimRobot<'a> {
    /// The robot over `sim`, keeping up to `keep` frames.
    pub fn new(sim: &'a mut Sim, keep: usize) -> Self {
        SimRobot {
            sim,
            keep,
            frames: Vec::new(),
            encoded: Vec::new(),
        }
    }
}

impl Robot for SimRobot<'_> {
    type Error = SimError;
    fn sense(&mut self) -> Result<Sensed, SimError> {
        let img = self.sim.render_eye()?;
        let frame = png(&img)?;
        if self.frames.len() < self.keep {
            self.frames.push(img);
            self.encoded.push(frame.clone());
        }
        let s = self.sim.state();
        Ok(Sensed {
            frame,
            position: s.pose.pos,
            orientation: s.pose.quat,
            gripper: s.gripper,
        })
    }
    fn command(
        &mut self,
        position: [f64; 3],
        orientation: [f64; 4],
        gripper: f64,
    ) -> Result<(), SimError> {
        self.sim.step_towards(
            &crate::Pose {
                pos: position,
                quat: orientation,
            },
            gripper,
        );
        Ok(())
    }
}

/// The board with the peg at `slot` (the peg-pick lesson's scenes).
pub fn peg_board(slot: crate::Slot) -> crate::BoardState {
    crate::BoardState {
        door_open: false,
        peg: Some(slot),
        probe: None,
    }
}

/// The board with the probe at `l_A` behind a door, open or closed (probe measure's scenes).
pub fn probe_board(door_open: bool) -> crate::BoardState {
    crate::BoardState {
        door_open,
        peg: None,
        probe: Some(crate::Slot::A),
    }
}
