//! Signing in: a person gives their bearer token once (or their client certificate names
//! them, [`crate::certificate`]); the console keeps the credential server-side in a session
//! named by a random cookie, and re-authenticates it on every request, so a revoked token or
//! principal is signed out at once. Each session has its own CSRF token, which
//! every form carries and every POST must return; the sign-in form itself is protected by a
//! double-submitted pre-session value.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::{Form, FromRequestParts, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use axum::Extension;
use seeswitch_server::api::auth::allowed;
use seeswitch_server::principals::{Principal, Role};
use serde::Deserialize;

use crate::certificate::ClientCertificate;
use crate::page::{self, escape};
use crate::Console;

/// The session cookie's name.
pub const SESSION_COOKIE: &str = "seeswitch_session";
/// The sign-in form's double-submit cookie.
const SIGNIN_COOKIE: &str = "seeswitch_signin";
/// How long a session lasts without a request.
pub const IDLE: Duration = Duration::from_secs(8 * 3600);
/// Most sessions kept at once; the longest idle goes first.
pub const MAX_SESSIONS: usize = 10_000;

/// What a person signed in with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Credential {
    /// Their bearer token.
    Token(String),
    /// Their client certificate, naming this principal.
    Certificate(String),
}

impl Credential {
    /// The principal it authenticates now, on a connection whose certificate names
    /// `connection`: a token anywhere, a certificate only on a connection presenting it.
    fn authenticate(&self, console: &Console, connection: Option<&str>) -> Option<Principal> {
        let principals = &console.state.principals;
        let found = match self {
            Credential::Token(token) => principals.authenticate(token),
            Credential::Certificate(name) if connection == Some(name.as_str()) => {
                principals.authenticate_certificate(name)
            }
            Credential::Certificate(_) => return None,
        };
        found
            .map_err(|e| tracing::info!(error = %e, "a console credential no longer authenticates"))
            .ok()
    }
}

/// One signed-in person.
struct WebSession {
    credential: Credential,
    csrf: String,
    last_seen: Instant,
}

/// The signed-in sessions, in memory (a restart signs everyone out).
#[derive(Default)]
pub struct Sessions {
    map: Mutex<HashMap<String, WebSession>>,
}

/// 256 random bits, hex.
fn random_id() -> String {
    rand::random::<[u8; 32]>()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Whether `a` and `b` are equal, in time independent of where they differ.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

impl Sessions {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, WebSession>> {
        self.map.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A new session for `credential`: its id.
    fn open(&self, credential: Credential) -> String {
        let mut map = self.lock();
        map.retain(|_, s| s.last_seen.elapsed() < IDLE);
        if map.len() >= MAX_SESSIONS {
            let oldest = map
                .iter()
                .min_by_key(|(_, s)| s.last_seen)
                .map(|(id, _)| id.clone());
            if let Some(id) = oldest {
                map.remove(&id);
            }
        }
        let id = random_id();
        let session = WebSession {
            credential,
            csrf: random_id(),
            last_seen: Instant::now(),
        };
        map.insert(id.clone(), session);
        id
    }

    /// The credential and CSRF token of live session `id`.
    fn touch(&self, id: &str) -> Option<(Credential, String)> {
        let mut map = self.lock();
        let s = map.get_mut(id)?;
        if s.last_seen.elapsed() >= IDLE {
            map.remove(id);
            return None;
        }
        s.last_seen = Instant::now();
        Some((s.credential.clone(), s.csrf.clone()))
    }

    fn close(&self, id: &str) {
        self.lock().remove(id);
    }
}

/// The value of cookie `name` in `headers`.
pub fn cookie<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v)
}

/// A `Set-Cookie` value: `HttpOnly`, `SameSite=Strict`, and `Secure` under TLS.
fn set_cookie(name: &str, value: &str, tls: bool, max_age: Option<u64>) -> String {
    let mut c = format!("{name}={value}; Path=/; HttpOnly; SameSite=Strict");
    if tls {
        c.push_str("; Secure");
    }
    if let Some(s) = max_age {
        c.push_str(&format!("; Max-Age={s}"));
    }
    c
}

/// A signed-in person: their principal (re-authenticated now) and their session's CSRF token.
pub struct Person {
    /// The principal.
    pub principal: Principal,
    /// The session's CSRF token, for the forms a page writes.
    pub csrf: String,
    session: String,
    /// The principal the connection's certificate named when this person came.
    connection: Option<String>,
}

impl Person {
    /// Whether the session this person came with is still live and its credential still
    /// authenticates a person (not revoked): what a long-lived stream checks as it goes.
    pub fn still_signed_in(&self, console: &Console) -> bool {
        console
            .sessions
            .touch(&self.session)
            .and_then(|(credential, _)| {
                credential.authenticate(console, self.connection.as_deref())
            })
            .is_some_and(|p| is_person(&p))
    }

    /// The principal's name.
    pub fn name(&self) -> &str {
        &self.principal.name
    }

    /// Whether they hold a role the gRPC method `path` needs (`api::auth::allowed`).
    pub fn may(&self, path: &str) -> bool {
        allowed(path).is_some_and(|roles| roles.iter().any(|r| self.principal.roles.contains(r)))
    }

    /// Refuses unless [`Person::may`] call `path`, saying what `what` needs.
    pub fn require(&self, path: &str, what: &str) -> Result<(), Response> {
        if self.may(path) {
            return Ok(());
        }
        let needs: Vec<&str> = allowed(path)
            .unwrap_or(&[])
            .iter()
            .map(|r| r.name())
            .collect();
        Err(page::refusal(
            StatusCode::FORBIDDEN,
            &format!(
                "{} (roles: {}) may not {what}: it needs the role {}; ask an admin to grant it",
                self.name(),
                roles(&self.principal),
                needs.join(" or ")
            ),
        ))
    }

    /// Refuses a form whose CSRF token is not this session's.
    pub fn check_csrf(&self, sent: &str) -> Result<(), Response> {
        if same(sent, &self.csrf) {
            Ok(())
        } else {
            Err(page::refusal(
                StatusCode::FORBIDDEN,
                "the form's CSRF token is missing or not this session's: reload the page and \
                 send it again",
            ))
        }
    }
}

/// A principal's roles, for a message.
fn roles(p: &Principal) -> String {
    let names: Vec<&str> = p.roles.iter().map(|r| r.name()).collect();
    names.join(", ")
}

/// Whether a principal may use the console: any role but a robot's.
fn is_person(p: &Principal) -> bool {
    p.roles.iter().any(|r| *r != Role::Robot)
}

impl FromRequestParts<Arc<Console>> for Person {
    type Rejection = Response;

    async fn from_request_parts(
        parts: &mut Parts,
        console: &Arc<Console>,
    ) -> Result<Self, Self::Rejection> {
        let to_sign_in = || Redirect::to("/signin").into_response();
        let id = cookie(&parts.headers, SESSION_COOKIE).ok_or_else(to_sign_in)?;
        let (credential, csrf) = console.sessions.touch(id).ok_or_else(to_sign_in)?;
        let connection = parts
            .extensions
            .get::<ClientCertificate>()
            .and_then(ClientCertificate::named)
            .map(str::to_string);
        match credential.authenticate(console, connection.as_deref()) {
            Some(principal) if is_person(&principal) => Ok(Person {
                principal,
                csrf,
                session: id.to_string(),
                connection,
            }),
            _ => {
                console.sessions.close(id);
                Err(to_sign_in())
            }
        }
    }
}

/// `GET /signin`: the form, with a fresh double-submit value.
pub async fn form(
    State(console): State<Arc<Console>>,
    certificate: Option<Extension<ClientCertificate>>,
) -> Response {
    signin_page(&console, certificate.as_ref(), None, StatusCode::OK)
}

/// The sign-in page again, saying why the last try was refused.
pub fn refused(
    console: &Console,
    certificate: Option<&Extension<ClientCertificate>>,
    why: &str,
    status: StatusCode,
) -> Response {
    signin_page(console, certificate, Some(why), status)
}

/// The form to sign in as the principal the connection's certificate names, if it names one.
fn certificate_form(certificate: Option<&Extension<ClientCertificate>>, nonce: &str) -> String {
    let Some(name) = ClientCertificate::of(certificate) else {
        return String::new();
    };
    format!(
        "<form method=\"post\" action=\"/signin/certificate\" class=\"signin\">\
         <input type=\"hidden\" name=\"nonce\" value=\"{nonce}\">\
         <button type=\"submit\" id=\"signin-certificate\">Sign in as {} with your \
         certificate</button></form><p>or with a token:</p>",
        escape(name)
    )
}

fn signin_page(
    console: &Console,
    certificate: Option<&Extension<ClientCertificate>>,
    error: Option<&str>,
    status: StatusCode,
) -> Response {
    let nonce = random_id();
    let error = error
        .map(|e| format!("<p class=\"error\">{}</p>", escape(e)))
        .unwrap_or_default();
    let by_certificate = certificate_form(certificate, &nonce);
    let body = format!(
        "<h1>Sign in</h1>{error}{by_certificate}<form method=\"post\" action=\"/signin\" class=\"signin\">\
         <input type=\"hidden\" name=\"nonce\" value=\"{nonce}\">\
         <label>Token <input type=\"password\" name=\"token\" id=\"token\" autocomplete=\"off\" \
         required></label> <button type=\"submit\" id=\"signin\">Sign in</button></form>\
         <p>Your token is the one <code>seeswitch principal add</code> or \
         <code>issue</code> printed for you. Robots cannot sign in.</p>"
    );
    let cookie = set_cookie(SIGNIN_COOKIE, &nonce, console.tls, Some(600));
    (
        status,
        [(header::SET_COOKIE, cookie)],
        page::layout("Sign in", None, &body),
    )
        .into_response()
}

/// The sign-in forms' fields (the certificate's form has no token).
#[derive(Deserialize)]
pub struct SignIn {
    #[serde(default)]
    token: String,
    /// The form's double-submit value.
    #[serde(default)]
    pub nonce: String,
}

/// `POST /signin`: a person's token becomes a session.
pub async fn sign_in(
    State(console): State<Arc<Console>>,
    certificate: Option<Extension<ClientCertificate>>,
    headers: HeaderMap,
    Form(f): Form<SignIn>,
) -> Response {
    let credential = Credential::Token(f.token.trim().to_string());
    open_session(
        &console,
        (&headers, &f.nonce, certificate.as_ref()),
        credential,
    )
}

/// Opens a session for `credential`, sent with the sign-in form's `nonce` on a request with
/// `headers` over a connection with `certificate`: refused unless the nonce is the form's,
/// the credential authenticates, and its principal is a person.
pub fn open_session(
    console: &Console,
    (headers, nonce, certificate): (&HeaderMap, &str, Option<&Extension<ClientCertificate>>),
    credential: Credential,
) -> Response {
    let again = |why: &str, status| refused(console, certificate, why, status);
    let sent = cookie(headers, SIGNIN_COOKIE).unwrap_or("");
    if nonce.is_empty() || !same(sent, nonce) {
        return again(
            "the sign-in form expired or came from elsewhere: sign in again",
            StatusCode::FORBIDDEN,
        );
    }
    let connection = ClientCertificate::of(certificate);
    let Some(principal) = credential.authenticate(console, connection) else {
        let why = match credential {
            Credential::Token(_) => "that token is not valid (revoked, or mistyped)",
            Credential::Certificate(_) => "your certificate's principal may not act (revoked)",
        };
        return again(why, StatusCode::UNAUTHORIZED);
    };
    if !is_person(&principal) {
        let why = format!(
            "{} is a robot: robots cannot use the console",
            principal.name
        );
        return again(&why, StatusCode::FORBIDDEN);
    }
    tracing::info!(principal = %principal.name, by = match credential { Credential::Token(_) => "token", Credential::Certificate(_) => "certificate" }, "signed in to the console");
    let id = console.sessions.open(credential);
    let cookie = set_cookie(SESSION_COOKIE, &id, console.tls, None);
    (
        [(header::SET_COOKIE, cookie)],
        Redirect::to(page::home_of(&principal)),
    )
        .into_response()
}

/// A form with only its CSRF token.
#[derive(Deserialize)]
pub struct CsrfOnly {
    #[serde(default)]
    csrf: String,
}

/// `POST /signout`.
pub async fn sign_out(
    State(console): State<Arc<Console>>,
    person: Person,
    Form(f): Form<CsrfOnly>,
) -> Response {
    if let Err(refused) = person.check_csrf(&f.csrf) {
        return refused;
    }
    console.sessions.close(&person.session);
    let cookie = set_cookie(SESSION_COOKIE, "", console.tls, Some(0));
    ([(header::SET_COOKIE, cookie)], Redirect::to("/signin")).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cookies_are_found_by_name_and_set_strict_and_http_only() {
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            "a=1; seeswitch_session=abc; b=2".parse().unwrap(),
        );
        assert_eq!(cookie(&h, SESSION_COOKIE), Some("abc"));
        assert_eq!(cookie(&h, "c"), None);
        let c = set_cookie(SESSION_COOKIE, "x", true, None);
        assert!(c.contains("HttpOnly") && c.contains("SameSite=Strict") && c.contains("Secure"));
        assert!(!set_cookie(SESSION_COOKIE, "x", false, None).contains("Secure"));
    }

    #[test]
    fn sessions_expire_when_closed_and_tokens_compare_whole() {
        let s = Sessions::default();
        let id = s.open(Credential::Token("sst_t".into()));
        let (credential, csrf) = s.touch(&id).unwrap();
        assert_eq!(credential, Credential::Token("sst_t".into()));
        assert_eq!(csrf.len(), 64);
        s.close(&id);
        assert!(s.touch(&id).is_none());
        assert!(same("abc", "abc") && !same("abc", "abd") && !same("abc", "ab"));
    }
}
