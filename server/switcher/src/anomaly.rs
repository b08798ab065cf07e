//! The anomaly detector (paper Sec. III-D), by one of two rules ([`AnomalyRule`]).
//!
//! The authors' ([`AnomalyRule::OwnClassScore`], the paper heads under
//! [`Recipe::Authors`](super::Recipe::Authors)): a query is an anomaly when its best class's
//! score is below that class's threshold, the `percentile_keep` quantile of the class's own
//! training frames' scores ([`super::authors::own_class_thresholds`]).
//!
//! Ours ([`AnomalyRule::MaxSimilarity`]): in the same embedding as the branch classifier, a
//! query's score for a class is its maximum cosine similarity to that class's training
//! representations; below the class's threshold on every class, the query is an anomaly.
//!
//! A class's threshold is set from its training scores, each the **leave-one-out** score of
//! one training image: its maximum similarity to the *rest* of its class. That is the same
//! statistic a query gets (the maximum over training images it is not one of), so the
//! threshold is a quantile of the distribution in-distribution queries actually have; scoring
//! a training image against a set that contains itself would always give 1. The sorted
//! scores are read at index `round(percentile_keep·(n−1))`.

use super::config::Recipe;
use super::error::{Result, SwitcherError};
use super::heads::cosines;

/// Index into `n` ascending training scores that the `percentile_keep` quantile reads:
/// `round(percentile_keep·(n−1))`, rounding halves to even as the reference's Python
/// `round` does (so 0.1 of 6 scores reads index 0, of 16 reads index 2).
pub fn percentile_keep_index(percentile_keep: f64, n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    let i = (percentile_keep * (n - 1) as f64).round_ties_even();
    (i.max(0.0) as usize).min(n - 1)
}

/// The threshold of one class: its training scores sorted ascending, read at
/// [`percentile_keep_index`]. `None` for no scores.
pub fn percentile_keep_threshold(scores: &[f32], percentile_keep: f64) -> Option<f32> {
    if scores.is_empty() {
        return None;
    }
    let mut sorted = scores.to_vec();
    sorted.sort_by(f32::total_cmp);
    Some(sorted[percentile_keep_index(percentile_keep, sorted.len())])
}

/// Maximum cosine similarity of `query` to `set` (`-1` for an empty set: nothing is near).
pub fn max_similarity<'a>(query: &[f32], set: impl IntoIterator<Item = &'a [f32]>) -> f32 {
    let set: Vec<&[f32]> = set.into_iter().collect();
    let mut scores = vec![0f32; set.len()];
    cosines(query, &set, &mut scores);
    scores.into_iter().fold(-1.0, f32::max)
}

/// The leave-one-out training score of each representation: its maximum similarity to the
/// others.
pub fn leave_one_out_scores(reps: &[&[f32]]) -> Vec<f32> {
    (0..reps.len())
        .map(|i| {
            let others = reps
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, r)| *r);
            max_similarity(reps[i], others)
        })
        .collect()
}

/// Which statistic a query's familiarity is judged by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnomalyRule {
    /// The maximum cosine to each class's training representations, against thresholds of
    /// leave-one-out scores (ours).
    MaxSimilarity,
    /// The best class's classifier score against that class's threshold of its own training
    /// frames' scores (the authors').
    OwnClassScore,
}

impl AnomalyRule {
    /// The rule of a classifier of `recipe`.
    pub fn of(recipe: Recipe) -> Self {
        match recipe {
            Recipe::Ours => AnomalyRule::MaxSimilarity,
            Recipe::Authors => AnomalyRule::OwnClassScore,
        }
    }
}

/// Refuses a class of fewer than two examples: a threshold needs a spread of scores (ours, a
/// leave-one-out score to exist).
fn check_two_each(reps: &[Vec<Vec<f32>>]) -> Result<()> {
    match reps.iter().position(|class| class.len() < 2) {
        Some(c) => Err(SwitcherError::TrainingData(format!(
            "class {c} has {} example(s); the anomaly threshold needs at least 2",
            reps[c].len()
        ))),
        None => Ok(()),
    }
}

/// A fitted detector: per class, its training representations and threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct AnomalyDetector {
    /// Per class, its training representations.
    pub(crate) reps: Vec<Vec<Vec<f32>>>,
    /// Per class, its threshold.
    pub(crate) thresholds: Vec<f32>,
    /// The rule the thresholds belong to.
    pub(crate) rule: AnomalyRule,
}

/// One query's anomaly verdict.
#[derive(Clone, Debug, PartialEq)]
pub struct AnomalyScores {
    /// Per class, the maximum similarity of the query to its training set (the authors'
    /// rule: the classifier's score).
    pub scores: Vec<f32>,
    /// True when no class's score reaches its threshold (the authors' rule: the best class's
    /// does not).
    pub anomaly: bool,
}

impl AnomalyDetector {
    /// Fits thresholds to the representations of each class (each needs two at least, for
    /// a leave-one-out score to exist).
    pub fn fit(reps: Vec<Vec<Vec<f32>>>, percentile_keep: f64) -> Result<Self> {
        check_two_each(&reps)?;
        let mut thresholds = Vec::with_capacity(reps.len());
        for class in &reps {
            let refs: Vec<&[f32]> = class.iter().map(Vec::as_slice).collect();
            let loo = leave_one_out_scores(&refs);
            // Non-empty by the check above.
            thresholds.push(percentile_keep_threshold(&loo, percentile_keep).unwrap_or(1.0));
        }
        Ok(AnomalyDetector {
            reps,
            thresholds,
            rule: AnomalyRule::MaxSimilarity,
        })
    }

    /// The authors' detector: `thresholds` set from the classes' own training scores (each
    /// class needs two examples, as ours does); the representations are kept for
    /// time-aligned decisions.
    pub fn own_class(reps: Vec<Vec<Vec<f32>>>, thresholds: Vec<f32>) -> Result<Self> {
        check_two_each(&reps)?;
        Ok(AnomalyDetector {
            reps,
            thresholds,
            rule: AnomalyRule::OwnClassScore,
        })
    }

    /// The rule the detector judges by.
    pub fn rule(&self) -> AnomalyRule {
        self.rule
    }

    /// The authors' gate on a query's classifier `scores`: their best class (the first of
    /// equals) is an anomaly when its score is strictly below its threshold.
    pub fn gate(&self, scores: &[f32]) -> AnomalyScores {
        let best = super::heads::argmax(scores);
        let anomaly = match (scores.get(best), self.thresholds.get(best)) {
            (Some(s), Some(t)) => s < t,
            _ => true,
        };
        AnomalyScores {
            scores: scores.to_vec(),
            anomaly,
        }
    }

    /// Per-class thresholds.
    pub fn thresholds(&self) -> &[f32] {
        &self.thresholds
    }

    /// Scores a query representation against every class ([`AnomalyRule::MaxSimilarity`]).
    pub fn score(&self, query: &[f32]) -> AnomalyScores {
        let scores: Vec<f32> = self
            .reps
            .iter()
            .map(|class| max_similarity(query, class.iter().map(Vec::as_slice)))
            .collect();
        let anomaly = !scores.iter().zip(&self.thresholds).any(|(s, t)| s >= t);
        AnomalyScores { scores, anomaly }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switcher_threshold_index_is_round_half_even_of_p_times_n_minus_1() {
        assert_eq!(percentile_keep_index(0.1, 11), 1);
        assert_eq!(percentile_keep_index(0.1, 6), 0); // 0.5 → 0
        assert_eq!(percentile_keep_index(0.1, 16), 2); // 1.5 → 2
        assert_eq!(percentile_keep_index(0.1, 26), 2); // 2.5 → 2
        assert_eq!(percentile_keep_index(0.1, 1), 0);
        assert_eq!(percentile_keep_index(1.0, 7), 6);
        assert_eq!(percentile_keep_index(0.5, 4), 2); // 1.5 → 2
        assert_eq!(percentile_keep_index(0.25, 3), 0); // 0.5 → 0
        let scores = [0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.4, 0.6, 0.05, 1.0];
        // Sorted: 0.05 0.1 0.2 …; index 1.
        assert_eq!(percentile_keep_threshold(&scores, 0.1), Some(0.1));
        assert_eq!(percentile_keep_threshold(&[], 0.1), None);
    }

    #[test]
    fn switcher_anomaly_detector_flags_what_is_far_from_every_class() {
        let class_a = vec![
            vec![1.0, 0.0, 0.0],
            vec![0.99, 0.1, 0.0],
            vec![0.98, 0.0, 0.1],
        ];
        let class_b = vec![
            vec![0.0, 1.0, 0.0],
            vec![0.1, 0.99, 0.0],
            vec![0.0, 0.98, 0.1],
        ];
        let d = AnomalyDetector::fit(vec![class_a, class_b], 0.1).unwrap();
        assert!(!d.score(&[1.0, 0.05, 0.05]).anomaly);
        assert!(!d.score(&[0.05, 1.0, 0.0]).anomaly);
        let far = d.score(&[0.0, 0.0, 1.0]);
        assert!(far.anomaly);
        assert_eq!(far.scores.len(), 2);
        assert!(AnomalyDetector::fit(vec![vec![vec![1.0]]], 0.1).is_err());
    }
}
