//! Signing in with a client certificate. On a mutual-TLS server the console asks each
//! browser for a certificate signed by the server's client CA; one naming a principal (its
//! `seeswitch:principal:` URI, as `seeswitch cert client` writes) signs that person in
//! without a token. The session holds the principal's name, is good only on a connection
//! presenting the same certificate, and is re-authenticated on every request as a gRPC call
//! with that certificate is: a revoked principal is signed out at once.

use std::sync::Arc;

use axum::extract::{Form, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::Response;
use axum::Extension;
use tokio_rustls::rustls::pki_types::CertificateDer;

use crate::signin::{self, Credential};
use crate::Console;

/// The principal the connection's verified client certificate names, if it names one.
/// Every request of a TLS connection carries it; a plaintext console has none.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ClientCertificate(pub Option<String>);

impl ClientCertificate {
    /// The principal `certificates` (the peer's chain, its own first) name.
    pub fn of_connection(certificates: Option<&[CertificateDer<'_>]>) -> Self {
        let Some(leaf) = certificates.and_then(|c| c.first()) else {
            return ClientCertificate(None);
        };
        match seeswitch_server::principals::certificate_principal(leaf) {
            Ok(name) => ClientCertificate(name),
            Err(e) => {
                tracing::info!(error = %e, "a console client certificate names no principal");
                ClientCertificate(None)
            }
        }
    }

    /// The principal named.
    pub fn named(&self) -> Option<&str> {
        self.0.as_deref()
    }

    /// The principal named, from a handler's extension.
    pub fn of(extension: Option<&Extension<ClientCertificate>>) -> Option<&str> {
        extension.and_then(|Extension(c)| c.named())
    }
}

/// `POST /signin/certificate`: the connection's certificate becomes a session (the form's
/// token, if any, is not read).
pub async fn sign_in(
    State(console): State<Arc<Console>>,
    certificate: Option<Extension<ClientCertificate>>,
    headers: HeaderMap,
    Form(form): Form<signin::SignIn>,
) -> Response {
    let Some(name) = ClientCertificate::of(certificate.as_ref()) else {
        return signin::refused(
            &console,
            certificate.as_ref(),
            "this connection presents no client certificate naming a principal: sign in with \
             your token, or have an admin make you one (`seeswitch cert client --name NAME`) \
             and import it into the browser",
            StatusCode::UNAUTHORIZED,
        );
    };
    signin::open_session(
        &console,
        (&headers, &form.nonce, certificate.as_ref()),
        Credential::Certificate(name.to_string()),
    )
}
