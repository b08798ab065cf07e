//! The MuJoCo arm as a [`Robot`] the executor drives: what the demo and `bench exec` run.

use seeswitch_client::{Robot, Sensed};
use seeswitch_proto::v1::Sample;
use seeswitch_sim::{RgbImage, Sim, SimError, SimSample};

/// Encodes a simulator frame as PNG (what the robot streams).
pub fn png(img: &RgbImage) -> anyhow::Result<Vec<u8>> {
    Ok(seeswitch_switcher::frame::encode_png(
        img.width(),
        img.height(),
        3,
        img.as_raw(),
    )?)
}

/// A scripted demonstration as the samples a teacher streams.
pub fn samples(recorded: &[SimSample]) -> anyhow::Result<Vec<Sample>> {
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
        let frame = png(&img).map_err(|e| SimError::Render(e.to_string()))?;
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
            &seeswitch_sim::Pose {
                pos: position,
                quat: orientation,
            },
            gripper,
        );
        Ok(())
    }
}

/// The board with the peg at `slot` (the peg-pick lesson's scenes).
pub fn peg_board(slot: seeswitch_sim::Slot) -> seeswitch_sim::BoardState {
    seeswitch_sim::BoardState {
        door_open: false,
        peg: Some(slot),
        probe: None,
    }
}

/// The board with the probe at `l_A` behind a door, open or closed (probe measure's scenes).
pub fn probe_board(door_open: bool) -> seeswitch_sim::BoardState {
    seeswitch_sim::BoardState {
        door_open,
        peg: None,
        probe: Some(seeswitch_sim::Slot::A),
    }
}
