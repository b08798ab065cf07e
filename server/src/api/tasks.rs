//! The Tasks service: create, list, read (also as of the past) and diff task graphs.

use seeswitch_proto::v1::{
    get_graph_request::AsOf as PbAsOf, tasks_server, CreateTaskRequest, DiffGraphRequest,
    GetGraphRequest, Graph, GraphDiff, ListTasksRequest, ListTasksResponse, TaskSummary,
};
use tonic::{Request, Response, Status};

use super::convert::{actor_of, command_id, diff_to_pb, graph_to_pb, task_id};
use super::status::{projection_status, store_status, task_status};
use super::{blocking, AppState};
use crate::projection::AsOf;
use crate::tasks::CommandMeta;
use seeswitch_domain::graph::{Command, DEFAULT_WINDOW};

/// Serves `seeswitch.v1.Tasks`.
pub struct TasksService {
    state: AppState,
}

impl TasksService {
    /// The service over `state`.
    pub fn new(state: AppState) -> Self {
        TasksService { state }
    }
}

#[tonic::async_trait]
impl tasks_server::Tasks for TasksService {
    async fn create_task(
        &self,
        req: Request<CreateTaskRequest>,
    ) -> Result<Response<Graph>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let task = task_id(r.task)?;
        let meta = CommandMeta {
            command_id: command_id(r.command_id)?,
            actor,
            correlation_id: String::new(),
            expected_version: None,
            blob_refs: vec![],
        };
        let e = if r.context_window == 0 {
            DEFAULT_WINDOW
        } else {
            r.context_window
        };
        let tasks = self.state.tasks.clone();
        let out = blocking(move || {
            tasks
                .execute(
                    &task,
                    Command::CreateTask {
                        name: r.name,
                        context_window: e,
                    },
                    &meta,
                )
                .map_err(task_status)
        })
        .await?;
        Ok(Response::new(graph_to_pb(&out.graph)))
    }

    async fn list_tasks(
        &self,
        _req: Request<ListTasksRequest>,
    ) -> Result<Response<ListTasksResponse>, Status> {
        let store = self.state.store.clone();
        let streams = blocking(move || store.streams().map_err(store_status)).await?;
        Ok(Response::new(ListTasksResponse {
            tasks: streams
                .into_iter()
                // `$`-streams are the system's (principals, session records), not tasks.
                .filter(|(stream, _)| !crate::principals::is_system_stream(stream))
                .map(|(task, last)| TaskSummary {
                    task,
                    version: last + 1,
                })
                .collect(),
        }))
    }

    async fn get_graph(&self, req: Request<GetGraphRequest>) -> Result<Response<Graph>, Status> {
        let r = req.into_inner();
        let task = task_id(r.task)?;
        let as_of = match r.as_of {
            None => AsOf::Latest,
            Some(PbAsOf::Version(v)) => AsOf::Version(v),
            Some(PbAsOf::TimeUs(t)) => AsOf::Time(t),
        };
        let tasks = self.state.tasks.clone();
        let g = blocking(move || {
            tasks
                .projection()
                .graph(task.as_str(), as_of)
                .map_err(projection_status)
        })
        .await?;
        Ok(Response::new(graph_to_pb(&g)))
    }

    async fn diff_graph(
        &self,
        req: Request<DiffGraphRequest>,
    ) -> Result<Response<GraphDiff>, Status> {
        let r = req.into_inner();
        let task = task_id(r.task)?;
        if r.from_version > r.to_version {
            return Err(Status::invalid_argument(format!(
                "from_version {} is after to_version {}: give the older version first",
                r.from_version, r.to_version
            )));
        }
        let tasks = self.state.tasks.clone();
        let d = blocking(move || {
            tasks
                .projection()
                .diff(task.as_str(), r.from_version, r.to_version)
                .map_err(projection_status)
        })
        .await?;
        Ok(Response::new(diff_to_pb(&d)))
    }
}
