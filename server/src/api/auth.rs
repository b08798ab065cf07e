//! Authentication, authorisation and per-principal limits of every call, as one tower layer
//! in front of all `seeswitch.v1` services. A caller authenticates with a bearer token, or
//! with a client certificate naming its principal (mutual TLS), or both if they agree.
//!
//! Architecture Invariant: a `seeswitch.v1` call reaches its handler only with an
//! authenticated [`Principal`] in its extensions, holding a role [`allowed`] for its method;
//! handlers take the actor from there (`convert::actor_of`), never from the request.
//! Health and reflection are open (probes and `grpcurl list` carry no token).

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use seeswitch_proto::v1::UserCommandKind;
use tonic::Status;

use crate::metrics::Metrics;
use crate::principals::{self, AuthError, Principal, Principals, Role};

/// The roles that may call `path` (`/package.Service/Method`); `None`: no role may (an unknown
/// method is refused here, before routing, so probing names needs a valid token).
pub fn allowed(path: &str) -> Option<&'static [Role]> {
    use Role::*;
    const ANY: &[Role] = &[Robot, Teacher, Auditor, Admin];
    let (service, method) = path.strip_prefix("/seeswitch.v1.")?.split_once('/')?;
    Some(match (service, method) {
        ("Tasks", "CreateTask") => &[Teacher, Admin],
        ("Tasks", "ListTasks" | "GetGraph" | "DiffGraph") => ANY,
        (
            "Teaching",
            "RecordDemonstration"
            | "ConfirmAnomaly"
            | "DismissAnomaly"
            | "AnswerAnomaly"
            | "WatchAnomalies",
        ) => &[Teacher],
        ("Teaching", "RecordRollout" | "RaiseAnomaly") => &[Robot, Teacher],
        ("Execution", "Execute") => &[Robot],
        ("History", "ReadAll" | "ReadStream" | "Subscribe") => &[Auditor, Admin],
        ("History", "Audit" | "ReplaySession" | "ListSessions" | "Export") => {
            &[Auditor, Admin, Teacher]
        }
        ("Principals", _) | ("Admin", "Backup") => &[Admin],
        _ => return None,
    })
}

/// The roles that may send `command` inside an `Execution.Execute` stream: a robot raises,
/// pauses and continues; answering an anomaly (Refine, Branch) is a teacher's act.
pub fn allowed_in_stream(command: UserCommandKind) -> &'static [Role] {
    use Role::*;
    match command {
        UserCommandKind::Anomaly | UserCommandKind::Pause | UserCommandKind::Continue => &[Robot],
        UserCommandKind::Approve | UserCommandKind::Branch => &[Teacher],
        UserCommandKind::Unspecified => &[],
    }
}

/// Refuses `command` unless `principal` holds one of the roles it needs.
pub fn authorize_in_stream(principal: &Principal, command: UserCommandKind) -> Result<(), Status> {
    let needs = allowed_in_stream(command);
    if needs.iter().any(|r| principal.roles.contains(r)) {
        return Ok(());
    }
    Err(Status::permission_denied(format!(
        "{} may not send {} inside an execution stream (it needs the role {}): a robot raises \
         anomalies, and a teacher answers them through Teaching.AnswerAnomaly",
        principal.name,
        command.as_str_name(),
        needs
            .iter()
            .map(|r| r.name())
            .collect::<Vec<_>>()
            .join(" or "),
    )))
}

/// Whether `path` needs no token: the standard health and reflection services.
fn open(path: &str) -> bool {
    path.starts_with("/grpc.health.v1.Health/")
        || path.starts_with("/grpc.reflection.v1.ServerReflection/")
        || path.starts_with("/grpc.reflection.v1alpha.ServerReflection/")
}

/// Per-principal limits on calls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CallLimits {
    /// Sustained calls per second per principal (token bucket); 0: unlimited.
    pub requests_per_second: f64,
    /// Calls a principal may make at once above the sustained rate.
    pub burst: u32,
    /// Calls (streams included) one principal may have open at once; 0: unlimited.
    pub max_streams: u32,
}

impl Default for CallLimits {
    fn default() -> Self {
        CallLimits {
            requests_per_second: 200.0,
            burst: 400,
            max_streams: 64,
        }
    }
}

/// What the layer keeps per principal.
struct Usage {
    tokens: f64,
    refilled: Instant,
    open: u32,
}

/// The layer's shared state.
struct Gate {
    principals: Arc<Principals>,
    metrics: Arc<Metrics>,
    limits: CallLimits,
    usage: Mutex<HashMap<String, Usage>>,
}

/// An open call of a principal; frees its stream slot when the response ends.
struct Slot {
    gate: Arc<Gate>,
    name: String,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut usage = self.gate.usage.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(u) = usage.get_mut(&self.name) {
            u.open = u.open.saturating_sub(1);
        }
    }
}

/// What a call authenticated with: kept for the call's life, so an open stream is checked
/// again (a revoked principal's or token's streams end).
#[derive(Clone)]
struct Credential {
    token: Option<String>,
    certificate: Option<String>,
}

impl std::fmt::Debug for Credential {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the secret.
        f.debug_struct("Credential")
            .field("token", &self.token.as_ref().map(|_| "…"))
            .field("certificate", &self.certificate)
            .finish()
    }
}

/// How often an open call's credential is checked again.
const RECHECK_EVERY: Duration = Duration::from_secs(1);

impl Gate {
    /// The principal `credential` authenticates now.
    fn authenticate(&self, credential: &Credential) -> Result<Principal, Status> {
        let refused = |e: AuthError| match e {
            AuthError::Unavailable(_) => Status::unavailable(e.to_string()),
            _ => Status::unauthenticated(e.to_string()),
        };
        Ok(match (&credential.token, &credential.certificate) {
            (None, None) => return Err(Status::unauthenticated(
                "no credentials: send `authorization: Bearer <token>` (an admin issues tokens with `seeswitch principal add`), or on a mutual-TLS server a client certificate naming a principal (`seeswitch cert client --name NAME`)",
            )),
            (Some(token), None) => self.principals.authenticate(token).map_err(refused)?,
            (None, Some(name)) => self
                .principals
                .authenticate_certificate(name)
                .map_err(refused)?,
            // The token authenticates (expiry, revocation); the certificate must agree, so
            // a holder of one principal's certificate cannot act with another's token.
            (Some(token), Some(name)) => {
                let p = self.principals.authenticate(token).map_err(refused)?;
                if &p.name != name {
                    return Err(refused(AuthError::Mismatch {
                        certificate: name.clone(),
                        token: p.name,
                    }));
                }
                p
            }
        })
    }

    /// The caller of a request with `headers` to `path`, checked against roles and limits.
    /// `certificate` is the principal the connection's verified client certificate names.
    fn admit(
        &self,
        path: &str,
        headers: &http::HeaderMap,
        certificate: Option<String>,
    ) -> Result<(Principal, Credential), Status> {
        let credential = Credential {
            token: bearer(headers)?.map(str::to_string),
            certificate,
        };
        let principal = self.authenticate(&credential)?;
        let roles = allowed(path).ok_or_else(|| {
            Status::permission_denied(format!("{path} is not a method any role may call"))
        })?;
        if !roles.iter().any(|r| principal.roles.contains(r)) {
            let need: Vec<&str> = roles.iter().map(|r| r.name()).collect();
            let has: Vec<&str> = principal.roles.iter().map(|r| r.name()).collect();
            return Err(Status::permission_denied(format!(
                "{} (roles: {}) may not call {path}: it needs one of {}; ask an admin to grant it",
                principal.name,
                if has.is_empty() {
                    "none".into()
                } else {
                    has.join(", ")
                },
                need.join(", ")
            )));
        }
        Ok((principal, credential))
    }

    /// Takes one call of `name` out of its bucket and one stream slot.
    fn take(self: &Arc<Self>, name: &str) -> Result<Slot, Status> {
        let l = self.limits;
        let mut usage = self.usage.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        let u = usage.entry(name.to_string()).or_insert(Usage {
            tokens: f64::from(l.burst),
            refilled: now,
            open: 0,
        });
        if l.requests_per_second > 0.0 {
            let dt = now.duration_since(u.refilled).as_secs_f64();
            u.tokens = (u.tokens + dt * l.requests_per_second).min(f64::from(l.burst.max(1)));
            u.refilled = now;
            if u.tokens < 1.0 {
                let wait = Duration::from_secs_f64((1.0 - u.tokens) / l.requests_per_second);
                return Err(Status::resource_exhausted(format!(
                    "{name} is over its {} calls/s: retry in {} ms",
                    l.requests_per_second,
                    wait.as_millis().max(1)
                )));
            }
            u.tokens -= 1.0;
        }
        if l.max_streams > 0 && u.open >= l.max_streams {
            return Err(Status::resource_exhausted(format!(
                "{name} already has {} calls open (the limit): close one first",
                u.open
            )));
        }
        u.open += 1;
        Ok(Slot {
            gate: self.clone(),
            name: name.to_string(),
        })
    }
}

/// The token of `authorization: Bearer <token>`; `None` without that header.
fn bearer(headers: &http::HeaderMap) -> Result<Option<&str>, Status> {
    let Some(v) = headers.get(http::header::AUTHORIZATION) else {
        return Ok(None);
    };
    v.to_str()
        .ok()
        .and_then(|s| s.strip_prefix("Bearer "))
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(Some)
        .ok_or_else(|| {
            Status::unauthenticated("the authorization metadata must be `Bearer <token>`")
        })
}

/// The principal named by the client certificate of the connection `extensions` came on.
/// tonic puts the certificates there only on a TLS connection of a server with a client CA,
/// whose handshake has verified them against that CA (without one it asks for none).
fn certificate_principal(extensions: &http::Extensions) -> Result<Option<String>, Status> {
    use tonic::transport::server::{TcpConnectInfo, TlsConnectInfo};
    let certs = extensions
        .get::<TlsConnectInfo<TcpConnectInfo>>()
        .and_then(|i| i.peer_certs());
    // The first certificate is the client's own; the rest is its chain.
    let Some(leaf) = certs.as_ref().and_then(|c| c.first()) else {
        return Ok(None);
    };
    principals::certificate_principal(leaf).map_err(|e| Status::unauthenticated(e.to_string()))
}

/// The tower layer: wraps the router so every call passes the `Gate`.
#[derive(Clone)]
pub struct AuthLayer {
    gate: Arc<Gate>,
}

impl AuthLayer {
    /// Authenticates against `principals`, counts refusals into `metrics`, enforces `limits`.
    pub fn new(principals: Arc<Principals>, metrics: Arc<Metrics>, limits: CallLimits) -> Self {
        AuthLayer {
            gate: Arc::new(Gate {
                principals,
                metrics,
                limits,
                usage: Mutex::new(HashMap::new()),
            }),
        }
    }
}

impl<S> tower_layer::Layer<S> for AuthLayer {
    type Service = Auth<S>;

    fn layer(&self, inner: S) -> Auth<S> {
        Auth {
            inner,
            gate: self.gate.clone(),
        }
    }
}

/// The service [`AuthLayer`] makes.
#[derive(Clone)]
pub struct Auth<S> {
    inner: S,
    gate: Arc<Gate>,
}

type BoxFuture<T, E> = Pin<Box<dyn std::future::Future<Output = Result<T, E>> + Send>>;

impl<S, B> tower_service::Service<http::Request<B>> for Auth<S>
where
    S: tower_service::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>
        + Send
        + 'static,
    S::Future: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<B>) -> Self::Future {
        let path = req.uri().path().to_string();
        if open(&path) {
            return self.call_open(req);
        }
        // The directory read is an in-memory lookup unless the log moved (then one short
        // stream read), so it runs inline rather than on a blocking thread.
        let admitted = certificate_principal(req.extensions())
            .and_then(|certificate| self.gate.admit(&path, req.headers(), certificate))
            .and_then(|(p, c)| self.gate.take(&p.name).map(|slot| (p, c, slot)));
        let (principal, credential, slot) = match admitted {
            Ok(x) => x,
            Err(status) => {
                self.gate.metrics.refused();
                tracing::info!(%path, code = ?status.code(), reason = status.message(), "call refused");
                return Box::pin(async move { Ok(status.into_http()) });
            }
        };
        req.extensions_mut().insert(principal);
        let call = self.inner.call(req);
        let gate = self.gate.clone();
        Box::pin(async move {
            let mut response = call.await?;
            cap_message(response.headers_mut());
            // The slot lives as long as the response body: a stream holds it until it ends.
            let held = |body| Held::new(body, slot, gate, Some(credential));
            Ok(response.map(|body| tonic::body::Body::new(held(body))))
        })
    }
}

/// Longest `grpc-message` sent, in bytes (percent-encoded): well inside clients' header
/// limits, whatever a handler's message quotes.
const MAX_STATUS_MESSAGE: usize = 2048;

/// Cuts an over-long `grpc-message` in `headers` (outside any `%XX` escape) and says so.
fn cap_message(headers: &mut http::HeaderMap) {
    let Some(message) = headers.get("grpc-message") else {
        return;
    };
    let bytes = message.as_bytes();
    if bytes.len() <= MAX_STATUS_MESSAGE {
        return;
    }
    let mut cut = MAX_STATUS_MESSAGE;
    // Back off to the start of an escape the cut would split.
    if let Some(p) = bytes[cut - 2..cut].iter().position(|&b| b == b'%') {
        cut = cut - 2 + p;
    }
    let mut capped = bytes[..cut].to_vec();
    capped.extend_from_slice(b"%E2%80%A6 (message cut)");
    if let Ok(v) = http::HeaderValue::from_bytes(&capped) {
        headers.insert("grpc-message", v);
    }
}

/// The usage bucket every unauthenticated call (health, reflection) shares: probes need no
/// token, but together they get one principal's rate and open streams, so idle
/// `Health.Watch` streams cannot pile up without bound.
const ANONYMOUS: &str = "$anonymous";

impl<S> Auth<S> {
    /// An open call (health, reflection): limited as one shared principal, never rechecked.
    fn call_open<B>(
        &mut self,
        req: http::Request<B>,
    ) -> BoxFuture<http::Response<tonic::body::Body>, S::Error>
    where
        S: tower_service::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>
            + Send
            + 'static,
        S::Future: Send + 'static,
    {
        let slot = match self.gate.take(ANONYMOUS) {
            Ok(slot) => slot,
            Err(status) => {
                self.gate.metrics.refused();
                return Box::pin(async move { Ok(status.into_http()) });
            }
        };
        let call = self.inner.call(req);
        let gate = self.gate.clone();
        Box::pin(async move {
            let response = call.await?;
            Ok(response.map(|body| tonic::body::Body::new(Held::new(body, slot, gate, None))))
        })
    }
}

/// A response body that holds its call's stream slot until it is dropped, and ends the call
/// with UNAUTHENTICATED once its credential no longer authenticates (a principal or token
/// revoked, a token expired): a revoked principal's open streams end within
/// [`RECHECK_EVERY`].
struct Held {
    body: tonic::body::Body,
    slot: Slot,
    gate: Arc<Gate>,
    /// `None`: an open call, which has none to recheck.
    credential: Option<Credential>,
    recheck: tokio::time::Interval,
    cut: bool,
}

impl Held {
    fn new(
        body: tonic::body::Body,
        slot: Slot,
        gate: Arc<Gate>,
        credential: Option<Credential>,
    ) -> Self {
        let recheck =
            tokio::time::interval_at(tokio::time::Instant::now() + RECHECK_EVERY, RECHECK_EVERY);
        Held {
            body,
            slot,
            gate,
            credential,
            recheck,
            cut: false,
        }
    }

    /// The trailers that end the call, if its credential stopped authenticating.
    fn revoked(&mut self) -> Option<http::HeaderMap> {
        let status = self.gate.authenticate(self.credential.as_ref()?).err()?;
        if status.code() != tonic::Code::Unauthenticated {
            return None; // the directory could not be read: not a revocation
        }
        tracing::info!(
            principal = self.slot.name,
            reason = status.message(),
            "credential no longer authenticates: ending its open call"
        );
        let status = Status::unauthenticated(format!(
            "this call's credential no longer authenticates: {}",
            status.message()
        ));
        let mut trailers = http::HeaderMap::new();
        // Only fails for a message that cannot be a header value; ours are plain text.
        let _ = status.add_header(&mut trailers);
        self.cut = true;
        Some(trailers)
    }

    /// Whether a recheck is due (registers the timer's wake-up when it is not).
    fn due(&mut self, cx: &mut Context<'_>) -> bool {
        let mut due = false;
        while self.recheck.poll_tick(cx).is_ready() {
            due = true;
        }
        due
    }
}

impl http_body::Body for Held {
    type Data = bytes::Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        if self.cut {
            return Poll::Ready(None);
        }
        let cut = |trailers| Poll::Ready(Some(Ok(http_body::Frame::trailers(trailers))));
        // An idle stream is checked on the timer; every message before it is sent.
        if self.due(cx) {
            if let Some(trailers) = self.revoked() {
                return cut(trailers);
            }
        }
        match Pin::new(&mut self.body).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) if frame.is_data() => match self.revoked() {
                Some(trailers) => cut(trailers),
                None => Poll::Ready(Some(Ok(frame))),
            },
            Poll::Ready(Some(Ok(mut frame))) => {
                if let Some(trailers) = frame.trailers_mut() {
                    cap_message(trailers);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            other => other,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.cut || self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_of_the_api_has_roles_and_unknown_ones_have_none() {
        for path in [
            "/seeswitch.v1.Tasks/CreateTask",
            "/seeswitch.v1.Tasks/ListTasks",
            "/seeswitch.v1.Tasks/GetGraph",
            "/seeswitch.v1.Tasks/DiffGraph",
            "/seeswitch.v1.Teaching/RecordDemonstration",
            "/seeswitch.v1.Teaching/RecordRollout",
            "/seeswitch.v1.Teaching/RaiseAnomaly",
            "/seeswitch.v1.Teaching/ConfirmAnomaly",
            "/seeswitch.v1.Teaching/DismissAnomaly",
            "/seeswitch.v1.Execution/Execute",
            "/seeswitch.v1.History/ReadAll",
            "/seeswitch.v1.History/ReadStream",
            "/seeswitch.v1.History/Subscribe",
            "/seeswitch.v1.History/Audit",
            "/seeswitch.v1.History/ReplaySession",
            "/seeswitch.v1.History/ListSessions",
            "/seeswitch.v1.Principals/AddPrincipal",
            "/seeswitch.v1.Admin/Backup",
        ] {
            assert!(allowed(path).is_some_and(|r| !r.is_empty()), "{path}");
        }
        assert_eq!(allowed("/seeswitch.v1.Tasks/DropEverything"), None);
        assert_eq!(allowed("/other.Service/Method"), None);
        assert_eq!(
            allowed("/seeswitch.v1.Teaching/ConfirmAnomaly"),
            Some(&[Role::Teacher][..])
        );
        assert!(!allowed("/seeswitch.v1.Teaching/RecordDemonstration")
            .unwrap()
            .contains(&Role::Auditor));
    }

    fn gate(limits: CallLimits) -> Arc<Gate> {
        let store = Arc::new(seeswitch_store::MemoryStore::default());
        Arc::new(Gate {
            principals: Arc::new(Principals::new(store)),
            metrics: Arc::new(Metrics::default()),
            limits,
            usage: Mutex::new(HashMap::new()),
        })
    }

    #[test]
    fn the_bucket_refuses_beyond_its_burst_and_streams_beyond_the_limit() {
        let g = gate(CallLimits {
            requests_per_second: 0.001,
            burst: 3,
            max_streams: 0,
        });
        let slots: Vec<_> = (0..3).map(|_| g.take("robot:a").unwrap()).collect();
        let e = g.take("robot:a").err().unwrap();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted);
        assert!(g.take("robot:b").is_ok(), "limits are per principal");
        drop(slots);

        let g = gate(CallLimits {
            requests_per_second: 0.0,
            burst: 0,
            max_streams: 2,
        });
        let a = g.take("robot:a").unwrap();
        let _b = g.take("robot:a").unwrap();
        assert_eq!(
            g.take("robot:a").err().unwrap().code(),
            tonic::Code::ResourceExhausted
        );
        drop(a);
        assert!(g.take("robot:a").is_ok(), "a closed call frees its slot");
    }

    #[test]
    fn credentials_must_be_a_bearer_token() {
        let mut h = http::HeaderMap::new();
        assert_eq!(bearer(&h).unwrap(), None);
        h.insert(http::header::AUTHORIZATION, "Basic abc".parse().unwrap());
        assert_eq!(bearer(&h).unwrap_err().code(), tonic::Code::Unauthenticated);
        h.insert(http::header::AUTHORIZATION, "Bearer sst_1".parse().unwrap());
        assert_eq!(bearer(&h).unwrap(), Some("sst_1"));
    }

    #[test]
    fn an_over_long_status_message_is_cut_outside_an_escape() {
        let mut h = http::HeaderMap::new();
        let long = "%41".repeat(2000);
        h.insert("grpc-message", long.parse().unwrap());
        cap_message(&mut h);
        let v = h.get("grpc-message").unwrap().to_str().unwrap();
        assert!(v.len() < MAX_STATUS_MESSAGE + 40, "{}", v.len());
        assert!(v.ends_with("%E2%80%A6 (message cut)"), "{v}");
        let kept = v.strip_suffix("%E2%80%A6 (message cut)").unwrap();
        assert_eq!(kept.len() % 3, 0, "no escape is split");
        let mut short = http::HeaderMap::new();
        short.insert("grpc-message", "fine".parse().unwrap());
        cap_message(&mut short);
        assert_eq!(short.get("grpc-message").unwrap(), "fine");
    }

    #[test]
    fn a_call_needs_a_credential_and_a_certificate_and_token_must_agree() {
        let g = gate(CallLimits::default());
        let robot = g
            .principals
            .ensure("robot:a", &[Role::Robot], "admin:test")
            .unwrap();
        let teacher = g
            .principals
            .ensure("teacher:b", &[Role::Teacher], "admin:test")
            .unwrap();
        let exec = "/seeswitch.v1.Execution/Execute";
        let none = http::HeaderMap::new();
        let as_token = |t: &str| {
            let mut h = http::HeaderMap::new();
            let v = format!("Bearer {t}").parse().unwrap();
            h.insert(http::header::AUTHORIZATION, v);
            h
        };
        let code = |r: Result<(Principal, Credential), Status>| r.unwrap_err().code();
        assert_eq!(
            code(g.admit(exec, &none, None)),
            tonic::Code::Unauthenticated
        );
        let by_cert = g.admit(exec, &none, Some("robot:a".into())).unwrap();
        assert_eq!(by_cert.0.name, "robot:a");
        let both = g.admit(exec, &as_token(&robot.token), Some("robot:a".into()));
        assert_eq!(both.unwrap().0.name, "robot:a");
        let e = g
            .admit(exec, &as_token(&teacher.token), Some("robot:a".into()))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        assert!(e.message().contains("teacher:b"), "{}", e.message());
        // Roles apply to a certificate's principal exactly as to a token's.
        let confirm = "/seeswitch.v1.Teaching/ConfirmAnomaly";
        let e = g.admit(confirm, &none, Some("robot:a".into())).unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied);
        let e = g
            .admit(exec, &none, Some("robot:nobody".into()))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
    }
}
