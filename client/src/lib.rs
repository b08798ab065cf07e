//! See & Switch client library: typed clients of the `seeswitch.v1` services.
//!
//! The executor (robot backends, input modalities) will live here too; for now it holds the
//! history client auditors and replay tools use.

pub mod history;

pub use history::HistoryClient;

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
    /// The server answered with an error status.
    #[error("server said {}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
}
