//! See & Switch client library: typed clients of the `seeswitch.v1` services.
//!
//! The executor drives a [`Robot`] through an execution session; the teaching client creates
//! tasks and streams demonstrations; the history client reads and follows the log.

pub mod execute;
pub mod history;
pub mod teach;

pub use execute::{Answer, ExecutionReport, Executor, Robot, Sensed, User};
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
