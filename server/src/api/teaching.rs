//! The Teaching service: demonstrations and rollouts streamed sample by sample, anomalies
//! raised, confirmed and dismissed.
//!
//! Invariant: nothing of a recording is stored until all of it has arrived and passed every
//! check (frame format and size, poses, order); then its frames and trajectory become blobs
//! and one command appends its events. A refused upload leaves the store as it was.

use std::collections::BTreeMap;

use seeswitch_proto::v1::{
    recording_chunk::Chunk, teaching_server, AnomalyRequest, AnswerAnomalyRequest,
    AnswerAnomalyResponse, DismissAnomalyRequest, Graph, RaiseAnomalyRequest, RecordingChunk,
    RecordingHeader, WaitingAnomaly, WatchAnomaliesRequest,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::convert::{actor_of, command_id, graph_to_pb, parse_id, task_id};
use super::status::{graph_status, store_status, task_status};
use super::{blocking, AppState};
use crate::codec;
use crate::recording_blobs::store_recording;
use crate::tasks::CommandMeta;
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{
    validate_samples_within, AnomalyId, BranchIds, Command, DsId, PartId, Recording, RecordingId,
    Recovery, Sample,
};
use seeswitch_switcher::frame::check_frame;

/// Most samples in one recording (at 20 Hz: over an hour).
pub const MAX_SAMPLES: usize = 100_000;
/// Most bytes of frames in one recording.
pub const MAX_RECORDING_BYTES: usize = 1 << 30;

/// Serves `seeswitch.v1.Teaching`.
pub struct TeachingService {
    state: AppState,
}

impl TeachingService {
    /// The service over `state`.
    pub fn new(state: AppState) -> Self {
        TeachingService { state }
    }

    /// Stores an upload's blobs and runs the command built from its recording.
    async fn commit(
        &self,
        actor: String,
        upload: Upload,
        command: impl FnOnce(Recording, PartId) -> Result<Command, Status> + Send + 'static,
    ) -> Result<Response<Graph>, Status> {
        let state = self.state.clone();
        let (task, out) = blocking(move || {
            let h = upload.header;
            let task = task_id(h.task)?;
            let part = parse_id("part", h.part, PartId::new)?;
            let id = parse_id("recording", h.recording, RecordingId::new)?;
            let modality = codec::modality_from_pb(h.modality).ok_or_else(|| {
                Status::invalid_argument(
                    "modality: name how it was taught (kinesthetic, joystick, gesture, scripted)",
                )
            })?;
            let command_id = command_id(h.command_id)?;
            let frames = upload.frames.values().map(Vec::as_slice);
            let stored = store_recording(&*state.blobs, id, modality, &upload.samples, frames)
                .map_err(store_status)?;
            let meta = CommandMeta {
                command_id,
                actor,
                correlation_id: String::new(),
                expected_version: (h.expected_version > 0).then_some(h.expected_version),
                blob_refs: stored.blob_refs,
            };
            let cmd = command(stored.recording, part)?;
            let out = state
                .tasks
                .execute(&task, cmd, &meta)
                .map_err(task_status)?;
            Ok((task, out))
        })
        .await?;
        // A Branch changes a DS's successors: retrain its classifier, off the request path.
        if let Some(engine) = &self.state.engine {
            let dss = seeswitch_domain::graph::stale_classifiers(&out.events);
            super::execution::schedule_retraining(
                engine.clone(),
                self.state.metrics.clone(),
                &self.state.background,
                task.clone(),
                dss,
            );
            // A new part (or a split): build its monitor before a robot asks for it.
            super::execution::schedule_monitors(engine.clone(), &self.state.background, task);
        }
        Ok(Response::new(graph_to_pb(&out.graph)))
    }
}

/// A recording received whole and checked, not yet stored.
struct Upload {
    header: RecordingHeader,
    samples: Vec<Sample>,
    /// Distinct frames by digest (a still robot sends the same frame many times).
    frames: BTreeMap<Digest, Vec<u8>>,
}

async fn receive(
    mut stream: Streaming<RecordingChunk>,
    limits: &seeswitch_domain::graph::Limits,
) -> Result<Upload, Status> {
    let header = match stream.message().await? {
        Some(RecordingChunk {
            chunk: Some(Chunk::Header(h)),
        }) => h,
        _ => {
            return Err(Status::invalid_argument(
                "a recording stream starts with its header, then its samples",
            ))
        }
    };
    let mut samples = Vec::new();
    let mut frames = BTreeMap::new();
    let mut bytes = 0usize;
    let mut size = None;
    while let Some(chunk) = stream.message().await? {
        let s = match chunk.chunk {
            Some(Chunk::Sample(s)) => s,
            _ => {
                return Err(Status::invalid_argument(
                    "only one header per recording; the rest are samples",
                ))
            }
        };
        let index = samples.len();
        if index >= MAX_SAMPLES {
            return Err(Status::resource_exhausted(format!(
                "a recording holds at most {MAX_SAMPLES} samples"
            )));
        }
        let bad = |what: String| Status::invalid_argument(format!("sample {index}: {what}"));
        let info = check_frame(&s.frame).map_err(|e| bad(e.to_string()))?;
        match size {
            None => size = Some((info.width, info.height)),
            Some(wh) if wh != (info.width, info.height) => {
                return Err(bad(format!(
                    "frame is {}×{} but the recording's first frame is {}×{}: one camera, one size",
                    info.width, info.height, wh.0, wh.1
                )))
            }
            Some(_) => {}
        }
        let pose = codec::pose_from_wire(s.position, s.orientation).map_err(bad)?;
        let frame = Digest::of(&s.frame);
        if let std::collections::btree_map::Entry::Vacant(slot) = frames.entry(frame) {
            bytes += s.frame.len();
            if bytes > MAX_RECORDING_BYTES {
                return Err(Status::resource_exhausted(format!(
                    "the recording's frames exceed {MAX_RECORDING_BYTES} bytes: split it"
                )));
            }
            slot.insert(s.frame);
        }
        samples.push(Sample {
            t: s.t,
            pose,
            gripper: s.gripper,
            frame,
        });
    }
    validate_samples_within(&samples, limits).map_err(graph_status)?;
    Ok(Upload {
        header,
        samples,
        frames,
    })
}

/// An optional recording id: empty means none.
fn optional_rollout(id: String) -> Result<Option<RecordingId>, Status> {
    (!id.is_empty())
        .then(|| parse_id("rollout", id, RecordingId::new))
        .transpose()
}

fn simple_meta(actor: String, command: String, expected: u64) -> Result<CommandMeta, Status> {
    Ok(CommandMeta {
        command_id: command_id(command)?,
        actor,
        correlation_id: String::new(),
        expected_version: (expected > 0).then_some(expected),
        blob_refs: vec![],
    })
}

impl TeachingService {
    async fn run(
        &self,
        task: String,
        cmd: Command,
        meta: CommandMeta,
    ) -> Result<Response<Graph>, Status> {
        let task = task_id(task)?;
        let tasks = self.state.tasks.clone();
        let out = blocking(move || tasks.execute(&task, cmd, &meta).map_err(task_status)).await?;
        Ok(Response::new(graph_to_pb(&out.graph)))
    }
}

#[tonic::async_trait]
impl teaching_server::Teaching for TeachingService {
    type WatchAnomaliesStream = ReceiverStream<Result<WaitingAnomaly, Status>>;

    async fn answer_anomaly(
        &self,
        req: Request<AnswerAnomalyRequest>,
    ) -> Result<Response<AnswerAnomalyResponse>, Status> {
        let teacher = actor_of(&req)?;
        super::answers::answer(&self.state, &teacher, req.into_inner())
            .await
            .map(Response::new)
    }

    async fn watch_anomalies(
        &self,
        req: Request<WatchAnomaliesRequest>,
    ) -> Result<Response<Self::WatchAnomaliesStream>, Status> {
        super::answers::watch(&self.state, req.into_inner()).map(Response::new)
    }

    async fn record_demonstration(
        &self,
        req: Request<Streaming<RecordingChunk>>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let upload = receive(req.into_inner(), &self.state.limits).await?;
        let (anomaly, new_ds, tail) = (
            upload.header.anomaly.clone(),
            upload.header.new_ds.clone(),
            upload.header.tail.clone(),
        );
        self.commit(actor, upload, move |recording, part| {
            let recovery = if anomaly.is_empty() {
                None
            } else {
                Some(Recovery {
                    anomaly: parse_id("anomaly", anomaly, AnomalyId::new)?,
                    ids: BranchIds {
                        ds: parse_id("new_ds", new_ds, DsId::new)?,
                        tail: parse_id("tail", tail, PartId::new)?,
                    },
                })
            };
            Ok(Command::RecordDemonstration {
                recording,
                part,
                recovery,
            })
        })
        .await
    }

    async fn record_rollout(
        &self,
        req: Request<Streaming<RecordingChunk>>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let upload = receive(req.into_inner(), &self.state.limits).await?;
        self.commit(actor, upload, |recording, part| {
            Ok(Command::RecordRollout { recording, part })
        })
        .await
    }

    async fn raise_anomaly(
        &self,
        req: Request<RaiseAnomalyRequest>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = Command::RaiseAnomaly {
            anomaly: parse_id("anomaly", r.anomaly, AnomalyId::new)?,
            part: parse_id("part", r.part, PartId::new)?,
            t: r.t,
            score: r.score,
            rollout: optional_rollout(r.rollout)?,
        };
        let meta = simple_meta(actor, r.command_id, r.expected_version)?;
        self.run(r.task, cmd, meta).await
    }

    async fn confirm_anomaly(
        &self,
        req: Request<AnomalyRequest>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = Command::ConfirmAnomaly {
            anomaly: parse_id("anomaly", r.anomaly, AnomalyId::new)?,
            recovery: None,
        };
        let meta = simple_meta(actor, r.command_id, r.expected_version)?;
        self.run(r.task, cmd, meta).await
    }

    async fn dismiss_anomaly(
        &self,
        req: Request<DismissAnomalyRequest>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = Command::DismissAnomaly {
            anomaly: parse_id("anomaly", r.anomaly, AnomalyId::new)?,
            rollout: optional_rollout(r.rollout)?,
        };
        let meta = simple_meta(actor, r.command_id, r.expected_version)?;
        self.run(r.task, cmd, meta).await
    }
}
