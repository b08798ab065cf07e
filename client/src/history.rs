//! The History client: read and follow the log.

use seeswitch_proto::v1::history_client::HistoryClient as Raw;
use seeswitch_proto::v1::{ReadAllRequest, ReadStreamRequest, StoredEvent, SubscribeRequest};
use tonic::transport::Channel;

use crate::ClientError;

/// A connected History client.
#[derive(Clone)]
pub struct HistoryClient {
    raw: Raw<Channel>,
}

impl HistoryClient {
    /// Connects to a server, e.g. `http://127.0.0.1:50051`.
    pub async fn connect(addr: impl Into<String>) -> Result<Self, ClientError> {
        let addr = addr.into();
        let raw = Raw::connect(addr.clone())
            .await
            .map_err(|source| ClientError::Connect { addr, source })?;
        Ok(HistoryClient { raw })
    }

    /// Up to `max` events of all streams from `from`, and the log's head.
    pub async fn read_all(&mut self, from: u64, max: u32) -> Result<(Vec<StoredEvent>, u64), ClientError> {
        let r = self
            .raw
            .read_all(ReadAllRequest { from_position: from, max })
            .await?
            .into_inner();
        Ok((r.events, r.head))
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
}
