//! Recordings: what the domain knows of one demonstration or rollout (its data is a blob).

use super::RecordingId;
use seeswitch_digest::Digest;

/// How a recording was produced (paper Sec. III-C, Table I).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Modality {
    /// The user guided the arm by hand under gravity compensation.
    Kinesthetic,
    /// Joystick or keyboard teleoperation.
    Joystick,
    /// Hand-gesture teleoperation.
    Gesture,
    /// Produced by a program: the simulator's scripted demonstrator, or an autonomous rollout.
    Scripted,
}

impl Modality {
    /// Its name, lower case (`kinesthetic`, `joystick`, `gesture`, `scripted`).
    pub fn name(self) -> &'static str {
        match self {
            Modality::Kinesthetic => "kinesthetic",
            Modality::Joystick => "joystick",
            Modality::Gesture => "gesture",
            Modality::Scripted => "scripted",
        }
    }
}

/// One demonstration or rollout: its samples live in the blob store under `trajectory`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recording {
    /// Client-chosen id.
    pub id: RecordingId,
    /// Digest of the trajectory blob (the encoded [`Sample`](super::Sample)s).
    pub trajectory: Digest,
    /// Number of samples.
    pub len: u32,
    /// How it was taught or produced.
    pub modality: Modality,
}
