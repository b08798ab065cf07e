//! See & Switch client library: typed clients of the `seeswitch.v1` services.
//!
//! The executor drives a [`Robot`] through an execution session; the teaching client creates
//! tasks and streams demonstrations; the history client reads and follows the log.

pub mod execute;
pub mod history;
pub mod teach;

pub use execute::{Answer, ExecutionReport, Executor, Reconnect, Robot, Sensed, User};
pub use history::HistoryClient;
pub use teach::{GraphAt, TeachClient};

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Could not reach the server.
    #[error("cannot connect to {addr}: {source} (is `seeswitch serve` running there?)")]
    Connect {
        /// The address tried.
        addr: String,
        /// The transport's error.
        #[source]
        source: tonic::transport::Error,
    },
    /// A malformed argument (address, actor).
    #[error("{0}")]
    Invalid(String),
    /// The robot failed (sensing or commanding).
    #[error("robot: {0}")]
    Robot(Box<dyn std::error::Error + Send + Sync>),
    /// The server answered with an error status.
    #[error("server said {}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
}

/// Connects to `addr` and checks `actor`, the identity every call of the client carries.
pub(crate) async fn connect(
    addr: String,
    actor: &str,
) -> Result<
    (
        tonic::transport::Channel,
        tonic::metadata::MetadataValue<tonic::metadata::Ascii>,
    ),
    ClientError,
> {
    let channel = tonic::transport::Channel::from_shared(addr.clone())
        .map_err(|e| ClientError::Invalid(format!("address {addr:?}: {e}")))?
        .connect()
        .await
        .map_err(|source| ClientError::Connect { addr, source })?;
    let actor = actor
        .parse()
        .map_err(|_| ClientError::Invalid(format!("actor {actor:?} must be printable ASCII")))?;
    Ok((channel, actor))
}
