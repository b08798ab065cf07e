//! The teaching client: create tasks, stream demonstrations and rollouts, handle anomalies,
//! and read graphs (latest, as of the past, diffs).

use seeswitch_proto::v1::{
    get_graph_request::AsOf, recording_chunk::Chunk, tasks_client::TasksClient,
    teaching_client::TeachingClient, AnomalyRequest, AnswerAnomalyRequest, AnswerAnomalyResponse,
    AnswerKind, CreateTaskRequest, DiffGraphRequest, DismissAnomalyRequest, GetGraphRequest, Graph,
    GraphDiff, ListTasksRequest, RaiseAnomalyRequest, RecordingChunk, RecordingHeader, Sample,
    TaskSummary, WaitingAnomaly, WatchAnomaliesRequest,
};
use tonic::Request;

use crate::{ClientError, Connection, Endpoint};

/// A connected teaching client acting as one principal (the server records it as the actor
/// of every event it causes).
#[derive(Clone)]
pub struct TeachClient {
    tasks: TasksClient<Connection>,
    teaching: TeachingClient<Connection>,
}

/// Which state of a graph to read.
#[derive(Debug, Clone, Copy)]
pub enum GraphAt {
    /// The latest.
    Latest,
    /// After the first n events.
    Version(u64),
    /// As of a time, µs since the Unix epoch.
    TimeUs(i64),
}

impl TeachClient {
    /// Connects to `endpoint` as its principal (e.g. `teacher:alice`).
    pub async fn connect(endpoint: &Endpoint) -> Result<Self, ClientError> {
        let channel = crate::connect(endpoint).await?;
        Ok(TeachClient {
            tasks: TasksClient::new(channel.clone()).max_decoding_message_size(16 << 20),
            teaching: TeachingClient::new(channel).max_encoding_message_size(16 << 20),
        })
    }

    /// Creates a task; `context_window` 0 means the paper's default `e = 10`.
    pub async fn create_task(
        &mut self,
        task: &str,
        name: &str,
        context_window: u32,
        command_id: &str,
    ) -> Result<Graph, ClientError> {
        let r = Request::new(CreateTaskRequest {
            task: task.into(),
            name: name.into(),
            context_window,
            command_id: command_id.into(),
        });
        Ok(self.tasks.create_task(r).await?.into_inner())
    }

    /// Every task with its latest version.
    pub async fn list_tasks(&mut self) -> Result<Vec<TaskSummary>, ClientError> {
        Ok(self
            .tasks
            .list_tasks(Request::new(ListTasksRequest {}))
            .await?
            .into_inner()
            .tasks)
    }

    /// A task's graph.
    pub async fn graph(&mut self, task: &str, at: GraphAt) -> Result<Graph, ClientError> {
        let as_of = match at {
            GraphAt::Latest => None,
            GraphAt::Version(v) => Some(AsOf::Version(v)),
            GraphAt::TimeUs(t) => Some(AsOf::TimeUs(t)),
        };
        let r = Request::new(GetGraphRequest {
            task: task.into(),
            as_of,
        });
        Ok(self.tasks.get_graph(r).await?.into_inner())
    }

    /// What changed between two versions, and who changed it.
    pub async fn diff(
        &mut self,
        task: &str,
        from_version: u64,
        to_version: u64,
    ) -> Result<GraphDiff, ClientError> {
        let r = Request::new(DiffGraphRequest {
            task: task.into(),
            from_version,
            to_version,
        });
        Ok(self.tasks.diff_graph(r).await?.into_inner())
    }

    /// Streams a demonstration (initial, or a recovery when `header.anomaly` is set).
    pub async fn record_demonstration(
        &mut self,
        header: RecordingHeader,
        samples: Vec<Sample>,
    ) -> Result<Graph, ClientError> {
        let r = Request::new(tokio_stream::iter(chunks(header, samples)));
        Ok(self.teaching.record_demonstration(r).await?.into_inner())
    }

    /// Streams an execution rollout of `header.part`.
    pub async fn record_rollout(
        &mut self,
        header: RecordingHeader,
        samples: Vec<Sample>,
    ) -> Result<Graph, ClientError> {
        let r = Request::new(tokio_stream::iter(chunks(header, samples)));
        Ok(self.teaching.record_rollout(r).await?.into_inner())
    }

    /// Flags an anomaly.
    pub async fn raise_anomaly(&mut self, req: RaiseAnomalyRequest) -> Result<Graph, ClientError> {
        let r = Request::new(req);
        Ok(self.teaching.raise_anomaly(r).await?.into_inner())
    }

    /// Confirms an anomaly (the recovery follows as a demonstration naming it).
    pub async fn confirm_anomaly(&mut self, req: AnomalyRequest) -> Result<Graph, ClientError> {
        let r = Request::new(req);
        Ok(self.teaching.confirm_anomaly(r).await?.into_inner())
    }

    /// Approves continuing: Refine with the anomaly's rollout.
    pub async fn dismiss_anomaly(
        &mut self,
        req: DismissAnomalyRequest,
    ) -> Result<Graph, ClientError> {
        let r = Request::new(req);
        Ok(self.teaching.dismiss_anomaly(r).await?.into_inner())
    }

    /// Answers an anomaly a robot's session waits on; the answer reaches the robot's stream.
    pub async fn answer_anomaly(
        &mut self,
        task: &str,
        anomaly: &str,
        kind: AnswerKind,
    ) -> Result<AnswerAnomalyResponse, ClientError> {
        let r = Request::new(AnswerAnomalyRequest {
            task: task.into(),
            anomaly: anomaly.into(),
            kind: kind as i32,
        });
        Ok(self.teaching.answer_anomaly(r).await?.into_inner())
    }

    /// The anomalies sessions wait on (of `task`; empty: every task): those waiting now,
    /// then each as it is raised.
    pub async fn watch_anomalies(
        &mut self,
        task: &str,
    ) -> Result<tonic::Streaming<WaitingAnomaly>, ClientError> {
        let r = Request::new(WatchAnomaliesRequest { task: task.into() });
        Ok(self.teaching.watch_anomalies(r).await?.into_inner())
    }
}

fn chunks(header: RecordingHeader, samples: Vec<Sample>) -> Vec<RecordingChunk> {
    std::iter::once(Chunk::Header(header))
        .chain(samples.into_iter().map(Chunk::Sample))
        .map(|c| RecordingChunk { chunk: Some(c) })
        .collect()
}
