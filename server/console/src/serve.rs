//! Serving the console on its own listener: plaintext (loopback development), or TLS with the
//! gRPC server's certificate and key (then its cookies are `Secure`). On a mutual-TLS server
//! the console asks browsers for a client certificate signed by the same CA, without
//! requiring one: a person whose certificate names a principal may sign in with it
//! ([`crate::certificate`]), everyone else with their token.

use std::future::Future;
use std::sync::Arc;

use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::rustls::{RootCertStore, ServerConfig};
use tokio_rustls::TlsAcceptor;

use crate::certificate::ClientCertificate;

/// The certificate chain and key the console serves TLS with (PEM).
pub struct ConsoleTls {
    /// The certificate chain.
    pub cert_pem: Vec<u8>,
    /// Its private key.
    pub key_pem: Vec<u8>,
    /// The CA whose client certificates sign people in (the gRPC server's mutual-TLS CA).
    pub client_ca_pem: Option<Vec<u8>>,
}

/// Why the console could not be served.
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    /// The certificate or key do not parse, or do not match.
    #[error("the console's TLS certificate and key: {0}")]
    Tls(String),
    /// The listener failed.
    #[error("the console's listener: {0}")]
    Io(#[from] std::io::Error),
}

/// Serves `router` on `listener` until `shutdown` resolves: over TLS with `tls`, else
/// plaintext. Connections still open at shutdown are closed once their requests finish.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    tls: Option<ConsoleTls>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ConsoleError> {
    let Some(tls) = tls else {
        return Ok(axum::serve(listener, router)
            .with_graceful_shutdown(shutdown)
            .await?);
    };
    let acceptor = TlsAcceptor::from(Arc::new(server_config(&tls)?));
    tokio::pin!(shutdown);
    loop {
        let (tcp, peer) = tokio::select! {
            accepted = listener.accept() => accepted?,
            _ = &mut shutdown => return Ok(()),
        };
        let (acceptor, router) = (acceptor.clone(), router.clone());
        tokio::spawn(async move {
            let stream = match acceptor.accept(tcp).await {
                Ok(s) => s,
                Err(e) => {
                    tracing::debug!(%peer, error = %e, "console TLS handshake failed");
                    return;
                }
            };
            // Every request of the connection carries the principal its certificate names.
            let named = ClientCertificate::of_connection(stream.get_ref().1.peer_certificates());
            let service = TowerToHyperService::new(router.layer(axum::Extension(named)));
            let served = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new())
                .serve_connection(TokioIo::new(stream), service)
                .await;
            if let Err(e) = served {
                tracing::debug!(%peer, error = %e, "console connection ended with an error");
            }
        });
    }
}

fn server_config(tls: &ConsoleTls) -> Result<ServerConfig, ConsoleError> {
    let bad = |e: &dyn std::fmt::Display| ConsoleError::Tls(e.to_string());
    let certs = CertificateDer::pem_slice_iter(&tls.cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(&e))?;
    let key = PrivateKeyDer::from_pem_slice(&tls.key_pem).map_err(|e| bad(&e))?;
    let builder = ServerConfig::builder();
    let Some(ca) = &tls.client_ca_pem else {
        return builder
            .with_no_client_auth()
            .with_single_cert(certs, key)
            .map_err(|e| bad(&e));
    };
    let mut roots = RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(ca) {
        roots.add(c.map_err(|e| bad(&e))?).map_err(|e| bad(&e))?;
    }
    // Asked for, not required: a person without a certificate signs in with a token.
    let verifier = WebPkiClientVerifier::builder(Arc::new(roots))
        .allow_unauthenticated()
        .build()
        .map_err(|e| bad(&e))?;
    builder
        .with_client_cert_verifier(verifier)
        .with_single_cert(certs, key)
        .map_err(|e| bad(&e))
}
