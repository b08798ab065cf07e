//! The console: web pages served by `seeswitch serve --web ADDR` from the same process and
//! store as the gRPC services — teachers answer the anomalies robots wait on, auditors read
//! how a task was taught and look at its graph as of any version.
//!
//! * [`signin`]: people sign in with their token; sessions, cookies, CSRF;
//! * [`certificate`]: or with a client certificate naming their principal (mutual TLS);
//! * [`inbox`]: the anomalies sessions wait on, and the answers (Approve, Branch, Dismiss);
//! * [`history`]: the teaching history, filtered;
//! * [`graph`]: tasks and their graphs as of a version or a time, with a diff;
//! * [`sessions`]: the sessions running now and recorded, a session's frames and decisions,
//!   its MCAP;
//! * [`recordings`]: a demonstration's, recovery's or rollout's frames and metrics;
//! * [`frames`]: frames from the blob store;
//! * [`page`]: the HTML every page shares; [`serve`]: plaintext or TLS.
//!
//! Architecture Invariant: a console request acts as the signed-in person's principal,
//! re-authenticated from its token (or its connection's client certificate) on every request
//! (a revoked token or principal ends its sessions at once), and is authorised by the role the equivalent gRPC method needs in
//! `seeswitch_server::api::auth::allowed` — one table of roles for both. Robots cannot sign
//! in. Every form carries the session's CSRF token; cookies are `HttpOnly`,
//! `SameSite=Strict`, and `Secure` under TLS.

pub mod certificate;
pub mod frames;
pub mod graph;
pub mod history;
pub mod inbox;
pub mod page;
pub mod recordings;
pub mod serve;
pub mod sessions;
pub mod signin;

use std::sync::Arc;

use axum::routing::{get, post};
use axum::Router;
use seeswitch_server::api::AppState;

pub use serve::{serve, ConsoleTls};

/// What every page handler reads: the server's state and the signed-in sessions.
pub struct Console {
    /// The same state the gRPC services serve.
    pub state: AppState,
    /// Who is signed in.
    pub sessions: signin::Sessions,
    /// Whether the console is served over TLS (its cookies are then `Secure`).
    pub tls: bool,
}

/// Largest form body accepted, bytes: a token, ids and a CSRF token fit many times over.
pub const MAX_FORM_BYTES: usize = 16 << 10;

/// The console's routes over `state`.
pub fn router(state: AppState, tls: bool) -> Router {
    let console = Arc::new(Console {
        state,
        sessions: signin::Sessions::default(),
        tls,
    });
    Router::new()
        .route("/", get(page::home))
        .route("/console.css", get(page::css))
        .route("/console.js", get(page::script))
        .route("/signin", get(signin::form).post(signin::sign_in))
        .route("/signin/certificate", post(certificate::sign_in))
        .route("/signout", post(signin::sign_out))
        .route("/inbox", get(inbox::page))
        .route("/inbox/events", get(inbox::events))
        .route("/inbox/answer", post(inbox::answer))
        .route("/history", get(history::page))
        .route("/tasks", get(graph::tasks))
        .route("/tasks/{task}", get(graph::task))
        .route(
            "/tasks/{task}/recordings/{recording}",
            get(recordings::recording),
        )
        .route("/sessions", get(sessions::list))
        .route("/sessions/{id}", get(sessions::session))
        .route("/sessions/{id}/mcap", get(sessions::mcap))
        .route("/frames/{digest}", get(frames::frame))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_FORM_BYTES))
        .layer(axum::middleware::map_response(page::security_headers))
        .with_state(console)
}
