//! `seeswitch import mcap FILE --task T`: a demonstration in an MCAP file, read and checked
//! here, then written into a stopped server's store (`--store`) or sent to a running server's
//! `Teaching` service as its token's principal (`--server`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::store_location::OpenStore;
use anyhow::Context;
use seeswitch_client::{ClientError, GraphAt, TeachClient};
use seeswitch_domain::graph::{Modality, PartId, RecordingId, TaskId};
use seeswitch_proto::v1 as pb;
use seeswitch_server::api::{MAX_RECORDING_BYTES, MAX_SAMPLES};
use seeswitch_server::codec;
use seeswitch_server::import::bag::messages::GripperJoints;
use seeswitch_server::import::bag::write::{store_demonstration, Target};
use seeswitch_server::import::bag::{read_demonstration, BagOptions, Clock, Demonstration};
use seeswitch_server::projection::Projection;
use seeswitch_server::tasks::Tasks;
use seeswitch_store::EventStore;

use crate::source::Source;

/// How each message's time is read.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ClockArg {
    /// The stamp in the message (a ROS header's, a Foxglove `timestamp`).
    Header,
    /// When the recorder logged it.
    Log,
}

/// How the demonstration was taught.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ModalityArg {
    /// Guided by hand.
    Kinesthetic,
    /// Joystick or keyboard teleoperation.
    Joystick,
    /// Hand gestures.
    Gesture,
    /// A program.
    Scripted,
}

/// `seeswitch import mcap …`.
#[derive(Debug, clap::Args)]
pub struct McapArgs {
    /// The MCAP file.
    pub file: PathBuf,
    /// The task (created if it does not exist).
    #[arg(long)]
    pub task: String,
    /// How the demonstration was taught: the history records it.
    #[arg(long, value_enum)]
    pub modality: ModalityArg,
    /// The part it becomes (default: the recording's id).
    #[arg(long)]
    pub part: Option<String>,
    /// The recording's id (default: the file's name without `.mcap`).
    #[arg(long)]
    pub recording: Option<String>,
    /// The name of a task the import creates (default: its id).
    #[arg(long)]
    pub name: Option<String>,
    /// The eye-in-hand camera's topic (default: the one image topic).
    #[arg(long)]
    pub image_topic: Option<String>,
    /// The end effector's pose topic (default: the one pose topic).
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// The gripper's joint-state topic (default: the one joint-state topic).
    #[arg(long)]
    pub gripper_topic: Option<String>,
    /// A joint of the gripper (repeat for several: their positions are summed). Default: a
    /// joint named `gripper`, else every joint whose name has `finger` in it.
    #[arg(long = "gripper-joint")]
    pub gripper_joints: Vec<String>,
    /// Which time each message is placed at.
    #[arg(long, value_enum, default_value = "header")]
    pub clock: ClockArg,
    /// Where to write it.
    #[command(flatten)]
    pub source: Source,
}

/// Runs `import mcap`.
pub fn run(args: McapArgs) -> anyhow::Result<()> {
    let options = BagOptions {
        image_topic: args.image_topic.clone(),
        pose_topic: args.pose_topic.clone(),
        gripper_topic: args.gripper_topic.clone(),
        gripper_joints: if args.gripper_joints.is_empty() {
            GripperJoints::Auto
        } else {
            GripperJoints::Named(args.gripper_joints.clone())
        },
        clock: match args.clock {
            ClockArg::Header => Clock::Header,
            ClockArg::Log => Clock::Log,
        },
        max_samples: MAX_SAMPLES,
        max_frame_bytes: MAX_RECORDING_BYTES,
    };
    let demo = read_demonstration(&args.file, &options)
        .with_context(|| format!("importing {} (nothing was written)", args.file.display()))?;
    let target = target(&args)?;
    for t in &demo.topics {
        println!(
            "  {:<8} {} ({}, {} messages)",
            t.stream.name(),
            t.topic,
            t.schema,
            t.messages
        );
    }
    let version = match (&args.source.store, &args.source.server) {
        (Some(store), _) => write_store(store, &demo, &target)?,
        (None, Some(server)) => send(&args.source, server, &demo, &target)?,
        (None, None) => unreachable!("clap requires --store or --server"),
    };
    println!(
        "imported {}: {} samples at 20 Hz ({:.2} s), {} distinct frames, as part {} of task {} \
         (version {version})",
        args.file.display(),
        demo.samples.len(),
        demo.samples.len().saturating_sub(1) as f64 / 20.0,
        demo.frames.len(),
        target.part,
        target.task,
    );
    Ok(())
}

/// The target the flags name, with their defaults.
fn target(args: &McapArgs) -> anyhow::Result<Target> {
    let stem = || {
        args.file
            .file_stem()
            .map(|s| s.to_string_lossy().replace(char::is_whitespace, "-"))
            .unwrap_or_else(|| "imported".into())
    };
    let recording = args.recording.clone().unwrap_or_else(stem);
    Ok(Target {
        task: TaskId::new(args.task.clone()).context("--task")?,
        name: args.name.clone().unwrap_or_else(|| args.task.clone()),
        part: PartId::new(args.part.clone().unwrap_or_else(|| recording.clone()))
            .context("--part")?,
        recording: RecordingId::new(recording).context("--recording")?,
        modality: match args.modality {
            ModalityArg::Kinesthetic => Modality::Kinesthetic,
            ModalityArg::Joystick => Modality::Joystick,
            ModalityArg::Gesture => Modality::Gesture,
            ModalityArg::Scripted => Modality::Scripted,
        },
    })
}

/// Writes into the stopped server's store in `dir`; the task's version after.
fn write_store(dir: &Path, demo: &Demonstration, target: &Target) -> anyhow::Result<u64> {
    let store = OpenStore::open_dir(dir).with_context(|| {
        format!(
            "opening the store in {} (if a server is running on it, import with --server)",
            dir.display()
        )
    })?;
    let events: Arc<dyn EventStore> = store.clone();
    let tasks = Tasks::new(events.clone(), Arc::new(Projection::new(events, 64)));
    let out = store_demonstration(&tasks, &*store, demo, target)
        .context("writing the demonstration (nothing of it was stored)")?;
    Ok(out.graph.version())
}

/// Sends to the running server as the token's principal; the task's version after.
fn send(
    source: &Source,
    server: &str,
    demo: &Demonstration,
    target: &Target,
) -> anyhow::Result<u64> {
    let endpoint = source.endpoint(server)?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mut client = TeachClient::connect(&endpoint).await?;
        let task = target.task.to_string();
        match client.graph(&task, GraphAt::Latest).await {
            Ok(_) => {}
            Err(ClientError::Status(s)) if s.code() == tonic::Code::NotFound => {
                let id = target.create_command_id(demo);
                client.create_task(&task, &target.name, 0, &id).await?;
            }
            Err(other) => return Err(other.into()),
        }
        let header = pb::RecordingHeader {
            task,
            command_id: target.command_id(demo),
            expected_version: 0,
            recording: target.recording.to_string(),
            modality: codec::modality_to_pb(target.modality) as i32,
            part: target.part.to_string(),
            ..Default::default()
        };
        let graph = client.record_demonstration(header, samples(demo)).await?;
        anyhow::Ok(graph.version)
    })
}

/// The samples as the `Teaching` service takes them, each with its frame.
fn samples(demo: &Demonstration) -> Vec<pb::Sample> {
    demo.samples
        .iter()
        .enumerate()
        .map(|(t, s)| pb::Sample {
            t: t as u32,
            position: s.pose.position.to_vec(),
            orientation: s.pose.orientation.to_vec(),
            gripper: s.gripper,
            frame: demo.frames[s.frame].clone(),
        })
        .collect()
}
