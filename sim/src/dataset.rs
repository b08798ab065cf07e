//! The dataset of the paper's controlled experiment (Sec. V-A): the 8 board states from door
//! open/closed × peg at `l_A`/absent × probe at `l_B`/absent; for each, one demonstration and
//! N test executions, written as PNG frames plus poses (CSV) and a JSON manifest.
//!
//! Every recording starts at home and first looks over the board (the decision state the
//! Switcher must resolve: which of the 8 states is this?), then does the variant's task —
//! peg pick when the peg is there, else probe measure when the probe is there, else back
//! home. A test execution replays the demonstration's poses and gripper (thresholded to
//! open/closed, as an executor commands it) at 20 Hz on a fresh scene of the same state.

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::control::{Pose, GRIPPER_MAX};
use crate::demonstrator::{Demonstrator, NoiseConfig, SimSample};
use crate::scene::{BoardState, SceneConfig, Slot};
use crate::simulator::Sim;
use crate::task::Task;
use crate::variation::VariationConfig;
use crate::SimError;

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlledDatasetConfig {
    /// Seed of everything (appearance per recording, demonstrator noise).
    pub seed: u64,
    /// The board states to record (default: all 8 of [`controlled_states`]).
    pub states: Vec<BoardState>,
    /// Test executions per state (the paper: 5).
    pub executions: usize,
    /// Appearance variation between recordings (the paper's setup: none).
    pub variation: VariationConfig,
    /// Demonstrator noise.
    pub noise: NoiseConfig,
    /// The FR3 model folder (`None`: as [`SceneConfig::fr3_dir`]).
    pub fr3_dir: Option<PathBuf>,
}

impl Default for ControlledDatasetConfig {
    /// Seed 0, the 8 states, 5 executions each, no appearance variation, default noise.
    fn default() -> Self {
        ControlledDatasetConfig {
            seed: 0,
            states: controlled_states(),
            executions: 5,
            variation: VariationConfig::default(),
            noise: NoiseConfig::default(),
            fr3_dir: None,
        }
    }
}

/// One written recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingSummary {
    /// Folder, relative to the dataset root.
    pub dir: String,
    /// Samples (= frames).
    pub samples: usize,
    /// The variant's task goal was reached (`None`: the variant has no task).
    pub success: Option<bool>,
    /// Index of the first and one past the last sample of the look-over-board dwell: the
    /// decision state's context window.
    pub decision_window: [usize; 2],
}

/// One board state's recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateSummary {
    /// Name, e.g. `door-open_peg-A_probe-none` (the folder).
    pub name: String,
    /// The board state.
    pub board: BoardState,
    /// The variant's task (`None`: nothing to do, return home).
    pub task: Option<Task>,
    /// The demonstration.
    pub demonstration: RecordingSummary,
    /// The test executions.
    pub executions: Vec<RecordingSummary>,
}

/// What was written (also saved as `manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    /// The config.
    pub config: ControlledDatasetConfig,
    /// One entry per board state, in the config's order.
    pub states: Vec<StateSummary>,
}

/// The 8 board states of the controlled experiment.
pub fn controlled_states() -> Vec<BoardState> {
    let mut v = Vec::with_capacity(8);
    for door_open in [false, true] {
        for peg in [Some(Slot::A), None] {
            for probe in [Some(Slot::B), None] {
                v.push(BoardState {
                    door_open,
                    peg,
                    probe,
                });
            }
        }
    }
    v
}

/// The task a state's variant does.
pub fn variant_task(board: &BoardState) -> Option<Task> {
    match (board.peg, board.probe) {
        (Some(_), _) => Some(Task::PegPick),
        (None, Some(_)) => Some(Task::ProbeMeasure),
        (None, None) => None,
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `samples` into `dir`: `frames/NNNNNN.png` and `poses.csv`
/// (`t,x,y,z,qw,qx,qy,qz,gripper,frame`).
pub fn write_recording(dir: &Path, samples: &[SimSample]) -> Result<(), SimError> {
    let frames = dir.join("frames");
    fs::create_dir_all(&frames).map_err(io(&frames))?;
    let csv_path = dir.join("poses.csv");
    let mut csv = String::from("t,x,y,z,qw,qx,qy,qz,gripper,frame\n");
    for (i, s) in samples.iter().enumerate() {
        let name = format!("{i:06}.png");
        let png = frames.join(&name);
        s.frame.save(&png).map_err(|e| SimError::Encode {
            path: png.clone(),
            reason: e.to_string(),
        })?;
        let p = s.pose;
        csv.push_str(&format!(
            "{:.4},{},{},{},{},{},{},{},{},frames/{name}\n",
            s.t, p[0], p[1], p[2], p[3], p[4], p[5], p[6], s.gripper
        ));
    }
    fs::File::create(&csv_path)
        .and_then(|mut f| f.write_all(csv.as_bytes()))
        .map_err(io(&csv_path))
}

/// Replays a recording's poses and gripper at 20 Hz, recording what the robot sees: one
/// test execution. The gripper is commanded closed while the recorded fingers are short of
/// open and not opening (the opening after a release passes through the same widths as the
/// closing before a grasp), open otherwise — binary, as an executor commands a hand.
pub fn replay(sim: &mut Sim, reference: &[SimSample]) -> Result<Vec<SimSample>, SimError> {
    let t0 = sim.time();
    let mut out = Vec::with_capacity(reference.len());
    for (i, r) in reference.iter().enumerate() {
        let next = reference.get(i + 1).map_or(r.gripper, |n| n.gripper);
        let closed = r.gripper < 0.9 * GRIPPER_MAX && next <= r.gripper + 1e-4;
        sim.step_towards(
            &Pose::from_array(r.pose),
            if closed { 0.0 } else { GRIPPER_MAX },
        );
        let s = sim.state();
        out.push(SimSample {
            t: s.time - t0,
            pose: s.pose.to_array(),
            gripper: s.gripper,
            frame: sim.render_eye()?,
        });
    }
    Ok(out)
}

/// Records one variant (look over the board, then its task) from a fresh scene.
fn record_variant(
    sim: &mut Sim,
    board: &BoardState,
    demo: &mut Demonstrator,
) -> Result<(Vec<SimSample>, [usize; 2]), SimError> {
    let start = sim.time();
    let mut samples = demo.look_over_board(sim)?;
    // The dwell at the inspection pose is the last second of the look: 20 samples.
    let window = [samples.len().saturating_sub(20), samples.len()];
    let offset = sim.time() - start;
    let rest = match variant_task(board) {
        Some(Task::PegPick) => demo.peg_pick(sim, board.peg.unwrap_or(Slot::A))?,
        Some(Task::ProbeMeasure) => demo.probe_measure(sim, board.probe.unwrap_or(Slot::B))?,
        Some(Task::CableWrap) => demo.cable_wrap(sim)?,
        None => demo.return_home(sim)?,
    };
    // The task's first sample is the look's last state again.
    samples.extend(rest.into_iter().skip(1).map(|mut s| {
        s.t += offset;
        s
    }));
    Ok((samples, window))
}

/// Generates the controlled-experiment dataset into `out` (created; existing files are
/// overwritten) and returns what it wrote, also saved as `out/manifest.json`. `progress` is
/// called after each recording with (done, total).
pub fn generate_controlled_dataset(
    config: &ControlledDatasetConfig,
    out: &Path,
    mut progress: impl FnMut(usize, usize),
) -> Result<DatasetSummary, SimError> {
    fs::create_dir_all(out).map_err(io(out))?;
    let states = &config.states;
    let total = states.len() * (1 + config.executions);
    let mut done = 0;
    let mut summaries = Vec::new();
    for (si, board) in states.iter().enumerate() {
        let name = board.name();
        let task = variant_task(board);
        let scene = |k: usize| SceneConfig {
            seed: config
                .seed
                .wrapping_mul(1000)
                .wrapping_add((si * 100 + k) as u64),
            board: *board,
            variation: config.variation.clone(),
            fr3_dir: config.fr3_dir.clone(),
            cable: None,
        };
        let mut sim = Sim::new(&scene(0))?;
        let mut demo = Demonstrator::new(config.seed.wrapping_add(si as u64), config.noise);
        let (samples, window) = record_variant(&mut sim, board, &mut demo)?;
        let success = task.map(|t| sim.task_success(t));
        let dir = format!("{name}/demo");
        write_recording(&out.join(&dir), &samples)?;
        done += 1;
        progress(done, total);
        let demonstration = RecordingSummary {
            dir,
            samples: samples.len(),
            success,
            decision_window: window,
        };
        let mut executions = Vec::new();
        for k in 1..=config.executions {
            let mut sim = Sim::new(&scene(k))?;
            let run = replay(&mut sim, &samples)?;
            let dir = format!("{name}/exec_{k:02}");
            write_recording(&out.join(&dir), &run)?;
            executions.push(RecordingSummary {
                dir,
                samples: run.len(),
                success: task.map(|t| sim.task_success(t)),
                decision_window: window,
            });
            done += 1;
            progress(done, total);
        }
        summaries.push(StateSummary {
            name,
            board: *board,
            task,
            demonstration,
            executions,
        });
    }
    let summary = DatasetSummary {
        config: config.clone(),
        states: summaries,
    };
    let manifest = out.join("manifest.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| SimError::Encode {
        path: manifest.clone(),
        reason: e.to_string(),
    })?;
    fs::write(&manifest, json).map_err(io(&manifest))?;
    Ok(summary)
}
