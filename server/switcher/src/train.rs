//! Deterministic training of one DS's branch classifier and anomaly detector, and the
//! classifier's canonical bytes (its digest names it in the `SwitcherRetrained` event, so a
//! classifier rebuilt by replay can be checked bit for bit). The byte format is in the
//! private `bytes` module.

mod bytes;
mod token_blob;

pub use token_blob::TOKEN_BLOB_BYTES;

use super::anomaly::{max_similarity, AnomalyDetector, AnomalyRule, AnomalyScores};
use super::authors;
use super::config::{Method, Recipe, SwitcherConfig};
use super::contrast::ContrastHead;
use super::error::{Result, SwitcherError};
use super::heads::{
    all_finite, argmax, checked_representation, class_prototypes, nearest_prototype, prototype,
};
use super::mil::MilModel;
#[cfg(test)]
use super::PATCHES;
use super::{Embedding, DIM};
use seeswitch_digest::Digest;

/// One training example.
#[derive(Clone, Copy, Debug)]
pub struct Example<'a> {
    /// Its label (an opaque successor name).
    pub label: &'a str,
    /// The digest of its frame.
    pub frame: Digest,
    /// The task time the frame was taken at, when known (see
    /// [`SwitcherConfig::time_align`]).
    pub t: Option<u32>,
    /// The frame's embedding.
    pub embedding: &'a Embedding,
}

impl<'a> Example<'a> {
    /// An example whose task time is unknown.
    pub fn new(label: &'a str, frame: Digest, embedding: &'a Embedding) -> Self {
        Example {
            label,
            frame,
            t: None,
            embedding,
        }
    }

    /// The same example, taken at task time `t`.
    pub fn at(self, t: u32) -> Self {
        Example { t: Some(t), ..self }
    }
}

/// The learned part of a head.
#[derive(Clone, Debug, PartialEq)]
enum Head {
    /// One prototype per class (`mean`, `concat`, `attn`).
    Prototypes(Vec<Vec<f32>>),
    /// The MIL head.
    Mil(MilModel),
    /// The `contrast` head: the patch tokens of every training example (canonical order),
    /// and the head of the whole window's per-place prototypes. The examples are kept because
    /// a time-aligned decision contrasts the prototypes of the examples near `t`, and the
    /// anomaly detector holds `attn` representations, not patch tokens.
    Contrast {
        /// Which of an embedding's patch tokens the head compares.
        layer: TokenLayer,
        /// Per training example, its `PATCHES·DIM` patch tokens of that layer.
        tokens: Vec<Vec<f32>>,
        /// Where the stored classifier keeps the tokens.
        storage: TokenStorage,
        /// The head of each class's prototype over the whole window.
        whole: ContrastHead,
    },
}

/// Where a stored `contrast` classifier keeps its examples' patch tokens.
#[derive(Clone, Debug, PartialEq)]
enum TokenStorage {
    /// In its own bytes: classifiers recorded before token blobs (384 KiB an example, copied
    /// again by every retraining).
    Inline,
    /// Each example's in a token blob, named in the classifier's bytes by these digests
    /// (parallel to the examples): what training gives now.
    Blobs(Vec<Digest>),
}

impl TokenStorage {
    /// Token blobs for these tokens.
    fn blobs_of(tokens: &[Vec<f32>]) -> Self {
        TokenStorage::Blobs(tokens.iter().map(|t| token_blob::digest(t)).collect())
    }
}

/// Which patch tokens a `contrast` head compares. Training always takes
/// [`TokenLayer::Local`]; a classifier recorded before the backbone had a `local` output
/// keeps deciding on the last layer's tokens, as it did when it was recorded, so replaying
/// a past version gives the decisions that version gave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum TokenLayer {
    /// The last layer's ([`Embedding::patches`]).
    Last,
    /// Block [`LOCAL_LAYER`](super::embed::LOCAL_LAYER)'s ([`Embedding::local`]).
    Local,
}

impl TokenLayer {
    /// The tokens of `e` this layer names.
    fn of(self, e: &Embedding) -> &[f32] {
        match self {
            TokenLayer::Last => &e.patches,
            TokenLayer::Local => &e.local,
        }
    }
}

/// What training reports.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainMetrics {
    /// Fraction of training examples the classifier assigns to their own label.
    pub train_accuracy: f32,
    /// Per class (in label order), the anomaly threshold.
    pub thresholds: Vec<f32>,
    /// Per class, its number of training examples.
    pub n_per_class: Vec<usize>,
    /// The MIL head's last-epoch cross-entropy; `None` for the prototype heads.
    pub final_loss: Option<f64>,
}

/// A trained per-DS classifier: branch selection and anomaly detection in one embedding.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainedClassifier {
    config: SwitcherConfig,
    labels: Vec<String>,
    /// (class, frame digest) of every training example, in canonical order.
    frames: Vec<(usize, Digest)>,
    /// The task time of every training example, parallel to `frames`; `None` unless every
    /// example's time is known.
    times: Option<Vec<u32>>,
    head: Head,
    anomaly: AnomalyDetector,
    train_accuracy: f32,
    final_loss: Option<f64>,
}

/// Trains a classifier. Labels are sorted and examples ordered by (label, frame digest)
/// first, so the result depends on the set of examples and the config (seed included), not
/// on the order they were gathered in. Every class needs two examples (the anomaly
/// threshold is a leave-one-out statistic) and there must be at least one class.
pub fn train(config: &SwitcherConfig, examples: &[Example<'_>]) -> Result<TrainedClassifier> {
    config.validate()?;
    let Canonical {
        labels,
        ordered,
        times,
    } = canonical_order(examples)?;
    let reps = checked_representations(config, &ordered)?;
    let (head, final_loss) = train_head(config, &ordered, &reps, labels.len());
    let train_accuracy = train_accuracy(&head, &ordered, &reps);
    let frames = ordered.iter().map(|(c, d, _)| (*c, *d)).collect();
    let anomaly = fit_anomaly(config, &ordered, reps, &head, labels.len())?;
    Ok(TrainedClassifier {
        config: *config,
        labels,
        frames,
        times,
        head,
        anomaly,
        train_accuracy,
        final_loss,
    })
}

/// (class, frame digest, embedding) of one training example.
type OrderedExample<'a> = (usize, Digest, &'a Embedding);

/// Training examples in canonical order.
struct Canonical<'a> {
    /// The classes' labels, sorted; a class indexes this.
    labels: Vec<String>,
    /// Every example, ordered by (class, frame digest, task time).
    ordered: Vec<OrderedExample<'a>>,
    /// The examples' task times, parallel to `ordered`, when every one is known.
    times: Option<Vec<u32>>,
}

/// Sorts the labels and orders the examples canonically; refuses an empty set.
fn canonical_order<'a>(examples: &[Example<'a>]) -> Result<Canonical<'a>> {
    let mut labels: Vec<String> = examples.iter().map(|x| x.label.to_string()).collect();
    labels.sort();
    labels.dedup();
    if labels.is_empty() {
        return Err(SwitcherError::TrainingData("no examples".into()));
    }
    let class_of = |l: &str| labels.binary_search_by(|x| x.as_str().cmp(l)).unwrap_or(0);
    let mut sorted: Vec<(usize, &Example<'a>)> =
        examples.iter().map(|x| (class_of(x.label), x)).collect();
    // Stable, and the time breaks ties: one frame (a robot standing still) may be taken at
    // several times.
    sorted.sort_by_key(|(c, x)| (*c, x.frame, x.t));
    let times: Option<Vec<u32>> = sorted.iter().map(|(_, x)| x.t).collect();
    let ordered: Vec<OrderedExample<'a>> = sorted
        .iter()
        .map(|(c, x)| (*c, x.frame, x.embedding))
        .collect();
    Ok(Canonical {
        labels,
        ordered,
        times,
    })
}

/// Each example's representation, the example checked as a query is: every value the
/// classifier is made from must be finite. For `attn` that is the attention and the patches
/// it keeps, so training no longer reads all 790 KB of every example (it was most of the
/// training time); `contrast` keeps every patch token, so its examples are checked whole.
fn checked_representations(
    config: &SwitcherConfig,
    ordered: &[OrderedExample<'_>],
) -> Result<Vec<Vec<f32>>> {
    ordered
        .iter()
        .map(|(_, _, e)| {
            if config.method == Method::Contrast {
                e.check()?;
            }
            represent(config, e)
        })
        .collect()
}

/// The representation `config`'s head and anomaly detector compare, of an embedding not
/// trusted yet: ours ([`checked_representation`]) or the authors' ([`authors::checked_pooled`]).
fn represent(config: &SwitcherConfig, e: &Embedding) -> Result<Vec<f32>> {
    match config.recipe {
        Recipe::Ours => checked_representation(config.method, &config.attn, e),
        Recipe::Authors => authors::checked_pooled(config.method, &config.attn, e),
    }
}

/// The anomaly detector of the examples' representations `reps`, grouped by class: ours
/// (leave-one-out scores), or the authors' (each example's score for its own class by the
/// trained `head`, at least two a class as ours needs).
fn fit_anomaly(
    config: &SwitcherConfig,
    ordered: &[OrderedExample<'_>],
    reps: Vec<Vec<f32>>,
    head: &Head,
    n_classes: usize,
) -> Result<AnomalyDetector> {
    let own: Vec<f32> = match config.recipe {
        Recipe::Ours => Vec::new(),
        Recipe::Authors => ordered
            .iter()
            .zip(&reps)
            .map(|((c, _, e), r)| head_scores(head, e, r).1[*c])
            .collect(),
    };
    let classes: Vec<usize> = ordered.iter().map(|(c, _, _)| *c).collect();
    let mut per_class: Vec<Vec<Vec<f32>>> = vec![Vec::new(); n_classes];
    for (c, r) in classes.iter().zip(reps) {
        per_class[*c].push(r);
    }
    match config.recipe {
        Recipe::Ours => AnomalyDetector::fit(per_class, config.percentile_keep),
        Recipe::Authors => {
            let thresholds =
                authors::own_class_thresholds(&own, &classes, n_classes, config.percentile_keep);
            AnomalyDetector::own_class(per_class, thresholds)
        }
    }
}

/// The head `config.method` trains on the examples, and the MIL head's last-epoch loss.
fn train_head(
    config: &SwitcherConfig,
    ordered: &[OrderedExample<'_>],
    reps: &[Vec<f32>],
    n_classes: usize,
) -> (Head, Option<f64>) {
    let classes: Vec<usize> = ordered.iter().map(|(c, _, _)| *c).collect();
    match config.method {
        Method::Mil => {
            let bags: Vec<&[f32]> = ordered
                .iter()
                .map(|(_, _, e)| e.patches.as_slice())
                .collect();
            let (m, loss) =
                MilModel::train(&bags, &classes, DIM, n_classes, &config.mil, config.seed);
            (Head::Mil(m), Some(loss))
        }
        Method::Contrast => {
            let layer = TokenLayer::Local;
            let tokens: Vec<Vec<f32>> = ordered
                .iter()
                .map(|(_, _, e)| layer.of(e).to_vec())
                .collect();
            let storage = TokenStorage::blobs_of(&tokens);
            (
                contrast_head((layer, storage), tokens, reps, &classes, n_classes),
                None,
            )
        }
        Method::Mean | Method::Concat | Method::Attn => {
            let prototypes = match config.recipe {
                Recipe::Ours => class_prototypes(reps, &classes, n_classes),
                Recipe::Authors => authors::prototypes(reps, &classes, n_classes),
            };
            (Head::Prototypes(prototypes), None)
        }
    }
}

/// The class and scores `head` gives a query whose representation is `rep` (unused by MIL,
/// which reads the patch tokens; `contrast` reads both).
fn head_scores(head: &Head, query: &Embedding, rep: &[f32]) -> (usize, Vec<f32>) {
    match head {
        Head::Prototypes(p) => nearest_prototype(rep, p),
        Head::Mil(m) => m.classify(&query.patches),
        Head::Contrast { layer, whole, .. } => {
            let s = whole.scores(layer.of(query), rep);
            (argmax(&s), s)
        }
    }
}

/// The fraction of the training examples `head` assigns to their own class.
fn train_accuracy(head: &Head, ordered: &[OrderedExample<'_>], reps: &[Vec<f32>]) -> f32 {
    let correct = ordered
        .iter()
        .zip(reps)
        .filter(|((c, _, e), rep)| head_scores(head, e, rep).0 == *c)
        .count();
    correct as f32 / ordered.len() as f32
}

impl TrainedClassifier {
    /// The config it was trained with.
    pub fn config(&self) -> &SwitcherConfig {
        &self.config
    }

    /// Its classes' labels, sorted; a class index indexes this.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// (class, frame digest) of every training example, in canonical order.
    pub fn frames(&self) -> &[(usize, Digest)] {
        &self.frames
    }

    /// Training metrics.
    pub fn metrics(&self) -> TrainMetrics {
        let mut n_per_class = vec![0; self.labels.len()];
        for (c, _) in &self.frames {
            n_per_class[*c] += 1;
        }
        TrainMetrics {
            train_accuracy: self.train_accuracy,
            thresholds: self.anomaly.thresholds().to_vec(),
            n_per_class,
            final_loss: self.final_loss,
        }
    }

    /// The predicted class of a query and every class's score (cosine similarity to its
    /// prototype, or the MIL probability).
    pub fn classify(&self, query: &Embedding) -> Result<(usize, Vec<f32>)> {
        let (class, scores, _) = self.assess(query)?;
        Ok((class, scores))
    }

    /// The class and scores of `query`, whose representation is `rep`.
    fn classify_rep(&self, query: &Embedding, rep: &[f32]) -> (usize, Vec<f32>) {
        head_scores(&self.head, query, rep)
    }

    /// The query's anomaly scores against each class.
    pub fn anomaly(&self, query: &Embedding) -> Result<AnomalyScores> {
        Ok(self.assess(query)?.2)
    }

    /// Class, class scores and anomaly scores of a query, from one check and one
    /// representation of it (what a decision needs; [`classify`](Self::classify) and
    /// [`anomaly`](Self::anomaly) are its parts). Whole-window prototypes: the time of the
    /// query is not known.
    pub fn assess(&self, query: &Embedding) -> Result<(usize, Vec<f32>, AnomalyScores)> {
        self.assess_maybe_at(query, None)
    }

    /// [`assess`](Self::assess) for a query taken at task time `t`: the class scores come from
    /// the time-aligned prototypes where [`SwitcherConfig::time_align`] allows. The anomaly
    /// scores stay whole-window: a view is familiar if it matches the class anywhere in the
    /// window, which is what its leave-one-out threshold measures (the authors' gate: the
    /// whole-window scores, which their thresholds were set on).
    pub fn assess_at(&self, query: &Embedding, t: u64) -> Result<(usize, Vec<f32>, AnomalyScores)> {
        self.assess_maybe_at(query, Some(t))
    }

    fn assess_maybe_at(
        &self,
        query: &Embedding,
        t: Option<u64>,
    ) -> Result<(usize, Vec<f32>, AnomalyScores)> {
        let rep = represent(&self.config, query)?;
        let whole = || self.classify_rep(query, &rep);
        // The authors' gate reads the whole-window scores; ours, the representation.
        let authors_gate = self.anomaly.rule() == AnomalyRule::OwnClassScore;
        let (class, scores, gated) = match t.and_then(|t| self.aligned_scores(query, &rep, t)) {
            Some(s) => (argmax(&s), s, authors_gate.then(|| whole().1)),
            None => {
                let (c, s) = whole();
                let gated = authors_gate.then(|| s.clone());
                (c, s, gated)
            }
        };
        if !all_finite(&scores) {
            return Err(SwitcherError::BadQuery(
                "a patch token the decision reads is not finite".into(),
            ));
        }
        let anomaly = match gated {
            Some(w) => self.anomaly.gate(&w),
            None => self.anomaly.score(&rep),
        };
        Ok((class, scores, anomaly))
    }

    /// Per class, the maximum similarity of `rep` to its examples taken within `time_align`
    /// of `t` (the nearest of them, as the [`Monitor`](super::Monitor) scores: a prototype
    /// of even three neighbouring frames blurs a branch that turns away quickly). The
    /// `contrast` head instead contrasts the prototypes of those examples (patch tokens and
    /// `attn` representations): it needs a prototype per place, and three frames 50 ms apart
    /// see each place alike. `None` (whole-window prototypes) when alignment is off, the
    /// times are unknown, the head is MIL, or some class has no frame near `t`: scores of
    /// different kinds would not be comparable.
    fn aligned_scores(&self, query: &Embedding, rep: &[f32], t: u64) -> Option<Vec<f32>> {
        let k = u64::from(self.config.time_align?);
        let times = self.times.as_ref()?;
        if matches!(self.head, Head::Mil(_)) {
            return None;
        }
        let near = |ft: &u32| u64::from(*ft).abs_diff(t) <= k;
        // The anomaly detector keeps each class's representations in canonical order.
        let mut members: Vec<Vec<&[f32]>> = vec![Vec::new(); self.labels.len()];
        let mut index_in_class = vec![0usize; self.labels.len()];
        let mut near_examples = Vec::new();
        for (i, ((c, _), ft)) in self.frames.iter().zip(times).enumerate() {
            let j = index_in_class[*c];
            index_in_class[*c] += 1;
            if near(ft) {
                members[*c].push(&self.anomaly.reps[*c][j]);
                near_examples.push(i);
            }
        }
        if members.iter().any(Vec::is_empty) {
            return None;
        }
        if let Head::Contrast { layer, tokens, .. } = &self.head {
            let mut near_tokens: Vec<Vec<&[f32]>> = vec![Vec::new(); self.labels.len()];
            for i in near_examples {
                near_tokens[self.frames[i].0].push(&tokens[i]);
            }
            let pooled = members.iter().map(|m| prototype(m)).collect();
            let head = ContrastHead::new(&near_tokens, pooled);
            return Some(head.scores(layer.of(query), rep));
        }
        Some(
            members
                .into_iter()
                .map(|m| max_similarity(rep, m))
                .collect(),
        )
    }

    /// The task time of every training example, in canonical order; `None` when unknown.
    pub fn times(&self) -> Option<&[u32]> {
        self.times.as_deref()
    }

    /// BLAKE3 of [`TrainedClassifier::to_bytes`].
    pub fn digest(&self) -> Digest {
        Digest::of(&self.to_bytes())
    }

    /// The canonical serialisation: little-endian, fixed field order, every parameter.
    pub fn to_bytes(&self) -> Vec<u8> {
        bytes::encode(self)
    }

    /// Parses [`TrainedClassifier::to_bytes`] of a classifier that names no token blobs
    /// (every head but `contrast`, and `contrast` classifiers recorded before token blobs);
    /// anything else is a typed error. A classifier as stored: [`from_stored`](Self::from_stored).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        Self::from_stored(bytes, |digest| {
            Err(SwitcherError::TokenBlob {
                digest: *digest,
                reason:
                    "this classifier names token blobs: load it with from_stored, from its store"
                        .into(),
            })
        })
    }

    /// Parses [`TrainedClassifier::to_bytes`], taking the bytes of each token blob it names
    /// from `token_blob` (a blob store's `get_blob`). Each blob is checked against the
    /// digest it is named by.
    pub fn from_stored(
        bytes: &[u8],
        mut token_blob: impl FnMut(&Digest) -> Result<Vec<u8>>,
    ) -> Result<Self> {
        bytes::decode(bytes, &mut token_blob)
    }

    /// The digests of the token blobs its bytes name, in example order (empty but for
    /// `contrast` classifiers trained since token blobs): with the classifier's own digest,
    /// every blob an event that records it references.
    pub fn token_blob_digests(&self) -> &[Digest] {
        match &self.head {
            Head::Contrast {
                storage: TokenStorage::Blobs(d),
                ..
            } => d,
            _ => &[],
        }
    }

    /// This classifier with its tokens kept as `recorded` keeps them: inline (as recorded
    /// before token blobs) or in token blobs. So training again on a record's inputs gives
    /// the recorded bytes in either form; nothing it decides on changes.
    pub fn keeping_tokens_as(mut self, recorded: &TrainedClassifier) -> Self {
        if let (
            Head::Contrast {
                tokens, storage, ..
            },
            Head::Contrast {
                storage: theirs, ..
            },
        ) = (&mut self.head, &recorded.head)
        {
            *storage = match theirs {
                TokenStorage::Inline => TokenStorage::Inline,
                TokenStorage::Blobs(_) => TokenStorage::blobs_of(tokens),
            };
        }
        self
    }

    /// The token blobs its bytes name, each with its digest, one at a time (384 KiB each):
    /// to be stored before the classifier's bytes.
    pub fn token_blobs(&self) -> impl Iterator<Item = (Digest, Vec<u8>)> + '_ {
        let tokens: &[Vec<f32>] = match &self.head {
            Head::Contrast { tokens, .. } => tokens,
            _ => &[],
        };
        self.token_blob_digests()
            .iter()
            .zip(tokens)
            .map(|(d, t)| (*d, token_blob::encode(t)))
    }
}

/// The `contrast` head of these examples' patch tokens of `layer` (kept as `storage` says)
/// and `attn` representations (`reps`; `classes[i]`: example `i`'s class): each class's
/// prototypes are the means of its examples' tokens and representations.
fn contrast_head(
    (layer, storage): (TokenLayer, TokenStorage),
    tokens: Vec<Vec<f32>>,
    reps: &[Vec<f32>],
    classes: &[usize],
    n_classes: usize,
) -> Head {
    let mut examples: Vec<Vec<&[f32]>> = vec![Vec::new(); n_classes];
    for (p, c) in tokens.iter().zip(classes) {
        examples[*c].push(p);
    }
    let whole = ContrastHead::new(&examples, class_prototypes(reps, classes, n_classes));
    Head::Contrast {
        layer,
        tokens,
        storage,
        whole,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::constructed;

    /// Class "a" and "b" differ at places 0..8: along axis 0 / 1 in the last layer's tokens
    /// and along axis 2 / 3 in the `local` ones. A query that is "a" in its `local` tokens and
    /// "b" in its last layer's tells which tokens a head compares.
    fn scene(last: usize, local: usize) -> Embedding {
        let mut e = constructed(|k| if k < 8 { last } else { 10 + k % 5 }, |_, _| 1.0);
        e.local = constructed(|k| if k < 8 { local } else { 10 + k % 5 }, |_, _| 1.0).local;
        e
    }

    #[test]
    fn switcher_contrast_trains_on_local_tokens_and_a_recorded_last_layer_head_keeps_its_own() {
        let examples: Vec<Embedding> = (0..4).map(|i| scene(i / 2, 2 + i / 2)).collect();
        let ex: Vec<Example<'_>> = examples
            .iter()
            .enumerate()
            .map(|(i, e)| Example::new(["a", "b"][i / 2], Digest::of(&[i as u8]), e))
            .collect();
        let local = train(&SwitcherConfig::default(), &ex).unwrap();
        assert!(matches!(
            local.head,
            Head::Contrast {
                layer: TokenLayer::Local,
                ..
            }
        ));
        let query = scene(1, 2);
        assert_eq!(local.classify(&query).unwrap().0, 0);
        // Stored as head byte 4 (token blobs), read back the same through its blobs.
        // Each class's two examples have the same tokens: one blob for both.
        let blobs: std::collections::HashMap<Digest, Vec<u8>> = local.token_blobs().collect();
        assert_eq!((local.token_blob_digests().len(), blobs.len()), (4, 2));
        let back =
            TrainedClassifier::from_stored(&local.to_bytes(), |d| Ok(blobs[d].clone())).unwrap();
        assert_eq!(back, local);

        // A classifier recorded before `local` existed: head byte 2, the last layer's tokens.
        let mut recorded = local.clone();
        if let Head::Contrast { layer, tokens, .. } = &recorded.head {
            assert_eq!(*layer, TokenLayer::Local);
            let last: Vec<Vec<f32>> = examples.iter().map(|e| e.patches.clone()).collect();
            assert_ne!(*tokens, last);
            let classes: Vec<usize> = recorded.frames.iter().map(|(c, _)| *c).collect();
            let reps: Vec<Vec<f32>> = recorded.anomaly.reps.iter().flatten().cloned().collect();
            recorded.head = contrast_head(
                (TokenLayer::Last, TokenStorage::Inline),
                last,
                &reps,
                &classes,
                2,
            );
        }
        let bytes = recorded.to_bytes();
        let back = TrainedClassifier::from_bytes(&bytes).unwrap();
        assert_eq!(back, recorded);
        assert_eq!(back.digest(), Digest::of(&bytes));
        // It decides on the last layer's tokens, as when it was recorded.
        assert_eq!(back.classify(&query).unwrap().0, 1);
        // A `local` classifier recorded before token blobs (head byte 3, inline): training
        // again gives its bytes once its tokens are kept as it keeps them.
        let mut inline = local.clone();
        if let Head::Contrast { storage, .. } = &mut inline.head {
            *storage = TokenStorage::Inline;
        }
        let bytes = inline.to_bytes();
        assert!(bytes.len() > 4 * PATCHES * DIM * 4, "tokens inline");
        assert_eq!(TrainedClassifier::from_bytes(&bytes).unwrap(), inline);
        let again = train(&SwitcherConfig::default(), &ex).unwrap();
        assert_ne!(again.digest(), inline.digest());
        assert_eq!(
            again.keeping_tokens_as(&inline).digest(),
            Digest::of(&bytes)
        );
        assert_eq!(
            local.clone().keeping_tokens_as(&local).digest(),
            local.digest()
        );
        // Both layers' time-aligned decisions read the same tokens as the whole window's.
        let timed: Vec<Example<'_>> = ex.iter().map(|x| x.at(0)).collect();
        let aligned = train(&SwitcherConfig::default(), &timed).unwrap();
        assert_eq!(aligned.assess_at(&query, 0).unwrap().0, 0);
    }
}
