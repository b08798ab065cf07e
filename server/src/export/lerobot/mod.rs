//! A task's recordings as a LeRobot v3.0 dataset — the format robot-learning users train
//! policies from (Hugging Face `lerobot`): every recording of the task's log (its initial
//! demonstration, each recovery, each execution rollout) as one episode, in log order, with
//! its frames stored inside the Parquet data files as image-typed columns, so no video
//! encoder is needed.
//!
//! Each sample is a frame at the recordings' 20 Hz ([`FPS`]): `observation.state` is the end
//! effector's position (m), orientation quaternion `w x y z` (as stored) and gripper,
//! float32; `action` is the next sample's state (the pose and gripper commanded next), the
//! episode's last sample repeating its own; `observation.images.eye_in_hand` the PNG or JPEG
//! as stored. `meta/episodes` keeps our provenance beside LeRobot's columns (`seeswitch/…`:
//! recording, part, kind, modality, actor, time).
//!
//! Frames are read from the blob store as their rows are written, an episode after another,
//! and written in bounded row groups: memory holds one row group of frames, plus the states
//! (a few floats per frame) the statistics need.

mod data;
mod episodes;
mod meta;
mod stats;

use std::fs::File;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use seeswitch_migrations::Schema;

use super::plan::SAMPLE_PERIOD_NS;
use crate::codec::CodecError;
use crate::recording_blobs::{read_samples, ReadError};
use data::{DataFiles, Row};
use meta::{Info, NamedStats, Written};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Sample, TaskId};
use seeswitch_store::{BlobStore, EventStore, StoreError};
use seeswitch_switcher::frame::{check_header, decode_limits, FrameFormat, FrameInfo};
use stats::{image_sample, vector_stats, ChannelHistogram};

pub use episodes::{Episode, Kind};
pub use stats::FeatureStats;

/// Frames per second: the recordings' sample rate (one sample per [`SAMPLE_PERIOD_NS`]).
pub const FPS: u32 = (1_000_000_000 / SAMPLE_PERIOD_NS) as u32;

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LerobotExported {
    /// Episodes: one per recording.
    pub episodes: u64,
    /// Frames (rows) over all episodes.
    pub frames: u64,
    /// Data files.
    pub files: u64,
}

/// Why a task could not be exported as a LeRobot dataset.
#[derive(Debug, thiserror::Error)]
pub enum LerobotError {
    /// No such task in the store.
    #[error("no task '{0}' in this store: `seeswitch history --summary` lists the tasks")]
    NoTask(String),
    /// The task records no demonstration or rollout.
    #[error("task '{0}' has no recordings yet: teach its demonstration first")]
    NoRecordings(String),
    /// The output directory holds something else.
    #[error(
        "{0} is not empty and is no LeRobot export of this task: give a new or empty directory"
    )]
    OutNotEmpty(PathBuf),
    /// The output directory holds another task's export.
    #[error("{out} holds the LeRobot export of task '{task}': give another directory (an export replaces only one of its own task)")]
    OtherTask {
        /// The directory.
        out: PathBuf,
        /// The task exported there.
        task: String,
    },
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stored event does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// A recording's trajectory could not be read.
    #[error(transparent)]
    Trajectory(#[from] ReadError),
    /// A frame a sample names is missing.
    #[error("frame {0} is missing from the store: run `seeswitch store verify`")]
    MissingBlob(Digest),
    /// A frame does not read as the image it was stored as.
    #[error("frame {sample} of recording '{recording}' does not decode: {reason}")]
    Frame {
        /// The recording.
        recording: String,
        /// The sample's index in it.
        sample: usize,
        /// What failed.
        reason: String,
    },
    /// The task's frames differ in size: a LeRobot image feature has one shape.
    #[error("frame {sample} of recording '{recording}' is {found:?} (width, height), the task's first frame {expected:?}: a dataset's frames must have one size")]
    FrameShape {
        /// The recording.
        recording: String,
        /// The sample's index in it.
        sample: usize,
        /// The first frame's width and height.
        expected: (u32, u32),
        /// This frame's.
        found: (u32, u32),
    },
    /// Writing Parquet failed.
    #[error("writing Parquet: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    /// Building a table failed.
    #[error("building a table: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
}

/// Writes every recording of task `task` of `store` as a LeRobot v3.0 dataset in directory
/// `out`, which must be new, empty, or an earlier export of the same task (replaced whole;
/// the dataset is written beside it first, so a failed export leaves `out` as it was).
pub fn task_to_lerobot(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    task: &str,
    out: &Path,
) -> Result<LerobotExported, LerobotError> {
    let id = TaskId::new(task.to_string()).map_err(|_| LerobotError::NoTask(task.to_string()))?;
    let Some(last) = store.stream_version(task)? else {
        return Err(LerobotError::NoTask(task.to_string()));
    };
    let (name, episodes) = episodes::task_episodes(store, &Schema::seeswitch(), &id)?;
    if episodes.is_empty() {
        return Err(LerobotError::NoRecordings(task.to_string()));
    }
    let staging = staging_dir(out, task)?;
    let text = if name.is_empty() { task } else { &name };
    let written = write_dataset(blobs, &staging, text, &episodes).and_then(|exported| {
        write_json(
            &staging.join("meta/seeswitch.json"),
            &meta::provenance_json(task, last + 1),
        )?;
        Ok(exported)
    });
    match written {
        Ok(exported) => {
            swap_into(&staging, out)?;
            Ok(exported)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

/// The whole dataset under `root`: data files, then `meta/`.
fn write_dataset(
    blobs: &dyn BlobStore,
    root: &Path,
    task: &str,
    episodes: &[Episode],
) -> Result<LerobotExported, LerobotError> {
    let mut writer = EpisodeWriter {
        blobs,
        data: DataFiles::new(root),
        all: Columns::new(),
        images: ChannelHistogram::default(),
        shape: None,
        frames: 0,
    };
    let mut written = Vec::with_capacity(episodes.len());
    for (index, episode) in episodes.iter().enumerate() {
        written.push(writer.episode(index as u64, episode)?);
    }
    let EpisodeWriter {
        data,
        all,
        images,
        shape,
        frames,
        ..
    } = writer;
    let files = data.finish()?;
    let (width, height) = shape.unwrap_or_default();
    let info = Info {
        fps: FPS,
        episodes: written.len() as u64,
        frames,
        height,
        width,
    };
    write_json(&root.join("meta/info.json"), &meta::info_json(&info))?;
    write_json(
        &root.join("meta/stats.json"),
        &meta::stats_json(&all.stats(&images)),
    )?;
    meta::write_tasks(root, task)?;
    meta::write_episodes(root, task, &written)?;
    Ok(LerobotExported {
        episodes: info.episodes,
        frames,
        files,
    })
}

/// Writes episodes one after another, and gathers the dataset's statistics.
struct EpisodeWriter<'a> {
    blobs: &'a dyn BlobStore,
    data: DataFiles,
    /// Every row's numeric values so far.
    all: Columns,
    /// Every sampled frame's pixels so far.
    images: ChannelHistogram,
    /// The first frame's width and height.
    shape: Option<(u32, u32)>,
    /// Rows written so far.
    frames: u64,
}

impl EpisodeWriter<'_> {
    /// Writes `episode` as episode `index`: its rows, each frame read as it is written.
    fn episode(&mut self, index: u64, episode: &Episode) -> Result<Written, LerobotError> {
        let samples = read_samples(self.blobs, &episode.recording.trajectory)?;
        let file = self.data.start_episode()?;
        let from = self.frames;
        let mut sampled = image_sample(samples.len()).into_iter().peekable();
        let mut columns = Columns::new();
        let mut images = ChannelHistogram::default();
        for (i, sample) in samples.iter().enumerate() {
            let frame = self
                .blobs
                .get_blob(&sample.frame)?
                .ok_or(LerobotError::MissingBlob(sample.frame))?;
            let info = self.check(&frame, episode, i)?;
            if sampled.next_if_eq(&i).is_some() {
                images
                    .add(&pixels(&frame, info).map_err(|reason| frame_error(episode, i, reason))?);
            }
            let next = samples.get(i + 1).unwrap_or(sample);
            let row = Row {
                state: state_of(sample),
                action: state_of(next),
                frame: &frame,
                path: frame_name(sample, info.format),
                timestamp: i as f32 / FPS as f32,
                frame_index: i as i64,
                episode_index: index as i64,
                index: (from + i as u64) as i64,
            };
            columns.push(&row);
            self.data.push(&row)?;
        }
        self.data.end_episode()?;
        self.frames += samples.len() as u64;
        self.all.extend(&columns);
        self.images.merge(&images);
        Ok(Written {
            episode: episode.clone(),
            index,
            file,
            from,
            to: self.frames,
            stats: columns.stats(&images),
        })
    }

    /// The frame's header, which must give the task's one size.
    fn check(
        &mut self,
        frame: &[u8],
        episode: &Episode,
        sample: usize,
    ) -> Result<FrameInfo, LerobotError> {
        let info = check_header(frame).map_err(|e| frame_error(episode, sample, e.to_string()))?;
        let found = (info.width, info.height);
        let expected = *self.shape.get_or_insert(found);
        if found != expected {
            return Err(LerobotError::FrameShape {
                recording: episode.recording.id.as_str().to_string(),
                sample,
                expected,
                found,
            });
        }
        Ok(info)
    }
}

fn frame_error(episode: &Episode, sample: usize, reason: String) -> LerobotError {
    LerobotError::Frame {
        recording: episode.recording.id.as_str().to_string(),
        sample,
        reason,
    }
}

/// A sample's state: position, orientation `w x y z`, gripper.
fn state_of(sample: &Sample) -> [f32; 8] {
    let [x, y, z] = sample.pose.position;
    let [w, qx, qy, qz] = sample.pose.orientation;
    [x, y, z, w, qx, qy, qz, sample.gripper].map(|v| v as f32)
}

/// The name an image struct gives its frame: its digest, with its format's extension.
fn frame_name(sample: &Sample, format: FrameFormat) -> String {
    let extension = match format {
        FrameFormat::Png => "png",
        FrameFormat::Jpeg => "jpg",
    };
    format!("{}.{extension}", sample.frame)
}

/// The frame's pixels, decoded under the limits its header allows.
fn pixels(frame: &[u8], info: FrameInfo) -> Result<image::RgbImage, String> {
    let mut reader = image::ImageReader::new(Cursor::new(frame))
        .with_guessed_format()
        .map_err(|e| e.to_string())?;
    reader.limits(decode_limits(info.width, info.height));
    Ok(reader.decode().map_err(|e| e.to_string())?.to_rgb8())
}

/// The numeric values of rows, by column: what their statistics are computed from.
struct Columns {
    state: Vec<Vec<f64>>,
    action: Vec<Vec<f64>>,
    /// `timestamp`, `frame_index`, `episode_index`, `index`, `task_index`.
    scalars: Vec<Vec<f64>>,
}

impl Columns {
    fn new() -> Columns {
        Columns {
            state: vec![Vec::new(); 8],
            action: vec![Vec::new(); 8],
            scalars: vec![Vec::new(); data::SCALARS.len()],
        }
    }

    fn push(&mut self, row: &Row<'_>) {
        for (d, (state, action)) in row.state.iter().zip(&row.action).enumerate() {
            self.state[d].push(f64::from(*state));
            self.action[d].push(f64::from(*action));
        }
        let scalars = [
            f64::from(row.timestamp),
            row.frame_index as f64,
            row.episode_index as f64,
            row.index as f64,
            0.0,
        ];
        for (column, value) in self.scalars.iter_mut().zip(scalars) {
            column.push(value);
        }
    }

    fn extend(&mut self, other: &Columns) {
        let pairs = self
            .state
            .iter_mut()
            .chain(&mut self.action)
            .chain(&mut self.scalars)
            .zip(
                other
                    .state
                    .iter()
                    .chain(&other.action)
                    .chain(&other.scalars),
            );
        for (mine, theirs) in pairs {
            mine.extend_from_slice(theirs);
        }
    }

    /// Every feature's statistics, in the features' order, the image's from `images`.
    fn stats(&self, images: &ChannelHistogram) -> Vec<NamedStats> {
        let named = |feature, image, stats| NamedStats {
            feature,
            image,
            stats,
        };
        let mut all = vec![
            named("observation.state", false, vector_stats(&self.state)),
            named("action", false, vector_stats(&self.action)),
            named(data::CAMERA, true, images.stats()),
        ];
        for ((name, _), column) in data::SCALARS.iter().zip(&self.scalars) {
            all.push(named(
                name,
                false,
                vector_stats(std::slice::from_ref(column)),
            ));
        }
        all
    }
}

/// Creates file `path` and its directories.
fn create_file(path: &Path) -> Result<File, LerobotError> {
    let io = |source| LerobotError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    File::create(path).map_err(io)
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), LerobotError> {
    let mut text = serde_json::to_string_pretty(value).expect("JSON values serialise");
    text.push('\n');
    let mut file = create_file(path)?;
    std::io::Write::write_all(&mut file, text.as_bytes()).map_err(|source| LerobotError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// A path beside `out`, named after it: `.<name>.lerobot-<what>`.
fn beside(out: &Path, what: &str) -> PathBuf {
    let name = out
        .file_name()
        .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned());
    out.with_file_name(format!(".{name}.lerobot-{what}"))
}

/// Checks that `out` may take an export of `task`, and makes the empty directory the
/// dataset is written to first.
fn staging_dir(out: &Path, task: &str) -> Result<PathBuf, LerobotError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| LerobotError::Io { path, source }
    };
    if out.exists() {
        let mut entries =
            std::fs::read_dir(out).map_err(|_| LerobotError::OutNotEmpty(out.into()))?;
        if entries.next().is_some() {
            let earlier = std::fs::read(out.join("meta/seeswitch.json")).ok();
            let earlier: Option<serde_json::Value> =
                earlier.and_then(|b| serde_json::from_slice(&b).ok());
            match earlier.as_ref().and_then(|e| e["task"].as_str()) {
                Some(t) if t == task => {}
                Some(t) => {
                    return Err(LerobotError::OtherTask {
                        out: out.into(),
                        task: t.into(),
                    })
                }
                None => return Err(LerobotError::OutNotEmpty(out.into())),
            }
        }
    }
    let staging = beside(out, "partial");
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
    }
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    Ok(staging)
}

/// Puts the dataset written at `staging` in `out`'s place.
fn swap_into(staging: &Path, out: &Path) -> Result<(), LerobotError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| LerobotError::Io { path, source }
    };
    if out.exists() {
        let old = beside(out, "old");
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io(&old))?;
        }
        std::fs::rename(out, &old).map_err(io(out))?;
        std::fs::rename(staging, out).map_err(io(out))?;
        std::fs::remove_dir_all(&old).map_err(io(&old))
    } else {
        std::fs::rename(staging, out).map_err(io(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_domain::graph::Pose;

    #[test]
    fn the_state_is_position_quaternion_w_first_and_gripper() {
        let sample = Sample {
            t: 0,
            pose: Pose {
                position: [0.4, -0.1, 0.3],
                orientation: [0.0, 1.0, 0.0, 0.0],
            },
            gripper: 0.5,
            frame: Digest::of(b"frame"),
        };
        assert_eq!(state_of(&sample), [0.4, -0.1, 0.3, 0.0, 1.0, 0.0, 0.0, 0.5]);
        assert_eq!(data::STATE_NAMES[3], "qw");
        assert_eq!(FPS, 20);
        let name = frame_name(&sample, FrameFormat::Jpeg);
        assert_eq!(name, format!("{}.jpg", Digest::of(b"frame")));
    }

    #[test]
    fn an_out_dir_must_be_new_empty_or_an_export_of_the_same_task() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("dataset");
        assert!(staging_dir(&out, "peg").is_ok(), "a new directory");
        std::fs::create_dir_all(&out).unwrap();
        assert!(staging_dir(&out, "peg").is_ok(), "an empty one");
        std::fs::write(out.join("mine.txt"), "x").unwrap();
        let refused = staging_dir(&out, "peg").unwrap_err();
        assert!(matches!(refused, LerobotError::OutNotEmpty(_)), "{refused}");
        std::fs::remove_file(out.join("mine.txt")).unwrap();
        let earlier = meta::provenance_json("peg", 7);
        write_json(&out.join("meta/seeswitch.json"), &earlier).unwrap();
        let staging = staging_dir(&out, "peg").unwrap();
        let refused = staging_dir(&out, "probe").unwrap_err();
        assert!(
            matches!(&refused, LerobotError::OtherTask { task, .. } if task == "peg"),
            "{refused}"
        );
        // The export that replaces it takes its place whole.
        write_json(
            &staging.join("meta/seeswitch.json"),
            &meta::provenance_json("peg", 9),
        )
        .unwrap();
        swap_into(&staging, &out).unwrap();
        let now: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("meta/seeswitch.json")).unwrap())
                .unwrap();
        assert_eq!(now["task_version"], 9);
        assert!(!staging.exists() && !beside(&out, "old").exists());
    }
}
