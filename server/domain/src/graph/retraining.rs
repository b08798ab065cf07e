//! The record of one retraining of a decision state's classifier (paper Sec. III-D): enough to
//! rebuild a bit-identical classifier by replay, and to check that it is.

use super::{DsId, PartId, TaskEvent};
use seeswitch_digest::Digest;

/// The decision states whose classifiers `events` make stale, each once, in order: a branch
/// gives its DS a new class, a rollout aggregated inside a DS window gives it new frames.
/// What is retrained after a command, whichever service ran it.
pub fn stale_classifiers<'a>(events: impl IntoIterator<Item = &'a TaskEvent>) -> Vec<DsId> {
    let mut stale: Vec<DsId> = Vec::new();
    for event in events {
        let ds = match event {
            TaskEvent::BranchAdded { ds, .. } => ds,
            TaskEvent::RolloutAggregated { ds: Some(ds), .. } => ds,
            _ => continue,
        };
        if !stale.contains(ds) {
            stale.push(ds.clone());
        }
    }
    stale
}

/// What went into a DS classifier and what came out. The trained parameters are a blob named
/// by `classifier`; training is deterministic, so the same inputs give the same digest.
#[derive(Debug, Clone, PartialEq)]
pub struct Retraining {
    /// The DS whose classifier this is.
    pub ds: DsId,
    /// The head: `mean`, `concat`, `attn` or `mil`.
    pub method: String,
    /// The full configuration in its canonical text form (every hyperparameter).
    pub config: String,
    /// Seed of every random choice in training.
    pub seed: u64,
    /// The training set in training order: label (a permitted successor) and frame digest.
    pub examples: Vec<(PartId, Digest)>,
    /// The task time of each example, parallel to `examples`; empty in records written
    /// before the Switcher aligned decisions in time.
    pub timesteps: Vec<u32>,
    /// Digest of the frozen backbone the frames were embedded with.
    pub backbone: Digest,
    /// Digest of the trained parameters.
    pub classifier: Digest,
    /// Accuracy on the training set.
    pub train_accuracy: f32,
    /// Per-class anomaly thresholds (`percentile_keep` quantiles), in label order of
    /// first appearance.
    pub thresholds: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::testkit::*;
    use crate::graph::GraphError;

    fn retrained(ds_id: &str, labels: &[&str]) -> TaskEvent {
        TaskEvent::SwitcherRetrained(Box::new(Retraining {
            ds: ds(ds_id),
            method: "mean".into(),
            config: "method=mean".into(),
            seed: 1,
            examples: labels
                .iter()
                .map(|l| (part(l), Digest::of(l.as_bytes())))
                .collect(),
            timesteps: (0..labels.len() as u32).collect(),
            backbone: Digest::of(b"backbone"),
            classifier: Digest::of(b"params"),
            train_accuracy: 1.0,
            thresholds: vec![0.9; labels.len()],
        }))
    }

    #[test]
    fn the_graph_keeps_the_latest_classifier_of_a_ds_and_checks_its_labels() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "s1", 50, "d1", "s0b")).unwrap();
        let before = g.clone();
        assert!(matches!(
            g.apply(&retrained("nope", &["s1"])),
            Err(GraphError::Unknown { .. })
        ));
        assert!(matches!(
            g.apply(&retrained("d1", &["s0"])),
            Err(GraphError::NotASuccessor { .. })
        ));
        assert!(matches!(
            g.apply(&retrained("d1", &[])),
            Err(GraphError::EmptyTrainingSet { .. })
        ));
        assert_eq!(g, before, "refused events change nothing");
        g.apply(&retrained("d1", &["s0b", "s1"])).unwrap();
        assert_eq!(g.classifier(&ds("d1")).unwrap().examples.len(), 2);
        assert_eq!(g.version(), before.version() + 1);
        assert_eq!(
            g.parts(),
            before.parts(),
            "retraining leaves the structure alone"
        );
    }

    #[test]
    fn branches_and_aggregated_rollouts_make_their_ds_classifier_stale_once() {
        let branch = |d: &str| TaskEvent::BranchAdded {
            ds: ds(d),
            part: part("n1"),
            recording: recording("r1", 10),
            anomaly: anomaly("a1"),
            offset: 40,
        };
        let aggregated = |d: Option<&str>| TaskEvent::RolloutAggregated {
            ds: d.map(ds),
            part: part("s0"),
            recording: rec("ro"),
        };
        let events = [
            aggregated(None),
            branch("d2"),
            aggregated(Some("d1")),
            branch("d2"),
            TaskEvent::AnomalyConfirmed {
                anomaly: anomaly("a1"),
            },
        ];
        assert_eq!(stale_classifiers(&events), [ds("d2"), ds("d1")]);
        assert!(stale_classifiers(&[]).is_empty());
    }
}
