//! Simulated Robothon-style task board for See & Switch (paper Sec. IV-A, V-A): a MuJoCo
//! scene with the Menagerie FR3 arm, its gripper and an eye-in-hand camera (224×224 RGB), a
//! board with a hinged door over a probe measurement point, a peg at `l_A`/`l_B`, a probe, a
//! bowl, a post and (in cable-wrap scenes only) a cable; seeded appearance variations;
//! Cartesian control; scripted demonstrators that record 20 Hz samples like a teaching user;
//! and the dataset of the paper's controlled experiment.
//!
//! MuJoCo is libmujoco 3.17.0 from `.ci/setup.sh`; rendering is offscreen EGL (Mesa llvmpipe
//! on a CPU machine).

#![warn(missing_docs)]

pub mod camera;
pub mod control;
pub mod dataset;
pub mod demonstrator;
mod error;
mod math;
#[cfg(feature = "robot")]
pub mod robot;
pub mod scene;
pub mod simulator;
pub mod task;
pub mod variation;

pub use camera::{contact_sheet, RgbImage};
pub use control::{Pose, RobotState};
pub use dataset::{generate_controlled_dataset, ControlledDatasetConfig, DatasetSummary};
pub use demonstrator::{Demonstrator, NoiseConfig, SimSample};

pub use error::SimError;
pub use scene::{BoardState, CableStart, SceneConfig, Slot};
pub use simulator::{Object, Sim};
pub use task::Task;
pub use variation::VariationConfig;
