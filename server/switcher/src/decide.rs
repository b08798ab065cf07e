//! The Switcher's answers at execution time: the per-DS [`Switcher`] (branch selection plus
//! anomaly, active only inside its DS window) and the per-timestep [`Monitor`] (anomaly only,
//! against the active part's own frames near the same timestep, so an unexpected scene is
//! flagged before any DS exists).

use std::ops::RangeInclusive;

use super::anomaly::{leave_one_out_scores, max_similarity, percentile_keep_threshold};
use super::config::SwitcherConfig;
use super::error::Result;
use super::heads::checked_representation;
use super::train::TrainedClassifier;
use super::Embedding;

/// A selected successor: its class index and its label.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Successor {
    /// Index into the classifier's labels.
    pub index: usize,
    /// The label (opaque to the Switcher).
    pub label: String,
}

/// One decision of a per-DS classifier.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// False when `t` is outside the DS window: no model is active, execution continues.
    pub active: bool,
    /// The successor to switch to; `None` when inactive or when the view is an anomaly.
    pub successor: Option<Successor>,
    /// The classifier's best class, anomaly or not (`None` when inactive): what execution
    /// follows once the user has approved the view (Refine).
    pub predicted: Option<Successor>,
    /// True when the view matches no class of the DS.
    pub anomaly: bool,
    /// Per class, the classifier's score (cosine similarity to the prototype, or the MIL
    /// probability).
    pub scores: Vec<f32>,
    /// Per class, the anomaly score (maximum similarity to that class's training set).
    pub anomaly_scores: Vec<f32>,
    /// The anomaly threshold of the predicted class (NaN when inactive).
    pub threshold: f32,
}

/// A trained classifier bound to its DS window.
#[derive(Clone, Debug)]
pub struct Switcher {
    classifier: TrainedClassifier,
    window: RangeInclusive<u64>,
}

impl Switcher {
    /// A Switcher active for the timesteps in `window` (the DS window `W_d`).
    pub fn new(classifier: TrainedClassifier, window: RangeInclusive<u64>) -> Self {
        Switcher { classifier, window }
    }

    /// The classifier.
    pub fn classifier(&self) -> &TrainedClassifier {
        &self.classifier
    }

    /// The DS window.
    pub fn window(&self) -> &RangeInclusive<u64> {
        &self.window
    }

    /// The decision for the view `query` at timestep `t`.
    pub fn decide(&self, query: &Embedding, t: u64) -> Result<Decision> {
        if !self.window.contains(&t) {
            return Ok(Decision {
                active: false,
                successor: None,
                predicted: None,
                anomaly: false,
                scores: Vec::new(),
                anomaly_scores: Vec::new(),
                threshold: f32::NAN,
            });
        }
        let (class, scores, a) = self.classifier.assess_at(query, t)?;
        let predicted = Successor {
            index: class,
            label: self.classifier.labels()[class].clone(),
        };
        Ok(Decision {
            active: true,
            successor: (!a.anomaly).then(|| predicted.clone()),
            predicted: Some(predicted),
            anomaly: a.anomaly,
            scores,
            anomaly_scores: a.scores,
            threshold: self.classifier.metrics().thresholds[class],
        })
    }
}

/// One verdict of the [`Monitor`].
#[derive(Clone, Debug, PartialEq)]
pub struct MonitorVerdict {
    /// False when fewer than two reference frames lie near `t` (no threshold can be set).
    pub active: bool,
    /// True when the view is farther from the reference frames than the threshold allows.
    pub anomaly: bool,
    /// Maximum similarity of the view to the reference frames near `t`.
    pub score: f32,
    /// The `percentile_keep` threshold of those frames' leave-one-out scores.
    pub threshold: f32,
    /// How many reference frames lay within the window.
    pub references: usize,
}

/// The per-timestep anomaly monitor of one skill part.
#[derive(Clone, Debug)]
pub struct Monitor {
    config: SwitcherConfig,
    k: u64,
    /// (timestep, representation), sorted by timestep.
    frames: Vec<(u64, Vec<f32>)>,
}

impl Monitor {
    /// A monitor over the part's own frames (demonstration and aggregated rollouts), each at
    /// its timestep; a view at `t` is compared with the frames in `t-k..=t+k`.
    pub fn new(config: &SwitcherConfig, frames: &[(u64, &Embedding)], k: u64) -> Result<Self> {
        config.validate()?;
        let mut out = Vec::with_capacity(frames.len());
        // Checked as a query is: what the representation is made from must be finite.
        for (t, e) in frames {
            out.push((*t, checked_representation(config.method, &config.attn, e)?));
        }
        // Stable, so frames at one timestep keep their given order (fixes the float sums).
        out.sort_by_key(|(t, _)| *t);
        Ok(Monitor {
            config: *config,
            k,
            frames: out,
        })
    }

    /// The verdict for the view `query` at timestep `t`.
    pub fn check(&self, query: &Embedding, t: u64) -> Result<MonitorVerdict> {
        let q = checked_representation(self.config.method, &self.config.attn, query)?;
        let lo = t.saturating_sub(self.k);
        let hi = t.saturating_add(self.k);
        let near: Vec<&[f32]> = self
            .frames
            .iter()
            .filter(|(ft, _)| (lo..=hi).contains(ft))
            .map(|(_, r)| r.as_slice())
            .collect();
        if near.len() < 2 {
            return Ok(MonitorVerdict {
                active: false,
                anomaly: false,
                score: f32::NAN,
                threshold: f32::NAN,
                references: near.len(),
            });
        }
        let score = max_similarity(&q, near.iter().copied());
        let threshold =
            percentile_keep_threshold(&leave_one_out_scores(&near), self.config.percentile_keep)
                .unwrap_or(1.0);
        Ok(MonitorVerdict {
            active: true,
            anomaly: score < threshold,
            score,
            threshold,
            references: near.len(),
        })
    }
}
