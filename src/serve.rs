//! `seeswitch serve`: the gRPC server on an embedded sled store.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use seeswitch_server::store::{EventStore, SledStore, StoreOptions};

/// Options of `serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// Directory of the store (created if missing).
    #[arg(long)]
    pub store: PathBuf,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
}

/// Runs the server until Ctrl-C or SIGTERM.
pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    let store = Arc::new(
        SledStore::open(&a.store, StoreOptions::default())
            .with_context(|| format!("opening the store in {}", a.store.display()))?,
    );
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("cannot listen on {}: is another server running there?", a.listen))?;
        tracing::info!(addr = %a.listen, store = %a.store.display(), head = store.head(), "serving");
        seeswitch_server::api::serve(store, listener, shutdown_signal()).await?;
        tracing::info!("stopped");
        anyhow::Ok(())
    })
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("installing a SIGTERM handler cannot fail on Unix");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        _ = term.recv() => {},
    }
}
