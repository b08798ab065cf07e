//! The per-timestep anomaly [`Monitor`] of one skill part: the view at task time `t` against
//! the part's own recorded frames near `t`, so an unexpected scene is flagged before any DS
//! exists. Ours, not the paper's (its heads keep the authors' threshold rule).
//!
//! **Score.** A view's score is its best [patch match](super::patch_grid) with the reference
//! frames in `t-k..=t+k`: each of its patches against the reference's patches at and around
//! the same place, the third-worst patch deciding. So a few patches showing something no
//! reference shows near `t` make the view unfamiliar, while a camera a few pixels off or
//! another light, which change every patch a little, do not.
//!
//! **Calibration.** A view is unfamiliar when its score is below the `percentile_keep`
//! quantile of the near frames' *calibration scores*. A frame's calibration scores must be evidence of the kind a query gives — a view
//! from another execution, never a near-copy of the frame itself:
//!
//! 1. **another camera and light** — for each of the frame's perturbed views
//!    ([`super::augment::CAMERA_VIEWS`]: the camera re-seated by about 2 mm, the light
//!    changed by some 15 %), the view's score against the frames within `k` of its time (the
//!    frame itself among them): what an execution off by that much gets;
//! 2. **across recordings** — where the part has several (its demonstration and the rollouts
//!    a teacher approved into it), the frame's score against the *other* recordings' frames
//!    within `k` of its time: exactly what an execution's view gets;
//! 3. **time-shifted**, only where neither exists — its score against its own recording's
//!    frames at least [`CALIBRATION_GAP`] steps away (and within
//!    `k + CALIBRATION_GAP`): a view off its reference by a step or two.
//!
//! What this replaces — a pooled vector of the view, thresholds from each frame's
//! leave-one-out similarity to its immediate neighbours — raised about one false alarm per
//! run on the taught scenes, and missed a peg moved to another slot at the home pose once its
//! thresholds allowed for the camera (`docs/experiments/monitor.md`).
//!
//! Whether a run of unfamiliar views raises an anomaly (persistence) is execution's rule, not
//! the monitor's: it judges one view.

use super::anomaly::percentile_keep_threshold;
use super::config::SwitcherConfig;
use super::error::Result;
use super::patch_grid::PatchGrid;
use super::Embedding;

/// How far in time (steps) a frame's own-recording calibration evidence starts: frames
/// closer than this are near-copies of it.
pub const CALIBRATION_GAP: u64 = 2;

/// One verdict of the [`Monitor`].
#[derive(Clone, Debug, PartialEq)]
pub struct MonitorVerdict {
    /// False when fewer than two reference frames lie near `t`, or none has calibration
    /// evidence (no threshold can be set).
    pub active: bool,
    /// True when the view is farther from the reference frames than the threshold allows.
    pub anomaly: bool,
    /// The view's best patch match with the reference frames near `t`.
    pub score: f32,
    /// The `percentile_keep` threshold of those frames' calibration scores.
    pub threshold: f32,
    /// How many reference frames lay within the window.
    pub references: usize,
    /// The reference frame the view matched best (its index among those the monitor was
    /// made of); `None` when the monitor is not active at `t`.
    pub nearest: Option<usize>,
}

/// One reference frame of a part: a recorded view at its task time.
#[derive(Clone, Debug)]
pub struct Reference<'a> {
    /// Task time of the view.
    pub t: u64,
    /// Which recording of the part it came from (any value; equal means the same).
    pub recording: usize,
    /// What it looks like.
    pub seen: Seen<'a>,
    /// Embeddings of its perturbed views ([`super::augment`]), calibration evidence only;
    /// may be empty.
    pub views: Vec<&'a Embedding>,
}

/// A reference frame's look: its embedding, or the grid the monitor makes of it (kept by an
/// execution that embedded the frame already; see [`PatchGrid::of`]).
#[derive(Clone, Copy, Debug)]
pub enum Seen<'a> {
    /// The frame's embedding.
    Embedding(&'a Embedding),
    /// The monitor's grid of the frame's embedding.
    Grid(&'a PatchGrid),
}

/// A reference frame as the monitor keeps it.
#[derive(Clone, Debug)]
struct Kept {
    /// Its index among the references given.
    index: usize,
    t: u64,
    recording: usize,
    grid: PatchGrid,
    /// Its calibration scores (see the module's documentation).
    calibration: Vec<f32>,
}

/// The per-timestep anomaly monitor of one skill part.
#[derive(Clone, Debug)]
pub struct Monitor {
    config: SwitcherConfig,
    k: u64,
    /// Sorted by timestep.
    frames: Vec<Kept>,
}

impl Monitor {
    /// A monitor over one recording's frames, each at its timestep; a view at `t` is compared
    /// with the frames in `t-k..=t+k`.
    pub fn new(config: &SwitcherConfig, frames: &[(u64, &Embedding)], k: u64) -> Result<Self> {
        let refs: Vec<Reference<'_>> = frames
            .iter()
            .map(|(t, embedding)| Reference {
                t: *t,
                recording: 0,
                seen: Seen::Embedding(embedding),
                views: Vec::new(),
            })
            .collect();
        Monitor::of_recordings(config, &refs, k)
    }

    /// A monitor over the frames of one or more recordings of the part.
    pub fn of_recordings(config: &SwitcherConfig, refs: &[Reference<'_>], k: u64) -> Result<Self> {
        config.validate()?;
        let mut kept: Vec<(Kept, Vec<PatchGrid>)> = Vec::with_capacity(refs.len());
        // Checked as a query is: what the grid is made from must be finite.
        for (index, r) in refs.iter().enumerate() {
            let grid = match r.seen {
                Seen::Embedding(e) => PatchGrid::of(e)?,
                Seen::Grid(g) => g.clone(),
            };
            let views = r.views.iter().map(|v| PatchGrid::of(v));
            let frame = Kept {
                index,
                t: r.t,
                recording: r.recording,
                grid,
                calibration: Vec::new(),
            };
            kept.push((frame, views.collect::<Result<Vec<_>>>()?));
        }
        // Stable, so frames at one timestep keep their given order.
        kept.sort_by_key(|(f, _)| f.t);
        let (mut frames, views): (Vec<Kept>, Vec<Vec<PatchGrid>>) = kept.into_iter().unzip();
        let calibration: Vec<Vec<f32>> = (0..frames.len())
            .map(|i| calibration_scores(&frames, i, &views[i], k))
            .collect();
        for (f, c) in frames.iter_mut().zip(calibration) {
            f.calibration = c;
        }
        Ok(Monitor {
            config: *config,
            k,
            frames,
        })
    }

    /// The frames within `k` of `t`.
    fn near(&self, t: u64) -> &[Kept] {
        let (lo, hi) = (t.saturating_sub(self.k), t.saturating_add(self.k));
        let from = self.frames.partition_point(|f| f.t < lo);
        let to = self.frames.partition_point(|f| f.t <= hi);
        &self.frames[from..to]
    }

    /// The verdict for the view `query` at timestep `t`.
    pub fn check(&self, query: &Embedding, t: u64) -> Result<MonitorVerdict> {
        // Checked as every reference was.
        let q = PatchGrid::of(query)?;
        let near = self.near(t);
        let evidence: Vec<f32> = near
            .iter()
            .flat_map(|f| f.calibration.iter().copied())
            .collect();
        let threshold = percentile_keep_threshold(&evidence, self.config.percentile_keep);
        let (Some(threshold), true) = (threshold, near.len() >= 2) else {
            return Ok(MonitorVerdict {
                active: false,
                anomaly: false,
                score: f32::NAN,
                threshold: f32::NAN,
                references: near.len(),
                nearest: None,
            });
        };
        let (nearest, score) = near.iter().map(|f| (f.index, f.grid.matched(&q))).fold(
            (None, -1.0),
            |best, (i, m)| {
                if m > best.1 {
                    (Some(i), m)
                } else {
                    best
                }
            },
        );
        Ok(MonitorVerdict {
            active: true,
            anomaly: score < threshold,
            score,
            threshold,
            references: near.len(),
            nearest,
        })
    }
}

/// The best patch match of `query` with any of `grids` (`-1` for none: nothing is near).
fn best_match<'a>(query: &PatchGrid, grids: impl IntoIterator<Item = &'a PatchGrid>) -> f32 {
    grids
        .into_iter()
        .map(|g| g.matched(query))
        .fold(-1.0, f32::max)
}

/// Frame `i`'s calibration scores (see the module's documentation): one per perturbed view
/// in `views`, one across recordings where others lie within `k` of its time, and the
/// time-shifted one only where there is neither; empty where no evidence exists.
fn calibration_scores(frames: &[Kept], i: usize, views: &[PatchGrid], k: u64) -> Vec<f32> {
    let me = &frames[i];
    let dt = |f: &Kept| f.t.abs_diff(me.t);
    let grids = |keep: &dyn Fn(&Kept) -> bool| -> Vec<&PatchGrid> {
        frames.iter().filter(|f| keep(f)).map(|f| &f.grid).collect()
    };
    let near = grids(&|f| dt(f) <= k);
    let mut scores: Vec<f32> = views
        .iter()
        .map(|v| best_match(v, near.iter().copied()))
        .collect();
    let own = &me.grid;
    let others = grids(&|f| f.recording != me.recording && dt(f) <= k);
    if !others.is_empty() {
        scores.push(best_match(own, others));
    }
    if scores.is_empty() {
        let shifted = grids(&|f| {
            f.recording == me.recording && (CALIBRATION_GAP..=k + CALIBRATION_GAP).contains(&dt(f))
        });
        if !shifted.is_empty() {
            scores.push(best_match(own, shifted));
        }
    }
    scores
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DIM, HEADS, PATCHES};

    /// An embedding every local token of which is the unit vector at `angle` in its first two
    /// components: any two such frames match at `cos` of their angles' difference.
    fn at_angle(angle: f32) -> Embedding {
        let mut local = vec![0f32; PATCHES * DIM];
        for p in 0..PATCHES {
            local[p * DIM] = angle.cos();
            local[p * DIM + 1] = angle.sin();
        }
        Embedding {
            cls: vec![0.0; DIM],
            patches: vec![0.0; PATCHES * DIM],
            attn: vec![0.0; HEADS * PATCHES],
            local,
        }
    }

    fn kept(t: u64, recording: usize, angle: f32) -> Kept {
        Kept {
            index: 0,
            t,
            recording,
            grid: PatchGrid::of(&at_angle(angle)).unwrap(),
            calibration: Vec::new(),
        }
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 0.01
    }

    #[test]
    fn calibration_reads_other_recordings_where_there_are_some() {
        // Recording 0 turns 0.1 rad a step; recording 1 is 0.5 rad off it.
        let mut frames: Vec<Kept> = (0..10).map(|t| kept(t, 0, t as f32 * 0.1)).collect();
        frames.extend((0..10).map(|t| kept(t, 1, t as f32 * 0.1 + 0.5)));
        frames.sort_by_key(|f| f.t);
        let i = frames
            .iter()
            .position(|f| f.t == 5 && f.recording == 0)
            .unwrap();
        // The nearest frame of recording 1 within k=3 is its t=2 frame, 0.2 rad away.
        let scores = calibration_scores(&frames, i, &[], 3);
        assert!(
            scores.len() == 1 && close(scores[0], 0.2f32.cos()),
            "{scores:?}"
        );
    }

    #[test]
    fn calibration_skips_near_copies_within_one_recording() {
        let frames: Vec<Kept> = (0..10).map(|t| kept(t, 0, t as f32 * 0.1)).collect();
        // Neighbours one step away are not evidence; two steps away are.
        let scores = calibration_scores(&frames, 5, &[], 3);
        assert!(
            scores.len() == 1 && close(scores[0], 0.2f32.cos()),
            "{scores:?}"
        );
        // A lone frame has no evidence.
        assert!(calibration_scores(&frames[..1], 0, &[], 3).is_empty());
    }

    #[test]
    fn perturbed_views_are_the_evidence_and_replace_the_time_shift() {
        let frames: Vec<Kept> = (0..10).map(|t| kept(t, 0, t as f32 * 0.1)).collect();
        // A view 1 rad off frame 5: its best match within k=3 of t=5 is frame 8, 0.7 rad away.
        let view = PatchGrid::of(&at_angle(0.5 + 1.0)).unwrap();
        let scores = calibration_scores(&frames, 5, &[view], 3);
        assert_eq!(scores.len(), 1, "no time-shifted score beside a view's");
        assert!(close(scores[0], 0.7f32.cos()), "{scores:?}");
    }

    #[test]
    fn a_view_below_the_near_frames_evidence_is_unfamiliar() {
        let frames: Vec<(u64, Embedding)> =
            (0..10).map(|t| (t, at_angle(t as f32 * 0.1))).collect();
        let refs: Vec<(u64, &Embedding)> = frames.iter().map(|(t, e)| (*t, e)).collect();
        let m = Monitor::new(&SwitcherConfig::default(), &refs, 3).unwrap();
        // Between two recorded frames: familiar.
        let v = m.check(&at_angle(0.55), 5).unwrap();
        assert!(v.active && !v.anomaly && v.references == 7, "{v:?}");
        // Far from all of them: unfamiliar.
        let v = m.check(&at_angle(2.0), 5).unwrap();
        assert!(v.active && v.anomaly, "{v:?}");
        // No frames near: no verdict.
        assert!(!m.check(&at_angle(0.5), 40).unwrap().active);
    }

    #[test]
    fn the_verdict_names_the_reference_the_view_matched_best() {
        // Given out of time order: the index is the one given, not the sorted place.
        let frames: Vec<(u64, Embedding)> = (0..10)
            .rev()
            .map(|t| (t, at_angle(t as f32 * 0.1)))
            .collect();
        let refs: Vec<(u64, &Embedding)> = frames.iter().map(|(t, e)| (*t, e)).collect();
        let m = Monitor::new(&SwitcherConfig::default(), &refs, 3).unwrap();
        let v = m.check(&at_angle(0.61), 5).unwrap();
        // The frame at t = 6 (angle 0.6) is the nearest; it was given at index 3.
        assert_eq!(v.nearest, Some(3), "{v:?}");
        assert!(close(v.score, (0.01f32).cos()), "{v:?}");
        assert_eq!(m.check(&at_angle(0.5), 40).unwrap().nearest, None);
    }
}
