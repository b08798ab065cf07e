//! The canonical bytes of a [`TrainedClassifier`]: little-endian, fixed field order, every
//! parameter. Its digest names the classifier in the `SwitcherRetrained` event, so these
//! bytes never change for a classifier already recorded.
//!
//! Layout, in order: the magic ([`MAGIC`]; [`MAGIC_TIMED`] when the classifier has a
//! time alignment or its examples' times; [`MAGIC_INPUT`] when its input or recipe is not
//! the colour input and our maths, which every classifier recorded before had); the config (method, gating, reduce, `attn_keep`,
//! `percentile_keep`, seed, the MIL parameters); the labels; the (class, frame digest) of
//! every example; the head; the anomaly detector's representations per class and its
//! thresholds; the training accuracy and final loss; in the timed format and after, the
//! time alignment and the examples' task times; last, in [`MAGIC_INPUT`]'s format only, the
//! input and recipe bytes.
//!
//! A `contrast` head is its byte and its examples' patch tokens: inline (head bytes 2 and 3,
//! every classifier recorded before token blobs), or the digests of their token blobs (head
//! bytes 4 and 5, `token_blob`), which the decoder is handed by whoever holds the blobs.

use super::{contrast_head, token_blob, Head, TokenLayer, TokenStorage, TrainedClassifier};
use crate::anomaly::{AnomalyDetector, AnomalyRule};
use crate::config::{AttnConfig, Gating, Input, Method, MilConfig, Recipe, Reduce, SwitcherConfig};
use crate::error::{Result, SwitcherError};
use crate::mil::MilModel;
use crate::{DIM, PATCHES};
use seeswitch_digest::Digest;

/// The serialisation of a classifier without time alignment (kept, so classifiers recorded
/// before it existed still rebuild bit for bit).
const MAGIC: &[u8; 8] = b"SSWCLS01";
/// The serialisation with time alignment: version 1, then the alignment and the examples'
/// task times at the end.
const MAGIC_TIMED: &[u8; 8] = b"SSWCLS02";
/// The serialisation with the backbone input and the recipe: the timed format, then an
/// input byte (0 colour, 1 gray) and a recipe byte (0 ours, 1 the authors').
const MAGIC_INPUT: &[u8; 8] = b"SSWCLS03";
/// `time_align` of `None`, as written.
const NO_ALIGN: u32 = u32::MAX;

/// [`TrainedClassifier::to_bytes`].
pub(super) fn encode(classifier: &TrainedClassifier) -> Vec<u8> {
    let mut w = Vec::new();
    let c = &classifier.config;
    let inputs = (c.input, c.recipe) != (Input::Colour, Recipe::Ours);
    let timed = inputs || c.time_align.is_some() || classifier.times.is_some();
    w.extend_from_slice(match (inputs, timed) {
        (true, _) => MAGIC_INPUT,
        (false, true) => MAGIC_TIMED,
        (false, false) => MAGIC,
    });
    put_config(&mut w, &classifier.config);
    put_labels(&mut w, &classifier.labels);
    put_frames(&mut w, &classifier.frames);
    put_head(&mut w, &classifier.head);
    for class in &classifier.anomaly.reps {
        put_matrix(&mut w, class);
    }
    put_f32s(&mut w, &classifier.anomaly.thresholds);
    put_f32s(&mut w, &[classifier.train_accuracy]);
    put_f64(&mut w, classifier.final_loss.unwrap_or(f64::NAN));
    if timed {
        put_times(
            &mut w,
            classifier.config.time_align,
            classifier.times.as_deref(),
        );
    }
    if inputs {
        w.push(input_byte(c.input));
        w.push(recipe_byte(c.recipe));
    }
    w
}

/// [`TrainedClassifier::from_bytes`].
pub(super) fn decode(
    bytes: &[u8],
    token_blob: &mut dyn FnMut(&Digest) -> Result<Vec<u8>>,
) -> Result<TrainedClassifier> {
    let mut r = Reader { buf: bytes, pos: 0 };
    let (timed, inputs) = read_magic(&mut r)?;
    let mut config = read_config(&mut r)?;
    let labels = read_labels(&mut r)?;
    let frames = read_frames(&mut r, labels.len())?;
    let stored = read_head(&mut r, labels.len(), frames.len(), token_blob)?;
    stored.check_fits(config.method)?;
    let reps = read_reps(&mut r, labels.len(), &frames)?;
    let head = stored.build(&reps, &frames, labels.len());
    let thresholds = r.f32s(labels.len())?;
    let train_accuracy = r.f32()?;
    let loss = r.f64()?;
    let mut times = None;
    if timed {
        config.time_align = read_time_align(&mut r)?;
        config.validate().map_err(|e| corrupt(e.to_string()))?;
        times = read_times(&mut r, frames.len())?;
    }
    if inputs {
        (config.input, config.recipe) = read_inputs(&mut r)?;
        config.validate().map_err(|e| corrupt(e.to_string()))?;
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
        anomaly: AnomalyDetector {
            reps,
            thresholds,
            rule: AnomalyRule::of(config.recipe),
        },
        train_accuracy,
        final_loss: (!loss.is_nan()).then_some(loss),
    })
}

/// The config's bytes, `time_align` aside (it is written last, in the timed format only).
fn put_config(w: &mut Vec<u8>, c: &SwitcherConfig) {
    w.push(method_byte(c.method));
    w.push(match c.attn.gating {
        Gating::Hard => 0,
        Gating::Soft => 1,
    });
    w.push(match c.attn.reduce {
        Reduce::Mean => 0,
        Reduce::Max => 1,
    });
    put_f64(w, c.attn.attn_keep);
    put_f64(w, c.percentile_keep);
    w.extend_from_slice(&c.seed.to_le_bytes());
    put_u32(w, c.mil.hidden);
    put_f32s(w, &[c.mil.dropout, c.mil.lr, c.mil.weight_decay]);
    put_u32(w, c.mil.epochs);
    put_f32s(w, &[c.mil.clip_norm]);
}

/// The byte a method is stored as.
fn method_byte(method: Method) -> u8 {
    match method {
        Method::Mean => 0,
        Method::Concat => 1,
        Method::Attn => 2,
        Method::Mil => 3,
        Method::Contrast => 4,
    }
}

fn put_labels(w: &mut Vec<u8>, labels: &[String]) {
    put_u32(w, labels.len());
    for l in labels {
        put_u32(w, l.len());
        w.extend_from_slice(l.as_bytes());
    }
}

fn put_frames(w: &mut Vec<u8>, frames: &[(usize, Digest)]) {
    put_u32(w, frames.len());
    for (c, d) in frames {
        put_u32(w, *c);
        w.extend_from_slice(d.as_bytes());
    }
}

/// The head: its byte (0 prototypes, 1 MIL, [`contrast_byte`] for `contrast`), then its
/// parameters.
fn put_head(w: &mut Vec<u8>, head: &Head) {
    match head {
        Head::Prototypes(p) => {
            w.push(0);
            put_matrix(w, p);
        }
        Head::Mil(m) => {
            w.push(1);
            let (din, hidden, classes) = m.sizes();
            put_u32(w, din);
            put_u32(w, hidden);
            put_u32(w, classes);
            put_u32(w, m.params().len());
            put_f32s(w, m.params());
        }
        // The prototypes and place weights are functions of the examples: not stored.
        Head::Contrast {
            layer,
            tokens,
            storage,
            ..
        } => {
            w.push(contrast_byte(*layer, storage));
            match storage {
                TokenStorage::Inline => put_matrix(w, tokens),
                TokenStorage::Blobs(digests) => {
                    put_u32(w, digests.len());
                    for d in digests {
                        w.extend_from_slice(d.as_bytes());
                    }
                }
            }
        }
    }
}

/// The head byte of a `contrast` head of `layer`'s tokens kept as `storage`: 2 (last layer)
/// and 3 (`local`) inline, as recorded before token blobs; 4 (`local`) and 5 (last layer) in
/// token blobs.
fn contrast_byte(layer: TokenLayer, storage: &TokenStorage) -> u8 {
    match (layer, storage) {
        (TokenLayer::Last, TokenStorage::Inline) => 2,
        (TokenLayer::Local, TokenStorage::Inline) => 3,
        (TokenLayer::Local, TokenStorage::Blobs(_)) => 4,
        (TokenLayer::Last, TokenStorage::Blobs(_)) => 5,
    }
}

/// The timed format's tail: the alignment ([`NO_ALIGN`] for none), then a flag and, when
/// set, the examples' task times.
fn put_times(w: &mut Vec<u8>, time_align: Option<u32>, times: Option<&[u32]>) {
    let k = time_align.unwrap_or(NO_ALIGN);
    w.extend_from_slice(&k.to_le_bytes());
    match times {
        None => w.push(0),
        Some(ts) => {
            w.push(1);
            for t in ts {
                w.extend_from_slice(&t.to_le_bytes());
            }
        }
    }
}

/// Whether the bytes are in the timed format, and whether they end with the input and
/// recipe.
fn read_magic(r: &mut Reader<'_>) -> Result<(bool, bool)> {
    match r.take(8)? {
        m if m == MAGIC => Ok((false, false)),
        m if m == MAGIC_TIMED => Ok((true, false)),
        m if m == MAGIC_INPUT => Ok((true, true)),
        _ => Err(corrupt("bad magic")),
    }
}

/// The byte an input is stored as.
fn input_byte(input: Input) -> u8 {
    match input {
        Input::Colour => 0,
        Input::Gray => 1,
    }
}

/// The byte a recipe is stored as.
fn recipe_byte(recipe: Recipe) -> u8 {
    match recipe {
        Recipe::Ours => 0,
        Recipe::Authors => 1,
    }
}

/// The input and recipe bytes of [`MAGIC_INPUT`]'s format.
fn read_inputs(r: &mut Reader<'_>) -> Result<(Input, Recipe)> {
    let input = match r.u8()? {
        b if b == input_byte(Input::Colour) => Input::Colour,
        b if b == input_byte(Input::Gray) => Input::Gray,
        b => return Err(corrupt(format!("input {b}"))),
    };
    let recipe = match r.u8()? {
        b if b == recipe_byte(Recipe::Ours) => Recipe::Ours,
        b if b == recipe_byte(Recipe::Authors) => Recipe::Authors,
        b => return Err(corrupt(format!("recipe {b}"))),
    };
    Ok((input, recipe))
}

/// The config as [`put_config`] wrote it (no time alignment yet), checked valid.
fn read_config(r: &mut Reader<'_>) -> Result<SwitcherConfig> {
    let method = read_method(r)?;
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
    let config = SwitcherConfig {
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
        input: Input::Colour,
        recipe: Recipe::Ours,
    };
    config.validate().map_err(|e| corrupt(e.to_string()))?;
    Ok(config)
}

fn read_method(r: &mut Reader<'_>) -> Result<Method> {
    Ok(match r.u8()? {
        0 => Method::Mean,
        1 => Method::Concat,
        2 => Method::Attn,
        3 => Method::Mil,
        4 => Method::Contrast,
        m => return Err(corrupt(format!("method {m}"))),
    })
}

/// The labels: UTF-8, a sorted, non-empty set.
fn read_labels(r: &mut Reader<'_>) -> Result<Vec<String>> {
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
    Ok(labels)
}

/// The (class, frame digest) of every example, each class one of `n_classes`.
fn read_frames(r: &mut Reader<'_>, n_classes: usize) -> Result<Vec<(usize, Digest)>> {
    let n_frames = r.count(36)?;
    let mut frames = Vec::with_capacity(n_frames);
    for _ in 0..n_frames {
        let c = r.u32()?;
        if c >= n_classes {
            return Err(corrupt(format!("frame of class {c}")));
        }
        frames.push((c, Digest(r.array()?)));
    }
    Ok(frames)
}

/// The head as stored: `contrast`'s needs the representations stored after it.
enum StoredHead {
    /// A head complete as read.
    Head(Head),
    /// A `contrast` head's layer and storage and per-example patch tokens, built once the
    /// anomaly detector's `attn` representations are read.
    Contrast((TokenLayer, TokenStorage), Vec<Vec<f32>>),
}

impl StoredHead {
    /// Refuses a head another than `method` trains.
    fn check_fits(&self, method: Method) -> Result<()> {
        let fits = match self {
            StoredHead::Head(Head::Prototypes(_)) => {
                !matches!(method, Method::Mil | Method::Contrast)
            }
            StoredHead::Head(Head::Mil(_)) => method == Method::Mil,
            StoredHead::Head(Head::Contrast { .. }) | StoredHead::Contrast(..) => {
                method == Method::Contrast
            }
        };
        if !fits {
            return Err(corrupt(format!(
                "a {} classifier with another head",
                method.name()
            )));
        }
        Ok(())
    }

    /// The head, given the anomaly detector's representations per class (`reps`).
    fn build(self, reps: &[Vec<Vec<f32>>], frames: &[(usize, Digest)], n_classes: usize) -> Head {
        match self {
            StoredHead::Head(h) => h,
            StoredHead::Contrast(kept, p) => {
                let classes: Vec<usize> = frames.iter().map(|(c, _)| *c).collect();
                let pooled: Vec<Vec<f32>> = reps.iter().flatten().cloned().collect();
                contrast_head(kept, p, &pooled, &classes, n_classes)
            }
        }
    }
}

/// The head as [`put_head`] wrote it, its sizes checked against `n_classes` classes and
/// `n_frames` examples; a `contrast` head's token blobs taken from `token_blob`.
fn read_head(
    r: &mut Reader<'_>,
    n_classes: usize,
    n_frames: usize,
    token_blob: &mut dyn FnMut(&Digest) -> Result<Vec<u8>>,
) -> Result<StoredHead> {
    let (layer, blobs) = match r.u8()? {
        0 => {
            let p = r.matrix()?;
            if p.len() != n_classes {
                return Err(corrupt("one prototype per class"));
            }
            return Ok(StoredHead::Head(Head::Prototypes(p)));
        }
        1 => return Ok(StoredHead::Head(Head::Mil(read_mil(r, n_classes)?))),
        2 => (TokenLayer::Last, false),
        3 => (TokenLayer::Local, false),
        4 => (TokenLayer::Local, true),
        5 => (TokenLayer::Last, true),
        h => return Err(corrupt(format!("head {h}"))),
    };
    if !blobs {
        let p = r.matrix()?;
        if p.len() != n_frames || p.iter().any(|r| r.len() != PATCHES * DIM) {
            return Err(corrupt("one set of patch tokens per training example"));
        }
        return Ok(StoredHead::Contrast((layer, TokenStorage::Inline), p));
    }
    let n = r.count(32)?;
    if n != n_frames {
        return Err(corrupt("one token blob per training example"));
    }
    let digests: Vec<Digest> = (0..n)
        .map(|_| r.array::<32>().map(Digest))
        .collect::<Result<_>>()?;
    let tokens = digests
        .iter()
        .map(|d| token_blob::decode(d, &token_blob(d)?))
        .collect::<Result<_>>()?;
    Ok(StoredHead::Contrast(
        (layer, TokenStorage::Blobs(digests)),
        tokens,
    ))
}

/// The MIL head's sizes and parameters.
fn read_mil(r: &mut Reader<'_>, n_classes: usize) -> Result<MilModel> {
    let (din, hidden, classes) = (r.u32()?, r.u32()?, r.u32()?);
    let n = r.count(4)?;
    let params = r.f32s(n)?;
    if classes != n_classes || din != DIM {
        return Err(corrupt("MIL sizes do not fit the labels"));
    }
    MilModel::from_parts(din, hidden, classes, params).ok_or_else(|| corrupt("MIL parameter count"))
}

/// The anomaly detector's representations: per class, one per example of that class.
fn read_reps(
    r: &mut Reader<'_>,
    n_classes: usize,
    frames: &[(usize, Digest)],
) -> Result<Vec<Vec<Vec<f32>>>> {
    let mut reps = Vec::with_capacity(n_classes);
    for c in 0..n_classes {
        let class = r.matrix()?;
        // A time-aligned decision finds an example's representation by its place in its
        // class.
        if class.len() != frames.iter().filter(|(k, _)| *k == c).count() {
            return Err(corrupt("one representation per training example"));
        }
        reps.push(class);
    }
    Ok(reps)
}

fn read_time_align(r: &mut Reader<'_>) -> Result<Option<u32>> {
    Ok(Some(r.u32()? as u32).filter(|k| *k != NO_ALIGN))
}

/// The examples' task times after their flag (0: unknown, 1: `n_frames` of them).
fn read_times(r: &mut Reader<'_>, n_frames: usize) -> Result<Option<Vec<u32>>> {
    match r.u8()? {
        0 => Ok(None),
        1 => Ok(Some(r.words(n_frames)?.map(u32::from_le_bytes).collect())),
        f => Err(corrupt(format!("times flag {f}"))),
    }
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

/// A cursor over the bytes being decoded; every read past the end is a typed error.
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
