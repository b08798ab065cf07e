//! Deterministic training of one DS's branch classifier and anomaly detector, and the
//! classifier's canonical bytes (its digest names it in the `SwitcherRetrained` event, so a
//! classifier rebuilt by replay can be checked bit for bit).

use super::anomaly::{max_similarity, AnomalyDetector, AnomalyScores};
use super::config::{AttnConfig, Gating, Method, MilConfig, Reduce, SwitcherConfig};
use super::contrast::ContrastHead;
use super::error::{Result, SwitcherError};
use super::heads::{all_finite, argmax, checked_representation, nearest_prototype, prototype};
use super::mil::MilModel;
use super::{Embedding, DIM, PATCHES};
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

/// The serialisation of a classifier without time alignment (kept, so classifiers recorded
/// before it existed still rebuild bit for bit).
const MAGIC: &[u8; 8] = b"SSWCLS01";
/// The serialisation with time alignment: version 1, then the alignment and the examples'
/// task times at the end.
const MAGIC_TIMED: &[u8; 8] = b"SSWCLS02";
/// `time_align` of `None`, as written.
const NO_ALIGN: u32 = u32::MAX;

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
        /// The head of each class's prototype over the whole window.
        whole: ContrastHead,
    },
}

/// Which patch tokens a `contrast` head compares. Training always takes
/// [`TokenLayer::Local`]; a classifier recorded before the backbone had a `local` output
/// keeps deciding on the last layer's tokens, as it did when it was recorded, so replaying
/// a past version gives the decisions that version gave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum TokenLayer {
    /// The last layer's ([`Embedding::patches`]; stored head byte 2).
    Last,
    /// Block [`LOCAL_LAYER`](super::embed::LOCAL_LAYER)'s ([`Embedding::local`]; head byte 3).
    Local,
}

impl TokenLayer {
    /// The head byte a `contrast` classifier of this layer is stored with.
    fn head_byte(self) -> u8 {
        match self {
            TokenLayer::Last => 2,
            TokenLayer::Local => 3,
        }
    }

    /// The layer a stored head byte names; `None` for a head that is not `contrast`.
    fn of_head_byte(byte: u8) -> Option<Self> {
        [TokenLayer::Last, TokenLayer::Local]
            .into_iter()
            .find(|l| l.head_byte() == byte)
    }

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
    let mut labels: Vec<String> = examples.iter().map(|x| x.label.to_string()).collect();
    labels.sort();
    labels.dedup();
    if labels.is_empty() {
        return Err(SwitcherError::TrainingData("no examples".into()));
    }
    let class_of = |l: &str| labels.binary_search_by(|x| x.as_str().cmp(l)).unwrap_or(0);
    let mut sorted: Vec<(usize, &Example<'_>)> =
        examples.iter().map(|x| (class_of(x.label), x)).collect();
    // Stable, and the time breaks ties: one frame (a robot standing still) may be taken at
    // several times.
    sorted.sort_by_key(|(c, x)| (*c, x.frame, x.t));
    let times: Option<Vec<u32>> = sorted.iter().map(|(_, x)| x.t).collect();
    let ordered: Vec<(usize, Digest, &Embedding)> = sorted
        .iter()
        .map(|(c, x)| (*c, x.frame, x.embedding))
        .collect();

    // Each example is checked as a query is: every value the classifier is made from must be
    // finite. For `attn` that is the attention and the patches it keeps, so training no
    // longer reads all 790 KB of every example (it was most of the training time);
    // `contrast` keeps every patch token, so its examples are checked whole.
    let reps: Vec<Vec<f32>> = ordered
        .iter()
        .map(|(_, _, e)| {
            if config.method == Method::Contrast {
                e.check()?;
            }
            checked_representation(config.method, &config.attn, e)
        })
        .collect::<Result<_>>()?;
    let mut per_class: Vec<Vec<Vec<f32>>> = vec![Vec::new(); labels.len()];
    for ((c, _, _), r) in ordered.iter().zip(&reps) {
        per_class[*c].push(r.clone());
    }
    let anomaly = AnomalyDetector::fit(per_class, config.percentile_keep)?;

    let classes: Vec<usize> = ordered.iter().map(|(c, _, _)| *c).collect();
    let (head, final_loss) = match config.method {
        Method::Mil => {
            let bags: Vec<&[f32]> = ordered
                .iter()
                .map(|(_, _, e)| e.patches.as_slice())
                .collect();
            let (m, loss) =
                MilModel::train(&bags, &classes, DIM, labels.len(), &config.mil, config.seed);
            (Head::Mil(m), Some(loss))
        }
        Method::Contrast => {
            let layer = TokenLayer::Local;
            let tokens = ordered
                .iter()
                .map(|(_, _, e)| layer.of(e).to_vec())
                .collect();
            (
                contrast_head(layer, tokens, &reps, &classes, labels.len()),
                None,
            )
        }
        Method::Mean | Method::Concat | Method::Attn => (
            Head::Prototypes(class_prototypes(&reps, &classes, labels.len())),
            None,
        ),
    };
    let mut classifier = TrainedClassifier {
        config: *config,
        labels,
        frames: ordered.iter().map(|(c, d, _)| (*c, *d)).collect(),
        times,
        head,
        anomaly,
        train_accuracy: 0.0,
        final_loss,
    };
    let correct = ordered
        .iter()
        .zip(&reps)
        .filter(|((c, _, e), rep)| classifier.classify_rep(e, rep).0 == *c)
        .count();
    classifier.train_accuracy = correct as f32 / ordered.len() as f32;
    Ok(classifier)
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

    /// The class and scores of `query`, whose representation is `rep` (unused by MIL, which
    /// reads the patch tokens; `contrast` reads both).
    fn classify_rep(&self, query: &Embedding, rep: &[f32]) -> (usize, Vec<f32>) {
        match &self.head {
            Head::Prototypes(p) => nearest_prototype(rep, p),
            Head::Mil(m) => m.classify(&query.patches),
            Head::Contrast { layer, whole, .. } => {
                let s = whole.scores(layer.of(query), rep);
                (argmax(&s), s)
            }
        }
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
    /// window, which is what its leave-one-out threshold measures.
    pub fn assess_at(&self, query: &Embedding, t: u64) -> Result<(usize, Vec<f32>, AnomalyScores)> {
        self.assess_maybe_at(query, Some(t))
    }

    fn assess_maybe_at(
        &self,
        query: &Embedding,
        t: Option<u64>,
    ) -> Result<(usize, Vec<f32>, AnomalyScores)> {
        let rep = checked_representation(self.config.method, &self.config.attn, query)?;
        let (class, scores) = match t.and_then(|t| self.aligned_scores(query, &rep, t)) {
            Some(s) => (argmax(&s), s),
            None => self.classify_rep(query, &rep),
        };
        if !all_finite(&scores) {
            return Err(SwitcherError::BadQuery(
                "a patch token the decision reads is not finite".into(),
            ));
        }
        Ok((class, scores, self.anomaly.score(&rep)))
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
        let mut w = Vec::new();
        let timed = self.config.time_align.is_some() || self.times.is_some();
        w.extend_from_slice(if timed { MAGIC_TIMED } else { MAGIC });
        let c = &self.config;
        w.push(match c.method {
            Method::Mean => 0,
            Method::Concat => 1,
            Method::Attn => 2,
            Method::Mil => 3,
            Method::Contrast => 4,
        });
        w.push(match c.attn.gating {
            Gating::Hard => 0,
            Gating::Soft => 1,
        });
        w.push(match c.attn.reduce {
            Reduce::Mean => 0,
            Reduce::Max => 1,
        });
        put_f64(&mut w, c.attn.attn_keep);
        put_f64(&mut w, c.percentile_keep);
        w.extend_from_slice(&c.seed.to_le_bytes());
        put_u32(&mut w, c.mil.hidden);
        put_f32s(&mut w, &[c.mil.dropout, c.mil.lr, c.mil.weight_decay]);
        put_u32(&mut w, c.mil.epochs);
        put_f32s(&mut w, &[c.mil.clip_norm]);
        put_u32(&mut w, self.labels.len());
        for l in &self.labels {
            put_u32(&mut w, l.len());
            w.extend_from_slice(l.as_bytes());
        }
        put_u32(&mut w, self.frames.len());
        for (c, d) in &self.frames {
            put_u32(&mut w, *c);
            w.extend_from_slice(d.as_bytes());
        }
        match &self.head {
            Head::Prototypes(p) => {
                w.push(0);
                put_matrix(&mut w, p);
            }
            Head::Mil(m) => {
                w.push(1);
                let (din, hidden, classes) = m.sizes();
                put_u32(&mut w, din);
                put_u32(&mut w, hidden);
                put_u32(&mut w, classes);
                put_u32(&mut w, m.params().len());
                put_f32s(&mut w, m.params());
            }
            // The prototypes and place weights are functions of the examples: not stored.
            Head::Contrast { layer, tokens, .. } => {
                w.push(layer.head_byte());
                put_matrix(&mut w, tokens);
            }
        }
        for class in &self.anomaly.reps {
            put_matrix(&mut w, class);
        }
        put_f32s(&mut w, &self.anomaly.thresholds);
        put_f32s(&mut w, &[self.train_accuracy]);
        put_f64(&mut w, self.final_loss.unwrap_or(f64::NAN));
        if timed {
            let k = c.time_align.unwrap_or(NO_ALIGN);
            w.extend_from_slice(&k.to_le_bytes());
            match &self.times {
                None => w.push(0),
                Some(ts) => {
                    w.push(1);
                    for t in ts {
                        w.extend_from_slice(&t.to_le_bytes());
                    }
                }
            }
        }
        w
    }

    /// Parses [`TrainedClassifier::to_bytes`]; anything else is a typed error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut r = Reader { buf: bytes, pos: 0 };
        let timed = match r.take(8)? {
            m if m == MAGIC => false,
            m if m == MAGIC_TIMED => true,
            _ => return Err(corrupt("bad magic")),
        };
        let method = match r.u8()? {
            0 => Method::Mean,
            1 => Method::Concat,
            2 => Method::Attn,
            3 => Method::Mil,
            4 => Method::Contrast,
            m => return Err(corrupt(format!("method {m}"))),
        };
        let gating = match r.u8()? {
            0 => Gating::Hard,
            1 => Gating::Soft,
            g => return Err(corrupt(format!("gating {g}"))),
        };
        let reduce = match r.u8()? {
            0 => Reduce::Mean,
            1 => Reduce::Max,
            g => return Err(corrupt(format!("reduce {g}"))),
        };
        let attn_keep = r.f64()?;
        let percentile_keep = r.f64()?;
        let seed = u64::from_le_bytes(r.array()?);
        let hidden = r.u32()?;
        let [dropout, lr, weight_decay] = [r.f32()?, r.f32()?, r.f32()?];
        let epochs = r.u32()?;
        let clip_norm = r.f32()?;
        let mut config = SwitcherConfig {
            method,
            attn: AttnConfig {
                gating,
                reduce,
                attn_keep,
            },
            percentile_keep,
            seed,
            mil: MilConfig {
                hidden,
                dropout,
                lr,
                weight_decay,
                epochs,
                clip_norm,
            },
            time_align: None,
        };
        config.validate().map_err(|e| corrupt(e.to_string()))?;
        let n_labels = r.count(4)?;
        let mut labels = Vec::with_capacity(n_labels);
        for _ in 0..n_labels {
            let len = r.count(1)?;
            let s = std::str::from_utf8(r.take(len)?).map_err(|_| corrupt("label is not UTF-8"))?;
            labels.push(s.to_string());
        }
        if labels.is_empty() || labels.windows(2).any(|w| w[0] >= w[1]) {
            return Err(corrupt("labels are not a sorted, non-empty set"));
        }
        let n_frames = r.count(36)?;
        let mut frames = Vec::with_capacity(n_frames);
        for _ in 0..n_frames {
            let c = r.u32()?;
            if c >= labels.len() {
                return Err(corrupt(format!("frame of class {c}")));
            }
            frames.push((c, Digest(r.array()?)));
        }
        /// The head as stored: `contrast`'s needs the representations stored after it.
        enum Stored {
            Head(Head),
            Contrast(TokenLayer, Vec<Vec<f32>>),
        }
        let stored = match r.u8()? {
            0 => {
                let p = r.matrix()?;
                if p.len() != labels.len() {
                    return Err(corrupt("one prototype per class"));
                }
                Stored::Head(Head::Prototypes(p))
            }
            1 => {
                let (din, hidden, classes) = (r.u32()?, r.u32()?, r.u32()?);
                let n = r.count(4)?;
                let params = r.f32s(n)?;
                if classes != labels.len() || din != DIM {
                    return Err(corrupt("MIL sizes do not fit the labels"));
                }
                Stored::Head(Head::Mil(
                    MilModel::from_parts(din, hidden, classes, params)
                        .ok_or_else(|| corrupt("MIL parameter count"))?,
                ))
            }
            h => {
                let layer =
                    TokenLayer::of_head_byte(h).ok_or_else(|| corrupt(format!("head {h}")))?;
                let p = r.matrix()?;
                if p.len() != frames.len() || p.iter().any(|r| r.len() != PATCHES * DIM) {
                    return Err(corrupt("one set of patch tokens per training example"));
                }
                // Built once the anomaly detector's `attn` representations are read.
                Stored::Contrast(layer, p)
            }
        };
        let head_fits = match &stored {
            Stored::Head(Head::Prototypes(_)) => !matches!(method, Method::Mil | Method::Contrast),
            Stored::Head(Head::Mil(_)) => method == Method::Mil,
            Stored::Head(Head::Contrast { .. }) | Stored::Contrast(..) => {
                method == Method::Contrast
            }
        };
        if !head_fits {
            return Err(corrupt(format!(
                "a {} classifier with another head",
                method.name()
            )));
        }
        let mut reps = Vec::with_capacity(labels.len());
        for c in 0..labels.len() {
            let class = r.matrix()?;
            // A time-aligned decision finds an example's representation by its place in its
            // class.
            if class.len() != frames.iter().filter(|(k, _)| *k == c).count() {
                return Err(corrupt("one representation per training example"));
            }
            reps.push(class);
        }
        let head = match stored {
            Stored::Head(h) => h,
            Stored::Contrast(layer, p) => {
                let classes: Vec<usize> = frames.iter().map(|(c, _)| *c).collect();
                let pooled: Vec<Vec<f32>> = reps.iter().flatten().cloned().collect();
                contrast_head(layer, p, &pooled, &classes, labels.len())
            }
        };
        let thresholds = r.f32s(labels.len())?;
        let train_accuracy = r.f32()?;
        let loss = r.f64()?;
        let mut times = None;
        if timed {
            config.time_align = Some(r.u32()? as u32).filter(|k| *k != NO_ALIGN);
            config.validate().map_err(|e| corrupt(e.to_string()))?;
            match r.u8()? {
                0 => {}
                1 => times = Some(r.words(frames.len())?.map(u32::from_le_bytes).collect()),
                f => return Err(corrupt(format!("times flag {f}"))),
            }
        }
        if r.pos != bytes.len() {
            return Err(corrupt("trailing bytes"));
        }
        Ok(TrainedClassifier {
            config,
            labels,
            frames,
            times,
            head,
            anomaly: AnomalyDetector { reps, thresholds },
            train_accuracy,
            final_loss: (!loss.is_nan()).then_some(loss),
        })
    }
}

/// The `contrast` head of these examples' patch tokens of `layer` and `attn`
/// representations (`reps`; `classes[i]`: example `i`'s class): each class's prototypes are
/// the means of its examples' tokens and representations.
fn contrast_head(
    layer: TokenLayer,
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
        whole,
    }
}

/// Per class, the [`prototype`] of its rows (`classes[i]`: row `i`'s class), summed in row
/// order.
fn class_prototypes(rows: &[Vec<f32>], classes: &[usize], n_classes: usize) -> Vec<Vec<f32>> {
    (0..n_classes)
        .map(|c| {
            let members: Vec<&[f32]> = rows
                .iter()
                .zip(classes)
                .filter(|(_, k)| **k == c)
                .map(|(r, _)| r.as_slice())
                .collect();
            prototype(&members)
        })
        .collect()
}

fn corrupt(m: impl Into<String>) -> SwitcherError {
    SwitcherError::Corrupt(m.into())
}

fn put_u32(w: &mut Vec<u8>, v: usize) {
    // Every count here is far below 2³²: sizes of DS datasets and embeddings.
    w.extend_from_slice(&(v as u32).to_le_bytes());
}

fn put_f64(w: &mut Vec<u8>, v: f64) {
    w.extend_from_slice(&v.to_le_bytes());
}

fn put_f32s(w: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        w.extend_from_slice(&x.to_le_bytes());
    }
}

fn put_matrix(w: &mut Vec<u8>, rows: &[Vec<f32>]) {
    put_u32(w, rows.len());
    put_u32(w, rows.first().map_or(0, Vec::len));
    for r in rows {
        put_f32s(w, r);
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or_else(|| corrupt("truncated"))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<usize> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }
    /// A count of items of at least `item` bytes each, refused when the rest of the buffer
    /// cannot hold them (so a corrupt count never allocates).
    fn count(&mut self, item: usize) -> Result<usize> {
        let n = self.u32()?;
        if n.saturating_mul(item) > self.buf.len() - self.pos {
            return Err(corrupt("count larger than the data"));
        }
        Ok(n)
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// `n` little-endian 4-byte words.
    fn words(&mut self, n: usize) -> Result<impl Iterator<Item = [u8; 4]> + 'a> {
        let bytes = self.take(n.checked_mul(4).ok_or_else(|| corrupt("count overflow"))?)?;
        Ok(bytes.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]))
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>> {
        Ok(self.words(n)?.map(f32::from_le_bytes).collect())
    }
    fn matrix(&mut self) -> Result<Vec<Vec<f32>>> {
        let rows = self.u32()?;
        let cols = self.u32()?;
        if (rows > 0 && cols == 0)
            || rows.saturating_mul(cols).saturating_mul(4) > self.buf.len() - self.pos
        {
            return Err(corrupt("matrix larger than the data"));
        }
        (0..rows).map(|_| self.f32s(cols)).collect()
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
        // Stored as head byte 3, read back the same.
        let back = TrainedClassifier::from_bytes(&local.to_bytes()).unwrap();
        assert_eq!(back, local);

        // A classifier recorded before `local` existed: head byte 2, the last layer's tokens.
        let mut recorded = local.clone();
        if let Head::Contrast { layer, tokens, .. } = &recorded.head {
            assert_eq!(*layer, TokenLayer::Local);
            let last: Vec<Vec<f32>> = examples.iter().map(|e| e.patches.clone()).collect();
            assert_ne!(*tokens, last);
            let classes: Vec<usize> = recorded.frames.iter().map(|(c, _)| *c).collect();
            let reps: Vec<Vec<f32>> = recorded.anomaly.reps.iter().flatten().cloned().collect();
            recorded.head = contrast_head(TokenLayer::Last, last, &reps, &classes, 2);
        }
        let bytes = recorded.to_bytes();
        let back = TrainedClassifier::from_bytes(&bytes).unwrap();
        assert_eq!(back, recorded);
        assert_eq!(back.digest(), Digest::of(&bytes));
        // It decides on the last layer's tokens, as when it was recorded.
        assert_eq!(back.classify(&query).unwrap().0, 1);
        // Both layers' time-aligned decisions read the same tokens as the whole window's.
        let timed: Vec<Example<'_>> = ex.iter().map(|x| x.at(0)).collect();
        let aligned = train(&SwitcherConfig::default(), &timed).unwrap();
        assert_eq!(aligned.assess_at(&query, 0).unwrap().0, 0);
    }
}
