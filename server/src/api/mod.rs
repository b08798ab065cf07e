//! gRPC services (`seeswitch.v1`): the transport adapts to the store and the domain, never the
//! other way round. Each service is a small struct over shared state.

mod history;
mod status;

pub use history::HistoryService;
pub use status::store_status;

use std::sync::Arc;

use crate::store::EventStore;

/// Largest gRPC message accepted or sent: a demonstration chunk with its frames fits.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Serves every service on a bound listener until `shutdown` resolves; in-flight calls finish
/// first. (The caller binds, so it can report a taken port and tests can bind port 0.)
pub async fn serve(
    store: Arc<dyn EventStore>,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    use seeswitch_proto::v1::history_server::HistoryServer;
    let history = HistoryServer::new(HistoryService::new(store))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    tonic::transport::Server::builder()
        .add_service(history)
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            shutdown,
        )
        .await
}
