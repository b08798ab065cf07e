//! The robot execution policy `Π^T` (paper Algorithm 1), one per execution session.
//!
//! Time-indexed replay of the active skill part on the shared task timeline: the reference at
//! task time `t` is `π_i(t) = p^{t−K_i}` of the part's demonstration; `t` advances only once the
//! robot is within `ε` of it. The Switcher's verdict for the frame at `t` may move execution to
//! a permitted, temporally valid successor; visited parts are remembered so execution cannot
//! loop. Pure: the caller senses, runs the Switcher and commands the robot.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use crate::graph::{DecisionState, PartId, Pose, RecordingId, Sample, SkillPart, TaskGraph};

/// Tolerances of the "is near" test of Algorithm 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyConfig {
    /// Position tolerance `ε`, metres.
    pub epsilon: f64,
    /// Orientation tolerance, radians (the paper's `ε` on the 7-D pose, split by unit).
    pub epsilon_angle: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            epsilon: 0.01,
            epsilon_angle: 0.1,
        }
    }
}

/// What the Switcher said about the frame at the current `t`, in terms of parts.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Keep the active part.
    Continue,
    /// Switch to this successor.
    Switch(PartId),
    /// The scene is outside everything demonstrated here: hold and ask the user.
    Anomaly,
}

/// What the robot tracks next: the reference of the active part at task time `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracking {
    /// The part being replayed.
    pub active: PartId,
    /// Task time of the reference.
    pub t: u32,
    /// Pose to track.
    pub reference: Pose,
    /// Gripper command to track.
    pub gripper: f64,
    /// Set when this step switched parts: the part left.
    pub switched_from: Option<PartId>,
    /// The task is complete: the active part ended with nothing after it.
    pub done: bool,
}

/// A policy that cannot start.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PolicyError {
    /// No initial demonstration yet.
    #[error("task '{0}' has no demonstration yet: teach one before executing it")]
    NoRoot(String),
    /// A part's recording was not loaded.
    #[error("the trajectory of recording '{0}' was not loaded")]
    MissingTrajectory(RecordingId),
    /// A loaded trajectory shorter than its recording claims.
    #[error("recording '{recording}' has {found} samples, the graph says {expected}")]
    ShortTrajectory {
        /// The recording.
        recording: RecordingId,
        /// Samples loaded.
        found: usize,
        /// Samples the graph names.
        expected: u32,
    },
}

/// The per-session state of Algorithm 1.
pub struct Policy {
    graph: Arc<TaskGraph>,
    trajectories: HashMap<RecordingId, Arc<Vec<Sample>>>,
    config: PolicyConfig,
    active: PartId,
    t: u32,
    visited: BTreeSet<PartId>,
    done: bool,
}

impl Policy {
    /// Starts at task time 0 on the root part `s_0`. `trajectories` must hold every
    /// demonstration of the graph's parts.
    pub fn new(
        graph: Arc<TaskGraph>,
        trajectories: HashMap<RecordingId, Arc<Vec<Sample>>>,
        config: PolicyConfig,
    ) -> Result<Self, PolicyError> {
        let root = graph
            .root()
            .cloned()
            .ok_or_else(|| PolicyError::NoRoot(graph.task().to_string()))?;
        for p in graph.parts().values() {
            let samples = trajectories
                .get(&p.recording)
                .ok_or_else(|| PolicyError::MissingTrajectory(p.recording.clone()))?;
            if samples.len() < p.end as usize {
                return Err(PolicyError::ShortTrajectory {
                    recording: p.recording.clone(),
                    found: samples.len(),
                    expected: p.end,
                });
            }
        }
        Ok(Policy {
            graph,
            trajectories,
            config,
            visited: BTreeSet::from([root.clone()]),
            active: root,
            t: 0,
            done: false,
        })
    }

    /// The graph this session executes (pinned for its whole duration).
    pub fn graph(&self) -> &Arc<TaskGraph> {
        &self.graph
    }

    /// The part being replayed.
    pub fn active(&self) -> &PartId {
        &self.active
    }

    /// Current task time.
    pub fn t(&self) -> u32 {
        self.t
    }

    /// Whether the task is complete.
    pub fn done(&self) -> bool {
        self.done
    }

    /// The DS whose classifier decides now; `None`: only the anomaly monitor runs.
    pub fn active_ds(&self) -> Option<&DecisionState> {
        self.graph.active_ds(&self.active, self.t)
    }

    /// The successors the active DS may switch to now: permitted, temporally valid at `t`,
    /// and not visited before (so execution cannot loop).
    pub fn candidates(&self) -> Vec<PartId> {
        let Some(d) = self.active_ds() else {
            return Vec::new();
        };
        d.successors
            .iter()
            .filter(|p| **p == self.active || self.valid_target(p))
            .cloned()
            .collect()
    }

    fn valid_target(&self, p: &PartId) -> bool {
        !self.visited.contains(p)
            && self
                .part(p)
                .is_some_and(|s| s.task_span().contains(&self.t))
    }

    fn part(&self, id: &PartId) -> Option<&SkillPart> {
        self.graph.part(id)
    }

    /// The demonstration samples `part` replays (loaded once, when the session started).
    pub fn trajectory(&self, part: &PartId) -> &[Sample] {
        let p = self.part(part).expect("part is in the graph");
        &self.trajectories[&p.recording]
    }

    /// The reference `π_active(t)` and gripper command.
    pub fn reference(&self) -> (Pose, f64) {
        let part = self
            .part(&self.active)
            .expect("active part is in the graph");
        // After the end (done), hold the last sample.
        let t = self.t.min(part.task_span().end - 1);
        let i = part.sample_at(t).expect("t clamped into the part");
        let s = &self.trajectories[&part.recording][i as usize];
        (s.pose, s.gripper)
    }

    fn directive(&self, switched_from: Option<PartId>) -> Tracking {
        let (reference, gripper) = self.reference();
        Tracking {
            active: self.active.clone(),
            t: self.t,
            reference,
            gripper,
            switched_from,
            done: self.done,
        }
    }

    /// One iteration of Algorithm 1 for the robot at `observed`, given the Switcher's verdict
    /// on the frame at the current `t`.
    pub fn step(&mut self, observed: &Pose, verdict: &Verdict) -> Tracking {
        if self.done {
            return self.directive(None);
        }
        let mut switched_from = None;
        match verdict {
            // Hold: the user decides (Branch or Refine) before execution goes on.
            Verdict::Anomaly => return self.directive(None),
            Verdict::Switch(p) if *p != self.active && self.candidates().contains(p) => {
                switched_from = Some(std::mem::replace(&mut self.active, p.clone()));
                self.visited.insert(p.clone());
            }
            Verdict::Switch(_) | Verdict::Continue => {}
        }
        let (reference, _) = self.reference();
        if self.is_near(observed, &reference) {
            self.t += 1;
            self.leave_finished_part();
        }
        self.directive(switched_from)
    }

    /// At the end of the active part: on to the DS's first permitted successor (`s_oldB`, the
    /// original continuation, unless visited), or done.
    fn leave_finished_part(&mut self) {
        let part = self
            .part(&self.active)
            .expect("active part is in the graph");
        if self.t < part.task_span().end {
            return;
        }
        let next = self
            .graph
            .ds_at_end_of(&self.active)
            .and_then(|d| d.successors.iter().find(|p| self.valid_target(p)).cloned());
        match next {
            Some(p) => {
                self.visited.insert(p.clone());
                self.active = p;
            }
            None => {
                self.done = true;
            }
        }
    }

    /// Whether the robot at `observed` is at the current reference: only then is its view
    /// the scene "at `t`" that the Switcher may judge.
    pub fn at_reference(&self, observed: &Pose) -> bool {
        self.is_near(observed, &self.reference().0)
    }

    fn is_near(&self, observed: &Pose, reference: &Pose) -> bool {
        let d: f64 = observed
            .position
            .iter()
            .zip(&reference.position)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        // Angle between unit quaternions; |dot| because q and −q are the same rotation.
        let dot: f64 = observed
            .orientation
            .iter()
            .zip(&reference.orientation)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            .abs()
            .min(1.0);
        d < self.config.epsilon && 2.0 * dot.acos() < self.config.epsilon_angle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::testkit::*;
    use crate::graph::Command;
    use seeswitch_digest::Digest;

    fn trajectory(len: u32, x0: f64) -> Arc<Vec<Sample>> {
        Arc::new(
            (0..len)
                .map(|t| Sample {
                    t,
                    pose: Pose {
                        position: [x0 + t as f64 * 0.001, 0.0, 0.3],
                        orientation: [1.0, 0.0, 0.0, 0.0],
                    },
                    gripper: 0.0,
                    frame: Digest::of(&t.to_le_bytes()),
                })
                .collect(),
        )
    }

    /// Root s0 (100 samples), anomaly at 40 → DS d1 with successors s0b and s1 (50 samples).
    fn branched() -> (Arc<TaskGraph>, HashMap<RecordingId, Arc<Vec<Sample>>>) {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "s1", 50, "d1", "s0b")).unwrap();
        let tr = HashMap::from([
            (rec("d0"), trajectory(100, 0.0)),
            (rec("rs1"), trajectory(50, 1.0)),
        ]);
        (Arc::new(g), tr)
    }

    /// Drives the policy with a perfect robot (always at the reference).
    fn drive(p: &mut Policy, verdict: impl Fn(&Policy) -> Verdict, max: usize) -> Vec<Tracking> {
        let mut out = Vec::new();
        for _ in 0..max {
            let (at, _) = p.reference();
            let v = verdict(p);
            let d = p.step(&at, &v);
            let done = d.done;
            out.push(d);
            if done {
                break;
            }
        }
        out
    }

    #[test]
    fn replays_the_root_and_continues_on_the_original_branch() {
        let (g, tr) = branched();
        let mut p = Policy::new(g, tr, PolicyConfig::default()).unwrap();
        let steps = drive(&mut p, |_| Verdict::Continue, 500);
        let last = steps.last().unwrap();
        assert!(last.done);
        assert_eq!(
            last.active,
            part("s0b"),
            "default successor is the original continuation"
        );
        assert_eq!(
            steps.len(),
            100,
            "one step per timestep for a perfect robot"
        );
    }

    #[test]
    fn switches_inside_the_window_on_the_shared_timeline() {
        let (g, tr) = branched();
        let mut p = Policy::new(g, tr, PolicyConfig::default()).unwrap();
        let steps = drive(
            &mut p,
            |p| {
                if p.active_ds().is_some() {
                    Verdict::Switch(part("s1"))
                } else {
                    Verdict::Continue
                }
            },
            500,
        );
        let sw = steps.iter().find(|d| d.switched_from.is_some()).unwrap();
        assert_eq!(
            (sw.switched_from.clone().unwrap(), sw.active.clone()),
            (part("s0b"), part("s1"))
        );
        // s1 has K = 40: its reference at task time t is its sample t − 40.
        let after = steps
            .iter()
            .find(|d| d.active == part("s1") && d.t == 45)
            .unwrap();
        assert!((after.reference.position[0] - (1.0 + 5.0 * 0.001)).abs() < 1e-12);
        let last = steps.last().unwrap();
        assert!(last.done && last.active == part("s1"));
        assert_eq!(last.t, 90, "s1 spans task time 40..90");
    }

    #[test]
    fn time_advances_only_near_the_reference_and_anomaly_holds() {
        let (g, tr) = branched();
        let mut p = Policy::new(g, tr, PolicyConfig::default()).unwrap();
        let far = Pose {
            position: [5.0, 5.0, 5.0],
            orientation: [1.0, 0.0, 0.0, 0.0],
        };
        assert_eq!(p.step(&far, &Verdict::Continue).t, 0);
        let (at, _) = p.reference();
        assert_eq!(p.step(&at, &Verdict::Anomaly).t, 0, "an anomaly holds");
        assert_eq!(p.step(&at, &Verdict::Continue).t, 1);
        let turned = Pose {
            orientation: [0.0, 1.0, 0.0, 0.0],
            ..p.reference().0
        };
        assert_eq!(
            p.step(&turned, &Verdict::Continue).t,
            1,
            "orientation counts too"
        );
    }

    #[test]
    fn never_switches_back_to_a_visited_part_or_outside_the_window() {
        let (g, tr) = branched();
        let mut p = Policy::new(g, tr, PolicyConfig::default()).unwrap();
        // Before the DS: a switch verdict is not acted on.
        let (at, _) = p.reference();
        assert_eq!(p.step(&at, &Verdict::Switch(part("s1"))).active, part("s0"));
        let steps = drive(
            &mut p,
            |p| match p.active().as_str() {
                "s0b" => Verdict::Switch(part("s1")),
                "s1" => Verdict::Switch(part("s0b")),
                _ => Verdict::Continue,
            },
            500,
        );
        assert_eq!(
            steps.iter().filter(|d| d.switched_from.is_some()).count(),
            1,
            "no loop back"
        );
    }

    #[test]
    fn refuses_to_start_without_what_it_needs() {
        let g = Arc::new({
            let mut g = TaskGraph::new(crate::graph::TaskId::new("t").unwrap());
            run(
                &mut g,
                Command::CreateTask {
                    name: "x".into(),
                    context_window: 10,
                },
            )
            .unwrap();
            g
        });
        assert!(matches!(
            Policy::new(g, HashMap::new(), PolicyConfig::default()),
            Err(PolicyError::NoRoot(_))
        ));
        let (g, mut tr) = branched();
        tr.remove(&rec("rs1"));
        assert!(matches!(
            Policy::new(g.clone(), tr.clone(), PolicyConfig::default()),
            Err(PolicyError::MissingTrajectory(_))
        ));
        tr.insert(rec("rs1"), trajectory(10, 0.0));
        assert!(matches!(
            Policy::new(g, tr, PolicyConfig::default()),
            Err(PolicyError::ShortTrajectory { .. })
        ));
    }
}
