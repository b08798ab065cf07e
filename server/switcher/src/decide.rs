//! The per-DS [`Switcher`] at execution time: branch selection plus anomaly, active only
//! inside its DS window. Outside any window the part's [`Monitor`](super::Monitor) judges.

use std::ops::RangeInclusive;

use super::error::Result;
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
