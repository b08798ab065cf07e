//! Grouping a folder's recording names into task groups: the structure the task-graph
//! importer rebuilds.
//!
//! A task group is `<user>_<modality>_<task>`. Its skill parts are the initial demonstration
//! (part 0, starting at timestep 0) and the branch demonstrations; every rollout
//! (`_trial_<n>`) is attached to the part the rest of its name denotes.
//!
//! Parent resolution (see [`crate::import::name`] for why): `_branch_from_<p>_at_<t>` branches
//! from the one skill part of the group that *starts* at timestep `p` (the initial
//! demonstration starts at 0, a branch at its offset); the older `_branch_at_<t>` branches from
//! the initial demonstration. A branch must start after its parent does (`t > p`), so ordering
//! the branches by offset (then by parent, then by file name) gives a valid creation order in
//! which every parent precedes its children.
use std::collections::BTreeMap;

use thiserror::Error;

use crate::import::name::{Branch, Modality, RecordingName};
use seeswitch_domain::graph::windows::{cluster_offsets, DsWindow};

/// One skill part of a task group: a demonstration and its rollouts.
#[derive(Debug, Clone, PartialEq)]
pub struct Part<T> {
    /// The demonstration's name.
    pub name: RecordingName,
    /// What the caller attached to the demonstration (a path, a decoded recording, …).
    pub demo: T,
    /// Index in [`TaskGroup::parts`] of the part this one branches from; `None` for part 0.
    pub parent: Option<usize>,
    /// Timestep at which this part starts: 0 for the initial demonstration, else the branch
    /// offset.
    pub offset: u32,
    /// The rollouts of this part, by trial number.
    pub trials: Vec<Trial<T>>,
}

/// One execution rollout of a skill part.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial<T> {
    /// The rollout's name.
    pub name: RecordingName,
    /// The trial number `n`.
    pub n: u32,
    /// What the caller attached to the rollout.
    pub item: T,
}

/// The recordings of one `<user>_<modality>_<task>`.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskGroup<T> {
    /// The participant.
    pub user: String,
    /// How the task was taught.
    pub modality: Modality,
    /// The task.
    pub task: String,
    /// Skill parts in a valid creation order: part 0 is the initial demonstration and every
    /// part comes after its parent.
    pub parts: Vec<Part<T>>,
}

impl<T> TaskGroup<T> {
    /// `<user>_<modality>_<task>`.
    pub fn key(&self) -> String {
        format!("{}_{}_{}", self.user, self.modality, self.task)
    }

    /// Whether this group is part of the paper's study (not a `*_test` group).
    pub fn is_study(&self) -> bool {
        crate::import::name::STUDY_TASKS.contains(&self.task.as_str())
    }

    /// The start offsets of the branch demonstrations (every part but part 0).
    pub fn branch_offsets(&self) -> Vec<u32> {
        self.parts.iter().skip(1).map(|p| p.offset).collect()
    }

    /// The group's DS windows: its branch offsets clustered with base length `e`.
    pub fn ds_windows(&self, context_window: u32) -> Vec<DsWindow> {
        cluster_offsets(&self.branch_offsets(), context_window)
    }
}

/// An inconsistency among the names of a folder.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum StudyError {
    /// Two files denote the same demonstration or rollout (e.g. both spellings of a branch).
    #[error("'{first}' and '{second}' are the same recording; remove one")]
    Duplicate {
        /// The first file name.
        first: String,
        /// The second file name.
        second: String,
    },
    /// Branches or rollouts without the group's initial demonstration.
    #[error("task group '{group}' has no initial demonstration '{group}.npz' (found '{example}')")]
    MissingRoot {
        /// The group.
        group: String,
        /// One of the group's files.
        example: String,
    },
    /// A branch whose offset is not after its parent's start.
    #[error(
        "'{name}' branches at timestep {offset}, not after its parent starts ({parent_start})"
    )]
    BranchNotAfterParent {
        /// The branch's file name.
        name: String,
        /// Its offset.
        offset: u32,
        /// The parent's start.
        parent_start: u32,
    },
    /// A branch from a parent no part of the group starts at.
    #[error("'{name}' branches from skill part {parent}, but no demonstration of '{group}' starts at timestep {parent}")]
    UnknownParent {
        /// The group.
        group: String,
        /// The branch's file name.
        name: String,
        /// The `<parent>` of the name.
        parent: u32,
    },
    /// A branch whose parent reference matches several parts.
    #[error("'{name}' branches from skill part {parent}, but {count} demonstrations of '{group}' start at timestep {parent}")]
    AmbiguousParent {
        /// The group.
        group: String,
        /// The branch's file name.
        name: String,
        /// The `<parent>` of the name.
        parent: u32,
        /// How many parts start there.
        count: usize,
    },
    /// A rollout of a demonstration that is not in the folder.
    #[error("'{name}' is a rollout of '{part}', which is not in the folder")]
    TrialOfUnknownPart {
        /// The rollout's file name.
        name: String,
        /// The demonstration it names.
        part: String,
    },
}

/// The part a name denotes within its group, with the old spelling normalised.
type PartKey = Option<(u32, u32)>;

fn part_key(branch: Option<Branch>) -> PartKey {
    branch.map(|b| (b.parent.unwrap_or(0), b.offset))
}

struct Pending<T> {
    demos: BTreeMap<PartKey, (RecordingName, T)>,
    trials: Vec<(RecordingName, T)>,
}

/// Groups named recordings (each with something the caller attaches, such as a path) into
/// task groups, sorted by key; see the module doc for the rules.
pub fn group_recordings<T>(
    items: impl IntoIterator<Item = (RecordingName, T)>,
) -> Result<Vec<TaskGroup<T>>, StudyError> {
    let mut groups: BTreeMap<(String, Modality, String), Pending<T>> = BTreeMap::new();
    for (name, item) in items {
        let g = groups
            .entry((name.user.clone(), name.modality, name.task.clone()))
            .or_insert_with(|| Pending {
                demos: BTreeMap::new(),
                trials: Vec::new(),
            });
        if name.trial.is_some() {
            g.trials.push((name, item));
        } else if let Some((first, _)) = g.demos.get(&part_key(name.branch)) {
            return Err(StudyError::Duplicate {
                first: first.to_string(),
                second: name.to_string(),
            });
        } else {
            g.demos.insert(part_key(name.branch), (name, item));
        }
    }
    groups.into_values().map(build_group).collect()
}

fn build_group<T>(pending: Pending<T>) -> Result<TaskGroup<T>, StudyError> {
    let Pending { mut demos, trials } = pending;
    let Some((root_name, root_item)) = demos.remove(&None) else {
        return Err(missing_root(&demos, &trials));
    };
    let group = root_name.group();
    // Branches in creation order: by offset, then parent, then name.
    let mut branches: Vec<Branched<T>> = demos
        .into_iter()
        .filter_map(|(k, (n, t))| k.map(|k| (k, n, t)))
        .collect();
    branches.sort_by(|a, b| (a.0 .1, a.0 .0, &a.1).cmp(&(b.0 .1, b.0 .0, &b.1)));
    let mut parts = vec![Part {
        name: root_name.clone(),
        demo: root_item,
        parent: None,
        offset: 0,
        trials: Vec::new(),
    }];
    let index = place_branches(&mut parts, branches, &group)?;
    for (name, item) in trials {
        attach_trial(&mut parts, &index, name, item)?;
    }
    for p in &mut parts {
        p.trials.sort_by_key(|t| t.n);
    }
    Ok(TaskGroup {
        user: root_name.user,
        modality: root_name.modality,
        task: root_name.task,
        parts,
    })
}

/// A branch demonstration: its (parent start, offset), name and item.
type Branched<T> = ((u32, u32), RecordingName, T);

/// The error for a group without its root demonstration, naming one of its recordings.
fn missing_root<T>(
    demos: &BTreeMap<PartKey, (RecordingName, T)>,
    trials: &[(RecordingName, T)],
) -> StudyError {
    // A group exists only because some name was put in it.
    let first = demos
        .values()
        .map(|(n, _)| n)
        .chain(trials.iter().map(|(n, _)| n))
        .next();
    StudyError::MissingRoot {
        group: first.map(RecordingName::group).unwrap_or_default(),
        example: first.map(ToString::to_string).unwrap_or_default(),
    }
}

/// Appends each branch (in creation order) to `parts` under the one part that starts at its
/// parent offset; the index of every part by key.
fn place_branches<T>(
    parts: &mut Vec<Part<T>>,
    branches: Vec<Branched<T>>,
    group: &str,
) -> Result<BTreeMap<PartKey, usize>, StudyError> {
    // Parts of every start offset, to resolve parents (all branches, not just earlier ones,
    // so that an ambiguity is reported even if one candidate comes later).
    let mut starts: BTreeMap<u32, usize> = BTreeMap::new();
    starts.insert(0, 1);
    for ((_, offset), _, _) in &branches {
        *starts.entry(*offset).or_default() += 1;
    }
    let mut index: BTreeMap<PartKey, usize> = BTreeMap::new();
    index.insert(None, 0);
    for ((parent, offset), name, item) in branches {
        let count = starts.get(&parent).copied().unwrap_or(0);
        if count == 0 {
            return Err(StudyError::UnknownParent {
                group: group.to_string(),
                name: name.to_string(),
                parent,
            });
        }
        if offset <= parent {
            return Err(StudyError::BranchNotAfterParent {
                name: name.to_string(),
                offset,
                parent_start: parent,
            });
        }
        if count > 1 {
            return Err(StudyError::AmbiguousParent {
                group: group.to_string(),
                name: name.to_string(),
                parent,
                count,
            });
        }
        // The unique part starting at `parent` starts before `offset`, so it is already placed.
        let parent_index = parts.iter().position(|p| p.offset == parent);
        index.insert(Some((parent, offset)), parts.len());
        parts.push(Part {
            name,
            demo: item,
            parent: parent_index,
            offset,
            trials: Vec::new(),
        });
    }
    Ok(index)
}

/// Adds a trial to the part it names; refuses a trial of no part, or a second trial of one
/// number.
fn attach_trial<T>(
    parts: &mut [Part<T>],
    index: &BTreeMap<PartKey, usize>,
    name: RecordingName,
    item: T,
) -> Result<(), StudyError> {
    let key = part_key(name.branch);
    let Some(&at) = index.get(&key) else {
        let part = RecordingName {
            trial: None,
            ..name.clone()
        };
        return Err(StudyError::TrialOfUnknownPart {
            name: name.to_string(),
            part: part.to_string(),
        });
    };
    let n = name.trial.unwrap_or_default();
    let trials = &mut parts[at].trials;
    if let Some(same) = trials.iter().find(|t| t.n == n) {
        return Err(StudyError::Duplicate {
            first: same.name.to_string(),
            second: name.to_string(),
        });
    }
    trials.push(Trial { name, n, item });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(names: &[&str]) -> Result<Vec<TaskGroup<usize>>, StudyError> {
        group_recordings(
            names
                .iter()
                .enumerate()
                .map(|(i, n)| (RecordingName::parse(n).unwrap(), i)),
        )
    }

    #[test]
    fn builds_parts_in_creation_order_with_trials() {
        let groups = group(&[
            "jan_kin_probe_branch_from_0_at_32_trial_1.npz",
            "jan_kin_probe_branch_from_32_at_50.npz",
            "jan_kin_probe_branch_from_0_at_32.npz",
            "jan_kin_probe_trial_0.npz",
            "jan_kin_probe.npz",
            "jan_kin_probe_branch_at_15.npz",
            "jan_kin_probe_branch_from_0_at_32_trial_0.npz",
            "jan_kin_test.npz",
        ])
        .unwrap();
        assert_eq!(groups.len(), 2);
        let g = &groups[0];
        assert_eq!(g.key(), "jan_kin_probe");
        assert!(g.is_study() && !groups[1].is_study());
        let summary: Vec<(u32, Option<usize>, Vec<u32>)> = g
            .parts
            .iter()
            .map(|p| (p.offset, p.parent, p.trials.iter().map(|t| t.n).collect()))
            .collect();
        assert_eq!(
            summary,
            vec![
                (0, None, vec![0]),
                (15, Some(0), vec![]),
                (32, Some(0), vec![0, 1]),
                (50, Some(2), vec![]),
            ]
        );
        assert_eq!(g.parts[2].trials[1].item, 0);
        assert_eq!(g.branch_offsets(), vec![15, 32, 50]);
        assert_eq!(g.ds_windows(10).len(), 3);
    }

    #[test]
    fn old_spelling_trial_attaches_to_the_root_branch() {
        let g = group(&[
            "a_joy_wrap.npz",
            "a_joy_wrap_branch_from_0_at_9.npz",
            "a_joy_wrap_branch_at_9_trial_2.npz",
        ])
        .unwrap();
        assert_eq!(g[0].parts[1].trials[0].n, 2);
    }

    #[test]
    fn inconsistencies_are_typed_errors() {
        assert!(matches!(
            group(&["a_kin_wrap.npz", "a_kin_wrap_branch_from_0_at_9_trial_0.npz"]),
            Err(StudyError::TrialOfUnknownPart { part, .. }) if part == "a_kin_wrap_branch_from_0_at_9.npz"
        ));
        assert!(matches!(
            group(&["a_kin_wrap.npz", "a_kin_wrap_branch_from_3_at_9.npz"]),
            Err(StudyError::UnknownParent { parent: 3, .. })
        ));
        assert!(matches!(
            group(&["a_kin_wrap_branch_from_0_at_9.npz"]),
            Err(StudyError::MissingRoot { group, .. }) if group == "a_kin_wrap"
        ));
        assert!(matches!(
            group(&[
                "a_kin_wrap.npz",
                "a_kin_wrap_branch_at_9.npz",
                "a_kin_wrap_branch_from_0_at_9.npz"
            ]),
            Err(StudyError::Duplicate { .. })
        ));
        assert!(matches!(
            group(&[
                "a_kin_wrap.npz",
                "a_kin_wrap_trial_1.npz",
                "a_kin_wrap_trial_1.npz"
            ]),
            Err(StudyError::Duplicate { .. })
        ));
        assert!(matches!(
            group(&["a_kin_wrap.npz", "a_kin_wrap_branch_from_0_at_0.npz"]),
            Err(StudyError::BranchNotAfterParent { offset: 0, .. })
        ));
        assert!(matches!(
            group(&[
                "a_kin_wrap.npz",
                "a_kin_wrap_branch_from_0_at_9.npz",
                "a_kin_wrap_branch_from_20_at_9.npz",
                "a_kin_wrap_branch_from_0_at_20.npz",
            ]),
            Err(StudyError::BranchNotAfterParent {
                offset: 9,
                parent_start: 20,
                ..
            })
        ));
        assert!(matches!(
            group(&[
                "a_kin_wrap.npz",
                "a_kin_wrap_branch_from_0_at_5.npz",
                "a_kin_wrap_branch_from_0_at_9.npz",
                "a_kin_wrap_branch_from_5_at_9.npz",
                "a_kin_wrap_branch_from_9_at_20.npz",
            ]),
            Err(StudyError::AmbiguousParent {
                parent: 9,
                count: 2,
                ..
            })
        ));
    }
}
