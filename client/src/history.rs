//! The History client: read and follow the log.

use crate::{ClientError, Connection, Endpoint};
use seeswitch_proto::v1::history_client::HistoryClient as Raw;
use seeswitch_proto::v1::{
    AuditEntry, AuditRequest, ExportChunk, ExportRequest, ReadAllRequest, ReadStreamRequest,
    StoredEvent, SubscribeRequest,
};

/// A connected History client (the principal needs the auditor or admin role; a teacher may
/// read [`audit`](Self::audit)).
#[derive(Clone)]
pub struct HistoryClient {
    raw: Raw<Connection>,
}

impl HistoryClient {
    /// Connects to `endpoint` as its principal.
    pub async fn connect(endpoint: &Endpoint) -> Result<Self, ClientError> {
        Ok(HistoryClient {
            raw: Raw::new(crate::connect(endpoint).await?),
        })
    }

    /// Up to `max` events of all streams from `from`, and the log's head.
    pub async fn read_all(
        &mut self,
        from: u64,
        max: u32,
    ) -> Result<(Vec<StoredEvent>, u64), ClientError> {
        let r = self
            .raw
            .read_all(ReadAllRequest {
                from_position: from,
                max,
            })
            .await?
            .into_inner();
        Ok((r.events, r.head))
    }

    /// A session or task exported by the server, file by file (`History.Export`).
    pub async fn export(
        &mut self,
        req: ExportRequest,
    ) -> Result<tonic::Streaming<ExportChunk>, ClientError> {
        Ok(self.raw.export(req).await?.into_inner())
    }

    /// Up to `max` events of `stream` from version `from`.
    pub async fn read_stream(
        &mut self,
        stream: &str,
        from: u64,
        backward: bool,
        max: u32,
    ) -> Result<Vec<StoredEvent>, ClientError> {
        let r = self
            .raw
            .read_stream(ReadStreamRequest {
                stream: stream.to_string(),
                from_version: from,
                backward,
                max,
            })
            .await?
            .into_inner();
        Ok(r.events)
    }

    /// Follows all streams (`stream` empty) or one, from `from`: catch-up, then live.
    pub async fn subscribe(
        &mut self,
        stream: &str,
        from: u64,
    ) -> Result<tonic::Streaming<StoredEvent>, ClientError> {
        Ok(self
            .raw
            .subscribe(SubscribeRequest {
                from_position: from,
                stream: stream.to_string(),
            })
            .await?
            .into_inner())
    }

    /// The task events as people read them, filtered as `request` asks: up to the head, or
    /// live with `follow`.
    pub async fn audit(
        &mut self,
        request: AuditRequest,
    ) -> Result<tonic::Streaming<AuditEntry>, ClientError> {
        Ok(self.raw.audit(request).await?.into_inner())
    }

    /// Replays session `request.session` through the policy and the Switcher as of a graph
    /// version: one entry per recorded step as it is decided, then the summary.
    pub async fn replay_session(
        &mut self,
        request: seeswitch_proto::v1::ReplayRequest,
    ) -> Result<tonic::Streaming<seeswitch_proto::v1::ReplayEntry>, ClientError> {
        Ok(self.raw.replay_session(request).await?.into_inner())
    }

    /// One page of the recorded sessions of `task` (empty: every task's) whose ids sort
    /// after `after`.
    pub async fn list_sessions(
        &mut self,
        task: &str,
        after: &str,
    ) -> Result<seeswitch_proto::v1::ListSessionsResponse, ClientError> {
        let request = seeswitch_proto::v1::ListSessionsRequest {
            task: task.to_string(),
            after: after.to_string(),
            max: 0,
        };
        Ok(self.raw.list_sessions(request).await?.into_inner())
    }
}
