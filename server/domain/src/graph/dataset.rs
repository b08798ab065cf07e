//! DS-window datasets (paper Sec. III-D, user-study configuration): per clustered window of
//! branch timesteps, the classes to tell apart, their training frames and the test rollouts.

use std::ops::Range;

use super::windows::{cluster_offsets, DsWindow};
use super::{DsId, PartId, RecordingId, TaskGraph};

/// Frames of one permitted successor's demonstration that fall inside a window.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WindowSlice {
    /// The successor part (the class).
    pub part: PartId,
    /// Its demonstration.
    pub recording: RecordingId,
    /// Sample indices of `recording` at task times inside the window.
    pub samples: Range<u32>,
}

/// The Switcher dataset of one DS window.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DsWindowDataset {
    /// The window.
    pub window: DsWindow,
    /// DSs whose `t_d` lies in the window, by `t_d` then id.
    pub decision_states: Vec<DsId>,
    /// Their permitted successors: the classes, in DS order then insertion order.
    pub successors: Vec<PartId>,
    /// Training data: the successors' demonstration frames inside the window.
    pub training: Vec<WindowSlice>,
    /// Test data: rollouts executed on, or aggregated into, the successors (sorted, unique).
    pub test: Vec<RecordingId>,
}

/// The dataset of each of `windows` for task `g`; one per window, in the same order.
pub fn ds_window_datasets(g: &TaskGraph, windows: &[DsWindow]) -> Vec<DsWindowDataset> {
    windows.iter().map(|w| dataset(g, w)).collect()
}

/// Clusters `g`'s DS timesteps with its own `e` and builds each window's dataset.
pub fn task_ds_window_datasets(g: &TaskGraph) -> Vec<DsWindowDataset> {
    let offsets: Vec<u32> = g.decision_states.values().map(|d| d.t).collect();
    ds_window_datasets(g, &cluster_offsets(&offsets, g.context_window))
}

fn dataset(g: &TaskGraph, window: &DsWindow) -> DsWindowDataset {
    let mut dss: Vec<_> = g
        .decision_states
        .values()
        .filter(|d| (window.start..=window.end).contains(&d.t))
        .collect();
    dss.sort_by(|a, b| (a.t, &a.id).cmp(&(b.t, &b.id)));
    let successors: Vec<PartId> = dss
        .iter()
        .flat_map(|d| d.successors.iter().cloned())
        .collect();
    let mut training = Vec::new();
    let mut test = Vec::new();
    for p in successors.iter().filter_map(|id| g.part(id)) {
        let span = p.task_span();
        let from = span.start.max(window.start);
        let to = span.end.min(window.end.saturating_add(1));
        if from < to {
            training.push(WindowSlice {
                part: p.id.clone(),
                recording: p.recording.clone(),
                samples: p.start + (from - p.offset)..p.start + (to - p.offset),
            });
        }
        test.extend(p.rollouts.iter().cloned());
        test.extend(
            g.rollouts
                .iter()
                .filter(|(_, on)| **on == p.id)
                .map(|(r, _)| r.clone()),
        );
    }
    test.sort();
    test.dedup();
    DsWindowDataset {
        window: window.clone(),
        decision_states: dss.iter().map(|d| d.id.clone()).collect(),
        successors,
        training,
        test,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::testkit::*;
    use crate::graph::Command;

    #[test]
    fn one_dataset_per_window_with_successor_frames_and_rollouts() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "n1", 5, "d1", "s0b")).unwrap();
        run(&mut g, raise("a2", "s0b", 45)).unwrap();
        run(&mut g, confirm("a2", "n2", 30, "-", "-")).unwrap();
        run(&mut g, raise("a3", "s0b", 80)).unwrap();
        run(&mut g, confirm("a3", "n3", 30, "d2", "s0c")).unwrap();
        run(
            &mut g,
            Command::RecordRollout {
                recording: recording("ro", 50),
                part: part("n2"),
            },
        )
        .unwrap();

        let sets = task_ds_window_datasets(&g);
        assert_eq!(sets.len(), 2);
        let first = &sets[0];
        assert_eq!((first.window.start, first.window.end), (40, 50));
        assert_eq!(first.decision_states, [ds("d1")]);
        assert_eq!(first.successors, [part("s0b"), part("n1"), part("n2")]);
        let slices: Vec<_> = first
            .training
            .iter()
            .map(|s| (s.part.clone(), s.samples.clone()))
            .collect();
        // s0b: task time 40..=50 is d0[40..51]; n1 has 5 samples; n2 starts at 45.
        assert_eq!(
            slices,
            [
                (part("s0b"), 40..51),
                (part("n1"), 0..5),
                (part("n2"), 0..6)
            ]
        );
        assert_eq!(first.test, [rec("ro")]);
        assert_eq!(sets[1].decision_states, [ds("d2")]);
        assert_eq!(sets[1].successors, [part("s0c"), part("n3")]);
        assert!(sets[1].test.is_empty());

        let empty = DsWindow {
            start: 0,
            end: 5,
            offsets: vec![],
        };
        let none = ds_window_datasets(&g, &[empty]);
        assert!(none[0].decision_states.is_empty() && none[0].training.is_empty());
    }
}
