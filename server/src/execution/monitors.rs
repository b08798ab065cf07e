//! The per-timestep monitors of skill parts, built once per part's recordings and kept.
//!
//! A part's monitor reads its demonstration's frames and those of the rollouts a teacher
//! approved into it (Refine), each at its task time, embedded through the cache. Building it
//! embeds frames the cache lacks — seconds per hundred frames — so the server builds a task's
//! monitors in the background when its graph gains a part or a rollout
//! ([`Monitors::prepare`]), and a session that opens finds its part's monitor ready.
//!
//! Invariant: one monitor per [`MonitorKey`] is built at a time; a session that asks while
//! the background builds it waits for that build rather than starting a second.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use seeswitch_digest::Digest;
use seeswitch_domain::graph::{PartId, SkillPart, TaskGraph};
use seeswitch_store::BlobStore;
use seeswitch_switcher::augment::CAMERA_VIEWS;
use seeswitch_switcher::patch_grid::PatchGrid;
use seeswitch_switcher::{Embedding, Input, Monitor, Reference, Seen};

use super::{Engine, ExecError, NearestFrame, Session, MONITOR_K};
use crate::projection::AsOf;
use crate::retrain::{RetrainError, Trainer};

/// What a part's monitor is made of: the part's place on its demonstration and the rollouts
/// aggregated into it. A split or a Refine makes a new key.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct MonitorKey {
    part: PartId,
    demonstration: Digest,
    start: u32,
    end: u32,
    offset: u32,
    rollouts: Vec<Digest>,
}

impl MonitorKey {
    fn of(g: &TaskGraph, p: &SkillPart) -> Self {
        MonitorKey {
            part: p.id.clone(),
            demonstration: g.recordings()[&p.recording].trajectory,
            start: p.start,
            end: p.end,
            offset: p.offset,
            rollouts: p
                .rollouts
                .iter()
                .map(|r| g.recordings()[r].trajectory)
                .collect(),
        }
    }
}

/// A part's monitor, and the frames it was made of: the frame a verdict matched best.
pub struct PartMonitor {
    monitor: Monitor,
    /// Each reference frame's digest, in the order the monitor was given them.
    frames: Vec<Digest>,
}

impl PartMonitor {
    /// The verdict for the view `query` at task time `t`.
    pub fn check(
        &self,
        query: &Embedding,
        t: u64,
    ) -> Result<seeswitch_switcher::MonitorVerdict, seeswitch_switcher::SwitcherError> {
        self.monitor.check(query, t)
    }

    /// The reference frame `verdict` (of this monitor) matched best.
    pub fn nearest_frame(&self, verdict: &seeswitch_switcher::MonitorVerdict) -> Option<Digest> {
        verdict.nearest.and_then(|i| self.frames.get(i).copied())
    }
}

type MonitorSlot = Arc<Mutex<Option<Arc<PartMonitor>>>>;

/// Frames embedded between two looks at whether the server is stopping.
const EMBED_CHUNK: usize = 32;

/// Executions' frames remembered for the monitors ([`Monitors::remember`]): about four
/// rollouts' samples, 96 MiB.
const REMEMBERED: usize = 1024;

/// The monitor's grids of frames executions sampled (96 KiB each), so a rollout approved into
/// a part joins its monitor without embedding its frames again; the oldest are forgotten
/// first.
#[derive(Default)]
struct Remembered {
    map: HashMap<Digest, PatchGrid>,
    order: VecDeque<Digest>,
}

/// The monitors built so far, by what they are made of.
#[derive(Default)]
pub(super) struct Monitors {
    slots: Mutex<HashMap<MonitorKey, MonitorSlot>>,
    remembered: Mutex<Remembered>,
    /// Set when the server stops: background builds end early (what they embedded stays
    /// in the cache).
    stopping: AtomicBool,
}

impl Monitors {
    /// The monitor of `part` in `g`, built now unless it was built before.
    pub(super) fn get(
        &self,
        trainer: &Trainer,
        blobs: &dyn BlobStore,
        g: &TaskGraph,
        part: &PartId,
    ) -> Result<Arc<PartMonitor>, ExecError> {
        let built = self.get_or_build(trainer, blobs, g, part, None)?;
        Ok(built.expect("a build that cannot stop returns its monitor"))
    }

    /// The monitor of `part`, built unless it was (or until `stop` is set: then `None`).
    fn get_or_build(
        &self,
        trainer: &Trainer,
        blobs: &dyn BlobStore,
        g: &TaskGraph,
        part: &PartId,
        stop: Option<&AtomicBool>,
    ) -> Result<Option<Arc<PartMonitor>>, ExecError> {
        let p = g.part(part).expect("the part is in the graph");
        let slot = self
            .slots
            .lock()
            .unwrap_or_else(|x| x.into_inner())
            .entry(MonitorKey::of(g, p))
            .or_default()
            .clone();
        let mut slot = slot.lock().unwrap_or_else(|x| x.into_inner());
        if let Some(m) = &*slot {
            return Ok(Some(m.clone()));
        }
        let Some(m) = build(self, (trainer, blobs), g, p, stop)? else {
            return Ok(None);
        };
        let m = Arc::new(m);
        *slot = Some(m.clone());
        Ok(Some(m))
    }

    /// Builds the monitor of every part of `g` not built yet, unless the server stops first.
    pub(super) fn prepare(
        &self,
        trainer: &Trainer,
        blobs: &dyn BlobStore,
        g: &TaskGraph,
    ) -> Result<(), ExecError> {
        for part in g.parts().keys() {
            let built = self.get_or_build(trainer, blobs, g, part, Some(&self.stopping))?;
            if built.is_none() {
                tracing::info!(part = %part, "the server is stopping: monitor left unbuilt");
                return Ok(());
            }
        }
        Ok(())
    }

    /// Remembers the monitor's grid of an execution's frame (its rollout's sample).
    pub(super) fn remember(&self, frame: Digest, grid: PatchGrid) {
        let mut r = self.remembered.lock().unwrap_or_else(|x| x.into_inner());
        if r.map.insert(frame, grid).is_none() {
            r.order.push_back(frame);
        }
        while r.order.len() > REMEMBERED {
            if let Some(old) = r.order.pop_front() {
                r.map.remove(&old);
            }
        }
    }

    fn remembered(&self, frame: &Digest) -> Option<PatchGrid> {
        let r = self.remembered.lock().unwrap_or_else(|x| x.into_inner());
        r.map.get(frame).cloned()
    }

    /// Ends background builds early from now on.
    pub(super) fn stop_preparing(&self) {
        self.stopping.store(true, Ordering::SeqCst);
    }
}

/// The frames of `p`'s recordings with their task times and recording: its demonstration's
/// samples in its span, then each aggregated rollout's samples in the span (a rollout's
/// sample `i` is at task time `i`).
fn reference_frames(
    trainer: &Trainer,
    g: &TaskGraph,
    p: &SkillPart,
) -> Result<Vec<(u64, usize, Digest)>, ExecError> {
    let demo = trainer.trajectory(&g.recordings()[&p.recording].trajectory)?;
    let mut out = Vec::with_capacity(p.len() as usize);
    for t in p.task_span() {
        let at = p.sample_at(t).expect("t in span") as usize;
        out.push((t as u64, 0, demo[at].frame));
    }
    for (i, r) in p.rollouts.iter().enumerate() {
        let rollout = trainer.trajectory(&g.recordings()[r].trajectory)?;
        for t in p.task_span() {
            if let Some(s) = rollout.get(t as usize) {
                out.push((t as u64, i + 1, s.frame));
            }
        }
    }
    Ok(out)
}

/// How one reference frame is seen: embedded (with its perturbed views, for a
/// demonstration's frame), or by the grid an execution left.
enum Looked {
    Embedded(Arc<Embedding>, Vec<Arc<Embedding>>),
    Remembered(PatchGrid),
}

impl Looked {
    fn reference(&self, t: u64, recording: usize) -> Reference<'_> {
        match self {
            Looked::Embedded(e, views) => Reference {
                t,
                recording,
                seen: Seen::Embedding(e),
                views: views.iter().map(|v| &**v).collect(),
            },
            Looked::Remembered(grid) => Reference {
                t,
                recording,
                seen: Seen::Grid(grid),
                views: Vec::new(),
            },
        }
    }
}

/// Builds the monitor of `p`, embedding through the cache; `None` if `stop` was set first.
/// The demonstration's frames also give their perturbed views
/// ([`seeswitch_switcher::augment::CAMERA_VIEWS`]), the monitor's calibration evidence.
fn build(
    monitors: &Monitors,
    (trainer, blobs): (&Trainer, &dyn BlobStore),
    g: &TaskGraph,
    p: &SkillPart,
    stop: Option<&AtomicBool>,
) -> Result<Option<PartMonitor>, ExecError> {
    let started = Instant::now();
    let refs = reference_frames(trainer, g, p)?;
    let mut looked: Vec<Looked> = Vec::with_capacity(refs.len());
    for chunk in refs.chunks(EMBED_CHUNK) {
        if stop.is_some_and(|s| s.load(Ordering::SeqCst)) {
            return Ok(None);
        }
        looked.extend(look_at(monitors, (trainer, blobs), chunk)?);
    }
    let references: Vec<Reference<'_>> = refs
        .iter()
        .zip(&looked)
        .map(|((t, recording, _), l)| l.reference(*t, *recording))
        .collect();
    let config = trainer.config().monitor();
    let monitor = Monitor::of_recordings(&config, &references, MONITOR_K)?;
    tracing::info!(part = %p.id, frames = refs.len(), recordings = 1 + p.rollouts.len(), ms = started.elapsed().as_millis() as u64, "monitor built");
    let frames = refs.iter().map(|(_, _, d)| *d).collect();
    Ok(Some(PartMonitor { monitor, frames }))
}

/// A chunk of reference frames as the monitor reads them (ours whatever the classifiers'
/// head): a rollout's frame by the grid its execution left where there is one,
/// else embedded through the cache; a demonstration's frame with its perturbed views.
fn look_at(
    monitors: &Monitors,
    (trainer, blobs): (&Trainer, &dyn BlobStore),
    chunk: &[(u64, usize, Digest)],
) -> Result<Vec<Looked>, ExecError> {
    let input = trainer.config().monitor().input;
    let mut looked: Vec<Option<Looked>> = chunk
        .iter()
        .map(|(_, recording, d)| {
            (*recording > 0)
                .then(|| monitors.remembered(d).map(Looked::Remembered))
                .flatten()
        })
        .collect();
    let todo: Vec<usize> = (0..chunk.len()).filter(|&i| looked[i].is_none()).collect();
    let mut frames = Vec::with_capacity(todo.len());
    for &i in &todo {
        let digest = &chunk[i].2;
        frames.push(
            blobs
                .get_blob(digest)?
                .ok_or(RetrainError::MissingBlob(*digest))?,
        );
    }
    let bytes: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let (cache, embedder) = (trainer.cache(), trainer.embedder());
    let originals = cache.embed_frames(embedder, &bytes, input)?;
    let demo: Vec<usize> = (0..todo.len()).filter(|&j| chunk[todo[j]].1 == 0).collect();
    let demo_bytes: Vec<&[u8]> = demo.iter().map(|&j| bytes[j]).collect();
    let mut views: Vec<Vec<Arc<Embedding>>> = vec![Vec::new(); todo.len()];
    for view in &CAMERA_VIEWS {
        let embedded = cache.embed_views(embedder, &demo_bytes, input, view)?;
        for (&j, e) in demo.iter().zip(embedded) {
            views[j].push(e);
        }
    }
    for ((&i, e), v) in todo.iter().zip(originals).zip(views) {
        looked[i] = Some(Looked::Embedded(e, v));
    }
    Ok(looked.into_iter().flatten().collect())
}

impl Engine {
    /// Shows teachers the view that raised `s`'s pending anomaly: its frame (a blob once its
    /// step is recorded), and each part the robot could go on with, by its taught frame
    /// nearest to the view. `embedded`: the view's embedding and the input it was embedded
    /// from, where at hand; else (or fed otherwise than the monitors read) it is embedded
    /// through the cache.
    pub(super) fn show_raising_frame(
        &self,
        s: &mut Session,
        frame: &[u8],
        embedded: Option<(&Embedding, Input)>,
    ) {
        let Some((part, t)) = s.waiting.as_ref().map(|w| (w.part.clone(), w.t)) else {
            return;
        };
        let nearest = self.nearest_to_view(s.policy.graph(), (&part, t), frame, embedded);
        if let Some(w) = s.waiting.as_mut() {
            w.frame = Some(Digest::of(frame));
            w.nearest = nearest.unwrap_or_default();
        }
    }

    /// Shows teachers the nearest taught frames of a session a restart parked again, once
    /// serving (its part's monitors may have to be built, which must not hold the start-up).
    pub fn show_restored(&self, restored: &super::Restored) -> Result<(), ExecError> {
        let Some(w) = self
            .answers
            .waiting(Some(&restored.task))
            .into_iter()
            .find(|w| w.session == restored.session)
        else {
            return Ok(()); // answered meanwhile
        };
        let Some(bytes) = w.frame.and_then(|d| self.blobs.get_blob(&d).transpose()) else {
            return Ok(());
        };
        let g = self.tasks.projection().graph(
            restored.task.as_str(),
            AsOf::Version(restored.graph_version),
        )?;
        if let Some(nearest) = self.nearest_to_view(&g, (&w.part, w.t), &bytes?, None) {
            self.answers.show_nearest(&w.anomaly, nearest);
        }
        Ok(())
    }

    /// The nearest taught frames ([`Engine::nearest_frames`]) to the view `frame` at `part`
    /// and `t`; `embedded`: its embedding and the input it was embedded from, where at hand
    /// (else, or fed otherwise than the monitors read, it is embedded through the cache).
    /// `None` where it cannot be embedded.
    fn nearest_to_view(
        &self,
        g: &TaskGraph,
        (part, t): (&PartId, u32),
        frame: &[u8],
        embedded: Option<(&Embedding, Input)>,
    ) -> Option<Vec<NearestFrame>> {
        let input = self.trainer.config().monitor().input;
        let again;
        let view = match embedded {
            Some((e, i)) if i == input => e,
            _ => match self
                .trainer
                .cache()
                .embed_frames(self.trainer.embedder(), &[frame], input)
            {
                Ok(mut e) => {
                    again = e.remove(0);
                    &*again
                }
                Err(e) => {
                    tracing::warn!(error = %e, "a raising view could not be embedded for the teacher's comparison");
                    return None;
                }
            },
        };
        Some(self.nearest_frames(g, part, t, view))
    }

    /// For each part the robot could go on with from `part` at `t` (the successors of the
    /// DS there, else `part` itself), its frame nearest to `view`, by its monitor.
    fn nearest_frames(
        &self,
        g: &TaskGraph,
        part: &PartId,
        t: u32,
        view: &Embedding,
    ) -> Vec<NearestFrame> {
        let candidates = match g.active_ds(part, t) {
            Some(d) => d.successors.clone(),
            None => vec![part.clone()],
        };
        let nearest = |p: &PartId| -> Result<NearestFrame, ExecError> {
            let m = self.monitor(g, p)?;
            let v = m.check(view, t as u64)?;
            Ok(NearestFrame {
                part: p.clone(),
                frame: m.nearest_frame(&v),
                score: v.score,
                threshold: v.threshold,
            })
        };
        candidates
            .iter()
            .filter(|p| g.part(p).is_some())
            .map(|p| {
                nearest(p).unwrap_or_else(|e| {
                    tracing::warn!(part = %p, error = %e, "no nearest frame for the teacher's comparison");
                    NearestFrame {
                        part: p.clone(),
                        frame: None,
                        score: f32::NAN,
                        threshold: f32::NAN,
                    }
                })
            })
            .collect()
    }
}
