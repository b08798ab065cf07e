//! A demonstration recorded elsewhere, in an MCAP file: a ROS 2 bag (rosbag2's default
//! format; CDR messages) or a Foxglove recording (protobuf), read through the file's index.
//!
//! * [`file`]: the MCAP file, its channels and its messages by topic;
//! * [`messages`]: the schemas read, decoded to frames, poses and gripper states;
//! * [`cdr`]: the CDR decoder of the ROS 2 messages (untrusted input);
//! * [`resample`]: the three streams onto the task's 20 Hz clock;
//! * [`write`]: the demonstration into a stopped server's store.
//!
//! Invariant: a file is read whole and checked — topics, schemas, every stamp in order, every
//! frame decoded — before anything is written; a refused file stores nothing. Frames are read
//! in a second pass, only those the resampled samples use.

pub mod cdr;
pub mod file;
pub mod messages;
pub mod resample;
pub mod write;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Pose, Sample, SAMPLE_RATE_HZ};
use seeswitch_switcher::frame::{check_frame, FrameError};

use file::McapFile;
use messages::{DecodeError, GripperJoints, PoseReading, Schema, Stream, KNOWN_SCHEMAS};
use resample::{ResampleError, Streams};

/// How far a quaternion's norm may be from 1 to be normalised rather than refused.
pub use super::folder::QUATERNION_TOLERANCE;

/// Why a file cannot be imported.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A chunk could not be read.
    #[error("reading the chunk at byte {offset}: {source}")]
    Read {
        /// Where.
        offset: u64,
        /// Why.
        source: std::io::Error,
    },
    /// Not a valid MCAP file.
    #[error("not a valid MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// No summary to read it by.
    #[error(
        "the file has no summary with chunk indexes (an unfinished recording?): `mcap recover` \
         rewrites it with one"
    )]
    NoSummary,
    /// A chunk claims more than the importer decompresses.
    #[error(
        "a chunk of {bytes} bytes exceeds the {} the importer reads",
        file::MAX_CHUNK_BYTES
    )]
    ChunkTooLarge {
        /// Its size.
        bytes: u64,
    },
    /// A message names a channel the summary lacks.
    #[error("a message names channel {0}, which the file's summary does not list")]
    UnknownChannel(u16),
    /// A named topic is not in the file.
    #[error("no topic {topic} in the file; it has: {available}")]
    NoSuchTopic {
        /// The topic asked for.
        topic: String,
        /// What the file has, with schemas.
        available: String,
    },
    /// No topic carries a stream.
    #[error("no {} topic in the file (schemas read: {KNOWN_SCHEMAS}); it has: {available}", stream.name())]
    MissingStream {
        /// The stream.
        stream: Stream,
        /// What the file has.
        available: String,
    },
    /// Several topics carry a stream.
    #[error("several {} topics ({candidates}): choose one with {}", stream.name(), stream.flag())]
    AmbiguousStream {
        /// The stream.
        stream: Stream,
        /// The candidates.
        candidates: String,
    },
    /// A topic's schema is not one the importer reads, or not of the stream it was named for.
    #[error("topic {topic} has schema {schema} ({encoding}), not a {} schema the importer reads ({KNOWN_SCHEMAS})", stream.name())]
    UnknownSchema {
        /// The topic.
        topic: String,
        /// Its schema's name.
        schema: String,
        /// Its message encoding.
        encoding: String,
        /// What it was named for.
        stream: Stream,
    },
    /// A message does not decode.
    #[error("{topic}, message {index}: {source}")]
    Decode {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// Why.
        source: DecodeError,
    },
    /// A message carries no stamp of its own.
    #[error(
        "{topic}, message {index}: its header stamp is {stamp_ns} ns; import by the time each \
         message was logged instead with --clock log"
    )]
    NoStamp {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// The stamp.
        stamp_ns: i64,
    },
    /// A topic's stamps go back in time.
    #[error("{topic}, message {index}: stamp {stamp_ns} ns is before the previous one ({previous_ns} ns): timestamps out of order")]
    OutOfOrder {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// Its stamp.
        stamp_ns: i64,
        /// The previous message's.
        previous_ns: i64,
    },
    /// A pose's orientation is not a unit quaternion.
    #[error("{topic}, message {index}: orientation has norm {norm}, not a unit quaternion")]
    NotUnitQuaternion {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// Its norm.
        norm: f64,
    },
    /// The streams cannot be resampled.
    #[error(transparent)]
    Resample(#[from] ResampleError),
    /// A frame is not an image the Switcher reads.
    #[error("{topic}, message {index}: {source}")]
    Frame {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// Why.
        source: FrameError,
    },
    /// Frames of several sizes.
    #[error(
        "{topic}, message {index}: a {got:?} frame after {first:?} ones: one camera, one size"
    )]
    FrameSize {
        /// The topic.
        topic: String,
        /// The message's index on its topic.
        index: usize,
        /// Its width and height.
        got: (u32, u32),
        /// The first frame's.
        first: (u32, u32),
    },
    /// Too many bytes of frames for one recording.
    #[error("the recording's frames exceed {max} bytes: split it")]
    TooLarge {
        /// The bound.
        max: usize,
    },
}

/// Which clock a message's time is read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clock {
    /// The stamp the message carries (a ROS header's, a Foxglove `timestamp`): when the
    /// sensor measured it.
    #[default]
    Header,
    /// When the recorder logged it (MCAP `log_time`).
    Log,
}

/// What to read from a file.
#[derive(Debug, Clone)]
pub struct BagOptions {
    /// The image topic; `None`: the one topic with an image schema.
    pub image_topic: Option<String>,
    /// The pose topic; `None`: the one with a pose schema.
    pub pose_topic: Option<String>,
    /// The gripper's joint-state topic; `None`: the one with a joint-state schema.
    pub gripper_topic: Option<String>,
    /// Which joints are the gripper's.
    pub gripper_joints: GripperJoints,
    /// Which clock.
    pub clock: Clock,
    /// Most samples (the teaching service's bound).
    pub max_samples: usize,
    /// Most bytes of distinct frames (the teaching service's bound).
    pub max_frame_bytes: usize,
}

/// A topic a demonstration was read from.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicUsed {
    /// What it carried.
    pub stream: Stream,
    /// The topic.
    pub topic: String,
    /// Its schema's name.
    pub schema: String,
    /// Messages read.
    pub messages: usize,
}

/// A demonstration read from a file and resampled: samples naming their frames by index.
#[derive(Debug, Clone)]
pub struct Demonstration {
    /// One sample per 20 Hz period.
    pub samples: Vec<BagSample>,
    /// The distinct frames, PNG or JPEG.
    pub frames: Vec<Vec<u8>>,
    /// The topics read.
    pub topics: Vec<TopicUsed>,
    /// The first sample's time, ns since the epoch on the file's clock.
    pub start_ns: i64,
}

/// One resampled timestep of a [`Demonstration`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BagSample {
    /// The pose.
    pub pose: Pose,
    /// The gripper.
    pub gripper: f64,
    /// Index of its frame in [`Demonstration::frames`].
    pub frame: usize,
}

impl Demonstration {
    /// The domain's samples: each frame named by its digest.
    pub fn samples(&self) -> Vec<Sample> {
        let digests: Vec<Digest> = self.frames.iter().map(|f| Digest::of(f)).collect();
        self.samples
            .iter()
            .enumerate()
            .map(|(t, s)| Sample {
                t: t as u32,
                pose: s.pose,
                gripper: s.gripper,
                frame: digests[s.frame],
            })
            .collect()
    }
}

/// The 20 Hz period, ns.
fn period_ns() -> i64 {
    (1e9 / SAMPLE_RATE_HZ).round() as i64
}

/// Reads the demonstration in `path`: the chosen topics, checked, resampled to 20 Hz.
pub fn read_demonstration(path: &Path, options: &BagOptions) -> Result<Demonstration, BagError> {
    let mut file = McapFile::open(path)?;
    let topics = choose_topics(&file, options)?;
    let names: Vec<&str> = topics.values().map(|(t, _)| t.as_str()).collect();
    let mut series = Series::new(&file, &topics, options);
    file.for_each(&names, |channel, header, data| {
        series.add(channel.id, header.log_time, data)
    })?;
    let ticks = resample::resample(
        &Streams {
            frames: &series.frames,
            poses: &series.poses,
            gripper: &series.gripper,
        },
        period_ns(),
        options.max_samples,
    )?;
    let (image_topic, image_schema) = topics[&Stream::Image].clone();
    let frames = read_frames(&mut file, &image_topic, image_schema, &ticks, options)?;
    let used = topics
        .iter()
        .map(|(stream, (topic, _))| TopicUsed {
            stream: *stream,
            topic: topic.clone(),
            schema: file
                .channels()
                .find(|c| &c.topic == topic)
                .and_then(|c| c.schema.as_ref().map(|s| s.name.clone()))
                .unwrap_or_default(),
            messages: series.counts[stream],
        })
        .collect();
    let samples = ticks
        .iter()
        .map(|t| BagSample {
            pose: Pose {
                position: t.pose.position,
                orientation: t.pose.orientation,
            },
            gripper: t.gripper,
            frame: frames.index[&t.frame],
        })
        .collect();
    Ok(Demonstration {
        samples,
        frames: frames.distinct,
        topics: used,
        start_ns: ticks[0].at_ns,
    })
}

/// The topic of each stream, with its schema: named by a flag, or the only candidate.
fn choose_topics(
    file: &McapFile,
    options: &BagOptions,
) -> Result<BTreeMap<Stream, (String, Schema)>, BagError> {
    let mut channels: Vec<_> = file
        .channels()
        .map(|c| (&**c, file.message_count(c.id) != Some(0)))
        .collect();
    channels.sort_by(|a, b| a.0.topic.cmp(&b.0.topic));
    let channels = Channels(channels);
    let mut chosen = BTreeMap::new();
    for (stream, flag) in [
        (Stream::Image, &options.image_topic),
        (Stream::Pose, &options.pose_topic),
        (Stream::Gripper, &options.gripper_topic),
    ] {
        let topic = match flag {
            Some(topic) => channels.named(stream, topic)?,
            None => channels.only(stream)?,
        };
        chosen.insert(stream, topic);
    }
    Ok(chosen)
}

/// A file's channels, by topic, each with whether it may have messages (a channel the file's
/// statistics count none on is never a default).
struct Channels<'a>(Vec<(&'a mcap::Channel<'static>, bool)>);

impl Channels<'_> {
    /// The channel of `topic`, which must carry `stream` in a schema the importer reads.
    fn named(&self, stream: Stream, topic: &str) -> Result<(String, Schema), BagError> {
        let c = self
            .0
            .iter()
            .map(|(c, _)| c)
            .find(|c| c.topic == topic)
            .ok_or_else(|| BagError::NoSuchTopic {
                topic: topic.to_string(),
                available: self.available(),
            })?;
        match schema_of(c).filter(|s| s.stream() == stream) {
            Some(s) => Ok((topic.to_string(), s)),
            None => Err(BagError::UnknownSchema {
                topic: topic.to_string(),
                schema: c.schema.as_ref().map_or(String::new(), |s| s.name.clone()),
                encoding: c.message_encoding.clone(),
                stream,
            }),
        }
    }

    /// The one channel that carries `stream`.
    fn only(&self, stream: Stream) -> Result<(String, Schema), BagError> {
        let candidates: Vec<_> = self
            .0
            .iter()
            .filter(|(_, has_messages)| *has_messages)
            .filter_map(|(c, _)| {
                schema_of(c)
                    .filter(|s| s.stream() == stream)
                    .map(|s| (*c, s))
            })
            .collect();
        match candidates.as_slice() {
            [(c, s)] => Ok((c.topic.clone(), *s)),
            [] => Err(BagError::MissingStream {
                stream,
                available: self.available(),
            }),
            many => Err(BagError::AmbiguousStream {
                stream,
                candidates: many
                    .iter()
                    .map(|(c, _)| describe(c))
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// Every topic, for a message.
    fn available(&self) -> String {
        if self.0.is_empty() {
            return "no topics".to_string();
        }
        let all: Vec<String> = self.0.iter().map(|(c, _)| describe(c)).collect();
        all.join(", ")
    }
}

/// A channel's schema, if the importer reads it.
fn schema_of(c: &mcap::Channel<'_>) -> Option<Schema> {
    c.schema
        .as_ref()
        .and_then(|s| Schema::of(&s.name, &c.message_encoding))
}

/// A channel as a message names it: topic, schema, encoding.
fn describe(c: &mcap::Channel<'_>) -> String {
    let schema = c.schema.as_ref().map_or("no schema", |s| s.name.as_str());
    format!("{} ({schema}, {})", c.topic, c.message_encoding)
}

/// The three streams as the first pass collects them: stamps checked, poses and gripper
/// states decoded, frames counted (not kept).
struct Series<'a> {
    /// Each chosen channel's stream, schema and topic.
    by_channel: BTreeMap<u16, (Stream, Schema, &'a str)>,
    options: &'a BagOptions,
    frames: Vec<i64>,
    poses: Vec<(i64, PoseReading)>,
    gripper: Vec<(i64, f64)>,
    counts: BTreeMap<Stream, usize>,
}

impl<'a> Series<'a> {
    fn new(
        file: &McapFile,
        topics: &'a BTreeMap<Stream, (String, Schema)>,
        options: &'a BagOptions,
    ) -> Self {
        let by_channel = file
            .channels()
            .filter_map(|c| {
                let (stream, (topic, schema)) = topics.iter().find(|(_, (t, _))| *t == c.topic)?;
                Some((c.id, (*stream, *schema, topic.as_str())))
            })
            .collect();
        Series {
            by_channel,
            options,
            frames: Vec::new(),
            poses: Vec::new(),
            gripper: Vec::new(),
            counts: topics.keys().map(|s| (*s, 0)).collect(),
        }
    }

    /// One message of channel `channel`, logged at `log_time`.
    fn add(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<(), BagError> {
        let Some(&(stream, schema, topic)) = self.by_channel.get(&channel) else {
            return Ok(());
        };
        let index = self.counts[&stream];
        *self
            .counts
            .get_mut(&stream)
            .expect("every stream is counted") += 1;
        let decode = |source| BagError::Decode {
            topic: topic.to_string(),
            index,
            source,
        };
        let (own, previous) = match stream {
            Stream::Image => (
                messages::stamp(schema, data).map_err(decode)?,
                self.frames.last().copied(),
            ),
            Stream::Pose => {
                let (stamp, reading) = messages::pose(schema, data).map_err(decode)?;
                let reading = unit(topic, index, reading)?;
                let previous = self.poses.last().map(|p| p.0);
                self.poses.push((stamp, reading));
                (stamp, previous)
            }
            Stream::Gripper => {
                let which = &self.options.gripper_joints;
                let (stamp, value) = messages::gripper(schema, data, which).map_err(decode)?;
                let previous = self.gripper.last().map(|g| g.0);
                self.gripper.push((stamp, value));
                (stamp, previous)
            }
        };
        let stamp = self.stamp(topic, index, own, log_time)?;
        if let Some(previous_ns) = previous.filter(|p| stamp < *p) {
            return Err(BagError::OutOfOrder {
                topic: topic.to_string(),
                index,
                stamp_ns: stamp,
                previous_ns,
            });
        }
        match stream {
            Stream::Image => self.frames.push(stamp),
            Stream::Pose => self.poses.last_mut().expect("pushed above").0 = stamp,
            Stream::Gripper => self.gripper.last_mut().expect("pushed above").0 = stamp,
        }
        Ok(())
    }

    /// A message's time on the chosen clock: its own stamp, or when it was logged.
    fn stamp(&self, topic: &str, index: usize, own: i64, log_time: u64) -> Result<i64, BagError> {
        match self.options.clock {
            Clock::Log => Ok(i64::try_from(log_time).unwrap_or(i64::MAX)),
            Clock::Header if own > 0 => Ok(own),
            Clock::Header => Err(BagError::NoStamp {
                topic: topic.to_string(),
                index,
                stamp_ns: own,
            }),
        }
    }
}

/// `reading` with its quaternion normalised, if it is near a unit one.
fn unit(topic: &str, index: usize, reading: PoseReading) -> Result<PoseReading, BagError> {
    let norm = reading
        .orientation
        .iter()
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(BagError::NotUnitQuaternion {
            topic: topic.to_string(),
            index,
            norm,
        });
    }
    Ok(PoseReading {
        orientation: reading.orientation.map(|x| x / norm),
        ..reading
    })
}

/// The frames the ticks use, read in a second pass: distinct ones, and where each image
/// message's frame sits among them.
struct Frames {
    distinct: Vec<Vec<u8>>,
    index: BTreeMap<usize, usize>,
}

fn read_frames(
    file: &mut McapFile,
    topic: &str,
    schema: Schema,
    ticks: &[resample::Tick],
    options: &BagOptions,
) -> Result<Frames, BagError> {
    let wanted: std::collections::BTreeSet<usize> = ticks.iter().map(|t| t.frame).collect();
    let mut out = Frames {
        distinct: Vec::new(),
        index: BTreeMap::new(),
    };
    let mut by_digest: BTreeMap<Digest, usize> = BTreeMap::new();
    let (mut index, mut bytes, mut size) = (0usize, 0usize, None);
    file.for_each(&[topic], |_, _, data| {
        let this = index;
        index += 1;
        if !wanted.contains(&this) {
            return Ok(());
        }
        let at = |source| BagError::Decode {
            topic: topic.to_string(),
            index: this,
            source,
        };
        let (_, frame) = messages::frame(schema, data).map_err(at)?;
        let info = check_frame(&frame).map_err(|source| BagError::Frame {
            topic: topic.to_string(),
            index: this,
            source,
        })?;
        let got = (info.width, info.height);
        match size {
            None => size = Some(got),
            Some(first) if first != got => {
                return Err(BagError::FrameSize {
                    topic: topic.to_string(),
                    index: this,
                    got,
                    first,
                })
            }
            Some(_) => {}
        }
        let slot = *by_digest.entry(Digest::of(&frame)).or_insert_with(|| {
            bytes += frame.len();
            out.distinct.push(frame);
            out.distinct.len() - 1
        });
        if bytes > options.max_frame_bytes {
            return Err(BagError::TooLarge {
                max: options.max_frame_bytes,
            });
        }
        out.index.insert(this, slot);
        Ok(())
    })?;
    Ok(out)
}
