//! Execution sessions: Algorithm 1 ([`Policy`]) driven by the Switcher, one per robot stream.
//!
//! Per observation: the frame is embedded; inside a DS window the DS's latest classifier picks
//! the successor (or flags an anomaly); everywhere the per-timestep monitor compares the view
//! with the active part's own frames near the same `t` (lowest priority), so an unexpected scene
//! is flagged before any DS exists; with no model the answer is "continue".
//!
//! Invariant: a session executes one pinned graph version from start to end; a Branch or a
//! Refine it causes lands in the log and is seen by the *next* session.
//! Invariant: retraining runs in the background; no observation waits for it.
//! Invariant: every session has a record in its own stream ([`session_stream`]):
//! `ExecutionStarted`, each `SwitchDecided`, each `ExecutionResumed`, `ExecutionFinished`. Its
//! event ids derive from the session id, so a retried write is a no-op, never a duplicate.

mod answers;
mod fleet;
mod monitors;
mod persistence;
mod progress;
mod replay;
mod restore;
mod resume;
mod sessions;

pub use answers::{AnswerError, AnswerKind, Answers, NearestFrame, TeacherAnswer, WaitingAnomaly};
pub use fleet::{Claims, Fleet, Servers};
pub use persistence::PERSISTENCE;
pub use replay::{ReplaySummary, ReplayedStep};
pub use restore::{Recovered, Restored};
pub use resume::{Abandon, RESUME_GRACE};
pub use sessions::{list_sessions, SessionInfo};

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use seeswitch_migrations::Schema;

use crate::codec::session::{decode_stored_session, session_to_new_event};
use crate::codec::{CodecError, Envelope};
use crate::projection::{AsOf, ProjectionError};
use crate::recording_blobs::store_recording;
use crate::retrain::{RetrainError, Trainer};
use crate::tasks::{CommandMeta, TaskError, Tasks};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{
    AnomalyId, Command, DecisionState, DsId, Modality, PartId, Pose, RecordingId, Retraining,
    Sample, TaskGraph, TaskId,
};
use seeswitch_domain::policy::{Policy, PolicyConfig, PolicyError, Tracking, Verdict};
use seeswitch_domain::session::{
    session_stream, CameraIntrinsics, SessionEvent, SessionOutcome, SessionRecord, UserCommand,
};
use seeswitch_store::{BlobStore, Direction, EventStore, ExpectedVersion, StoreError};
use seeswitch_switcher::frame::{check_frame, FrameError};
use seeswitch_switcher::{Embedding, Input, Recipe, Switcher, SwitcherError};

pub use seeswitch_domain::principal::SWITCHER_ACTOR;

/// The monitor compares a view at `t` with the part's frames in `t-k..=t+k`.
pub const MONITOR_K: u64 = 3;

/// Why a session could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// The graph cannot be executed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The graph could not be read.
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    /// A command of the session (anomaly, rollout) was refused.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// Trajectories or classifiers could not be loaded.
    #[error(transparent)]
    Retrain(#[from] RetrainError),
    /// The Switcher failed on a frame.
    #[error(transparent)]
    Switcher(#[from] SwitcherError),
    /// A frame refused at the boundary.
    #[error("observation {seq}: {source}")]
    Frame {
        /// The observation.
        seq: u64,
        /// Why.
        source: FrameError,
    },
    /// An observation out of order.
    #[error("observation {got} arrived where {want} was due: send each once, in order")]
    OutOfOrder {
        /// The seq received.
        got: u64,
        /// The seq expected.
        want: u64,
    },
    /// A pose that is not a pose.
    #[error("observation {seq}: {source}")]
    Pose {
        /// The observation.
        seq: u64,
        /// Why.
        source: seeswitch_domain::graph::PoseError,
    },
    /// A frame of another size than the task's.
    #[error("observation {seq}: the frame is {}×{}, but the task was taught with {}×{} frames: stream the camera the task was taught with, at its resolution", got.0, got.1, want.0, want.1)]
    FrameSize {
        /// The observation.
        seq: u64,
        /// Its frame's width and height.
        got: (u32, u32),
        /// The task's.
        want: (u32, u32),
    },
    /// A gripper value out of range.
    #[error(
        "observation {seq}: gripper is {value}; send 0 (open) .. 1 (closed), or a width in metres"
    )]
    Gripper {
        /// The observation.
        seq: u64,
        /// The value sent.
        value: f64,
    },
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A session record that does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The session id is taken.
    #[error("session '{0}' already exists: resume it (open with resume = true) or pick a new session id")]
    SessionExists(String),
    /// Resuming a session that has ended.
    #[error("session '{session}' has already finished ({outcome}): open a new session")]
    SessionFinished {
        /// The session.
        session: String,
        /// How it ended.
        outcome: &'static str,
    },
    /// A session this server ran was taken over by another (it was seen gone): this server
    /// lets it go, storing nothing more of it.
    #[error("session '{session}' was taken over by server '{server}': resume it there")]
    SessionMoved {
        /// The session.
        session: String,
        /// The server its record now names.
        server: String,
    },
    /// Resuming a session that lives on another server.
    #[error("session '{session}' lives on server '{server}'{}", match address {
        Some(address) => format!(" (at {address}): resume it there"),
        None => " which has stopped: a live server takes it over within seconds; retry the resume".into(),
    })]
    LivesElsewhere {
        /// The session.
        session: String,
        /// The server its record says it lives on.
        server: String,
        /// Where that server is reached; `None` when it is not alive.
        address: Option<String>,
    },
    /// Resuming a session that never started.
    #[error("no session '{0}' to resume: open it without resume")]
    NoSuchSession(String),
    /// Replaying a session the log has no record of.
    #[error("no session '{0}' in the log: name a recorded session (its record is the stream $session-<id>)")]
    NotRecorded(String),
    /// A recorded step whose frame is not in the blob store.
    #[error("observation {seq} of the record names frame {frame}, which the blob store does not hold: restore the store's blobs from a backup")]
    MissingFrame {
        /// The observation.
        seq: u64,
        /// Its frame's digest.
        frame: Digest,
    },
    /// Resuming a session that is still attached to a live stream.
    #[error(
        "session '{0}' is still attached to another stream: retry once that stream has dropped"
    )]
    SessionBusy(String),
    /// Resuming another robot's session, or on another task.
    #[error("session '{session}' {why}")]
    SessionMismatch {
        /// The session.
        session: String,
        /// What differs.
        why: String,
    },
}

/// One observation of the robot.
#[derive(Debug, Clone)]
pub struct Observed {
    /// Monotonic from 0.
    pub seq: u64,
    /// Encoded eye-in-hand frame.
    pub frame: Vec<u8>,
    /// Robot pose.
    pub pose: Pose,
    /// Gripper state.
    pub gripper: f64,
}

/// What the Switcher and the policy made of one observation.
#[derive(Debug, Clone)]
pub struct StepOutcome {
    /// What to track next.
    pub tracking: Tracking,
    /// The Switcher's judgement the policy acted on.
    pub judgement: Judgement,
    /// Time spent deciding (embedding, Switcher, policy).
    pub latency_us: u64,
}

/// The Switcher's judgement of one view, before the policy steps on its verdict.
#[derive(Debug, Clone)]
pub struct Judgement {
    /// The verdict acted on.
    pub verdict: Verdict,
    /// The DS whose classifier decided, if any.
    pub ds: Option<DsId>,
    /// Classifier labels and scores (empty when only the monitor ran).
    pub labels: Vec<String>,
    /// Per label, its score.
    pub scores: Vec<f32>,
    /// Anomaly score of the view (NaN when no model was active).
    pub anomaly_score: f32,
    /// The threshold the score was held to.
    pub threshold: f32,
    /// An anomaly raised by this observation.
    pub anomaly: Option<AnomalyId>,
}

impl Judgement {
    /// No model judged the view: `verdict`, with no scores.
    fn unjudged(verdict: Verdict) -> Self {
        Judgement {
            verdict,
            ds: None,
            labels: Vec::new(),
            scores: Vec::new(),
            anomaly_score: f32::NAN,
            threshold: f32::NAN,
            anomaly: None,
        }
    }
}

/// One execution session.
pub struct Session {
    task: TaskId,
    id: String,
    robot: String,
    policy: Policy,
    next_seq: u64,
    /// One sample per task timestep reached: the rollout, on the task timeline.
    rollout: Vec<Sample>,
    frames: BTreeMap<Digest, Vec<u8>>,
    /// Anomalies raised and not yet answered.
    pending: Option<AnomalyId>,
    /// What a teacher needs to answer the pending anomaly.
    waiting: Option<WaitingAnomaly>,
    /// Anomalies a teacher approved, with the teacher (Refine once the rollout is stored).
    approved: Vec<(AnomalyId, String)>,
    /// Anomalies a teacher dismissed as false alarms (event ids `<session>-dismiss-<n>`).
    dismissed: u32,
    /// Parts on which the user approved the view: no further anomalies there this session.
    quiet: Vec<PartId>,
    paused: bool,
    anomalies: u32,
    /// Unfamiliar views in a row that could have raised an anomaly.
    unfamiliar: persistence::Persistence,
    /// The size of the task's frames (its first demonstration's), which every observed
    /// frame must have; `None` where it could not be read.
    frame_size: Option<(u32, u32)>,
    /// Events in the session's record so far: the next one's stream version.
    logged: u64,
    /// Steps not yet in the record, with their frames, and when the first of them was taken.
    unlogged: Vec<(seeswitch_domain::session::Step, Vec<u8>)>,
    chunk_since: Option<Instant>,
    /// Switches recorded (event ids `<session>/switch-<n>`).
    switches: u32,
    /// Times resumed (event ids `<session>/resumed-<n>`).
    resumes: u32,
    /// A teacher's answer applied while the robot was away, to tell it when it resumes.
    told: Option<TeacherAnswer>,
    /// A teacher answered Branch while the robot was away: the session ends once it is told.
    branched: bool,
    /// A replay of a recorded session ([`Engine::replay`]): it decides as a live session does
    /// and writes nothing — no record, no anomaly, no rollout.
    replaying: bool,
}

impl Session {
    /// A session of `robot` on `task` that has taken no observation yet.
    fn new(
        task: &TaskId,
        id: &str,
        robot: &str,
        policy: Policy,
        frame_size: Option<(u32, u32)>,
    ) -> Self {
        Session {
            task: task.clone(),
            id: id.to_string(),
            robot: robot.to_string(),
            policy,
            next_seq: 0,
            rollout: Vec::new(),
            frames: BTreeMap::new(),
            pending: None,
            waiting: None,
            approved: Vec::new(),
            dismissed: 0,
            quiet: Vec::new(),
            paused: false,
            anomalies: 0,
            unfamiliar: persistence::Persistence::default(),
            frame_size,
            logged: 0,
            unlogged: Vec::new(),
            chunk_since: None,
            switches: 0,
            resumes: 0,
            told: None,
            branched: false,
            replaying: false,
        }
    }

    /// The session id.
    pub fn id(&self) -> &str {
        &self.id
    }
    /// The graph version executed.
    pub fn graph_version(&self) -> u64 {
        self.policy.graph().version()
    }
    /// The anomaly awaiting the user's answer.
    pub fn pending_anomaly(&self) -> Option<&AnomalyId> {
        self.pending.as_ref()
    }
    /// The pending anomaly as a teacher sees it.
    pub fn waiting(&self) -> Option<&WaitingAnomaly> {
        self.waiting.as_ref()
    }
    /// The answer a teacher gave while the robot was away, once: to tell it as it resumes.
    pub fn take_told(&mut self) -> Option<TeacherAnswer> {
        self.told.take()
    }
    /// Whether the session waits on a teacher's answer (and no Branch ended it).
    pub fn waits_on_teacher(&self) -> bool {
        self.pending.is_some() && !self.branched
    }
    /// Whether a teacher answered Branch while the robot was away (the session ends).
    pub fn branched(&self) -> bool {
        self.branched
    }
    /// Whether the task is complete.
    pub fn done(&self) -> bool {
        self.policy.done()
    }
    /// The seq of the observation expected next.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }
    /// The reference to track now (part, task time, pose, gripper): what a resumed robot
    /// tracks until its next observation is answered.
    pub fn reference(&self) -> (PartId, u32, Pose, f64) {
        let (pose, gripper) = self.policy.reference();
        (self.policy.active().clone(), self.policy.t(), pose, gripper)
    }
}

/// The record of `session` in `store`, `None` if it never started.
pub fn read_session(
    store: &dyn EventStore,
    schema: &Schema,
    session: &str,
) -> Result<Option<SessionRecord>, ExecError> {
    let stream = session_stream(session);
    let mut events = Vec::new();
    loop {
        let page = match store.read_stream(&stream, events.len() as u64, Direction::Forward, 256) {
            Ok(page) => page,
            Err(StoreError::StreamNotFound(_)) => return Ok(None),
            Err(e) => return Err(e.into()),
        };
        if page.is_empty() {
            break;
        }
        for r in page {
            let e = decode_stored_session(
                schema,
                &r.event.event_type,
                r.event.schema_version,
                &r.event.payload,
            )?;
            events.push((r.recorded_at_us.max(0) as u64, e));
        }
    }
    Ok((!events.is_empty()).then(|| SessionRecord {
        session: session.to_string(),
        events,
    }))
}

/// Runs sessions against one store: graphs, trajectories, classifiers, the Switcher.
pub struct Engine {
    tasks: Arc<Tasks>,
    trainer: Arc<Trainer>,
    blobs: Arc<dyn BlobStore>,
    /// Per classifier digest, the DS's Switcher (classifier bound to its window).
    switchers: Mutex<HashMap<Digest, Arc<Switcher>>>,
    monitors: monitors::Monitors,
    schema: Schema,
    /// Sessions alive on this server: attached to a stream, or parked awaiting resumption.
    sessions: Mutex<HashMap<String, resume::Slot>>,
    /// The anomalies live sessions wait on, for teachers to answer.
    answers: Answers,
    /// What observations must lie in.
    limits: seeswitch_domain::graph::Limits,
    /// How long a parked session waits for its robot.
    resume_grace: std::time::Duration,
    /// This server among the servers over the log: where sessions live.
    fleet: Fleet,
}

fn cmd_meta(command_id: String, actor: &str, session: &str) -> CommandMeta {
    CommandMeta {
        command_id,
        actor: actor.to_string(),
        correlation_id: session.to_string(),
        expected_version: None,
        blob_refs: Vec::new(),
    }
}

impl Engine {
    /// An engine over the command side, the trainer, and the blobs they share.
    pub fn new(tasks: Arc<Tasks>, trainer: Arc<Trainer>, blobs: Arc<dyn BlobStore>) -> Self {
        Engine {
            tasks,
            trainer,
            blobs,
            switchers: Mutex::default(),
            monitors: monitors::Monitors::default(),
            schema: Schema::seeswitch(),
            sessions: Mutex::default(),
            answers: Answers::default(),
            limits: seeswitch_domain::graph::Limits::default(),
            resume_grace: RESUME_GRACE,
            fleet: Fleet::default(),
        }
    }

    /// The same engine, as server `fleet.server()` among the servers over the log.
    pub fn with_fleet(mut self, fleet: Fleet) -> Self {
        self.fleet = fleet;
        self
    }

    /// This server among the servers over the log.
    pub fn fleet(&self) -> &Fleet {
        &self.fleet
    }

    /// The same engine, parked sessions waiting `grace` for their robots.
    pub fn with_resume_grace(mut self, grace: std::time::Duration) -> Self {
        self.resume_grace = grace;
        self
    }

    /// How long a parked session waits for its robot before it is finished as abandoned.
    pub fn resume_grace(&self) -> std::time::Duration {
        self.resume_grace
    }

    /// The same engine, checking observations against `limits`.
    pub fn with_limits(mut self, limits: seeswitch_domain::graph::Limits) -> Self {
        self.limits = limits;
        self
    }

    /// The anomalies sessions wait on, and the way teachers' answers reach them.
    pub fn answers(&self) -> &Answers {
        &self.answers
    }

    fn store(&self) -> &Arc<dyn EventStore> {
        self.tasks.store()
    }

    /// Appends `event` to the record of `s`, as its next version.
    fn log(&self, s: &mut Session, id: String, event: SessionEvent) -> Result<(), ExecError> {
        self.log_with(s, id, event, Vec::new())
    }

    /// Appends `event` to the record of `s`, referencing `blobs` (stored before).
    fn log_with(
        &self,
        s: &mut Session,
        id: String,
        event: SessionEvent,
        blobs: Vec<Digest>,
    ) -> Result<(), ExecError> {
        if s.replaying {
            s.logged += 1;
            return Ok(());
        }
        let at = RecordAt {
            session: &s.id,
            actor: &s.robot,
            logged: s.logged,
        };
        match self.append_record(&at, &id, &event, blobs) {
            Ok(()) => {}
            // Its record has moved on without this server: another took the session over.
            Err(ExecError::Store(StoreError::WrongExpectedVersion { .. })) if s.logged > 0 => {
                return Err(self.moved(&s.id))
            }
            Err(e) => return Err(e),
        }
        s.logged += 1;
        Ok(())
    }

    /// Fails with [`ExecError::SessionMoved`] unless the record of `s` still ends where this
    /// server last wrote it (a takeover's claim makes it longer).
    fn check_held(&self, s: &Session) -> Result<(), ExecError> {
        if s.replaying {
            return Ok(());
        }
        let recorded = self
            .store()
            .stream_version(&session_stream(&s.id))?
            .map_or(0, |v| v + 1);
        match recorded == s.logged {
            true => Ok(()),
            false => Err(self.moved(&s.id)),
        }
    }

    /// The session `session` lives elsewhere now, as its record says.
    fn moved(&self, session: &str) -> ExecError {
        let server = match self.session_record(session) {
            Ok(Some(record)) => record.server().to_string(),
            _ => String::new(),
        };
        tracing::warn!(
            session,
            server,
            "another server took this session over; letting it go"
        );
        ExecError::SessionMoved {
            session: session.to_string(),
            server,
        }
    }

    /// Appends `event` to a session's record at exactly its next version.
    fn append_record(
        &self,
        at: &RecordAt<'_>,
        id: &str,
        event: &SessionEvent,
        blob_refs: Vec<Digest>,
    ) -> Result<(), ExecError> {
        let new = session_to_new_event(
            &self.schema,
            event,
            Envelope {
                id,
                actor: at.actor,
                correlation_id: at.session,
                blob_refs,
            },
        )?;
        let expected = ExpectedVersion::after(at.logged);
        self.store()
            .append(&session_stream(at.session), expected, vec![new])?;
        Ok(())
    }

    /// The record of `session`, `None` if it never started.
    pub fn session_record(&self, session: &str) -> Result<Option<SessionRecord>, ExecError> {
        read_session(self.store().as_ref(), &self.schema, session)
    }

    /// The trainer (its embedder and cache).
    pub fn trainer(&self) -> &Arc<Trainer> {
        &self.trainer
    }

    /// Opens a session on the graph of `task` as of `version` (latest if `None`), executed by
    /// `robot` whose eye-in-hand camera is `camera` (if it said).
    pub fn open(
        &self,
        task: &TaskId,
        version: Option<u64>,
        session: &str,
        (robot, camera): (&str, Option<CameraIntrinsics>),
        config: PolicyConfig,
    ) -> Result<Session, ExecError> {
        let as_of = version.map_or(AsOf::Latest, AsOf::Version);
        let epsilon = config.epsilon;
        let (policy, frame_size) = self.policy_for(task, as_of, config)?;
        self.attach_new(session)?;
        let mut s = Session::new(task, session, robot, policy, frame_size);
        let started = SessionEvent::ExecutionStarted {
            task: task.clone(),
            robot: robot.to_string(),
            graph_version: s.graph_version(),
            epsilon,
            camera,
            server: self.fleet.server().to_string(),
        };
        if let Err(e) = self.log(&mut s, format!("{session}/started"), started) {
            self.detach(session);
            return Err(match e {
                ExecError::Store(StoreError::WrongExpectedVersion { .. }) => {
                    ExecError::SessionExists(session.to_string())
                }
                e => e,
            });
        }
        tracing::info!(task = %task, session, robot, version = s.graph_version(), "session opened");
        Ok(s)
    }

    /// Algorithm 1 over the graph of `task` as of `as_of`, with every part's trajectory, and
    /// the size of the frames the task was taught with.
    fn policy_for(
        &self,
        task: &TaskId,
        as_of: AsOf,
        config: PolicyConfig,
    ) -> Result<(Policy, Option<(u32, u32)>), ExecError> {
        let graph = self.tasks.projection().graph(task.as_str(), as_of)?;
        let mut trajectories = HashMap::new();
        for p in graph.parts().values() {
            if !trajectories.contains_key(&p.recording) {
                let r = &graph.recordings()[&p.recording];
                trajectories.insert(
                    p.recording.clone(),
                    Arc::new(self.trainer.trajectory(&r.trajectory)?),
                );
            }
        }
        let frame_size = self.frame_size(&graph, &trajectories)?;
        Ok((Policy::new(graph, trajectories, config)?, frame_size))
    }

    /// The Switcher of DS `d` for its classifier `record`, loaded from its blob once.
    fn switcher(&self, d: &DecisionState, record: &Retraining) -> Result<Arc<Switcher>, ExecError> {
        let cached = self
            .switchers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&record.classifier)
            .cloned();
        if let Some(s) = cached {
            return Ok(s);
        }
        let window = d.context_window();
        let s = Arc::new(Switcher::new(
            self.trainer.load(record)?,
            *window.start() as u64..=*window.end() as u64,
        ));
        self.switchers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(record.classifier, s.clone());
        Ok(s)
    }

    /// The monitor of `part` (built now unless built before, in the background or by
    /// another session).
    fn monitor(
        &self,
        g: &TaskGraph,
        part: &PartId,
    ) -> Result<Arc<monitors::PartMonitor>, ExecError> {
        self.monitors
            .get(&self.trainer, self.blobs.as_ref(), g, part)
    }

    /// Builds the monitors of every part of `task`'s latest graph that has none yet, so
    /// sessions open without embedding reference frames. Run in the background after a
    /// command gives the graph a part or a rollout.
    pub fn prepare_monitors(&self, task: &TaskId) -> Result<(), ExecError> {
        let g = self.tasks.projection().graph(task.as_str(), AsOf::Latest)?;
        self.monitors
            .prepare(&self.trainer, self.blobs.as_ref(), &g)
    }

    /// Ends [`Engine::prepare_monitors`] early from now on: the server is stopping.
    pub fn stop_preparing(&self) {
        self.monitors.stop_preparing();
    }

    /// The size of the frames `g` was taught with: its root demonstration's first frame.
    fn frame_size(
        &self,
        g: &TaskGraph,
        trajectories: &HashMap<RecordingId, Arc<Vec<Sample>>>,
    ) -> Result<Option<(u32, u32)>, ExecError> {
        let first = g
            .root()
            .and_then(|root| g.part(root))
            .and_then(|p| trajectories.get(&p.recording))
            .and_then(|t| t.first());
        let Some(sample) = first else {
            return Ok(None);
        };
        let Some(bytes) = self.blobs.get_blob(&sample.frame)? else {
            return Ok(None);
        };
        Ok(seeswitch_switcher::frame::check_header(&bytes)
            .ok()
            .map(|i| (i.width, i.height)))
    }

    /// Keeps the monitor's grid of a rollout's sample (when the frame was embedded as the
    /// monitor reads it), so the rollout, once approved, joins the part's monitor without
    /// embedding its frames again.
    fn remember_sample(&self, frame: Digest, embedding: &Embedding, input: Input) {
        if input != self.trainer.config().monitor().input {
            return;
        }
        if let Ok(grid) = seeswitch_switcher::patch_grid::PatchGrid::of(embedding) {
            self.monitors.remember(frame, grid);
        }
    }

    /// Loads what the session will need (the root part's monitor) before the robot moves, so
    /// the first observations do not wait for it.
    pub fn warm_up(&self, s: &Session) -> Result<(), ExecError> {
        self.monitor(s.policy.graph(), s.policy.active())
            .map(|_| ())
    }

    /// One step: the Switcher's verdict on the frame at `t`, then Algorithm 1; the step is
    /// recorded for the session's durable progress ([`Engine::flush`]).
    pub fn observe(&self, s: &mut Session, o: Observed) -> Result<StepOutcome, ExecError> {
        let received_us = now_us().max(0) as u64;
        let before = (s.policy.t(), s.policy.active().clone());
        let seen = (o.seq, o.frame.clone(), o.pose, o.gripper);
        let out = self.decide(s, o)?;
        self.record_step(s, before, seen, &out, received_us)?;
        Ok(out)
    }

    /// The Switcher's verdict on the frame at `t`, then Algorithm 1.
    fn decide(&self, s: &mut Session, o: Observed) -> Result<StepOutcome, ExecError> {
        let started = Instant::now();
        let info = self.check_observation(s, &o)?;
        let input = self.input_now(s)?;
        let embedding = self.embed_unless_holding(s, &o, info, input)?;
        s.next_seq += 1;
        let Some(embedding) = embedding else {
            // The session waits (paused, or on a teacher): the robot holds at its reference;
            // the Switcher does not run, and the rollout gains nothing.
            let judgement = Judgement::unjudged(Verdict::Anomaly);
            let tracking = s.policy.step(&o.pose, &judgement.verdict);
            return Ok(StepOutcome {
                tracking,
                judgement,
                latency_us: started.elapsed().as_micros() as u64,
            });
        };
        let t = s.policy.t();
        let (mut judgement, anomalous) = self.judge(s, &embedding, t)?;
        let may = may_raise(s, &o);
        if s.unfamiliar.judged(anomalous, may) {
            judgement.verdict = Verdict::Anomaly;
        }
        if judgement.verdict == Verdict::Anomaly {
            let id = self.raise(s, judgement.anomaly_score, judgement.threshold)?;
            tracing::info!(session = s.id, anomaly = %id, t, part = %s.policy.active(), score = judgement.anomaly_score, threshold = judgement.threshold, "anomaly");
            judgement.anomaly = Some(id);
            if !s.replaying {
                // A replay puts nothing before teachers.
                self.show_raising_frame(s, &o.frame, Some((&embedding, input)));
            }
        }
        let tracking = s.policy.step(&o.pose, &judgement.verdict);
        if tracking.switched_from.is_some() {
            s.unfamiliar.reset();
        }
        self.log_switch(s, &tracking, &judgement, t, o.seq)?;
        if tracking.t > t || tracking.done {
            let frame = Digest::of(&o.frame);
            if !s.replaying {
                self.remember_sample(frame, &embedding, input);
            }
            take_sample(s, frame, o);
        }
        Ok(StepOutcome {
            tracking,
            judgement,
            latency_us: started.elapsed().as_micros() as u64,
        })
    }

    /// Refuses an observation out of order, or whose frame header, size, pose or gripper
    /// is not what the session can take; the frame's header when it is.
    fn check_observation(
        &self,
        s: &Session,
        o: &Observed,
    ) -> Result<seeswitch_switcher::frame::FrameInfo, ExecError> {
        if o.seq != s.next_seq {
            return Err(ExecError::OutOfOrder {
                got: o.seq,
                want: s.next_seq,
            });
        }
        // The header here; the pixels once, later, by whichever step decodes them.
        let info = seeswitch_switcher::frame::check_header(&o.frame)
            .map_err(|source| ExecError::Frame { seq: o.seq, source })?;
        if let Some(want) = s
            .frame_size
            .filter(|&want| want != (info.width, info.height))
        {
            return Err(ExecError::FrameSize {
                seq: o.seq,
                got: (info.width, info.height),
                want,
            });
        }
        self.limits
            .check_pose(&o.pose)
            .map_err(|source| ExecError::Pose { seq: o.seq, source })?;
        if !self.limits.gripper_in_range(o.gripper) {
            return Err(ExecError::Gripper {
                seq: o.seq,
                value: o.gripper,
            });
        }
        Ok(info)
    }

    /// The frame's embedding, fed as whatever judges it now reads, or `None` while the
    /// session holds (its pixels are still checked then). An undecodable frame is the
    /// robot's error, like any other bad frame.
    fn embed_unless_holding(
        &self,
        s: &Session,
        o: &Observed,
        info: seeswitch_switcher::frame::FrameInfo,
        input: Input,
    ) -> Result<Option<Embedding>, ExecError> {
        let frame_error = |source| ExecError::Frame { seq: o.seq, source };
        if s.paused || s.pending.is_some() {
            check_frame(&o.frame).map_err(frame_error)?;
            return Ok(None);
        }
        // The Switcher decodes under the boundary's limits.
        let embedded = if s.replaying {
            self.replayed_embedding(o, input).map(|e| vec![e])
        } else {
            self.trainer.embedder().embed(&[&o.frame], input)
        };
        let embedded = embedded.map_err(|e| match e {
            SwitcherError::Undecodable(why) => frame_error(FrameError::Pixels(info.format, why)),
            e => e.into(),
        })?;
        Ok(embedded.into_iter().next())
    }

    /// What the backbone is fed for the view at the session's `t`: what the active DS's
    /// classifier was trained on (a paper head's: gray), else what the monitor reads.
    fn input_now(&self, s: &Session) -> Result<Input, ExecError> {
        Ok(match self.ds_switcher(s)? {
            Some((_, switcher)) => switcher.classifier().config().input,
            None => self.trainer.config().monitor().input,
        })
    }

    /// The active DS and its Switcher, when the policy is inside a DS window whose classifier
    /// is trained; `None` leaves the view to the part's monitor.
    fn ds_switcher(&self, s: &Session) -> Result<Option<(DsId, Arc<Switcher>)>, ExecError> {
        let g = s.policy.graph();
        let classifier = s
            .policy
            .active_ds()
            .and_then(|d| g.classifier(&d.id).map(|r| (d, r)));
        classifier
            .map(|(d, record)| Ok((d.id.clone(), self.switcher(d, record)?)))
            .transpose()
    }

    /// The judgement of the view at `t` — by the active DS's classifier inside its window,
    /// by the part's monitor elsewhere — and whether the view is unfamiliar.
    fn judge(
        &self,
        s: &Session,
        embedding: &Embedding,
        t: u32,
    ) -> Result<(Judgement, bool), ExecError> {
        let g = s.policy.graph().clone();
        let active = s.policy.active().clone();
        let mut judgement = Judgement::unjudged(Verdict::Continue);
        let Some((ds, switcher)) = self.ds_switcher(s)? else {
            let v = self.monitor(&g, &active)?.check(embedding, t as u64)?;
            if !v.active {
                return Ok((judgement, false));
            }
            judgement.anomaly_score = v.score;
            judgement.threshold = v.threshold;
            return Ok((judgement, v.anomaly));
        };
        let decision = switcher.decide(embedding, t as u64)?;
        judgement.ds = Some(ds);
        judgement.labels = switcher.classifier().labels().to_vec();
        judgement.scores = decision.scores.clone();
        judgement.threshold = decision.threshold;
        judgement.anomaly_score = decision
            .anomaly_scores
            .iter()
            .copied()
            .fold(f32::NAN, f32::max);
        let mut anomalous = decision.anomaly;
        if switcher.classifier().config().recipe == Recipe::Ours {
            if let Some(v) = self.successors_verdict(&g, &judgement.labels, embedding, t)? {
                (anomalous, judgement.anomaly_score, judgement.threshold) =
                    (v.anomaly, v.score, v.threshold);
            }
        }
        // Once the user has approved a flagged view on this part (Refine), the view is
        // known to be fine: follow the classifier's best class even where the view is still
        // unfamiliar.
        let choice = if s.quiet.contains(&active) || !anomalous {
            decision.predicted
        } else {
            None
        };
        if let Some(succ) = choice {
            let p = PartId::new(succ.label).expect("labels are part ids");
            if p != active {
                judgement.verdict = Verdict::Switch(p);
            }
        }
        Ok((judgement, anomalous))
    }

    /// Inside a DS window, for our heads: whether the view is unfamiliar to every successor's
    /// monitor at `t` (the per-DS anomaly, by the monitor's rule, so one rule of
    /// unfamiliarity holds everywhere); the verdict of the successor it is most familiar to.
    /// `None` where no successor's monitor judges at `t` (the classifier's own gate decides).
    fn successors_verdict(
        &self,
        g: &TaskGraph,
        labels: &[String],
        embedding: &Embedding,
        t: u32,
    ) -> Result<Option<seeswitch_switcher::MonitorVerdict>, ExecError> {
        let mut best: Option<seeswitch_switcher::MonitorVerdict> = None;
        for label in labels {
            let Some(part) = PartId::new(label.clone())
                .ok()
                .filter(|p| g.part(p).is_some())
            else {
                continue;
            };
            let v = self.monitor(g, &part)?.check(embedding, t as u64)?;
            let margin = |v: &seeswitch_switcher::MonitorVerdict| v.score - v.threshold;
            if v.active && best.as_ref().is_none_or(|b| margin(&v) > margin(b)) {
                best = Some(v);
            }
        }
        Ok(best)
    }

    /// Records a switch the policy made on `judgement`, with the classifier's scores.
    fn log_switch(
        &self,
        s: &mut Session,
        tracking: &Tracking,
        judgement: &Judgement,
        t: u32,
        seq: u64,
    ) -> Result<(), ExecError> {
        let (Some(from), Some(ds)) = (&tracking.switched_from, &judgement.ds) else {
            return Ok(());
        };
        s.switches += 1;
        let id = format!("{}/switch-{}", s.id, s.switches);
        let event = SessionEvent::SwitchDecided {
            t,
            from: from.clone(),
            to: tracking.active.clone(),
            ds: ds.clone(),
            labels: judgement.labels.clone(),
            scores: judgement.scores.clone(),
            seq,
        };
        self.log(s, id, event)
    }

    /// Teacher `by` approved the flagged view (Refine): go on; the rollout joins the training
    /// set when the session finishes, with `by` as the Refine's actor.
    pub fn approve(&self, s: &mut Session, by: &str) {
        if let Some(a) = s.pending.take() {
            s.approved.push((a, by.to_string()));
            s.quiet.push(s.policy.active().clone());
        }
        s.waiting = None;
        s.paused = false;
    }

    /// Teacher `by` dismissed the pending anomaly as a false alarm: go on, store that it was
    /// dismissed (by `by`), and aggregate nothing.
    pub fn dismiss(&self, s: &mut Session, by: &str) -> Result<(), ExecError> {
        let Some(anomaly) = s.pending.clone() else {
            return Ok(());
        };
        s.dismissed += 1;
        let meta = cmd_meta(format!("{}-dismiss-{}", s.id, s.dismissed), by, &s.id);
        let cmd = Command::DismissAnomaly {
            anomaly,
            rollout: None,
        };
        self.execute_for(s, cmd, &meta)?;
        s.pending = None;
        s.waiting = None;
        s.quiet.push(s.policy.active().clone());
        s.paused = false;
        Ok(())
    }

    /// Applies a teacher's answer to `s`; `true` when the session ends with it (Branch). An
    /// answer to an anomaly the session no longer waits on changes nothing.
    pub fn apply_answer(&self, s: &mut Session, answer: &TeacherAnswer) -> Result<bool, ExecError> {
        if s.pending.as_ref() != Some(&answer.anomaly) {
            return Ok(false);
        }
        self.log_answer(s, answer)?;
        tracing::info!(session = s.id, anomaly = %answer.anomaly, answer = answer.kind.name(), teacher = answer.teacher, "anomaly answered");
        match answer.kind {
            AnswerKind::Approve => self.approve(s, &answer.teacher),
            AnswerKind::Dismiss => self.dismiss(s, &answer.teacher)?,
            AnswerKind::Branch => {
                s.waiting = None;
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// A user command given in the robot's stream by its principal `by`: recorded after the
    /// steps before it (so a replay applies it where it was given), then applied. The id of
    /// the anomaly a flag raised.
    pub fn command(
        &self,
        s: &mut Session,
        command: UserCommand,
        by: &str,
    ) -> Result<Option<AnomalyId>, ExecError> {
        self.flush(s)?;
        let event = SessionEvent::UserCommanded {
            command,
            by: by.to_string(),
            next_seq: s.next_seq,
        };
        self.log(s, format!("{}/command-{}", s.id, s.logged), event)?;
        self.apply_command(s, command, by)
    }

    /// What a user command does: pause or go on (the robot holds while paused), approve with
    /// nothing pending (go on), or flag an anomaly the Switcher missed (it awaits a teacher).
    fn apply_command(
        &self,
        s: &mut Session,
        command: UserCommand,
        by: &str,
    ) -> Result<Option<AnomalyId>, ExecError> {
        match command {
            UserCommand::Pause => s.paused = true,
            UserCommand::Continue => s.paused = false,
            UserCommand::Approve => self.approve(s, by),
            UserCommand::Flag => return self.raise(s, f32::NAN, f32::NAN).map(Some),
        }
        Ok(None)
    }

    /// Runs a task command session `s` causes (an anomaly raised or dismissed); a replay runs
    /// none, as it appends nothing.
    fn execute_for(&self, s: &Session, cmd: Command, meta: &CommandMeta) -> Result<(), ExecError> {
        if !s.replaying {
            self.tasks.execute(&s.task, cmd, meta)?;
        }
        Ok(())
    }

    /// Raises an anomaly at the session's current part and time; it awaits a teacher.
    fn raise(&self, s: &mut Session, score: f32, threshold: f32) -> Result<AnomalyId, ExecError> {
        s.anomalies += 1;
        let id = AnomalyId::new(format!("{}-a{}", s.id, s.anomalies))
            .expect("session ids are valid ids");
        let cmd = Command::RaiseAnomaly {
            anomaly: id.clone(),
            part: s.policy.active().clone(),
            t: s.policy.t(),
            score: if score.is_finite() { score } else { 0.0 },
            rollout: None,
        };
        let meta = cmd_meta(format!("{}-raise-{}", s.id, s.anomalies), &s.robot, &s.id);
        self.execute_for(s, cmd, &meta)?;
        s.pending = Some(id.clone());
        s.waiting = Some(WaitingAnomaly {
            task: s.task.clone(),
            session: s.id.clone(),
            robot: s.robot.clone(),
            anomaly: id.clone(),
            part: s.policy.active().clone(),
            t: s.policy.t(),
            score,
            threshold,
            raised_at_us: now_us(),
            frame: None,
            nearest: Vec::new(),
            robot_away: false,
            order: 0,
        });
        Ok(id)
    }

    /// Ends the session: stores its rollout, aggregates it where the user approved (Refine),
    /// records `ExecutionFinished`, and returns the rollout's id and the DSs whose classifiers
    /// should be retrained.
    pub fn finish(
        &self,
        mut s: Session,
        outcome: SessionOutcome,
        reason: &str,
    ) -> Result<(Option<RecordingId>, Vec<DsId>), ExecError> {
        let stored = self
            .flush(&mut s)
            .and_then(|()| self.check_held(&s))
            .and_then(|()| self.store_rollout(&s));
        let (rollout, retrain) = match stored {
            Ok(r) => r,
            Err(e) => {
                self.detach(&s.id);
                return Err(e);
            }
        };
        let finished = SessionEvent::ExecutionFinished {
            outcome,
            reason: reason.to_string(),
            steps: s.next_seq,
            t: s.policy.t(),
            final_part: s.policy.active().clone(),
            rollout: rollout.clone(),
            anomalies: s.anomalies,
        };
        let id = format!("{}/finished", s.id);
        let logged = self.log(&mut s, id, finished);
        self.detach(&s.id);
        logged?;
        tracing::info!(session = s.id, outcome = outcome.name(), "session finished");
        Ok((rollout, retrain))
    }

    /// Stores the rollout of `s` (if any timestep was reached) and the Refines it carries.
    fn store_rollout(&self, s: &Session) -> Result<(Option<RecordingId>, Vec<DsId>), ExecError> {
        let rollout = Rollout {
            task: &s.task,
            session: &s.id,
            robot: &s.robot,
            part: s.policy.active().clone(),
            samples: &s.rollout,
            approved: &s.approved,
            frames: &s.frames,
        };
        self.record_rollout(&rollout)
    }

    /// Stores a session's rollout (its frames already blobs) and the Refines it carries, with
    /// ids derived from the session id: a retry, or a second closing, writes nothing twice.
    fn record_rollout(
        &self,
        r: &Rollout<'_>,
    ) -> Result<(Option<RecordingId>, Vec<DsId>), ExecError> {
        if r.samples.is_empty() {
            return Ok((None, Vec::new()));
        }
        let id =
            RecordingId::new(format!("{}-rollout", r.session)).expect("session ids are valid ids");
        let frames = r.frames.values().map(Vec::as_slice);
        let stored = store_recording(
            &*self.blobs,
            id.clone(),
            Modality::Scripted,
            r.samples,
            frames,
        )?;
        let recording = stored.recording;
        let mut meta = cmd_meta(format!("{}-rollout", r.session), r.robot, r.session);
        meta.blob_refs = stored.blob_refs;
        let part = r.part.clone();
        self.tasks
            .execute(r.task, Command::RecordRollout { recording, part }, &meta)?;
        let mut retrain = Vec::new();
        for (i, (a, teacher)) in r.approved.iter().enumerate() {
            let out = self.tasks.execute(
                r.task,
                Command::DismissAnomaly {
                    anomaly: a.clone(),
                    rollout: Some(id.clone()),
                },
                &cmd_meta(format!("{}-refine-{i}", r.session), teacher, r.session),
            )?;
            for ds in seeswitch_domain::graph::stale_classifiers(&out.events) {
                if !retrain.contains(&ds) {
                    retrain.push(ds);
                }
            }
        }
        tracing::info!(
            session = r.session,
            samples = r.samples.len(),
            "rollout stored"
        );
        Ok((Some(id), retrain))
    }

    /// Retrains `ds` on the latest graph and appends `SwitcherRetrained`. Meant for a
    /// background task: execution never waits for it. Idempotent per graph version, and
    /// nothing is trained where the graph's classifier was trained on the same set already
    /// (a command retried on another server schedules its retraining there again), or where
    /// another server of the fleet claimed this retraining. The classifier trained, if this
    /// server trained it or the graph has it current.
    pub fn retrain(&self, task: &TaskId, ds: &DsId) -> Result<Option<Digest>, ExecError> {
        let g = self.tasks.projection().graph(task.as_str(), AsOf::Latest)?;
        if self.trainer.is_current(&g, ds)? {
            let current = g.classifier(ds).expect("a current classifier exists");
            tracing::info!(task = %task, ds = %ds, classifier = %current.classifier, "switcher already trained on this set; not training again");
            return Ok(Some(current.classifier));
        }
        let work = format!("retrain {task} {ds} v{}", g.version());
        if !self.fleet.claim(&work) {
            tracing::info!(task = %task, ds = %ds, version = g.version(), "another server retrains this classifier");
            return Ok(None);
        }
        let trained = self.train_and_record(task, ds, &g);
        if trained.is_err() {
            self.fleet.release(&work); // for a retry, here or elsewhere
        }
        trained.map(Some)
    }

    /// Trains the classifier of `ds` on `g` and appends its `SwitcherRetrained`.
    fn train_and_record(
        &self,
        task: &TaskId,
        ds: &DsId,
        g: &TaskGraph,
    ) -> Result<Digest, ExecError> {
        let started = Instant::now();
        let retrained = self.trainer.retrain(g, ds)?;
        let (record, blobs) = (retrained.record, retrained.blobs);
        let digest = record.classifier;
        // Event ids are global: the task is part of the id, as two tasks may both have a `ds1`.
        let meta = CommandMeta {
            blob_refs: blobs,
            ..cmd_meta(
                format!("retrain-{task}-{ds}-v{}", g.version()),
                SWITCHER_ACTOR,
                "",
            )
        };
        self.tasks
            .execute(task, Command::RecordRetraining(Box::new(record)), &meta)?;
        tracing::info!(task = %task, ds = %ds, classifier = %digest, ms = started.elapsed().as_millis() as u64, "switcher retrained");
        Ok(digest)
    }
}

/// Where the next event of a session's record goes: its stream, actor, and version.
struct RecordAt<'a> {
    session: &'a str,
    actor: &'a str,
    /// Events in the record so far.
    logged: u64,
}

/// What a session's rollout is made of, from a live session or from its record.
struct Rollout<'a> {
    task: &'a TaskId,
    session: &'a str,
    robot: &'a str,
    /// The part active at the end: the rollout's part.
    part: PartId,
    samples: &'a [Sample],
    /// Anomalies a teacher approved, with the teacher.
    approved: &'a [(AnomalyId, String)],
    /// Frames not yet stored, by digest (none when the session's record stored them).
    frames: &'a BTreeMap<Digest, Vec<u8>>,
}

/// Whether an unfamiliar view may raise an anomaly: only where the user could answer with a
/// Branch (a DS needs an incoming part, so not at the first timestep of a part that starts
/// the task, the root at t = 0), at the reference (a view taken on the way to it is not the
/// scene at `t`; Algorithm 1 advances `t` there too), and not on a part whose view the user
/// has approved (Refine).
fn may_raise(s: &Session, o: &Observed) -> bool {
    let g = s.policy.graph();
    let active = s.policy.active();
    let part = g.part(active).expect("active part is in the graph");
    let can_branch = s.policy.t() > part.offset || g.ds_at_start_of(active).is_some();
    can_branch && s.policy.at_reference(&o.pose) && !s.quiet.contains(active)
}

/// The view at `t` was reached: it is the rollout's sample at task time `t`.
fn take_sample(s: &mut Session, frame: Digest, o: Observed) {
    if !s.replaying {
        // A replay stores no rollout: it keeps no frames for one.
        s.frames.entry(frame).or_insert(o.frame);
    }
    s.rollout.push(Sample {
        t: s.rollout.len() as u32,
        pose: o.pose,
        gripper: o.gripper,
        frame,
    });
}

/// Now, µs since the Unix epoch.
fn now_us() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as i64)
}
