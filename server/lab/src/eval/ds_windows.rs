//! `seeswitch eval ds-windows`: the paper's offline Switcher evaluation on recorded data
//! (Sec. V-B, the per-DS accuracy figure and the estimated autonomous success).
//!
//! Every task of a store is clustered into DS-window datasets (`graph::ds_window_datasets`,
//! as `seeswitch ds-windows` lists them). In each, the classes are the window's permitted
//! successors; training data are their demonstrations' frames inside the window, test data
//! the window frames of the rollouts that went through it, each labelled with the successor
//! it executed after the DS (from its session's `SwitchDecided` record, or for rollouts
//! without a session, such as imported trials, the successor it was recorded on or
//! aggregated into).
//!
//! - Branch selection, `s` shots per class: each class's demonstration plus `s − 1` of its
//!   rollouts (drawn per seeded split) train the head; the other rollouts are the test. Every
//!   test frame is decided whole-window (`classify`, the paper's heads) and time-aligned
//!   (`assess_at` at the frame's task time, what execution does).
//! - Anomaly detection: a head trained on the root part's demonstration frames only (the
//!   successor continuing the recording the DS is reached along), with the configured
//!   `percentile_keep`; rollouts of the root part are in-distribution, the others OOD.
//! - EAS (the paper's equation): per task, the mean over its rollouts with a known outcome of
//!   `y_r · Π_d â_{r,d}`, `y_r` = the session finished `Done`, `â_{r,d}` = the fraction of the
//!   rollout's window frames that the one-shot classifier (demonstrations only, so every
//!   rollout is held out) assigns to its successor.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{DsWindowDataset, PartId, RecordingId, TaskGraph};
use seeswitch_domain::session::{
    SessionEvent, SessionOutcome, SessionRecord, SESSION_STREAM_PREFIX,
};
use seeswitch_migrations::Schema;
use seeswitch_server::execution::read_session;
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_server::retrain::Trainer;
use seeswitch_store::{BlobStore, EventStore};
use seeswitch_switcher::{
    train, Embedding, EmbeddingCache, Example, Input, Method, SwitcherConfig, TrainedClassifier,
};
use serde::Serialize;

use crate::by_input::{inputs_read, ByInput};

use super::{bar, write_json};

/// Options of `eval ds-windows`.
#[derive(clap::Args, Debug)]
pub struct DsWindowsArgs {
    /// Directory of the store (its server stopped): made by `seeswitch demo --store` or
    /// `seeswitch import npz`.
    #[arg(long)]
    pub store: PathBuf,
    /// Output folder (created): `ds-windows.json`, `ds-windows.png`,
    /// `ds-windows-aligned.png`.
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the training/test splits, the label shuffle and every head.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Recordings per class that train a head: the demonstration, then rollouts (the paper:
    /// 1 and 3).
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 3])]
    pub shots: Vec<usize>,
    /// Random training/test splits per shot count above 1.
    #[arg(long, default_value_t = 5)]
    pub splits: usize,
    /// Heads, comma separated: mean, concat, attn (hard-gated, keep 0.4), mil, as the authors
    /// run them (gray input, their maths), or our contrast.
    #[arg(long, value_delimiter = ',', default_values_t = ["mean".to_string(), "concat".into(), "attn".into()])]
    pub heads: Vec<String>,
    /// Also evaluate the MIL head (slow: it trains `--mil-epochs` per dataset and split).
    #[arg(long)]
    pub mil: bool,
    /// Epochs of the MIL head.
    #[arg(long, default_value_t = 1000)]
    pub mil_epochs: usize,
    /// Quantile of the training scores that sets the anomaly threshold (the paper: 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub percentile_keep: f64,
    /// Base window length for clustering the DS timesteps; default: each task's own context window
    /// (the paper's `e`). `--e` is kept as a hidden alias.
    #[arg(long = "context-window", alias = "e")]
    pub context_window: Option<u32>,
    /// Embedding cache folder (default: the one beside the store, which execution filled).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// ONNX Runtime intra-op threads of the backbone (for frames not in the cache).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

/// The head whose results the histograms and the EAS use: the paper's `dinov2 small attn`.
const PAPER_HEAD: &str = "attn";
/// The label-shuffled control: `mean`, one shot, labels permuted over the training frames.
const SHUFFLED: &str = "mean-shuffled";

/// One frame of a window, embedded as each input the heads read.
struct Frame {
    digest: Digest,
    t: u32,
    embeddings: ByInput<Arc<Embedding>>,
}

impl Frame {
    /// The frame's embedding as `input` (one of the inputs the loader embedded).
    fn embedding(&self, input: Input) -> &Embedding {
        self.embeddings.get(input)
    }
}

/// A test rollout's window frames and the class it executed.
struct Rollout {
    id: RecordingId,
    class: usize,
    frames: Vec<Frame>,
}

/// One DS-window dataset, embedded.
struct Data {
    task: String,
    window: (u32, u32),
    classes: Vec<PartId>,
    /// The class continuing the recording the DS is reached along, if any.
    root: Option<usize>,
    /// Per class, its demonstration's window frames.
    demos: Vec<Vec<Frame>>,
    rollouts: Vec<Rollout>,
}

/// Frame counts of one decided test set.
#[derive(Default, Clone, Copy)]
struct Counts {
    whole: usize,
    aligned: usize,
    frames: usize,
}

impl Counts {
    fn add(&mut self, o: Counts) {
        self.whole += o.whole;
        self.aligned += o.aligned;
        self.frames += o.frames;
    }
}

/// Balanced accuracy, (whole-window, time-aligned), of per-class counts: the mean of each
/// tested class's fraction right (classes without test frames left out).
fn balanced(by_class: &[Counts]) -> (f64, f64) {
    let tested: Vec<&Counts> = by_class.iter().filter(|c| c.frames > 0).collect();
    let share = |f: fn(&Counts) -> usize| {
        tested
            .iter()
            .map(|c| f(c) as f64 / c.frames as f64)
            .sum::<f64>()
            / tested.len().max(1) as f64
    };
    (share(|c| c.whole), share(|c| c.aligned))
}

/// One head's branch selection on one dataset at one shot count.
#[derive(Serialize, Clone)]
struct BranchResult {
    head: String,
    shots: usize,
    /// Splits evaluated (1 for one shot: every rollout is held out).
    splits: usize,
    /// Test frames over all splits.
    test_frames: usize,
    /// Fraction of test frames decided right, whole-window (the paper's heads), mean over
    /// splits.
    accuracy_whole: f64,
    /// The same, time-aligned (`assess_at`).
    accuracy_aligned: f64,
    /// The mean over classes of each class's `accuracy_whole`: a rollout's label is the
    /// successor it executed, so classes are rarely balanced, and a head that always answers
    /// the larger class scores its share on `accuracy_whole` but 1 / classes here.
    balanced_whole: f64,
    /// The same, time-aligned.
    balanced_aligned: f64,
    /// Training accuracy (whole-window), mean over splits.
    train_accuracy: f64,
}

/// One head's anomaly detection on one dataset.
#[derive(Serialize, Clone)]
struct AnomalyResult {
    head: String,
    in_frames: usize,
    ood_frames: usize,
    /// OOD frames flagged.
    tpr: Option<f64>,
    /// In-distribution frames flagged.
    fpr: Option<f64>,
    /// Frames judged right (flagged iff OOD).
    accuracy: f64,
}

/// Why a dataset or shot count was not evaluated.
#[derive(Serialize, Clone)]
struct Skip {
    shots: Option<usize>,
    reason: String,
}

/// Everything about one dataset.
#[derive(Serialize)]
struct DatasetReport {
    task: String,
    start: u32,
    end: u32,
    classes: Vec<String>,
    root: Option<String>,
    demo_frames: Vec<usize>,
    /// Labelled rollouts per class.
    rollouts: Vec<usize>,
    branch: Vec<BranchResult>,
    anomaly: Vec<AnomalyResult>,
    skipped: Vec<Skip>,
}

/// Mean per-DS branch-selection accuracy of one head at one shot count.
#[derive(Serialize)]
struct BranchSummary {
    head: String,
    shots: usize,
    datasets: usize,
    mean_whole: f64,
    mean_aligned: f64,
    /// The means of the datasets' `balanced_whole` and `balanced_aligned`.
    mean_balanced_whole: f64,
    mean_balanced_aligned: f64,
}

/// Mean per-DS anomaly-detection figures of one head.
#[derive(Serialize)]
struct AnomalySummary {
    head: String,
    datasets: usize,
    mean_accuracy: f64,
    mean_tpr: Option<f64>,
    mean_fpr: Option<f64>,
    /// Datasets above 90 % accuracy (the paper's 46/79 for attn).
    above_90: usize,
}

/// The estimated autonomous success of one task.
#[derive(Serialize)]
struct EasRow {
    task: String,
    /// Rollouts with a known outcome.
    rollouts: usize,
    /// Fraction of them that finished `Done`.
    task_success: f64,
    /// EAS with the whole-window one-shot classifier.
    eas_whole: f64,
    /// EAS with the time-aligned one-shot classifier.
    eas_aligned: f64,
}

#[derive(Serialize)]
struct Report {
    store: PathBuf,
    seed: u64,
    shots: Vec<usize>,
    splits: usize,
    percentile_keep: f64,
    tasks: usize,
    datasets: Vec<DatasetReport>,
    branch: Vec<BranchSummary>,
    anomaly: Vec<AnomalySummary>,
    eas_head: &'static str,
    eas: Vec<EasRow>,
    embedded_frames: u64,
    wall_s: f64,
}

/// The heads by name, each trained with `seed` and `percentile_keep`.
fn heads(a: &DsWindowsArgs) -> anyhow::Result<Vec<(String, SwitcherConfig)>> {
    let mut names = a.heads.clone();
    if a.mil && !names.iter().any(|n| n == "mil") {
        names.push("mil".into());
    }
    names
        .into_iter()
        .map(|n| {
            let method = match n.as_str() {
                "mean" => Method::Mean,
                "concat" => Method::Concat,
                "attn" => Method::Attn,
                "mil" => Method::Mil,
                "contrast" => Method::Contrast,
                _ => anyhow::bail!(
                    "unknown head '{n}'; known: mean, concat, attn, contrast (and --mil)"
                ),
            };
            // The paper's heads as the authors' code runs them; `contrast` is ours.
            let mut c = SwitcherConfig {
                seed: a.seed,
                percentile_keep: a.percentile_keep,
                ..SwitcherConfig::paper(method)
            };
            c.mil.epochs = a.mil_epochs;
            c.validate()?;
            Ok((n, c))
        })
        .collect()
}

/// Every session record of the store, by the rollout it stored.
fn sessions_by_rollout(
    store: &dyn EventStore,
) -> anyhow::Result<BTreeMap<RecordingId, SessionRecord>> {
    let schema = Schema::seeswitch();
    let mut out = BTreeMap::new();
    for (stream, _) in store.streams()? {
        let Some(session) = stream.strip_prefix(SESSION_STREAM_PREFIX) else {
            continue;
        };
        let record = read_session(store, &schema, session)
            .with_context(|| format!("reading session {session}"))?;
        if let Some(r) = record {
            if let Some((_, Some(rollout))) = r.finished() {
                out.insert(rollout.clone(), r.clone());
            }
        }
    }
    Ok(out)
}

/// The successor `record`'s session executed after the DSs of `d`, on `gv`, the graph
/// version it executed: the last switch it decided at one of them, else (no switch there)
/// the first permitted successor of the DS its active part ended at, which is where the
/// policy goes on by itself. `None` when the session never met those DSs.
fn session_successor(
    record: &SessionRecord,
    gv: &TaskGraph,
    d: &DsWindowDataset,
    len: u32,
) -> Option<PartId> {
    let met: Vec<_> = d
        .decision_states
        .iter()
        .filter_map(|id| gv.decision_state(id))
        .collect();
    // (task time, part entered, at one of this window's DSs)
    let switches: Vec<(u32, &PartId, bool)> = record
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            SessionEvent::SwitchDecided { t, to, ds, .. } => {
                Some((*t, to, d.decision_states.contains(ds)))
            }
            _ => None,
        })
        .collect();
    if let Some((_, to, _)) = switches.iter().rev().find(|s| s.2) {
        return Some((*to).clone());
    }
    let active = switches
        .iter()
        .rev()
        .find(|s| s.0 < d.window.start)
        .map(|s| s.1)
        .or(gv.root())?;
    met.iter()
        .find(|ds| &ds.incoming == active && len > ds.t)
        .and_then(|ds| ds.successors.first().cloned())
}

/// Reads, labels and embeds DS-window datasets.
struct Loader<'a> {
    store: &'a Arc<dyn seeswitch_store::Store>,
    trainer: &'a Trainer,
    projection: &'a Projection,
    sessions: &'a BTreeMap<RecordingId, SessionRecord>,
    /// The inputs the heads read: each frame is embedded as each.
    inputs: Vec<Input>,
}

impl Loader<'_> {
    fn embed(&self, frames: &[(Digest, u32)]) -> anyhow::Result<Vec<Frame>> {
        let mut bytes = Vec::with_capacity(frames.len());
        for (d, _) in frames {
            bytes.push(
                self.store
                    .get_blob(d)?
                    .with_context(|| format!("frame {d} is missing from the store"))?,
            );
        }
        let refs: Vec<&[u8]> = bytes.iter().map(Vec::as_slice).collect();
        let mut out: Vec<Frame> = frames
            .iter()
            .map(|&(digest, t)| Frame {
                digest,
                t,
                embeddings: ByInput::new(),
            })
            .collect();
        for &input in &self.inputs {
            let embedded =
                self.trainer
                    .cache()
                    .embed_frames(self.trainer.embedder(), &refs, input)?;
            for (f, e) in out.iter_mut().zip(embedded) {
                f.embeddings.insert(input, e);
            }
        }
        Ok(out)
    }

    /// The successor of `d` rollout `r` executed, if known.
    fn successor(
        &self,
        g: &TaskGraph,
        d: &DsWindowDataset,
        r: &RecordingId,
    ) -> anyhow::Result<Option<PartId>> {
        let label = match self.sessions.get(r) {
            Some(record) => {
                let Some((_, _, version, _)) = record.started() else {
                    return Ok(None);
                };
                let gv = self
                    .projection
                    .graph(g.task().as_str(), AsOf::Version(version))?;
                session_successor(record, &gv, d, g.recordings()[r].len)
            }
            None => {
                let owners: BTreeSet<&PartId> = d
                    .successors
                    .iter()
                    .filter(|s| {
                        g.rollouts().get(r) == Some(s)
                            || g.part(s).is_some_and(|p| p.rollouts.contains(r))
                    })
                    .collect();
                (owners.len() == 1)
                    .then(|| owners.into_iter().next().cloned())
                    .flatten()
            }
        };
        Ok(label.filter(|l| d.successors.contains(l)))
    }

    /// One dataset, read, labelled and embedded; `None` when it has fewer than two classes.
    fn load(&self, task: &str, g: &TaskGraph, d: &DsWindowDataset) -> anyhow::Result<Option<Data>> {
        let mut classes: Vec<PartId> = Vec::new();
        for s in &d.successors {
            if !classes.contains(s) {
                classes.push(s.clone());
            }
        }
        if classes.len() < 2 {
            return Ok(None);
        }
        let index = |p: &PartId| classes.iter().position(|c| c == p);
        let root = d.decision_states.first().and_then(|id| {
            let ds = g.decision_state(id)?;
            let along = &g.part(&ds.incoming)?.recording;
            ds.successors
                .iter()
                .find(|s| g.part(s).is_some_and(|p| &p.recording == along))
                .and_then(index)
        });
        let mut demos: Vec<Vec<Frame>> = (0..classes.len()).map(|_| Vec::new()).collect();
        for slice in &d.training {
            let (Some(c), Some(p)) = (index(&slice.part), g.part(&slice.part)) else {
                continue;
            };
            let samples = self
                .trainer
                .trajectory(&g.recordings()[&slice.recording].trajectory)?;
            let frames: Vec<(Digest, u32)> = slice
                .samples
                .clone()
                .map(|i| (samples[i as usize].frame, p.offset + (i - p.start)))
                .collect();
            demos[c].extend(self.embed(&frames)?);
        }
        // Rollouts recorded on a later part (a session ends on its last part) went through
        // the window too: every session rollout of the task is a candidate.
        let mut candidates: BTreeSet<&RecordingId> = d.test.iter().collect();
        candidates.extend(
            self.sessions
                .iter()
                .filter(|(r, s)| {
                    g.recordings().contains_key(*r)
                        && s.started().is_some_and(|(t, ..)| t.as_str() == task)
                })
                .map(|(r, _)| r),
        );
        let mut rollouts = Vec::new();
        for r in candidates {
            let Some(class) = self.successor(g, d, r)?.as_ref().and_then(index) else {
                continue;
            };
            let samples = self.trainer.trajectory(&g.recordings()[r].trajectory)?;
            // A rollout's sample i was taken at task time i.
            let frames: Vec<(Digest, u32)> = (d.window.start..=d.window.end)
                .filter_map(|t| samples.get(t as usize).map(|s| (s.frame, t)))
                .collect();
            if frames.is_empty() {
                continue;
            }
            rollouts.push(Rollout {
                id: r.clone(),
                class,
                frames: self.embed(&frames)?,
            });
        }
        Ok(Some(Data {
            task: task.to_string(),
            window: (d.window.start, d.window.end),
            classes,
            root,
            demos,
            rollouts,
        }))
    }
}

/// Trains `config` on `train_frames`, the i-th labelled `labels[i]`, each at its task time.
fn fit(
    config: &SwitcherConfig,
    data: &Data,
    train_frames: &[(usize, &Frame)],
    labels: &[&str],
) -> anyhow::Result<TrainedClassifier> {
    let examples: Vec<Example<'_>> = train_frames
        .iter()
        .zip(labels)
        .map(|((_, f), l)| Example::new(l, f.digest, f.embedding(config.input)).at(f.t))
        .collect();
    train(config, &examples).with_context(|| {
        format!(
            "training on {} [{}, {}]",
            data.task, data.window.0, data.window.1
        )
    })
}

/// Decides every frame of `r`: (whole-window right, time-aligned right, frames).
fn decide(clf: &TrainedClassifier, data: &Data, r: &Rollout) -> anyhow::Result<Counts> {
    let truth = data.classes[r.class].as_str();
    let mut c = Counts::default();
    for f in &r.frames {
        let e = f.embedding(clf.config().input);
        let (w, _) = clf.classify(e)?;
        let (a, _, _) = clf.assess_at(e, u64::from(f.t))?;
        c.whole += usize::from(clf.labels()[w] == truth);
        c.aligned += usize::from(clf.labels()[a] == truth);
        c.frames += 1;
    }
    Ok(c)
}

/// A seed per (dataset, shots, split), so a split does not depend on what ran before it.
/// `StdRng::seed_from_u64` scrambles it further.
fn split_seed(seed: u64, dataset: usize, shots: usize, split: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ ((dataset as u64) << 24)
        ^ ((shots as u64) << 12)
        ^ split as u64
}

/// One head's branch selection on one dataset, with each test rollout's counts.
struct Branch {
    result: BranchResult,
    per_rollout: Vec<(RecordingId, Counts)>,
}

/// One head to evaluate: its name, its configuration and whether its training labels are
/// permuted (the label-shuffled control).
struct HeadRun<'a> {
    name: &'a str,
    config: &'a SwitcherConfig,
    shuffle: bool,
}

/// Branch-selection figures summed over the splits of one run, and each test rollout's
/// counts.
#[derive(Default)]
struct Tally {
    whole: f64,
    aligned: f64,
    balanced_whole: f64,
    balanced_aligned: f64,
    train_accuracy: f64,
    frames: usize,
    per_rollout: Vec<(RecordingId, Counts)>,
}

impl Tally {
    /// Decides every rollout of `test` with `clf`, adding the split's figures.
    fn score(
        &mut self,
        clf: &TrainedClassifier,
        data: &Data,
        test: Vec<&Rollout>,
    ) -> anyhow::Result<()> {
        self.train_accuracy += f64::from(clf.metrics().train_accuracy);
        let mut total = Counts::default();
        let mut by_class = vec![Counts::default(); data.classes.len()];
        for r in test {
            let c = decide(clf, data, r)?;
            total.add(c);
            by_class[r.class].add(c);
            self.per_rollout.push((r.id.clone(), c));
        }
        self.whole += total.whole as f64 / total.frames as f64;
        self.aligned += total.aligned as f64 / total.frames as f64;
        let (b_whole, b_aligned) = balanced(&by_class);
        self.balanced_whole += b_whole;
        self.balanced_aligned += b_aligned;
        self.frames += total.frames;
        Ok(())
    }

    /// The means over `splits` splits, as `name`'s result at `shots`.
    fn into_branch(self, name: &str, shots: usize, splits: usize) -> Branch {
        let n = splits as f64;
        Branch {
            result: BranchResult {
                head: name.to_string(),
                shots,
                splits,
                test_frames: self.frames,
                accuracy_whole: self.whole / n,
                accuracy_aligned: self.aligned / n,
                balanced_whole: self.balanced_whole / n,
                balanced_aligned: self.balanced_aligned / n,
                train_accuracy: self.train_accuracy / n,
            },
            per_rollout: self.per_rollout,
        }
    }
}

/// Branch selection of one head at `shots` (on permuted training labels where the run
/// says so). `Err(reason)` inside `Ok` when the dataset cannot be evaluated so (too few
/// rollouts or training frames).
fn branch(
    run: &HeadRun<'_>,
    data: &Data,
    di: usize,
    shots: usize,
    a: &DsWindowsArgs,
) -> anyhow::Result<Result<Branch, String>> {
    let mut per_class: Vec<Vec<&Rollout>> = vec![Vec::new(); data.classes.len()];
    for r in &data.rollouts {
        per_class[r.class].push(r);
    }
    let extra = shots - 1;
    if let Some(c) = per_class.iter().position(|v| v.len() < extra) {
        return Ok(Err(format!(
            "class {} has {} rollout(s), {extra} needed for training",
            data.classes[c],
            per_class[c].len()
        )));
    }
    let splits = if shots == 1 { 1 } else { a.splits.max(1) };
    let mut tally = Tally::default();
    for s in 0..splits {
        let mut rng = rand::rngs::StdRng::seed_from_u64(split_seed(a.seed, di, shots, s));
        let (train_frames, test) = draw_split(data, &per_class, extra, &mut rng);
        if test.is_empty() {
            return Ok(Err("no rollout left to test on".into()));
        }
        let clf = match fit_split(run, data, &train_frames, &mut rng) {
            Ok(c) => c,
            Err(reason) => return Ok(Err(reason)),
        };
        tally.score(&clf, data, test)?;
    }
    Ok(Ok(tally.into_branch(run.name, shots, splits)))
}

/// One split: the training frames with their classes (every demonstration frame, then
/// `extra` rollouts per class drawn with `rng`) and the test rollouts (the rest).
fn draw_split<'d>(
    data: &'d Data,
    per_class: &[Vec<&'d Rollout>],
    extra: usize,
    rng: &mut rand::rngs::StdRng,
) -> (Vec<(usize, &'d Frame)>, Vec<&'d Rollout>) {
    let mut train_frames: Vec<(usize, &Frame)> = Vec::new();
    for (c, demo) in data.demos.iter().enumerate() {
        train_frames.extend(demo.iter().map(|f| (c, f)));
    }
    let mut test: Vec<&Rollout> = Vec::new();
    for (c, rs) in per_class.iter().enumerate() {
        let mut rs = rs.clone();
        rs.shuffle(rng);
        for r in &rs[..extra] {
            train_frames.extend(r.frames.iter().map(|f| (c, f)));
        }
        test.extend(&rs[extra..]);
    }
    (train_frames, test)
}

/// Trains `run`'s head on one split's frames, labelled by class (the labels permuted with
/// `rng` for the shuffled control); `Err(reason)` when training fails.
fn fit_split(
    run: &HeadRun<'_>,
    data: &Data,
    train_frames: &[(usize, &Frame)],
    rng: &mut rand::rngs::StdRng,
) -> Result<TrainedClassifier, String> {
    let mut labels: Vec<&str> = train_frames
        .iter()
        .map(|(c, _)| data.classes[*c].as_str())
        .collect();
    if run.shuffle {
        labels.shuffle(rng);
    }
    fit(run.config, data, train_frames, &labels).map_err(|e| format!("{e:#}"))
}

/// Anomaly detection of one head: trained on the root class's demonstration frames, tested
/// on every labelled rollout.
fn anomaly(
    name: &str,
    config: &SwitcherConfig,
    data: &Data,
) -> anyhow::Result<Result<AnomalyResult, String>> {
    let Some(root) = data.root else {
        return Ok(Err(
            "no successor continues the recording the DS is reached along".into(),
        ));
    };
    let train_frames: Vec<(usize, &Frame)> = data.demos[root].iter().map(|f| (root, f)).collect();
    let labels = vec![data.classes[root].as_str(); train_frames.len()];
    let clf = match fit(config, data, &train_frames, &labels) {
        Ok(c) => c,
        Err(e) => return Ok(Err(format!("{e:#}"))),
    };
    let (mut tp, mut fp, mut ood, mut ind) = (0usize, 0usize, 0usize, 0usize);
    for r in &data.rollouts {
        for f in &r.frames {
            let flagged = clf.anomaly(f.embedding(clf.config().input))?.anomaly;
            if r.class == root {
                ind += 1;
                fp += usize::from(flagged);
            } else {
                ood += 1;
                tp += usize::from(flagged);
            }
        }
    }
    if ind + ood == 0 {
        return Ok(Err("no rollout to test on".into()));
    }
    let ratio = |n: usize, d: usize| (d > 0).then(|| n as f64 / d as f64);
    Ok(Ok(AnomalyResult {
        head: name.to_string(),
        in_frames: ind,
        ood_frames: ood,
        tpr: ratio(tp, ood),
        fpr: ratio(fp, ind),
        accuracy: (tp + ind - fp) as f64 / (ind + ood) as f64,
    }))
}

/// Runs the evaluation.
pub fn run(a: DsWindowsArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    let started = Instant::now();
    anyhow::ensure!(
        !a.shots.is_empty() && a.shots.iter().all(|&s| s >= 1),
        "--shots must name counts of at least 1 (the demonstration is the first)"
    );
    anyhow::ensure!(
        a.context_window != Some(0),
        "--context-window must be at least 1 (the paper uses 10)"
    );
    let heads = heads(&a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let sources = Sources::open(&a, host)?;
    let (graphs, pending) = sources.datasets(a.context_window)?;
    let plan = Plan {
        args: &a,
        heads: &heads,
    };
    let inputs = inputs_read(heads.iter().map(|(_, c)| c));
    let (reports, eas_terms) = plan.evaluate_all(&sources.loader(inputs), &graphs, &pending)?;

    let mut names: Vec<String> = heads.iter().map(|(n, _)| n.clone()).collect();
    names.push(SHUFFLED.into());
    let branch_summary = summarise_branch(&names, &a.shots, &reports);
    let anomaly_summary = summarise_anomaly(&heads, &reports);
    let eas = eas_rows(&sources.sessions, &graphs, &eas_terms);
    print_tables(&a.shots, &branch_summary, &anomaly_summary, &eas);
    write_histograms(&a, &reports)?;
    let report = Report {
        store: a.store.clone(),
        seed: a.seed,
        shots: a.shots.clone(),
        splits: a.splits,
        percentile_keep: a.percentile_keep,
        tasks: sources.tasks.len(),
        datasets: reports,
        branch: branch_summary,
        anomaly: anomaly_summary,
        eas_head: PAPER_HEAD,
        eas,
        embedded_frames: sources.cache.stats().computed,
        wall_s: started.elapsed().as_secs_f64(),
    };
    write_json(&a.out.join("ds-windows.json"), &report)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// A task's name and its latest graph.
type TaskGraphs = Vec<(String, Arc<TaskGraph>)>;

/// What the evaluation reads: the store, its embedding cache and a trainer over both, the
/// task graphs' projection, the session records and the task streams.
struct Sources {
    tasks: Vec<String>,
    sessions: BTreeMap<RecordingId, SessionRecord>,
    projection: Projection,
    trainer: Trainer,
    cache: Arc<EmbeddingCache>,
    store: Arc<dyn seeswitch_store::Store>,
}

impl Sources {
    /// Opens the store, the backbone and the embedding cache named by `a`, and reads the
    /// store's sessions and tasks.
    fn open(a: &DsWindowsArgs, host: &crate::Host<'_>) -> anyhow::Result<Self> {
        let store = (host.open_store)(&a.store)?;
        let embedder =
            Arc::new((host.load_embedder)(a.threads).context("loading the DINOv2 backbone")?);
        let cache_dir = a
            .cache
            .clone()
            .unwrap_or_else(|| EmbeddingCache::dir_beside(&a.store));
        let cache = Arc::new(
            EmbeddingCache::open(&cache_dir, 1024)
                .with_context(|| format!("opening the embedding cache {}", cache_dir.display()))?,
        );
        let blobs: Arc<dyn BlobStore> = store.clone();
        let trainer = Trainer::new(embedder, cache.clone(), blobs, SwitcherConfig::default());
        let events: Arc<dyn EventStore> = store.clone();
        let projection = Projection::new(events, 0);
        let sessions = sessions_by_rollout(&*store)?;
        let tasks: Vec<String> = store
            .streams()?
            .into_iter()
            .map(|(s, _)| s)
            .filter(|s| !seeswitch_server::principals::is_system_stream(s))
            .collect();
        tracing::info!(
            tasks = tasks.len(),
            sessions = sessions.len(),
            "reading the store"
        );
        Ok(Self {
            tasks,
            sessions,
            projection,
            trainer,
            cache,
            store,
        })
    }

    /// A loader of datasets from these sources, embedding each frame as each of `inputs`.
    fn loader(&self, inputs: Vec<Input>) -> Loader<'_> {
        Loader {
            store: &self.store,
            trainer: &self.trainer,
            projection: &self.projection,
            sessions: &self.sessions,
            inputs,
        }
    }

    /// Every task's latest graph, and every DS-window dataset (base window `e`) with the
    /// index of its task's graph.
    fn datasets(
        &self,
        e: Option<u32>,
    ) -> anyhow::Result<(TaskGraphs, Vec<(usize, DsWindowDataset)>)> {
        let mut graphs = Vec::new();
        let mut pending = Vec::new();
        for task in &self.tasks {
            let g = self
                .projection
                .graph(task, AsOf::Latest)
                .with_context(|| format!("rebuilding task '{task}'"))?;
            for d in crate::ds_windows::datasets(&g, e) {
                pending.push((graphs.len(), d));
            }
            graphs.push((task.clone(), g));
        }
        Ok((graphs, pending))
    }
}

/// What every dataset is evaluated with: the options and the heads.
struct Plan<'a> {
    args: &'a DsWindowsArgs,
    heads: &'a [(String, SwitcherConfig)],
}

impl Plan<'_> {
    /// Loads and evaluates every pending dataset (those with fewer than two classes left
    /// out), with a progress bar; the reports and the paper head's one-shot EAS terms.
    fn evaluate_all(
        &self,
        loader: &Loader<'_>,
        graphs: &TaskGraphs,
        pending: &[(usize, DsWindowDataset)],
    ) -> anyhow::Result<(Vec<DatasetReport>, EasTerms)> {
        let pb = bar(pending.len() as u64, "datasets");
        let mut reports = Vec::new();
        let mut eas_terms = EasTerms::new();
        for (di, (gi, d)) in pending.iter().enumerate() {
            let (task, g) = &graphs[*gi];
            pb.set_message(format!("{task} [{}, {}]", d.window.start, d.window.end));
            let Some(data) = loader.load(task, g, d)? else {
                pb.inc(1);
                continue;
            };
            let mut rep = DatasetReport::new(&data);
            self.branch_selection(&mut rep, &data, di, &mut eas_terms)?;
            self.anomaly_detection(&mut rep, &data)?;
            reports.push(rep);
            pb.inc(1);
        }
        pb.finish_and_clear();
        Ok((reports, eas_terms))
    }

    /// Branch selection of every head, and of the shuffled control at one shot, at every
    /// shot count, into `rep`; the paper head's one-shot counts go to `eas_terms`.
    fn branch_selection(
        &self,
        rep: &mut DatasetReport,
        data: &Data,
        di: usize,
        eas_terms: &mut EasTerms,
    ) -> anyhow::Result<()> {
        let mut runs: Vec<HeadRun<'_>> = self
            .heads
            .iter()
            .map(|(n, c)| HeadRun {
                name: n.as_str(),
                config: c,
                shuffle: false,
            })
            .collect();
        let mean = SwitcherConfig {
            method: Method::Mean,
            ..self.heads[0].1
        };
        runs.push(HeadRun {
            name: SHUFFLED,
            config: &mean,
            shuffle: true,
        });
        for &shots in &self.args.shots {
            for run in &runs {
                if run.shuffle && shots != 1 {
                    continue;
                }
                match branch(run, data, di, shots, self.args)? {
                    Ok(b) => {
                        if run.name == PAPER_HEAD && shots == 1 {
                            add_eas_terms(eas_terms, &data.task, b.per_rollout);
                        }
                        rep.branch.push(b.result);
                    }
                    Err(reason) => rep.skip(Some(shots), reason),
                }
            }
        }
        Ok(())
    }

    /// Anomaly detection of every head, into `rep`.
    fn anomaly_detection(&self, rep: &mut DatasetReport, data: &Data) -> anyhow::Result<()> {
        for (name, config) in self.heads {
            match anomaly(name, config, data)? {
                Ok(r) => rep.anomaly.push(r),
                Err(reason) => rep.skip(None, reason),
            }
        }
        Ok(())
    }
}

impl DatasetReport {
    /// The report of `data` before any head is evaluated on it.
    fn new(data: &Data) -> Self {
        DatasetReport {
            task: data.task.clone(),
            start: data.window.0,
            end: data.window.1,
            classes: data.classes.iter().map(ToString::to_string).collect(),
            root: data.root.map(|r| data.classes[r].to_string()),
            demo_frames: data.demos.iter().map(Vec::len).collect(),
            rollouts: (0..data.classes.len())
                .map(|c| data.rollouts.iter().filter(|r| r.class == c).count())
                .collect(),
            branch: Vec::new(),
            anomaly: Vec::new(),
            skipped: Vec::new(),
        }
    }

    /// Records why `shots` (`None`: anomaly detection) was not evaluated, once per shot
    /// count.
    fn skip(&mut self, shots: Option<usize>, reason: String) {
        if !self.skipped.iter().any(|s| s.shots == shots) {
            self.skipped.push(Skip { shots, reason });
        }
    }
}

/// Adds one dataset's per-rollout counts to `task`'s EAS terms, as fractions right.
fn add_eas_terms(eas_terms: &mut EasTerms, task: &str, per_rollout: Vec<(RecordingId, Counts)>) {
    let terms = eas_terms.entry(task.to_string()).or_default();
    for (id, c) in per_rollout {
        let n = c.frames as f64;
        terms
            .entry(id)
            .or_default()
            .push((c.whole as f64 / n, c.aligned as f64 / n));
    }
}

/// The per-DS accuracy histograms of the paper head, whole-window (`ds-windows.png`) and
/// time-aligned (`ds-windows-aligned.png`).
fn write_histograms(a: &DsWindowsArgs, reports: &[DatasetReport]) -> anyhow::Result<()> {
    for (aligned, file) in [(false, "ds-windows.png"), (true, "ds-windows-aligned.png")] {
        let how = if aligned {
            "time-aligned"
        } else {
            "whole-window"
        };
        super::plot::histograms(
            &a.out.join(file),
            &format!("per-DS test accuracy, {PAPER_HEAD}, {how}, seed {}", a.seed),
            &accuracy_panels(&a.shots, reports, aligned),
        )?;
    }
    Ok(())
}

/// The histograms' panels: the paper head's per-DS branch-selection accuracy at each shot
/// count (time-aligned or whole-window), then its per-DS anomaly-detection accuracy.
fn accuracy_panels(
    shots: &[usize],
    reports: &[DatasetReport],
    aligned: bool,
) -> Vec<(String, Vec<f64>)> {
    let mut panels: Vec<(String, Vec<f64>)> = shots
        .iter()
        .map(|&s| {
            let v = reports
                .iter()
                .flat_map(|r| &r.branch)
                .filter(|b| b.head == PAPER_HEAD && b.shots == s)
                .map(|b| {
                    if aligned {
                        b.accuracy_aligned
                    } else {
                        b.accuracy_whole
                    }
                })
                .collect();
            (format!("branch, {s}/class"), v)
        })
        .collect();
    panels.push((
        "anomaly".into(),
        reports
            .iter()
            .flat_map(|r| &r.anomaly)
            .filter(|x| x.head == PAPER_HEAD)
            .map(|x| x.accuracy)
            .collect(),
    ));
    panels
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

fn summarise_branch(
    names: &[String],
    shots: &[usize],
    reports: &[DatasetReport],
) -> Vec<BranchSummary> {
    let mut out = Vec::new();
    for n in names {
        for &s in shots {
            let rs: Vec<&BranchResult> = reports
                .iter()
                .flat_map(|r| &r.branch)
                .filter(|b| &b.head == n && b.shots == s)
                .collect();
            if rs.is_empty() {
                continue;
            }
            out.push(BranchSummary {
                head: n.clone(),
                shots: s,
                datasets: rs.len(),
                mean_whole: mean(rs.iter().map(|b| b.accuracy_whole)).unwrap_or(0.0),
                mean_aligned: mean(rs.iter().map(|b| b.accuracy_aligned)).unwrap_or(0.0),
                mean_balanced_whole: mean(rs.iter().map(|b| b.balanced_whole)).unwrap_or(0.0),
                mean_balanced_aligned: mean(rs.iter().map(|b| b.balanced_aligned)).unwrap_or(0.0),
            });
        }
    }
    out
}

fn summarise_anomaly(
    heads: &[(String, SwitcherConfig)],
    reports: &[DatasetReport],
) -> Vec<AnomalySummary> {
    heads
        .iter()
        .filter_map(|(n, _)| {
            let rs: Vec<&AnomalyResult> = reports
                .iter()
                .flat_map(|r| &r.anomaly)
                .filter(|x| &x.head == n)
                .collect();
            Some(AnomalySummary {
                head: n.clone(),
                datasets: rs.len(),
                mean_accuracy: mean(rs.iter().map(|x| x.accuracy))?,
                mean_tpr: mean(rs.iter().filter_map(|x| x.tpr)),
                mean_fpr: mean(rs.iter().filter_map(|x| x.fpr)),
                above_90: rs.iter().filter(|x| x.accuracy > 0.9).count(),
            })
        })
        .collect()
}

/// Per task, per rollout: the (whole-window, time-aligned) one-shot fraction of right
/// frames in each DS window it went through: the `â_{r,d}` of the EAS.
type EasTerms = BTreeMap<String, BTreeMap<RecordingId, Vec<(f64, f64)>>>;

/// The paper's EAS equation per task, over the rollouts whose session finished.
fn eas_rows(
    sessions: &BTreeMap<RecordingId, SessionRecord>,
    graphs: &[(String, Arc<TaskGraph>)],
    terms: &EasTerms,
) -> Vec<EasRow> {
    let mut out = Vec::new();
    for (task, g) in graphs {
        let outcomes: Vec<(&RecordingId, bool)> = sessions
            .iter()
            .filter(|(r, s)| {
                g.recordings().contains_key(*r)
                    && s.started().is_some_and(|(t, ..)| t.as_str() == task)
            })
            .filter_map(|(r, s)| s.finished().map(|(o, _)| (r, o == SessionOutcome::Done)))
            .collect();
        if outcomes.is_empty() {
            continue;
        }
        let none = BTreeMap::new();
        let task_terms = terms.get(task).unwrap_or(&none);
        let (mut whole, mut aligned, mut ok) = (0.0, 0.0, 0usize);
        for (r, y) in &outcomes {
            if !y {
                continue;
            }
            ok += 1;
            let ds = task_terms.get(*r).map_or(&[][..], Vec::as_slice);
            whole += ds.iter().map(|x| x.0).product::<f64>();
            aligned += ds.iter().map(|x| x.1).product::<f64>();
        }
        let n = outcomes.len() as f64;
        out.push(EasRow {
            task: task.clone(),
            rollouts: outcomes.len(),
            task_success: ok as f64 / n,
            eas_whole: whole / n,
            eas_aligned: aligned / n,
        });
    }
    out
}

/// The paper's figures as tables: mean per-DS branch-selection accuracy per head and shot
/// count (whole-window / time-aligned), anomaly detection per head, EAS per task.
/// Picks a summary's (whole-window, time-aligned) figures for one printed table.
type Figures = fn(&BranchSummary) -> (f64, f64);

fn print_tables(
    shots: &[usize],
    branch: &[BranchSummary],
    anomaly: &[AnomalySummary],
    eas: &[EasRow],
) {
    let pct = |x: f64| format!("{:.1}", 100.0 * x);
    let mut header = format!("{:<14}", "head");
    for s in shots {
        header.push_str(&format!(" {:>22}", format!("{s}/class whole|aligned")));
    }
    let tables: [(&str, Figures); 2] = [
        ("accuracy", |b| (b.mean_whole, b.mean_aligned)),
        ("balanced accuracy (mean over classes)", |b| {
            (b.mean_balanced_whole, b.mean_balanced_aligned)
        }),
    ];
    for (title, figures) in tables {
        println!("branch selection, mean per-DS {title} (%)\n{header}  DSs");
        let mut names: Vec<&str> = branch.iter().map(|b| b.head.as_str()).collect();
        names.dedup();
        for n in names {
            let mut row = format!("{n:<14}");
            let mut count = Vec::new();
            for s in shots {
                let cell =
                    branch
                        .iter()
                        .find(|b| b.head == n && b.shots == *s)
                        .map_or("-".into(), |b| {
                            count.push(b.datasets.to_string());
                            let (whole, aligned) = figures(b);
                            format!("{} | {}", pct(whole), pct(aligned))
                        });
                row.push_str(&format!(" {cell:>22}"));
            }
            println!("{row}  {}", count.join("/"));
        }
        println!();
    }
    println!("\nanomaly detection (root part in-distribution), mean per DS (%)");
    println!(
        "{:<14} {:>8} {:>7} {:>7} {:>10}",
        "head", "accuracy", "TPR", "FPR", ">90% DSs"
    );
    let opt = |x: Option<f64>| x.map_or("-".into(), pct);
    for x in anomaly {
        println!(
            "{:<14} {:>8} {:>7} {:>7} {:>10}",
            x.head,
            pct(x.mean_accuracy),
            opt(x.mean_tpr),
            opt(x.mean_fpr),
            format!("{}/{}", x.above_90, x.datasets)
        );
    }
    if !eas.is_empty() {
        println!("\ntask success (estimated autonomous success, {PAPER_HEAD} 1/class) (%)");
        println!(
            "{:<28} {:>8} {:>8} {:>11} {:>11}",
            "task", "rollouts", "success", "EAS whole", "EAS aligned"
        );
        for r in eas {
            println!(
                "{:<28} {:>8} {:>8} {:>11} {:>11}",
                r.task,
                r.rollouts,
                pct(r.task_success),
                pct(r.eas_whole),
                pct(r.eas_aligned)
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_accuracy_gives_each_class_the_same_weight() {
        let counts = |whole, aligned, frames| Counts {
            whole,
            aligned,
            frames,
        };
        // Always the larger class: 10 of 12 frames right, half of the classes.
        let by_class = [counts(10, 10, 10), counts(0, 1, 2), counts(0, 0, 0)];
        assert_eq!(balanced(&by_class), (0.5, 0.75));
    }

    #[test]
    fn split_seeds_differ_by_dataset_shots_and_split() {
        let s = split_seed(0, 1, 3, 0);
        assert_eq!(s, split_seed(0, 1, 3, 0));
        assert_ne!(s, split_seed(0, 1, 3, 1));
        assert_ne!(s, split_seed(0, 2, 3, 0));
        assert_ne!(s, split_seed(1, 1, 3, 0));
    }
}
