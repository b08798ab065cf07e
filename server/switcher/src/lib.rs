//! The Switcher (paper Sec. III-D): a frozen DINOv2 ViT-S/14 embedding shared by a per-DS
//! branch classifier and an anomaly detector.
//!
//! - [`embed`]: the backbone through ONNX Runtime, with the authors' preprocessing.
//! - [`augment`]: views of a frame as a camera a little off and another light would see it.
//! - [`cache`]: embeddings keyed by (model digest, frame digest), so retraining never re-runs
//!   the backbone.
//! - [`heads`]: our image representations (`mean`, `concat`, `attn`) and their prototypes;
//!   [`authors`]: the paper heads' as the authors' code computes them;
//!   [`mil`]: the attention-based MIL head; [`contrast`]: per-place prototypes compared
//!   where each pair of classes differs most.
//! - [`anomaly`]: max-cosine-similarity novelty scores with per-class `percentile_keep`
//!   thresholds.
//! - [`train`](mod@train): deterministic training of a [`TrainedClassifier`], its canonical bytes and
//!   digest; [`decide`]: the per-DS [`Switcher`]; [`monitor`]: the per-timestep [`Monitor`],
//!   calibrated on evidence that is not a near-copy of the view, comparing views patch by
//!   patch ([`patch_grid`]).
//! - [`agreement`]: whether the int8 backbone's decisions agree with fp32's, and the gate
//!   that refuses it when they do not.
//! - [`frame`]: the checks and limits every frame passes at the boundary, and under which
//!   the preprocessing decodes.
//! - [`synth`]: deterministic synthetic scenes for tests and `bench switcher`.
//!
//! Labels are opaque strings: the task graph decides what they name.

#![warn(missing_docs)]

pub mod agreement;
pub mod anomaly;
pub mod augment;
pub mod authors;
pub mod cache;
pub mod config;
pub mod contrast;
pub mod decide;
pub mod embed;
pub mod error;
pub mod frame;
pub mod heads;
pub mod mil;
pub mod monitor;
pub mod patch_grid;
pub mod rng;
pub mod synth;
#[cfg(test)]
mod tests;
#[cfg(any(test, feature = "testkit"))]
pub mod testutil;
pub mod train;

pub use cache::EmbeddingCache;
pub use config::{
    AttnConfig, Gating, Input, Method, MilConfig, Recipe, Reduce, SwitcherConfig, PAPER_ATTN_KEEP,
};
pub use decide::{Decision, Successor, Switcher};
pub use embed::{Embedder, EmbedderConfig, Embedding};
pub use error::SwitcherError;
pub use monitor::{Monitor, MonitorVerdict, Reference, Seen};
pub use train::{train, Example, TrainMetrics, TrainedClassifier};

/// Width of one token of DINOv2 ViT-S/14.
pub const DIM: usize = 384;
/// Patch tokens of a 224×224 image at patch size 14 (a 16×16 grid).
pub const PATCHES: usize = 256;
/// Attention heads of ViT-S.
pub const HEADS: usize = 6;
/// Side of the square network input.
pub const INPUT_SIDE: usize = 224;
