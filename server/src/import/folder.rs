//! Importing a folder of the authors' `.npz` recordings as task graphs.
//!
//! Every `.npz` of the folder is named per [`crate::import::name`]; the names are grouped by
//! [`group_recordings`] and each `<user>_<modality>_<task>` group becomes one task (its id is
//! the group key, e.g. `abhi_gst_peg_pick`, with `e` = [`DEFAULT_WINDOW`]) rebuilt through
//! [`Tasks::execute`], so the domain decides the graph exactly as it would live:
//!
//! 1. `CreateTask`, then the initial demonstration (`RecordDemonstration`);
//! 2. per branch, in creation order: `RaiseAnomaly` on the view of the parent demonstration
//!    that covers the branch offset, and `ConfirmAnomaly` with the recovery demonstration.
//!    The domain joins the DS the anomaly's part starts at when the offset is in its window,
//!    and otherwise splits the part and inserts a new DS;
//! 3. each part's trials right after its demonstration, as `RecordRollout`. A DS-window
//!    dataset's test rollouts are those executed on, or aggregated into, the window's
//!    successors (`graph::task_ds_window_datasets`); a rollout recorded on a part that is
//!    split later stays with the first half, which is no DS's successor. So the trials of a
//!    part that other parts branch from (in the study: the initial demonstration's) are also
//!    aggregated (`RaiseAnomaly` naming the rollout, then `DismissAnomaly`, i.e. Refine), and
//!    every later split hands them on to its tail: they are test data of every window the
//!    variant passes. Trials of the other parts are successors' rollouts as recorded.
//!
//! Frames are stored as 8-bit grayscale PNG blobs, each recording's samples as a trajectory
//! blob ([`crate::codec::encode_trajectory`]); a recording's command references all of them.
//!
//! Quaternions: the authors' `ori` rows may be slightly off unit norm (they are rounded and
//! single precision). A quaternion whose norm is within [`QUATERNION_TOLERANCE`] of 1 is
//! normalised; any other is refused with the file and sample named, since it is not an
//! orientation that rounding explains (a wrong array, a wrong layout).
//!
//! Idempotence: every id (task, recordings, parts, DSs, anomalies, commands) is derived from
//! the file names, so a re-run issues the same commands. A group whose commands are all in
//! its task's stream is skipped without reading its files; one that was interrupted resumes
//! at its first missing command. Files are taken to be immutable: a changed file under an
//! already-imported name is not re-read.
//!
//! Bad input: every name is parsed and grouped first, then every file of every group still to
//! be written is decoded, validated and its group's commands decided on a scratch graph
//! before anything is stored. An error names the file, and nothing (no event, no blob) of
//! any group is written.
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use thiserror::Error;

use crate::import::name::{self, NameError, RecordingName};
use crate::import::npz::{self, decode_npz, GrayFrame, NpzError};
use crate::import::study::{group_recordings, StudyError, TaskGroup};
use crate::projection::{AsOf, ProjectionError};
use crate::recording_blobs::{store_frame, store_recording};
use crate::tasks::{CommandMeta, TaskError, Tasks};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{
    validate_samples, AnomalyId, BranchIds, Command, DsId, GraphError, InvalidId, Modality, PartId,
    Pose, Recording, RecordingId, RecoveryDemonstration, Sample, TaskGraph, TaskId, DEFAULT_WINDOW,
};
use seeswitch_store::{BlobStore, Direction, StoreError};

/// How far a quaternion's norm may be from 1 for the importer to normalise it.
pub const QUATERNION_TOLERANCE: f64 = 0.05;

/// The actor of every imported event.
pub use seeswitch_domain::principal::IMPORT_ACTOR as ACTOR;

/// Which pass of the import a [`ImportProgress`] reports on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImportStage {
    /// Decoding and validating files, deciding the commands on scratch graphs.
    Checking,
    /// Storing blobs and appending events.
    Writing,
}

/// Reported after each file of each stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImportProgress {
    /// The stage.
    pub stage: ImportStage,
    /// Files done in this stage.
    pub done: usize,
    /// Files this stage handles (those of groups not yet fully imported).
    pub total: usize,
}

/// What an import did, and what the folder's tasks hold afterwards.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ImportReport {
    /// Task groups (tasks) in the folder.
    pub groups: usize,
    /// Groups this run appended events to; the others were already imported.
    pub groups_written: usize,
    /// `.npz` files in the folder.
    pub files: usize,
    /// Skill parts of the folder's task graphs (split halves counted).
    pub parts: usize,
    /// Decision states of the folder's task graphs.
    pub decision_states: usize,
    /// Rollouts of the folder's task graphs.
    pub rollouts: usize,
    /// Events this run appended.
    pub events_written: u64,
    /// Distinct blobs (frames, trajectories) the appended events reference.
    pub blobs_referenced: usize,
    /// Of those, the blobs that were not in the store before.
    pub blobs_stored: usize,
}

/// Why a folder could not be imported; each names the file to fix where there is one.
#[derive(Debug, Error)]
pub enum ImportError {
    /// The folder or a file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The folder or file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No `.npz` in the folder.
    #[error("{0} holds no .npz recordings: pass the folder of the authors' recordings")]
    NoRecordings(PathBuf),
    /// A file name outside the grammar.
    #[error("{path}: {source}; rename the file")]
    Name {
        /// The file.
        path: PathBuf,
        /// What is wrong with its name.
        source: NameError,
    },
    /// The names of the folder do not make consistent task groups.
    #[error("{0}")]
    Study(#[from] StudyError),
    /// An id derived from a file name is not a valid id (too long).
    #[error("{path}: {source}; shorten the file name")]
    Id {
        /// The file.
        path: PathBuf,
        /// Which id and why.
        source: InvalidId,
    },
    /// A file that is not a valid recording.
    #[error("{path}: {source}")]
    Npz {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: NpzError,
    },
    /// An orientation too far from unit norm to be a rounded quaternion.
    #[error(
        "{path}: sample {sample}: quaternion norm {norm:.6} is more than {QUATERNION_TOLERANCE} \
         from 1; 'ori' must hold 4×N quaternions (w x y z)"
    )]
    NotUnitQuaternion {
        /// The file.
        path: PathBuf,
        /// The sample index.
        sample: usize,
        /// The norm found.
        norm: f64,
    },
    /// Samples the domain refuses.
    #[error("{path}: {source}")]
    Samples {
        /// The file.
        path: PathBuf,
        /// Why.
        source: GraphError,
    },
    /// A frame that cannot be encoded as PNG (e.g. zero width or height).
    #[error("{path}: frame {frame} ({width}×{height}) cannot be stored as PNG: {detail}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The frame index.
        frame: usize,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The encoder's message.
        detail: String,
    },
    /// A branch whose offset the parent demonstration does not reach.
    #[error(
        "{path}: branches at timestep {offset}, but its parent '{parent}' covers task time \
         {start}..{end}; the parent recording must reach past the branch offset"
    )]
    BranchOutsideParent {
        /// The branch file.
        path: PathBuf,
        /// The branch offset.
        offset: u32,
        /// The parent's file name.
        parent: String,
        /// First task time of the parent.
        start: u32,
        /// One past its last task time.
        end: u32,
    },
    /// The domain refuses a command decided for the file.
    #[error("{path}: the task graph refuses it: {source}")]
    Refused {
        /// The file.
        path: PathBuf,
        /// Why.
        source: GraphError,
    },
    /// The task's stream holds events this import did not write, or in another order.
    #[error(
        "task '{task}' already holds events not written by importing these files ({detail}); \
         import into another store, or remove the folder's files that changed"
    )]
    Conflict {
        /// The task.
        task: String,
        /// What differs.
        detail: String,
    },
    /// Appending a file's commands failed.
    #[error("{path}: {source}")]
    Task {
        /// The file.
        path: PathBuf,
        /// Why.
        source: TaskError,
    },
    /// Storing or looking up a blob failed.
    #[error("{path}: storing its blobs: {source}")]
    Blob {
        /// The file.
        path: PathBuf,
        /// Why.
        source: StoreError,
    },
    /// Reading a task's stream or graph failed.
    #[error("reading task '{task}': {source}")]
    Read {
        /// The task.
        task: String,
        /// Why.
        source: ProjectionError,
    },
}

/// What one file is in its task graph.
#[derive(Debug, Clone, Copy)]
enum Role {
    /// The initial demonstration (creates the task).
    Root,
    /// A recovery demonstration branching from group part `parent` at `offset`.
    Branch { parent: usize, offset: u32 },
    /// A rollout of group part `part`; aggregated when other parts branch from that part.
    Trial { part: usize, aggregate: bool },
}

/// One file of a group, in import order, with the ids of the commands it becomes.
struct Item<'a> {
    path: &'a Path,
    name: &'a RecordingName,
    role: Role,
    command_ids: Vec<String>,
}

/// A group and how much of it the store holds.
struct GroupPlan<'a> {
    task: TaskId,
    group: &'a TaskGroup<PathBuf>,
    items: Vec<Item<'a>>,
    /// Commands (in item order) already in the task's stream.
    applied: usize,
}

impl GroupPlan<'_> {
    fn total(&self) -> usize {
        self.items.iter().map(|i| i.command_ids.len()).sum()
    }

    fn files_to_write(&self) -> usize {
        self.pending().count()
    }

    /// The items with commands still to apply, each with how many of its commands (from its
    /// first) are already in the stream.
    fn pending(&self) -> impl Iterator<Item = (&Item<'_>, usize)> {
        let mut at = 0;
        self.items.iter().filter_map(move |item| {
            let ids = item.command_ids.len();
            let skip = self.applied.saturating_sub(at).min(ids);
            at += ids;
            (skip < ids).then_some((item, skip))
        })
    }
}

/// Imports every `.npz` recording in `dir` (see the module doc); `progress` hears of each file.
pub fn import_folder(
    dir: &Path,
    tasks: &Tasks,
    blobs: &dyn BlobStore,
    progress: &dyn Fn(ImportProgress),
) -> Result<ImportReport, ImportError> {
    let paths = npz_files(dir)?;
    if paths.is_empty() {
        return Err(ImportError::NoRecordings(dir.to_path_buf()));
    }
    let groups = group_recordings(named(&paths)?)?;
    let mut plans = Vec::with_capacity(groups.len());
    for g in &groups {
        plans.push(plan_group(g, tasks)?);
    }
    let mut stage = Stage {
        progress,
        done: 0,
        total: plans.iter().map(GroupPlan::files_to_write).sum(),
    };
    // Pass 1: everything that can be refused is refused before anything is written.
    for plan in plans.iter().filter(|p| p.applied < p.total()) {
        check_group(plan, tasks, &mut stage)?;
    }
    // Pass 2: store the blobs of each file, then append its commands.
    let mut report = ImportReport {
        groups: groups.len(),
        files: paths.len(),
        ..ImportReport::default()
    };
    let mut referenced = HashSet::new();
    stage.done = 0;
    for plan in &plans {
        if plan.applied < plan.total() {
            report.groups_written += 1;
            write_group(plan, tasks, blobs, &mut stage, &mut report, &mut referenced)?;
        }
        count_graph(plan, tasks, &mut report)?;
    }
    report.blobs_referenced = referenced.len();
    Ok(report)
}

/// The recordings' names, parsed from their file names.
fn named(paths: &[PathBuf]) -> Result<Vec<(RecordingName, PathBuf)>, ImportError> {
    let mut named = Vec::with_capacity(paths.len());
    for path in paths {
        let file_name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default();
        let name = RecordingName::parse(file_name).map_err(|source| ImportError::Name {
            path: path.clone(),
            source,
        })?;
        named.push((name, path.clone()));
    }
    Ok(named)
}

/// Files done in the pass under way, reported as each one ends.
struct Stage<'a> {
    progress: &'a dyn Fn(ImportProgress),
    done: usize,
    total: usize,
}

impl Stage<'_> {
    /// One more file done in `stage`.
    fn file_done(&mut self, stage: ImportStage) {
        self.done += 1;
        (self.progress)(ImportProgress {
            stage,
            done: self.done,
            total: self.total,
        });
    }
}

/// Decides every pending command of `plan` on a scratch graph, storing nothing: a file the
/// domain refuses stops the import before anything is written.
fn check_group(
    plan: &GroupPlan<'_>,
    tasks: &Tasks,
    stage: &mut Stage<'_>,
) -> Result<(), ImportError> {
    let mut graph = start_graph(plan, tasks)?;
    for (item, skip) in plan.pending() {
        let rec = decode(item.path)?;
        let refused = |source| ImportError::Refused {
            path: item.path.to_path_buf(),
            source,
        };
        // The domain decides on ids and lengths; digests are known only once stored.
        let placeholder = Digest::of(&[]);
        samples(item, &rec, &vec![placeholder; rec.len()])?;
        let recording = recording(item, rec.len(), placeholder)?;
        for (_, command) in commands(plan, item, &graph, recording)?
            .into_iter()
            .skip(skip)
        {
            for e in &graph.handle(command).map_err(refused)? {
                graph.apply(e).map_err(refused)?;
            }
        }
        stage.file_done(ImportStage::Checking);
    }
    Ok(())
}

/// Stores the blobs of each pending file of `plan`, then appends its commands.
fn write_group(
    plan: &GroupPlan<'_>,
    tasks: &Tasks,
    blobs: &dyn BlobStore,
    stage: &mut Stage<'_>,
    report: &mut ImportReport,
    referenced: &mut HashSet<Digest>,
) -> Result<(), ImportError> {
    let mut graph = Arc::new(start_graph(plan, tasks)?);
    for (item, skip) in plan.pending() {
        let rec = decode(item.path)?;
        let (recording, refs) = store_blobs(item, &rec, blobs, report)?;
        referenced.extend(refs.iter().copied());
        let cmds = commands(plan, item, &graph, recording)?;
        for (id, command) in cmds.into_iter().skip(skip) {
            let meta = CommandMeta {
                blob_refs: if carries_recording(&command) {
                    refs.clone()
                } else {
                    Vec::new()
                },
                command_id: id,
                actor: ACTOR.to_string(),
                correlation_id: format!("import:{}", plan.task),
                expected_version: Some(graph.version()),
            };
            let out = tasks
                .execute(&plan.task, command, &meta)
                .map_err(|source| ImportError::Task {
                    path: item.path.to_path_buf(),
                    source,
                })?;
            report.events_written += out.events.len() as u64;
            graph = out.graph;
        }
        stage.file_done(ImportStage::Writing);
    }
    Ok(())
}

/// Adds `plan`'s task, as it is now, to the report's counts.
fn count_graph(
    plan: &GroupPlan<'_>,
    tasks: &Tasks,
    report: &mut ImportReport,
) -> Result<(), ImportError> {
    let g = tasks
        .projection()
        .graph(plan.task.as_str(), AsOf::Latest)
        .map_err(|source| ImportError::Read {
            task: plan.task.to_string(),
            source,
        })?;
    report.parts += g.parts().len();
    report.decision_states += g.decision_states().len();
    report.rollouts += g.rollouts().len();
    Ok(())
}

/// The `.npz` files directly in `dir`, by name (other files and folders are not recordings).
fn npz_files(dir: &Path) -> Result<Vec<PathBuf>, ImportError> {
    let io = |source| ImportError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "npz") && path.is_file() {
            paths.push(path);
        }
    }
    paths.sort();
    Ok(paths)
}

/// The file name without `.npz`: the base of every id derived from the file.
fn stem(name: &RecordingName) -> String {
    let s = name.to_string();
    s.strip_suffix(".npz").unwrap_or(&s).to_string()
}

fn plan_group<'a>(
    group: &'a TaskGroup<PathBuf>,
    tasks: &Tasks,
) -> Result<GroupPlan<'a>, ImportError> {
    let root = &group.parts[0];
    let task = TaskId::new(group.key()).map_err(|source| ImportError::Id {
        path: root.demo.clone(),
        source,
    })?;
    let mut items = Vec::new();
    for (i, part) in group.parts.iter().enumerate() {
        let s = stem(&part.name);
        let (role, command_ids) = match part.parent {
            None => (
                Role::Root,
                vec![
                    format!("import:{}:create", group.key()),
                    format!("import:{s}:demo"),
                ],
            ),
            Some(parent) => (
                Role::Branch {
                    parent,
                    offset: part.offset,
                },
                vec![format!("import:{s}:raise"), format!("import:{s}:confirm")],
            ),
        };
        items.push(Item {
            path: &part.demo,
            name: &part.name,
            role,
            command_ids,
        });
        let aggregate = group.parts.iter().any(|p| p.parent == Some(i));
        for trial in &part.trials {
            let s = stem(&trial.name);
            let mut command_ids = vec![format!("import:{s}:rollout")];
            if aggregate {
                command_ids.push(format!("import:{s}:raise"));
                command_ids.push(format!("import:{s}:dismiss"));
            }
            items.push(Item {
                path: &trial.item,
                name: &trial.name,
                role: Role::Trial { part: i, aggregate },
                command_ids,
            });
        }
    }
    let mut plan = GroupPlan {
        task,
        group,
        items,
        applied: 0,
    };
    plan.applied = applied_commands(&plan, tasks)?;
    Ok(plan)
}

/// How many of the plan's commands (a prefix) the task's stream already holds.
fn applied_commands(plan: &GroupPlan<'_>, tasks: &Tasks) -> Result<usize, ImportError> {
    let task = plan.task.as_str();
    let read = |source: StoreError| ImportError::Read {
        task: task.to_string(),
        source: source.into(),
    };
    let store = tasks.store();
    if store.stream_version(task).map_err(read)?.is_none() {
        return Ok(0);
    }
    let events = store
        .read_stream(task, 0, Direction::Forward, usize::MAX)
        .map_err(read)?;
    // Event ids are `<command id>/<n>`.
    let present: HashSet<&str> = events
        .iter()
        .filter_map(|e| e.event.id.rsplit_once('/').map(|(c, _)| c))
        .collect();
    let ids: Vec<&String> = plan.items.iter().flat_map(|i| &i.command_ids).collect();
    let applied = ids
        .iter()
        .take_while(|id| present.contains(id.as_str()))
        .count();
    if applied == 0 {
        return Err(ImportError::Conflict {
            task: task.to_string(),
            detail: "the task exists but was not created by this import".into(),
        });
    }
    if let Some(later) = ids[applied..]
        .iter()
        .find(|id| present.contains(id.as_str()))
    {
        return Err(ImportError::Conflict {
            task: task.to_string(),
            detail: format!(
                "command '{later}' is stored but the earlier '{}' is not",
                ids[applied]
            ),
        });
    }
    Ok(applied)
}

/// The graph the plan's remaining commands are decided on.
fn start_graph(plan: &GroupPlan<'_>, tasks: &Tasks) -> Result<TaskGraph, ImportError> {
    if plan.applied == 0 {
        return Ok(TaskGraph::new(plan.task.clone()));
    }
    tasks
        .projection()
        .graph(plan.task.as_str(), AsOf::Latest)
        .map(|g| (*g).clone())
        .map_err(|source| ImportError::Read {
            task: plan.task.to_string(),
            source,
        })
}

fn decode(path: &Path) -> Result<npz::Recording, ImportError> {
    let bytes = std::fs::read(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_npz(&bytes).map_err(|source| ImportError::Npz {
        path: path.to_path_buf(),
        source,
    })
}

/// The validated samples of `rec`, with `frames` as their frame digests.
fn samples(
    item: &Item<'_>,
    rec: &npz::Recording,
    frames: &[Digest],
) -> Result<Vec<Sample>, ImportError> {
    let path = || item.path.to_path_buf();
    let mut samples = Vec::with_capacity(rec.len());
    for (i, ((position, ori), (gripper, frame))) in rec
        .traj
        .iter()
        .zip(&rec.ori)
        .zip(rec.grip.iter().zip(frames))
        .enumerate()
    {
        let norm = ori.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
            return Err(ImportError::NotUnitQuaternion {
                path: path(),
                sample: i,
                norm,
            });
        }
        samples.push(Sample {
            // The decoder caps a recording far below 2^32 samples.
            t: i as u32,
            pose: Pose {
                position: *position,
                orientation: ori.map(|x| x / norm),
            },
            gripper: *gripper,
            frame: *frame,
        });
    }
    validate_samples(&samples).map_err(|source| ImportError::Samples {
        path: path(),
        source,
    })?;
    Ok(samples)
}

/// How `item` was taught.
fn modality(item: &Item<'_>) -> Modality {
    match item.role {
        // Rollouts are the robot's autonomous executions, whoever taught the skill.
        Role::Trial { .. } => Modality::Scripted,
        Role::Root | Role::Branch { .. } => match item.name.modality {
            name::Modality::Kin => Modality::Kinesthetic,
            name::Modality::Joy => Modality::Joystick,
            name::Modality::Gst => Modality::Gesture,
        },
    }
}

/// The domain's recording of `item`: `len` samples in the blob `trajectory`.
fn recording(item: &Item<'_>, len: usize, trajectory: Digest) -> Result<Recording, ImportError> {
    Ok(Recording {
        id: recording_id(item)?,
        trajectory,
        len: len as u32,
        modality: modality(item),
    })
}

/// The id of `item`'s recording: its file's stem.
fn recording_id(item: &Item<'_>) -> Result<RecordingId, ImportError> {
    RecordingId::new(stem(item.name)).map_err(|source| ImportError::Id {
        path: item.path.to_path_buf(),
        source,
    })
}

/// Stores `rec`'s frames (PNG, one at a time) and trajectory; returns its recording and the
/// blobs it references.
fn store_blobs(
    item: &Item<'_>,
    rec: &npz::Recording,
    blobs: &dyn BlobStore,
    report: &mut ImportReport,
) -> Result<(Recording, Vec<Digest>), ImportError> {
    let blob_err = |source| ImportError::Blob {
        path: item.path.to_path_buf(),
        source,
    };
    let mut frames = Vec::with_capacity(rec.len());
    for (i, f) in rec.frames.iter().enumerate() {
        let (digest, new) = store_frame(blobs, &png(item.path, i, f)?).map_err(blob_err)?;
        report.blobs_stored += usize::from(new);
        frames.push(digest);
    }
    let samples = samples(item, rec, &frames)?;
    let id = recording_id(item)?;
    let stored = store_recording(blobs, id, modality(item), &samples, []).map_err(blob_err)?;
    report.blobs_stored += usize::from(stored.trajectory_new);
    Ok((stored.recording, stored.blob_refs))
}

fn png(path: &Path, index: usize, f: &GrayFrame) -> Result<Vec<u8>, ImportError> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(&f.pixels, f.width, f.height, ExtendedColorType::L8)
        .map_err(|e| ImportError::Png {
            path: path.to_path_buf(),
            frame: index,
            width: f.width,
            height: f.height,
            detail: e.to_string(),
        })?;
    Ok(out)
}

/// Whether `command` carries a recording (and so references its blobs).
fn carries_recording(command: &Command) -> bool {
    matches!(
        command,
        Command::RecordDemonstration { .. }
            | Command::RecordRollout { .. }
            | Command::ConfirmAnomaly {
                recovery: Some(_),
                ..
            }
    )
}

/// The commands `item` becomes on `graph` (the graph before the item's first command, or
/// after some of them when resuming), with their ids.
fn commands(
    plan: &GroupPlan<'_>,
    item: &Item<'_>,
    graph: &TaskGraph,
    recording: Recording,
) -> Result<Vec<(String, Command)>, ImportError> {
    let id_err = |source| ImportError::Id {
        path: item.path.to_path_buf(),
        source,
    };
    let s = stem(item.name);
    let commands = match item.role {
        Role::Root => {
            let g = plan.group;
            vec![
                Command::CreateTask {
                    name: format!("{} ({}, {})", g.task, g.user, g.modality),
                    context_window: DEFAULT_WINDOW,
                },
                Command::RecordDemonstration {
                    recording,
                    part: PartId::new(s).map_err(id_err)?,
                    recovery: None,
                },
            ]
        }
        Role::Branch { parent, offset } => {
            branch_commands(plan, item, graph, recording, (parent, offset))?
        }
        Role::Trial { part, aggregate } => {
            let part = PartId::new(stem(&plan.group.parts[part].name)).map_err(id_err)?;
            trial_commands(graph, recording, part, aggregate, &s).map_err(id_err)?
        }
    };
    Ok(item.command_ids.iter().cloned().zip(commands).collect())
}

/// A branch file: its anomaly raised where the parent's part covers `offset`, and confirmed
/// with the file as the recovery.
fn branch_commands(
    plan: &GroupPlan<'_>,
    item: &Item<'_>,
    graph: &TaskGraph,
    recording: Recording,
    (parent, offset): (usize, u32),
) -> Result<Vec<Command>, ImportError> {
    let id_err = |source| ImportError::Id {
        path: item.path.to_path_buf(),
        source,
    };
    let s = stem(item.name);
    let anomaly = AnomalyId::new(format!("branch:{s}")).map_err(id_err)?;
    // When resuming after the raise, the anomaly names the part it was raised on.
    let on = match graph.anomaly(&anomaly) {
        Some(a) => a.part.clone(),
        None => covering_part(plan, item, parent, offset, graph)?,
    };
    let split = &graph
        .part(&on)
        .map(|p| p.recording.to_string())
        .unwrap_or_default();
    let raise = Command::RaiseAnomaly {
        anomaly: anomaly.clone(),
        part: on,
        t: offset,
        // The authors' files carry no anomaly score.
        score: 1.0,
        rollout: None,
    };
    let confirm = Command::ConfirmAnomaly {
        anomaly,
        recovery: Some(RecoveryDemonstration {
            recording,
            part: PartId::new(s).map_err(id_err)?,
            // Used only when the domain splits: the view of `split` from `offset`.
            ids: BranchIds {
                ds: DsId::new(format!("ds:{split}@{offset}")).map_err(id_err)?,
                tail: PartId::new(format!("{split}@{offset}")).map_err(id_err)?,
            },
        }),
    };
    Ok(vec![raise, confirm])
}

/// A trial file: its rollout of `part`, and, when it is aggregated, a Refine of it (an
/// anomaly raised on the rollout and dismissed).
fn trial_commands(
    graph: &TaskGraph,
    recording: Recording,
    part: PartId,
    aggregate: bool,
    stem: &str,
) -> Result<Vec<Command>, InvalidId> {
    let rollout = recording.id.clone();
    let mut cmds = vec![Command::RecordRollout {
        recording,
        part: part.clone(),
    }];
    if aggregate {
        let anomaly = AnomalyId::new(format!("refine:{stem}"))?;
        // Before any branch from this part: it is whole, and starts at its offset.
        let t = graph.part(&part).map_or(0, |p| p.offset);
        cmds.push(Command::RaiseAnomaly {
            anomaly: anomaly.clone(),
            part,
            t,
            score: 0.0,
            rollout: Some(rollout),
        });
        cmds.push(Command::DismissAnomaly {
            anomaly,
            rollout: None,
        });
    }
    Ok(cmds)
}

/// The view (part) of group part `parent`'s demonstration that covers task time `offset`.
fn covering_part(
    plan: &GroupPlan<'_>,
    item: &Item<'_>,
    parent: usize,
    offset: u32,
    graph: &TaskGraph,
) -> Result<PartId, ImportError> {
    let parent_name = &plan.group.parts[parent].name;
    let rec = stem(parent_name);
    let views: Vec<_> = graph
        .parts()
        .values()
        .filter(|p| p.recording.as_str() == rec)
        .collect();
    if let Some(p) = views.iter().find(|p| p.task_span().contains(&offset)) {
        return Ok(p.id.clone());
    }
    let start = views.iter().map(|p| p.offset).min().unwrap_or(0);
    let end = views.iter().map(|p| p.task_span().end).max().unwrap_or(0);
    Err(ImportError::BranchOutsideParent {
        path: item.path.to_path_buf(),
        offset,
        parent: parent_name.to_string(),
        start,
        end,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::npz::{encode_npz, Compression};
    use crate::projection::Projection;
    use seeswitch_store::{EventStore, MemoryStore};

    fn rec(n: usize, scale: f64) -> npz::Recording {
        npz::Recording {
            traj: (0..n).map(|i| [0.01 * i as f64, 0.0, 0.0]).collect(),
            ori: vec![[scale, 0.0, 0.0, 0.0]; n],
            grip: vec![0.0; n],
            frames: vec![
                GrayFrame {
                    width: 2,
                    height: 2,
                    pixels: vec![1, 2, 3, 4],
                };
                n
            ],
        }
    }

    fn write(dir: &Path, name: &str, r: &npz::Recording) {
        std::fs::write(dir.join(name), encode_npz(r, Compression::Stored).unwrap()).unwrap();
    }

    fn setup() -> (Arc<MemoryStore>, Tasks) {
        let store = Arc::new(MemoryStore::default());
        let events: Arc<dyn EventStore> = store.clone();
        let tasks = Tasks::new(events.clone(), Arc::new(Projection::new(events, 4)));
        (store, tasks)
    }

    #[test]
    fn near_unit_quaternions_are_normalised_others_refused() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "a_kin_wrap.npz",
            &rec(30, 1.0 + QUATERNION_TOLERANCE / 2.0),
        );
        let (store, tasks) = setup();
        let r = import_folder(dir.path(), &tasks, &*store, &|_| {}).unwrap();
        assert_eq!((r.groups_written, r.parts), (1, 1));
        let g = tasks
            .projection()
            .graph("a_kin_wrap", AsOf::Latest)
            .unwrap();
        let traj = &g.recordings().values().next().unwrap().trajectory;
        let samples =
            crate::codec::decode_trajectory(&store.get_blob(traj).unwrap().unwrap()).unwrap();
        assert!(samples
            .iter()
            .all(|s| s.pose.orientation == [1.0, 0.0, 0.0, 0.0]));

        write(dir.path(), "b_kin_wrap.npz", &rec(5, 0.5));
        let err = import_folder(dir.path(), &tasks, &*store, &|_| {}).unwrap_err();
        assert!(
            matches!(err, ImportError::NotUnitQuaternion { sample: 0, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("b_kin_wrap.npz"), "{err}");
    }

    #[test]
    fn an_interrupted_import_resumes_and_a_branch_past_its_parent_is_named() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "a_kin_wrap.npz", &rec(30, 1.0));
        write(dir.path(), "a_kin_wrap_trial_0.npz", &rec(4, 1.0));
        write(
            dir.path(),
            "a_kin_wrap_branch_from_0_at_12.npz",
            &rec(5, 1.0),
        );
        write(
            dir.path(),
            "a_kin_wrap_branch_from_0_at_15.npz",
            &rec(5, 1.0),
        );
        let (store, tasks) = setup();
        let full = import_folder(dir.path(), &tasks, &*store, &|_| {}).unwrap();
        assert_eq!(full.decision_states, 1, "12 and 15 share one DS");
        let log = store.read_all(0, usize::MAX).unwrap();

        // The same import cut short after 4 events (4 commands: a command lands whole) resumes.
        let (partial, tasks2) = setup();
        let mut events = log[..4].iter().map(|e| e.event.clone()).collect::<Vec<_>>();
        for b in log.iter().flat_map(|e| &e.event.blob_refs) {
            partial
                .put_blob(&store.get_blob(b).unwrap().unwrap())
                .unwrap();
        }
        let first = events.remove(0);
        let task = "a_kin_wrap";
        partial
            .append(
                task,
                seeswitch_store::ExpectedVersion::NoStream,
                vec![first],
            )
            .unwrap();
        partial
            .append(task, seeswitch_store::ExpectedVersion::Any, events)
            .unwrap();
        let resumed = import_folder(dir.path(), &tasks2, &*partial, &|_| {}).unwrap();
        assert_eq!(resumed.events_written as usize, log.len() - 4);
        let ids = |s: &dyn EventStore| {
            s.read_all(0, usize::MAX)
                .unwrap()
                .into_iter()
                .map(|e| (e.event.id, e.event.payload))
                .collect::<Vec<_>>()
        };
        assert_eq!(ids(&*partial), ids(&*store));

        write(dir.path(), "b_joy_probe.npz", &rec(10, 1.0));
        write(
            dir.path(),
            "b_joy_probe_branch_from_0_at_10.npz",
            &rec(3, 1.0),
        );
        let err = import_folder(dir.path(), &tasks, &*store, &|_| {}).unwrap_err();
        assert!(
            matches!(
                &err,
                ImportError::BranchOutsideParent {
                    offset: 10,
                    end: 10,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(store.stream_version("b_joy_probe").unwrap(), None);
    }
}
