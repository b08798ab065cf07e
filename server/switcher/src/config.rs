//! What a Switcher is trained with: the head (`method`) and its parameters, named as in the
//! paper (Sec. III-D, IV-C), what the backbone is fed ([`Input`]) and whose maths the
//! prototype heads follow ([`Recipe`]). [`SwitcherConfig::paper`] is a paper head exactly as
//! the authors' code runs it; [`SwitcherConfig::default`] is our own head, `contrast`.

use super::error::{Result, SwitcherError};

/// The branch-classifier head.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// Prototype of mean-pooled (L2-normalised) patch tokens.
    Mean,
    /// Prototype of the concatenated patch tokens.
    Concat,
    /// Prototype of attention-gated patch tokens (see [`AttnConfig`]).
    Attn,
    /// Gated-attention multiple-instance learning over the patch tokens (Ilse et al. 2018).
    Mil,
    /// Per-place prototypes compared, for each pair of classes, where the two differ most
    /// (see [`super::contrast`]); a pair whose examples stray at those places as far as the
    /// classes differ there is decided on `attn` representations. Not one of the paper's
    /// heads: it keeps deciding when the scene holds objects no demonstration showed. Its
    /// anomaly detector (and the monitor) compare `attn` representations with
    /// [`SwitcherConfig::attn`]'s gating.
    Contrast,
}

impl Method {
    /// Every head, in a fixed order.
    pub const ALL: [Method; 5] = [
        Method::Mean,
        Method::Concat,
        Method::Attn,
        Method::Mil,
        Method::Contrast,
    ];

    /// The head a [`Method::name`] names; `None` for any other string.
    pub fn from_name(name: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The paper's name of the head.
    pub fn name(self) -> &'static str {
        match self {
            Method::Mean => "mean",
            Method::Concat => "concat",
            Method::Attn => "attn",
            Method::Mil => "mil",
            Method::Contrast => "contrast",
        }
    }
}

/// What the backbone is fed: the frame's pixels as the network input (before the ImageNet
/// normalisation every input gets).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Input {
    /// The RGB channels as decoded, each /255. Our choice, not the paper's: colour is what
    /// tells the probe from the peg in a grey scene; `contrast` and the monitor were measured
    /// on it, and every classifier recorded before [`Input::Gray`] existed reads it.
    Colour,
    /// The authors' input: BT.709 luma `(0.2126·R + 0.7152·G) + 0.0722·B` in f32, each
    /// product and sum rounded (no fused multiply-add), clipped to [0, 255] and cut to a byte
    /// by truncation, /255, repeated to three channels (their dataset generator and
    /// `dino_model.py`'s `_prep_batch`).
    Gray,
}

impl Input {
    /// Both inputs, in a fixed order.
    pub const ALL: [Input; 2] = [Input::Colour, Input::Gray];

    /// The name the command line and the records use.
    pub fn name(self) -> &'static str {
        match self {
            Input::Colour => "colour",
            Input::Gray => "gray",
        }
    }
}

/// Whose maths the prototype heads (`mean`, `concat`, `attn`) and MIL's anomaly gate follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Recipe {
    /// The authors' code (`dino_model.py`): pooled vectors L2-normalised, prototypes the
    /// normalised mean of them; `attn` weights min-max scaled per frame, `K = round(256·keep)`
    /// with every patch tied with the K-th kept, soft gating over those K only; a query is an
    /// anomaly when its best class's score is below that class's threshold, the
    /// `percentile_keep` quantile of the class's own training scores.
    Authors,
    /// This project's: unnormalised pooled vectors and prototypes; raw attention, `K =
    /// ⌊256·keep⌋` with ties to the lower patch index, soft gating over all patches; an anomaly
    /// when the maximum cosine to every class's training images is below the class's
    /// threshold of leave-one-out scores. What `contrast`, its `attn` fallback and the monitor
    /// read, and what paper-head classifiers recorded before [`Recipe::Authors`] decide with.
    Ours,
}

/// How the CLS→patch attention gates patches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Gating {
    /// Keep the top `attn_keep` fraction of patches, averaged uniformly; discard the rest.
    Hard,
    /// Weight every patch by its attention (weights normalised to sum to one).
    Soft,
}

/// How the attention heads are reduced to one weight per patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Reduce {
    /// Mean over heads.
    Mean,
    /// Max over heads.
    Max,
}

/// The `attn` head's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttnConfig {
    /// Hard or soft gating.
    pub gating: Gating,
    /// Head reduction.
    pub reduce: Reduce,
    /// Fraction of patches gating keeps, in (0, 1] (the authors' class default 0.2; the
    /// paper's "dinov2 small attn" keeps [`PAPER_ATTN_KEEP`]).
    pub attn_keep: f64,
}

impl Default for AttnConfig {
    fn default() -> Self {
        AttnConfig {
            gating: Gating::Hard,
            reduce: Reduce::Mean,
            attn_keep: 0.2,
        }
    }
}

/// The `attn_keep` of the paper's "dinov2 small attn" (the authors' name table and their
/// evaluation notebook).
pub const PAPER_ATTN_KEEP: f64 = 0.4;

/// The MIL head's parameters (paper Sec. IV-C).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MilConfig {
    /// Hidden units of the gated attention.
    pub hidden: usize,
    /// Dropout on the pooled bag feature during training.
    pub dropout: f32,
    /// Adam learning rate.
    pub lr: f32,
    /// L2 weight decay, added to the gradient as in PyTorch's `Adam(weight_decay=…)`.
    pub weight_decay: f32,
    /// Full-batch epochs.
    pub epochs: usize,
    /// Global gradient-norm clip.
    pub clip_norm: f32,
}

impl Default for MilConfig {
    fn default() -> Self {
        MilConfig {
            hidden: 128,
            dropout: 0.1,
            lr: 7e-5,
            weight_decay: 1e-3,
            epochs: 1000,
            clip_norm: 5.0,
        }
    }
}

/// The default half-width `k` of [`SwitcherConfig::time_align`]: the frames at `t` and
/// its two neighbours, so a rollout a step ahead of or behind the demonstration still counts.
pub const DEFAULT_TIME_ALIGN: u32 = 1;

/// Longest accepted [`SwitcherConfig::time_align`] half-width; a longer one is the
/// whole-window prototype (`None`) by another name.
pub const MAX_TIME_ALIGN: u32 = 1000;

/// Everything a classifier is trained with; recorded with each retraining.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SwitcherConfig {
    /// The head.
    pub method: Method,
    /// The `attn` head's gating.
    pub attn: AttnConfig,
    /// Quantile of a class's training scores that sets its anomaly threshold, in (0, 1]
    /// (reference default 0.1).
    pub percentile_keep: f64,
    /// Seed of every random choice in training (MIL initialisation and dropout).
    pub seed: u64,
    /// The MIL head's parameters.
    pub mil: MilConfig,
    /// Time alignment of the prototype heads' decisions: a decision at task time `t` scores
    /// each class by the view's nearest frame among the class's frames taken in `t−k..=t+k`
    /// (when every class has one there, and the examples' task times are known), not by the
    /// prototype of the whole DS window.
    ///
    /// Why: execution replays trajectories on one task timeline, so the frames of each
    /// successor at `t` were taken from (nearly) the pose the robot is at now. A whole-window
    /// prototype averages viewpoints; where successors turn away from each other inside the
    /// window, the viewpoint then outweighs the scene difference the DS is about. `None`: the
    /// paper's whole-window prototypes. The MIL head ignores it.
    pub time_align: Option<u32>,
    /// What the backbone is fed for this classifier: its training frames and every query.
    pub input: Input,
    /// Whose maths the prototype heads and the anomaly gate follow (`contrast` has only ours).
    pub recipe: Recipe,
}

impl Default for SwitcherConfig {
    fn default() -> Self {
        SwitcherConfig {
            // Not the paper's best head (DINOv2 small attn): `contrast` decides far better
            // when the scene holds objects the demonstrations did not, and passes the demo
            // (`docs/experiments/growing-classes.md`). Its classifiers hold every training frame's
            // patch tokens (~10 MB a DS), which the store keeps as files (`blob_files`).
            method: Method::Contrast,
            attn: AttnConfig::default(),
            percentile_keep: 0.1,
            seed: 0,
            mil: MilConfig::default(),
            time_align: Some(DEFAULT_TIME_ALIGN),
            input: Input::Colour,
            recipe: Recipe::Ours,
        }
    }
}

impl SwitcherConfig {
    /// A paper head as the authors' code runs it: grayscale input, their maths
    /// ([`Recipe::Authors`]), whole-window prototypes, `attn` at hard gating, mean reduction and
    /// [`PAPER_ATTN_KEEP`]. `contrast` is not a paper head: its [`SwitcherConfig::default`].
    pub fn paper(method: Method) -> Self {
        if method == Method::Contrast {
            return SwitcherConfig::default();
        }
        SwitcherConfig {
            method,
            attn: AttnConfig {
                attn_keep: PAPER_ATTN_KEEP,
                ..AttnConfig::default()
            },
            time_align: None,
            input: Input::Gray,
            recipe: Recipe::Authors,
            ..SwitcherConfig::default()
        }
    }

    /// What the per-timestep [`Monitor`](super::Monitor) reads beside classifiers of this
    /// config: ours, whatever the head — `contrast`'s anomaly representation (our `attn`) of
    /// the colour input, which it was measured with — at this config's `percentile_keep`.
    pub fn monitor(&self) -> SwitcherConfig {
        SwitcherConfig {
            percentile_keep: self.percentile_keep,
            ..SwitcherConfig::default()
        }
    }

    /// Checks every value's range, so training never meets a nonsensical parameter.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(SwitcherError::Config(m));
        if self.method == Method::Contrast && self.recipe == Recipe::Authors {
            return bad("contrast is our own head: it has no authors' recipe".into());
        }
        if !(self.percentile_keep > 0.0 && self.percentile_keep <= 1.0) {
            return bad(format!(
                "percentile_keep must be in (0, 1], got {}",
                self.percentile_keep
            ));
        }
        if !(self.attn.attn_keep > 0.0 && self.attn.attn_keep <= 1.0) {
            return bad(format!(
                "attn_keep must be in (0, 1], got {}",
                self.attn.attn_keep
            ));
        }
        if let Some(k) = self.time_align.filter(|k| *k > MAX_TIME_ALIGN) {
            return bad(format!(
                "time_align must be at most {MAX_TIME_ALIGN} (or off), got {k}"
            ));
        }
        let m = &self.mil;
        if m.hidden == 0 || m.hidden > 4096 {
            return bad(format!("mil.hidden must be in 1..=4096, got {}", m.hidden));
        }
        if !(0.0..1.0).contains(&m.dropout) {
            return bad(format!("mil.dropout must be in [0, 1), got {}", m.dropout));
        }
        if !(m.lr.is_finite() && m.lr > 0.0) {
            return bad(format!("mil.lr must be positive, got {}", m.lr));
        }
        if !(m.weight_decay.is_finite() && m.weight_decay >= 0.0) {
            return bad(format!(
                "mil.weight_decay must be >= 0, got {}",
                m.weight_decay
            ));
        }
        if !(m.clip_norm.is_finite() && m.clip_norm > 0.0) {
            return bad(format!(
                "mil.clip_norm must be positive, got {}",
                m.clip_norm
            ));
        }
        Ok(())
    }
}
