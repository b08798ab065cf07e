//! Who may do what: principals (robots and people), their roles and their credentials —
//! bearer tokens, and client certificates that name a principal ([`certificate_principal`]).
//!
//! Every change is an event in the [`PRINCIPALS_STREAM`] of the same log as the tasks, so the
//! audit trail also says who could act, from when to when. The [`Directory`] is the fold of
//! that stream; [`Principals`] keeps it current against the store and appends new changes.
//! Tokens are 256 random bits shown once; only their BLAKE3 hash is stored (a slow password
//! hash buys nothing for secrets of that entropy).
//!
//! Transport-free: the gRPC layer (`api::auth`) maps its errors to statuses.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};

use prost::Message;
use rand::RngCore;
use seeswitch_migrations::{MigrationError, Schema};
use seeswitch_proto::v1 as pb;

use crate::command_ids;
use seeswitch_store::{Direction, EventStore, ExpectedVersion, NewEvent, StoreError};

pub use seeswitch_domain::streams::{is_system_stream, PRINCIPALS_STREAM};

/// Prefix of every bearer token, so a leaked one is recognisable (and greppable).
const TOKEN_PREFIX: &str = "sst_";

/// Longest principal name, in bytes.
const MAX_NAME_LEN: usize = 128;

/// How a client certificate names its principal: a subject-alternative-name URI of this
/// prefix followed by the name (`seeswitch:principal:robot:fr3-1`), as `seeswitch cert
/// client` writes it. A URI rather than the subject's common name, so that a certificate made
/// for something else (a host, a person's e-mail) never happens to name a principal.
pub const CERTIFICATE_URI_PREFIX: &str = "seeswitch:principal:";

/// Events read per page while catching up.
const PAGE: usize = 1024;

/// The actor of changes made with `seeswitch principal …` on a stopped server's store.
pub const LOCAL_ACTOR: &str = "local:cli";

/// Actor names the server and its tools write events as themselves: no principal may take
/// one, or its events would pass for theirs.
pub const RESERVED_NAMES: [&str; 3] = [
    crate::execution::SWITCHER_ACTOR,
    crate::import::folder::ACTOR,
    LOCAL_ACTOR,
];

/// What a principal may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Executes tasks, streams rollouts, raises anomalies.
    Robot,
    /// Creates tasks, demonstrates, confirms or dismisses anomalies.
    Teacher,
    /// Reads the history, graphs and diffs.
    Auditor,
    /// Manages principals and tasks.
    Admin,
}

impl Role {
    /// Every role, in order.
    pub const ALL: [Role; 4] = [Role::Robot, Role::Teacher, Role::Auditor, Role::Admin];

    /// The role's name as typed on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Teacher => "teacher",
            Role::Auditor => "auditor",
            Role::Admin => "admin",
        }
    }

    /// The role named `s`.
    pub fn parse(s: &str) -> Result<Role, PrincipalError> {
        Role::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| PrincipalError::UnknownRole(s.to_string()))
    }

    /// The wire value.
    pub fn to_pb(self) -> pb::Role {
        match self {
            Role::Robot => pb::Role::Robot,
            Role::Teacher => pb::Role::Teacher,
            Role::Auditor => pb::Role::Auditor,
            Role::Admin => pb::Role::Admin,
        }
    }

    /// The role of wire value `v`.
    pub fn from_pb(v: i32) -> Result<Role, PrincipalError> {
        match pb::Role::try_from(v) {
            Ok(pb::Role::Robot) => Ok(Role::Robot),
            Ok(pb::Role::Teacher) => Ok(Role::Teacher),
            Ok(pb::Role::Auditor) => Ok(Role::Auditor),
            Ok(pb::Role::Admin) => Ok(Role::Admin),
            _ => Err(PrincipalError::UnknownRole(format!("wire value {v}"))),
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// An authenticated caller: its name is the actor of every event it causes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// e.g. `robot:fr3-1`, `teacher:alice`.
    pub name: String,
    /// What it may do.
    pub roles: BTreeSet<Role>,
    /// Revoked by an admin: no credential of it authenticates any more (so an authenticated
    /// principal never is).
    pub revoked: bool,
}

/// A token as the directory knows it (never the secret).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenInfo {
    /// Public id (the first 16 hex digits of the token's hash), used to revoke it.
    pub id: String,
    /// The principal it authenticates.
    pub principal: String,
    /// Refused from this time on (µs since the Unix epoch); `None`: never expires.
    pub expires_at_us: Option<i64>,
    /// Refused for good.
    pub revoked: bool,
}

/// A freshly issued token: the only time its secret is seen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IssuedToken {
    /// The principal it authenticates.
    pub principal: String,
    /// Its public id.
    pub id: String,
    /// The bearer token itself.
    pub token: String,
    /// When it expires; `None`: never.
    pub expires_at_us: Option<i64>,
}

/// One change of the directory, as stored in [`PRINCIPALS_STREAM`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PrincipalEvent {
    /// A new principal.
    Added {
        /// Its name.
        name: String,
        /// Its first roles.
        roles: BTreeSet<Role>,
    },
    /// A role given.
    RoleGranted {
        /// The principal.
        name: String,
        /// The role.
        role: Role,
    },
    /// A role taken away.
    RoleRevoked {
        /// The principal.
        name: String,
        /// The role.
        role: Role,
    },
    /// A token that authenticates `principal`.
    TokenIssued {
        /// The principal.
        principal: String,
        /// Public id.
        id: String,
        /// BLAKE3 of the token.
        hash: [u8; 32],
        /// When it expires; `None`: never.
        expires_at_us: Option<i64>,
    },
    /// A token refused from now on.
    TokenRevoked {
        /// Its public id.
        id: String,
    },
    /// A principal refused from now on, whatever credential it presents; it stays listed,
    /// since the log names it as an actor.
    PrincipalRevoked {
        /// The principal.
        name: String,
    },
}

/// Why a directory change or read failed.
#[derive(Debug, thiserror::Error)]
pub enum PrincipalError {
    /// Names must be printable and short.
    #[error("principal name {0:?} is invalid: use 1..=128 characters without whitespace or '/', e.g. \"robot:fr3-1\"")]
    InvalidName(String),
    /// A name the server writes events as itself.
    #[error("principal name {0:?} is reserved for the server's own events: pick another name, e.g. \"teacher:alice\"")]
    ReservedName(String),
    /// The change would leave no unrevoked principal with the admin role.
    #[error("{0} is the last principal with the admin role: grant admin to another principal first, then retry")]
    LastAdmin(String),
    /// No such role.
    #[error("unknown role {0}: use robot, teacher, auditor or admin")]
    UnknownRole(String),
    /// A principal needs at least one role to do anything.
    #[error("give the principal at least one role (robot, teacher, auditor, admin)")]
    NoRoles,
    /// Name taken.
    #[error("principal {0} already exists: issue it another token instead")]
    AlreadyExists(String),
    /// No such principal.
    #[error("no principal {0}: add it first (`seeswitch principal add`)")]
    UnknownPrincipal(String),
    /// No such token.
    #[error("no token with id {0}: list the principals to see their token ids")]
    UnknownToken(String),
    /// The principal was revoked; it takes no new tokens or roles.
    #[error("principal {0} was revoked: add a new principal instead")]
    Revoked(String),
    /// The change would change nothing.
    #[error("{0}")]
    NoChange(String),
    /// An expiry already in the past.
    #[error("expiry {0} µs is in the past: give a future time or 0 for never")]
    ExpiredAlready(i64),
    /// The log could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The command id was used for another command.
    #[error("command id '{0}' was already used for a different principal change: send a new command with a fresh command id; reuse an id only to retry the same change")]
    CommandIdReused(String),
    /// A stored principal event does not decode.
    #[error("principal event at version {version} of {PRINCIPALS_STREAM}: {reason}")]
    Corrupt {
        /// Its stream version.
        version: u64,
        /// What is wrong.
        reason: String,
    },
}

/// Why a token was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum AuthError {
    /// Not one of ours.
    #[error("unknown token: ask an admin for a token (`seeswitch principal add`)")]
    Unknown,
    /// Past its expiry.
    #[error("token {id} of {principal} expired: ask an admin for a new one")]
    Expired {
        /// Token id.
        id: String,
        /// Whose.
        principal: String,
    },
    /// Revoked by an admin.
    #[error("token {id} of {principal} was revoked: ask an admin for a new one")]
    Revoked {
        /// Token id.
        id: String,
        /// Whose.
        principal: String,
    },
    /// The principal behind a valid credential was revoked.
    #[error("principal {0} was revoked: an admin adds a new principal (with a new certificate or token)")]
    PrincipalRevoked(String),
    /// A client certificate names a principal the directory does not know.
    #[error("the client certificate names principal {0}, which does not exist: an admin adds it (`seeswitch principal add --name {0}`), or use a certificate made for an existing one")]
    UnknownPrincipal(String),
    /// A client certificate that cannot be read, or names several principals.
    #[error("client certificate: {0}")]
    BadCertificate(String),
    /// The client certificate and the bearer token belong to different principals.
    #[error("the client certificate names {certificate} but the token is {token}'s: a call is made as one principal (send {certificate}'s token, or none)")]
    Mismatch {
        /// Whom the certificate names.
        certificate: String,
        /// Whom the token authenticates.
        token: String,
    },
    /// The directory could not be read.
    #[error("cannot read the principals: {0}")]
    Unavailable(String),
}

/// Checks that `name` may name a principal (what `seeswitch cert client` checks before
/// writing one into a certificate).
pub fn check_name(name: &str) -> Result<(), PrincipalError> {
    if name.is_empty()
        || name.len() > MAX_NAME_LEN
        || name
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || c == '/')
    {
        return Err(PrincipalError::InvalidName(name.to_string()));
    }
    if RESERVED_NAMES.contains(&name) {
        return Err(PrincipalError::ReservedName(name.to_string()));
    }
    Ok(())
}

/// The URI that names principal `name` in a client certificate.
pub fn certificate_uri(name: &str) -> String {
    format!("{CERTIFICATE_URI_PREFIX}{name}")
}

/// The principal a client certificate (DER) names by its [`certificate_uri`]; `Ok(None)` when
/// it names none. Only the name is read here: the TLS handshake has already checked that the
/// server's client CA signed the certificate, and the directory decides whether it may act.
pub fn certificate_principal(der: &[u8]) -> Result<Option<String>, AuthError> {
    let (_, cert) = x509_parser::parse_x509_certificate(der)
        .map_err(|e| AuthError::BadCertificate(format!("not an X.509 certificate: {e}")))?;
    let san = cert.subject_alternative_name().map_err(|e| {
        AuthError::BadCertificate(format!("unreadable subject alternative names: {e}"))
    })?;
    let Some(san) = san else {
        return Ok(None);
    };
    let mut names = san.value.general_names.iter().filter_map(|n| match n {
        x509_parser::extensions::GeneralName::URI(u) => u.strip_prefix(CERTIFICATE_URI_PREFIX),
        _ => None,
    });
    let Some(name) = names.next() else {
        return Ok(None);
    };
    if names.any(|other| other != name) {
        return Err(AuthError::BadCertificate(
            "it names more than one principal: make one certificate per principal".into(),
        ));
    }
    check_name(name).map_err(|e| AuthError::BadCertificate(e.to_string()))?;
    Ok(Some(name.to_string()))
}

fn hash_token(token: &str) -> [u8; 32] {
    *blake3::hash(token.as_bytes()).as_bytes()
}

fn token_id(hash: &[u8; 32]) -> String {
    hash[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Microseconds since the Unix epoch, now.
pub fn now_us() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0)
}

/// The event type and prost payload of `e`.
pub fn encode(e: &PrincipalEvent) -> (&'static str, Vec<u8>) {
    let roles = |r: &BTreeSet<Role>| r.iter().map(|r| r.to_pb() as i32).collect();
    match e {
        PrincipalEvent::Added { name, roles: r } => (
            "PrincipalAdded",
            pb::PrincipalAdded {
                name: name.clone(),
                roles: roles(r),
            }
            .encode_to_vec(),
        ),
        PrincipalEvent::RoleGranted { name, role } => (
            "RoleGranted",
            pb::RoleGranted {
                name: name.clone(),
                role: role.to_pb() as i32,
            }
            .encode_to_vec(),
        ),
        PrincipalEvent::RoleRevoked { name, role } => (
            "RoleRevoked",
            pb::RoleRevoked {
                name: name.clone(),
                role: role.to_pb() as i32,
            }
            .encode_to_vec(),
        ),
        PrincipalEvent::TokenIssued {
            principal,
            id,
            hash,
            expires_at_us,
        } => (
            "TokenIssued",
            pb::TokenIssued {
                principal: principal.clone(),
                token_id: id.clone(),
                token_hash: hash.to_vec(),
                expires_at_us: expires_at_us.unwrap_or(0),
            }
            .encode_to_vec(),
        ),
        PrincipalEvent::TokenRevoked { id } => (
            "TokenRevoked",
            pb::TokenRevoked {
                token_id: id.clone(),
            }
            .encode_to_vec(),
        ),
        PrincipalEvent::PrincipalRevoked { name } => (
            "PrincipalRevoked",
            pb::PrincipalRevoked { name: name.clone() }.encode_to_vec(),
        ),
    }
}

/// The principal event stored as `event_type` with (current-schema) `payload`.
pub fn decode(event_type: &str, payload: &[u8]) -> Result<PrincipalEvent, String> {
    let bad = |e: prost::DecodeError| format!("{event_type}: {e}");
    let role = |v: i32| Role::from_pb(v).map_err(|e| format!("{event_type}: {e}"));
    let name = |n: String| {
        check_name(&n)
            .map(|_| n)
            .map_err(|e| format!("{event_type}: {e}"))
    };
    Ok(match event_type {
        "PrincipalAdded" => {
            let m = pb::PrincipalAdded::decode(payload).map_err(bad)?;
            PrincipalEvent::Added {
                name: name(m.name)?,
                roles: m.roles.into_iter().map(role).collect::<Result<_, _>>()?,
            }
        }
        "RoleGranted" => {
            let m = pb::RoleGranted::decode(payload).map_err(bad)?;
            PrincipalEvent::RoleGranted {
                name: name(m.name)?,
                role: role(m.role)?,
            }
        }
        "RoleRevoked" => {
            let m = pb::RoleRevoked::decode(payload).map_err(bad)?;
            PrincipalEvent::RoleRevoked {
                name: name(m.name)?,
                role: role(m.role)?,
            }
        }
        "TokenIssued" => {
            let m = pb::TokenIssued::decode(payload).map_err(bad)?;
            let hash: [u8; 32] = m
                .token_hash
                .try_into()
                .map_err(|_| format!("{event_type}: token_hash is not 32 bytes"))?;
            PrincipalEvent::TokenIssued {
                principal: name(m.principal)?,
                id: m.token_id,
                hash,
                expires_at_us: (m.expires_at_us != 0).then_some(m.expires_at_us),
            }
        }
        "TokenRevoked" => {
            let m = pb::TokenRevoked::decode(payload).map_err(bad)?;
            PrincipalEvent::TokenRevoked { id: m.token_id }
        }
        "PrincipalRevoked" => {
            let m = pb::PrincipalRevoked::decode(payload).map_err(bad)?;
            PrincipalEvent::PrincipalRevoked {
                name: name(m.name)?,
            }
        }
        other => return Err(format!("{other} is not a principal event")),
    })
}

/// The principal event stored as `event_type` at `version`, lifted to the current schema.
pub fn decode_stored(
    schema: &Schema,
    event_type: &str,
    version: u32,
    payload: &[u8],
) -> Result<PrincipalEvent, String> {
    let current = schema
        .upcast(event_type, version, payload)
        .map_err(|e: MigrationError| e.to_string())?;
    decode(event_type, &current)
}

/// The fold of [`PRINCIPALS_STREAM`]: who exists, with which roles and tokens.
#[derive(Debug, Default, Clone)]
pub struct Directory {
    principals: BTreeMap<String, Principal>,
    tokens: BTreeMap<String, TokenInfo>,
    by_hash: HashMap<[u8; 32], String>,
    /// Events folded so far (the next stream version to read).
    version: u64,
}

impl Directory {
    /// Folds one event in. Events are decided before they are stored, so a stored event always
    /// applies; an inconsistent one (from a damaged log) is skipped rather than trusted.
    pub fn apply(&mut self, e: &PrincipalEvent) {
        self.version += 1;
        match e {
            PrincipalEvent::Added { name, roles } => {
                self.principals
                    .entry(name.clone())
                    .or_insert_with(|| Principal {
                        name: name.clone(),
                        roles: roles.clone(),
                        revoked: false,
                    });
            }
            PrincipalEvent::RoleGranted { name, role } => {
                if let Some(p) = self.principals.get_mut(name) {
                    p.roles.insert(*role);
                }
            }
            PrincipalEvent::RoleRevoked { name, role } => {
                if let Some(p) = self.principals.get_mut(name) {
                    p.roles.remove(role);
                }
            }
            PrincipalEvent::TokenIssued {
                principal,
                id,
                hash,
                expires_at_us,
            } => {
                self.by_hash.insert(*hash, id.clone());
                self.tokens.insert(
                    id.clone(),
                    TokenInfo {
                        id: id.clone(),
                        principal: principal.clone(),
                        expires_at_us: *expires_at_us,
                        revoked: false,
                    },
                );
            }
            PrincipalEvent::TokenRevoked { id } => {
                if let Some(t) = self.tokens.get_mut(id) {
                    t.revoked = true;
                }
            }
            PrincipalEvent::PrincipalRevoked { name } => {
                if let Some(p) = self.principals.get_mut(name) {
                    p.revoked = true;
                }
            }
        }
    }

    /// The principal `token` authenticates at time `now_us`.
    pub fn authenticate(&self, token: &str, now_us: i64) -> Result<Principal, AuthError> {
        let info = self
            .by_hash
            .get(&hash_token(token))
            .and_then(|id| self.tokens.get(id))
            .ok_or(AuthError::Unknown)?;
        if info.revoked {
            return Err(AuthError::Revoked {
                id: info.id.clone(),
                principal: info.principal.clone(),
            });
        }
        if info.expires_at_us.is_some_and(|t| now_us >= t) {
            return Err(AuthError::Expired {
                id: info.id.clone(),
                principal: info.principal.clone(),
            });
        }
        let p = self
            .principals
            .get(&info.principal)
            .ok_or(AuthError::Unknown)?;
        if p.revoked {
            return Err(AuthError::PrincipalRevoked(p.name.clone()));
        }
        Ok(p.clone())
    }

    /// The principal a verified client certificate names `name` (the certificate is the
    /// credential: the CA vouched for the name, the directory says whether it may act).
    pub fn authenticate_certificate(&self, name: &str) -> Result<Principal, AuthError> {
        let p = self
            .principals
            .get(name)
            .ok_or_else(|| AuthError::UnknownPrincipal(name.to_string()))?;
        if p.revoked {
            return Err(AuthError::PrincipalRevoked(p.name.clone()));
        }
        Ok(p.clone())
    }

    /// The principal named `name`.
    pub fn principal(&self, name: &str) -> Option<&Principal> {
        self.principals.get(name)
    }

    /// Every principal with its tokens.
    pub fn list(&self) -> Vec<(Principal, Vec<TokenInfo>)> {
        self.principals
            .values()
            .map(|p| {
                let tokens = self
                    .tokens
                    .values()
                    .filter(|t| t.principal == p.name)
                    .cloned()
                    .collect();
                (p.clone(), tokens)
            })
            .collect()
    }

    fn known(&self, name: &str) -> Result<&Principal, PrincipalError> {
        self.principals
            .get(name)
            .ok_or_else(|| PrincipalError::UnknownPrincipal(name.to_string()))
    }

    /// Refuses a change that takes `name`'s admin role away (or all of its roles, revoking
    /// it) when no other unrevoked principal holds that role: nobody could manage the
    /// principals of a running server any more.
    fn keep_an_admin(&self, name: &str) -> Result<(), PrincipalError> {
        let admin = |p: &Principal| !p.revoked && p.roles.contains(&Role::Admin);
        let is_admin = self.principals.get(name).is_some_and(admin);
        let another = self.principals.values().any(|p| p.name != name && admin(p));
        if is_admin && !another {
            return Err(PrincipalError::LastAdmin(name.to_string()));
        }
        Ok(())
    }

    /// The principal `name`, if it exists and is not revoked (a revoked one takes no changes).
    fn live(&self, name: &str) -> Result<&Principal, PrincipalError> {
        let p = self.known(name)?;
        if p.revoked {
            return Err(PrincipalError::Revoked(name.to_string()));
        }
        Ok(p)
    }

    /// A new token for `principal`, with the event that records it.
    fn issue(
        &self,
        principal: &str,
        expires_at_us: Option<i64>,
        now_us: i64,
    ) -> Result<(IssuedToken, PrincipalEvent), PrincipalError> {
        if let Some(t) = expires_at_us.filter(|t| *t <= now_us) {
            return Err(PrincipalError::ExpiredAlready(t));
        }
        let mut secret = [0u8; 32];
        rand::rngs::OsRng.fill_bytes(&mut secret);
        let token = format!(
            "{TOKEN_PREFIX}{}",
            secret
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect::<String>()
        );
        let hash = hash_token(&token);
        let id = token_id(&hash);
        Ok((
            IssuedToken {
                principal: principal.to_string(),
                id: id.clone(),
                token,
                expires_at_us,
            },
            PrincipalEvent::TokenIssued {
                principal: principal.to_string(),
                id,
                hash,
                expires_at_us,
            },
        ))
    }
}

/// A change an admin asks for.
#[derive(Debug, Clone)]
pub enum PrincipalCommand {
    /// A new principal and its first token.
    Add {
        /// Its name.
        name: String,
        /// Its roles (at least one).
        roles: BTreeSet<Role>,
        /// When the token expires; `None`: never.
        expires_at_us: Option<i64>,
    },
    /// Another token.
    Issue {
        /// The principal.
        name: String,
        /// When it expires; `None`: never.
        expires_at_us: Option<i64>,
    },
    /// Refuse a token.
    RevokeToken {
        /// Its id.
        id: String,
    },
    /// Give a role.
    Grant {
        /// The principal.
        name: String,
        /// The role.
        role: Role,
    },
    /// Take a role away.
    Revoke {
        /// The principal.
        name: String,
        /// The role.
        role: Role,
    },
    /// Refuse a principal for good, whichever credential it presents (tokens and client
    /// certificates alike: a certificate cannot be recalled, so the directory refuses it).
    RevokePrincipal {
        /// The principal.
        name: String,
    },
}

/// What a command did: the principal it concerned, and the token it issued, if any.
#[derive(Debug, Clone)]
pub struct PrincipalOutcome {
    /// The principal after the change.
    pub principal: Principal,
    /// Its tokens after the change.
    pub tokens: Vec<TokenInfo>,
    /// The token issued by `Add` or `Issue`.
    pub issued: Option<IssuedToken>,
}

/// The directory kept current against the log, and the only writer of principal events.
pub struct Principals {
    store: Arc<dyn EventStore>,
    schema: Schema,
    /// The fold, and the store head it was last caught up to (skips reads when nothing moved).
    state: Mutex<(Directory, u64)>,
}

impl Principals {
    /// The directory over `store`'s [`PRINCIPALS_STREAM`]; read on first use.
    pub fn new(store: Arc<dyn EventStore>) -> Self {
        Principals {
            store,
            schema: Schema::seeswitch(),
            state: Mutex::new((Directory::default(), u64::MAX)),
        }
    }

    /// The directory, caught up with every principal event in the log.
    fn current(&self) -> Result<MutexGuard<'_, (Directory, u64)>, PrincipalError> {
        let mut guard = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let head = self.store.head();
        if guard.1 == head {
            return Ok(guard);
        }
        loop {
            let from = guard.0.version;
            let page = self
                .store
                .read_stream(PRINCIPALS_STREAM, from, Direction::Forward, PAGE);
            let page = match page {
                Ok(p) => p,
                Err(StoreError::StreamNotFound(_)) => Vec::new(),
                Err(e) => return Err(e.into()),
            };
            let n = page.len();
            for e in page {
                let event = decode_stored(
                    &self.schema,
                    &e.event.event_type,
                    e.event.schema_version,
                    &e.event.payload,
                )
                .map_err(|reason| PrincipalError::Corrupt {
                    version: e.version,
                    reason,
                })?;
                guard.0.apply(&event);
            }
            if n < PAGE {
                break;
            }
        }
        guard.1 = head;
        Ok(guard)
    }

    /// The principal `token` authenticates now.
    pub fn authenticate(&self, token: &str) -> Result<Principal, AuthError> {
        let guard = self
            .current()
            .map_err(|e| AuthError::Unavailable(e.to_string()))?;
        guard.0.authenticate(token, now_us())
    }

    /// The principal named `name` by a verified client certificate, if it may act now.
    pub fn authenticate_certificate(&self, name: &str) -> Result<Principal, AuthError> {
        let guard = self
            .current()
            .map_err(|e| AuthError::Unavailable(e.to_string()))?;
        guard.0.authenticate_certificate(name)
    }

    /// Every principal with its tokens.
    pub fn list(&self) -> Result<Vec<(Principal, Vec<TokenInfo>)>, PrincipalError> {
        Ok(self.current()?.0.list())
    }

    /// Whether any principal exists (a fresh store needs its first admin).
    pub fn is_empty(&self) -> Result<bool, PrincipalError> {
        Ok(self.current()?.0.principals.is_empty())
    }

    /// A token for `name` holding at least `roles`: the principal is added if missing, and
    /// given the roles it lacks (for set-ups such as the demo and tests, re-run on one store).
    pub fn ensure(
        &self,
        name: &str,
        roles: &[Role],
        actor: &str,
    ) -> Result<IssuedToken, PrincipalError> {
        let has = self.current()?.0.principal(name).map(|p| p.roles.clone());
        let Some(has) = has else {
            let cmd = PrincipalCommand::Add {
                name: name.to_string(),
                roles: roles.iter().copied().collect(),
                expires_at_us: None,
            };
            return self
                .execute(cmd, actor)?
                .issued
                .ok_or_else(|| PrincipalError::NoChange("no token issued".into()));
        };
        for role in roles.iter().filter(|r| !has.contains(r)) {
            let cmd = PrincipalCommand::Grant {
                name: name.to_string(),
                role: *role,
            };
            self.execute(cmd, actor)?;
        }
        let cmd = PrincipalCommand::Issue {
            name: name.to_string(),
            expires_at_us: None,
        };
        self.execute(cmd, actor)?
            .issued
            .ok_or_else(|| PrincipalError::NoChange("no token issued".into()))
    }

    /// Decides `cmd` on the current directory and appends its events as `actor`, under a
    /// fresh command id (no idempotency: see [`Principals::execute_as`]).
    pub fn execute(
        &self,
        cmd: PrincipalCommand,
        actor: &str,
    ) -> Result<PrincipalOutcome, PrincipalError> {
        self.execute_as(cmd, actor, &command_ids::fresh("principal"))
    }

    /// Decides `cmd` on the current directory and appends its events as `actor`, with ids
    /// `<command_id>/<n>`. A retry under the same id appends nothing and returns the
    /// principal as it is now, without a token: a token is shown once (a client that lost
    /// it issues a new one). The id used for another command is refused.
    pub fn execute_as(
        &self,
        cmd: PrincipalCommand,
        actor: &str,
        command_id: &str,
    ) -> Result<PrincipalOutcome, PrincipalError> {
        // The lock is held from decision to append, so two admins cannot both add one name.
        let mut guard = self.current()?;
        if let Some(done) = self.already_applied(&guard.0, &cmd, command_id)? {
            return Ok(done);
        }
        let decided = guard.0.decide(cmd, now_us())?;
        let expected = ExpectedVersion::after(guard.0.version);
        let new_events = decided
            .events
            .iter()
            .enumerate()
            .map(|(n, e)| {
                self.new_event(e, command_ids::event_id(command_id, n), actor, command_id)
            })
            .collect();
        // A lost race surfaces as WrongExpectedVersion: nothing written, the caller retries.
        match self.store.append(PRINCIPALS_STREAM, expected, new_events) {
            Err(StoreError::IdempotencyConflict { .. }) => {
                return Err(PrincipalError::CommandIdReused(command_id.to_string()))
            }
            r => r?,
        };
        for e in &decided.events {
            guard.0.apply(e);
        }
        guard.0.outcome(&decided.principal, decided.issued)
    }

    /// The outcome of `cmd` if it is already in the log under `command_id`.
    fn already_applied(
        &self,
        dir: &Directory,
        cmd: &PrincipalCommand,
        command_id: &str,
    ) -> Result<Option<PrincipalOutcome>, PrincipalError> {
        let stored = command_ids::recent_events_of(
            &*self.store,
            PRINCIPALS_STREAM,
            dir.version,
            command_id,
        )?;
        if stored.is_empty() {
            return Ok(None);
        }
        let mut events = Vec::with_capacity(stored.len());
        for e in &stored {
            let event = decode_stored(
                &self.schema,
                &e.event.event_type,
                e.event.schema_version,
                &e.event.payload,
            )
            .map_err(|reason| PrincipalError::Corrupt {
                version: e.version,
                reason,
            })?;
            events.push(event);
        }
        let Some(principal) = cmd.decided_as(&events, dir) else {
            return Err(PrincipalError::CommandIdReused(command_id.to_string()));
        };
        // The token it issued, without its secret: that was shown once, to the first call.
        let issued = events.iter().find_map(|e| match e {
            PrincipalEvent::TokenIssued {
                principal,
                id,
                expires_at_us,
                ..
            } => Some(IssuedToken {
                principal: principal.clone(),
                id: id.clone(),
                token: String::new(),
                expires_at_us: *expires_at_us,
            }),
            _ => None,
        });
        Ok(Some(dir.outcome(&principal, issued)?))
    }

    /// `event` as the store appends it.
    fn new_event(
        &self,
        event: &PrincipalEvent,
        id: String,
        actor: &str,
        command_id: &str,
    ) -> NewEvent {
        let (event_type, payload) = encode(event);
        let schema_version = self
            .schema
            .current_version(event_type)
            .expect("every principal event type is in the schema");
        NewEvent {
            id,
            event_type: event_type.to_string(),
            schema_version,
            actor: actor.to_string(),
            correlation_id: command_id.to_string(),
            payload,
            blob_refs: vec![],
        }
    }
}

/// A command decided on the directory: the events to append, the principal they concern,
/// and the token issued (its secret exists only here, never in an event).
struct Decided {
    principal: String,
    events: Vec<PrincipalEvent>,
    issued: Option<IssuedToken>,
}

impl Directory {
    /// The events `cmd` gives now, or why it is refused.
    fn decide(&self, cmd: PrincipalCommand, now: i64) -> Result<Decided, PrincipalError> {
        let decided = |principal: String, events, issued| Decided {
            principal,
            events,
            issued,
        };
        Ok(match cmd {
            PrincipalCommand::Add {
                name,
                roles,
                expires_at_us,
            } => {
                check_name(&name)?;
                if roles.is_empty() {
                    return Err(PrincipalError::NoRoles);
                }
                if self.principal(&name).is_some() {
                    return Err(PrincipalError::AlreadyExists(name));
                }
                let (issued, token) = self.issue(&name, expires_at_us, now)?;
                let added = PrincipalEvent::Added {
                    name: name.clone(),
                    roles,
                };
                decided(name, vec![added, token], Some(issued))
            }
            PrincipalCommand::Issue {
                name,
                expires_at_us,
            } => {
                self.live(&name)?;
                let (issued, token) = self.issue(&name, expires_at_us, now)?;
                decided(name, vec![token], Some(issued))
            }
            PrincipalCommand::RevokeToken { id } => {
                let principal = self.revocable_token(&id)?;
                decided(principal, vec![PrincipalEvent::TokenRevoked { id }], None)
            }
            PrincipalCommand::Grant { name, role } => {
                if self.live(&name)?.roles.contains(&role) {
                    return Err(PrincipalError::NoChange(format!(
                        "{name} already has the {role} role"
                    )));
                }
                let e = PrincipalEvent::RoleGranted {
                    name: name.clone(),
                    role,
                };
                decided(name, vec![e], None)
            }
            PrincipalCommand::Revoke { name, role } => {
                self.check_role_revocable(&name, role)?;
                let e = PrincipalEvent::RoleRevoked {
                    name: name.clone(),
                    role,
                };
                decided(name, vec![e], None)
            }
            PrincipalCommand::RevokePrincipal { name } => {
                if self.known(&name)?.revoked {
                    return Err(PrincipalError::NoChange(format!(
                        "{name} is already revoked"
                    )));
                }
                self.keep_an_admin(&name)?;
                let e = PrincipalEvent::PrincipalRevoked { name: name.clone() };
                decided(name, vec![e], None)
            }
        })
    }

    /// The principal of token `id`, if it can be revoked.
    fn revocable_token(&self, id: &str) -> Result<String, PrincipalError> {
        let t = self
            .tokens
            .get(id)
            .ok_or_else(|| PrincipalError::UnknownToken(id.to_string()))?;
        if t.revoked {
            return Err(PrincipalError::NoChange(format!(
                "token {id} is already revoked"
            )));
        }
        Ok(t.principal.clone())
    }

    /// Refuses taking `role` from `name` when it lacks it, or when it is the last admin.
    fn check_role_revocable(&self, name: &str, role: Role) -> Result<(), PrincipalError> {
        if !self.live(name)?.roles.contains(&role) {
            return Err(PrincipalError::NoChange(format!(
                "{name} does not have the {role} role"
            )));
        }
        if role == Role::Admin {
            self.keep_an_admin(name)?;
        }
        Ok(())
    }

    /// Principal `name` with its tokens, and the token just issued.
    fn outcome(
        &self,
        name: &str,
        issued: Option<IssuedToken>,
    ) -> Result<PrincipalOutcome, PrincipalError> {
        let principal = self.known(name)?.clone();
        let tokens = self
            .tokens
            .values()
            .filter(|t| t.principal == name)
            .cloned()
            .collect();
        Ok(PrincipalOutcome {
            principal,
            tokens,
            issued,
        })
    }
}

impl PrincipalCommand {
    /// The principal concerned, if `events` are what this command appended (a token's
    /// secret aside, which no event holds); `None` when they are another command's.
    fn decided_as(&self, events: &[PrincipalEvent], dir: &Directory) -> Option<String> {
        use PrincipalEvent as E;
        let issued_to = |e: &E, who: &str, expiry: Option<i64>| {
            matches!(e, E::TokenIssued { principal, expires_at_us, .. }
                if principal == who && *expires_at_us == expiry)
        };
        let same = match (self, events) {
            (
                PrincipalCommand::Add {
                    name,
                    roles,
                    expires_at_us,
                },
                [E::Added { name: n, roles: r }, token],
            ) => n == name && r == roles && issued_to(token, name, *expires_at_us),
            (
                PrincipalCommand::Issue {
                    name,
                    expires_at_us,
                },
                [token],
            ) => issued_to(token, name, *expires_at_us),
            (PrincipalCommand::RevokeToken { id }, [E::TokenRevoked { id: i }]) => {
                return (i == id).then(|| dir.tokens.get(id).map(|t| t.principal.clone()))?;
            }
            (PrincipalCommand::Grant { name, role }, [E::RoleGranted { name: n, role: r }])
            | (PrincipalCommand::Revoke { name, role }, [E::RoleRevoked { name: n, role: r }]) => {
                n == name && r == role
            }
            (PrincipalCommand::RevokePrincipal { name }, [E::PrincipalRevoked { name: n }]) => {
                n == name
            }
            _ => false,
        };
        same.then(|| self.principal().to_string())
    }

    /// The principal the command names (`RevokeToken` names a token, not a principal).
    fn principal(&self) -> &str {
        match self {
            PrincipalCommand::Add { name, .. }
            | PrincipalCommand::Issue { name, .. }
            | PrincipalCommand::Grant { name, .. }
            | PrincipalCommand::Revoke { name, .. }
            | PrincipalCommand::RevokePrincipal { name } => name,
            PrincipalCommand::RevokeToken { id } => id,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_store::MemoryStore;

    fn principals() -> (Arc<MemoryStore>, Principals) {
        let store = Arc::new(MemoryStore::default());
        let p = Principals::new(store.clone());
        (store, p)
    }

    fn add(p: &Principals, name: &str, roles: &[Role], exp: Option<i64>) -> IssuedToken {
        p.execute(
            PrincipalCommand::Add {
                name: name.into(),
                roles: roles.iter().copied().collect(),
                expires_at_us: exp,
            },
            "admin:test",
        )
        .unwrap()
        .issued
        .unwrap()
    }

    #[test]
    fn a_token_authenticates_its_principal_and_only_its_hash_is_stored() {
        let (store, p) = principals();
        let t = add(&p, "robot:arm-1", &[Role::Robot], None);
        let who = p.authenticate(&t.token).unwrap();
        assert_eq!(who.name, "robot:arm-1");
        assert_eq!(who.roles, [Role::Robot].into());
        assert_eq!(p.authenticate("sst_00"), Err(AuthError::Unknown));
        let events = store.read_all(0, 10).unwrap();
        assert_eq!(events.len(), 2);
        for e in &events {
            assert_eq!(e.stream, PRINCIPALS_STREAM);
            assert_eq!(e.event.actor, "admin:test");
            let secret = t.token.as_bytes();
            assert!(!e.event.payload.windows(secret.len()).any(|w| w == secret));
        }
    }

    #[test]
    fn revoked_and_expired_tokens_are_refused() {
        let (_, p) = principals();
        let t = add(&p, "teacher:alice", &[Role::Teacher], None);
        p.execute(
            PrincipalCommand::RevokeToken { id: t.id.clone() },
            "admin:test",
        )
        .unwrap();
        assert!(matches!(
            p.authenticate(&t.token),
            Err(AuthError::Revoked { .. })
        ));
        let soon = now_us() + 50_000;
        let s = p
            .execute(
                PrincipalCommand::Issue {
                    name: "teacher:alice".into(),
                    expires_at_us: Some(soon),
                },
                "admin:test",
            )
            .unwrap()
            .issued
            .unwrap();
        assert!(p.authenticate(&s.token).is_ok());
        std::thread::sleep(std::time::Duration::from_millis(60));
        assert!(matches!(
            p.authenticate(&s.token),
            Err(AuthError::Expired { .. })
        ));
    }

    #[test]
    fn a_second_directory_on_the_same_log_sees_every_change() {
        let (store, p) = principals();
        add(&p, "admin:root", &[Role::Admin], None);
        let t = add(&p, "auditor:eve", &[Role::Auditor], None);
        p.execute(
            PrincipalCommand::Grant {
                name: "auditor:eve".into(),
                role: Role::Admin,
            },
            "admin:test",
        )
        .unwrap();
        let other = Principals::new(store);
        assert_eq!(
            other.authenticate(&t.token).unwrap().roles,
            [Role::Auditor, Role::Admin].into()
        );
        p.execute(
            PrincipalCommand::Revoke {
                name: "auditor:eve".into(),
                role: Role::Admin,
            },
            "admin:test",
        )
        .unwrap();
        assert_eq!(
            other.authenticate(&t.token).unwrap().roles,
            [Role::Auditor].into()
        );
    }

    #[test]
    fn the_last_admin_can_neither_lose_its_role_nor_be_revoked() {
        let (store, p) = principals();
        add(&p, "admin:root", &[Role::Admin, Role::Teacher], None);
        add(&p, "teacher:alice", &[Role::Teacher], None);
        let drop_role = |name: &str| PrincipalCommand::Revoke {
            name: name.into(),
            role: Role::Admin,
        };
        let revoke = |name: &str| PrincipalCommand::RevokePrincipal { name: name.into() };
        let head = store.head();
        for cmd in [drop_role("admin:root"), revoke("admin:root")] {
            match p.execute(cmd.clone(), "admin:root") {
                Err(e @ PrincipalError::LastAdmin(_)) => {
                    assert!(e
                        .to_string()
                        .contains("grant admin to another principal first"))
                }
                other => panic!("{cmd:?}: expected LastAdmin, got {other:?}"),
            }
        }
        assert_eq!(store.head(), head, "nothing stored");
        // Its other roles are its own to drop; with a second admin, the first may go.
        let teacher = PrincipalCommand::Revoke {
            name: "admin:root".into(),
            role: Role::Teacher,
        };
        p.execute(teacher, "admin:root").unwrap();
        let grant = PrincipalCommand::Grant {
            name: "teacher:alice".into(),
            role: Role::Admin,
        };
        p.execute(grant, "admin:root").unwrap();
        p.execute(revoke("admin:root"), "teacher:alice").unwrap();
        assert!(matches!(
            p.execute(drop_role("teacher:alice"), "teacher:alice"),
            Err(PrincipalError::LastAdmin(_))
        ));
    }

    #[test]
    fn the_servers_own_actor_names_are_not_principal_names() {
        let (store, p) = principals();
        for name in RESERVED_NAMES {
            let cmd = PrincipalCommand::Add {
                name: name.into(),
                roles: [Role::Teacher].into(),
                expires_at_us: None,
            };
            match p.execute(cmd, "admin:test") {
                Err(e @ PrincipalError::ReservedName(_)) => {
                    assert!(e.to_string().contains(name), "{e}")
                }
                other => panic!("{name}: expected ReservedName, got {other:?}"),
            }
            assert!(check_name(name).is_err(), "{name} in a certificate");
        }
        assert!(RESERVED_NAMES.contains(&"switcher"));
        assert_eq!(store.head(), 0);
    }

    #[test]
    fn every_principal_change_retried_under_its_command_id_appends_nothing() {
        let (store, p) = principals();
        add(&p, "admin:root", &[Role::Admin], None);
        let robot = PrincipalCommand::Add {
            name: "robot:a".into(),
            roles: [Role::Robot].into(),
            expires_at_us: None,
        };
        let first = p.execute_as(robot.clone(), "admin:root", "c1").unwrap();
        let token = first.issued.clone().unwrap();
        let issue = PrincipalCommand::Issue {
            name: "robot:a".into(),
            expires_at_us: None,
        };
        let second = p.execute_as(issue.clone(), "admin:root", "c2").unwrap();
        let changes = [
            (robot, "c1"),
            (issue, "c2"),
            (
                PrincipalCommand::Grant {
                    name: "robot:a".into(),
                    role: Role::Teacher,
                },
                "c3",
            ),
            (
                PrincipalCommand::Revoke {
                    name: "robot:a".into(),
                    role: Role::Teacher,
                },
                "c4",
            ),
            (
                PrincipalCommand::RevokeToken {
                    id: second.issued.unwrap().id,
                },
                "c5",
            ),
            (
                PrincipalCommand::RevokePrincipal {
                    name: "robot:a".into(),
                },
                "c6",
            ),
        ];
        for (cmd, id) in &changes[2..] {
            p.execute_as(cmd.clone(), "admin:root", id).unwrap();
        }
        let head = store.head();
        for (cmd, id) in &changes {
            let again = p.execute_as(cmd.clone(), "admin:root", id).unwrap();
            assert_eq!(again.principal.name, "robot:a", "{cmd:?}");
            assert_eq!(store.head(), head, "{cmd:?} retried");
            if let Some(t) = again.issued {
                assert!(t.token.is_empty(), "{cmd:?}: shown once");
            }
        }
        let retried = p
            .execute_as(changes[0].0.clone(), "admin:root", "c1")
            .unwrap();
        assert_eq!(retried.issued.unwrap().id, token.id);
        for (cmd, id) in [(&changes[2].0, "c1"), (&changes[0].0, "c6")] {
            match p.execute_as(cmd.clone(), "admin:root", id) {
                Err(PrincipalError::CommandIdReused(used)) => assert_eq!(used, id),
                other => panic!("{cmd:?} as {id}: {other:?}"),
            }
        }
        assert_eq!(store.head(), head);
        let ids: Vec<_> = store
            .read_stream(PRINCIPALS_STREAM, 0, Direction::Forward, 100)
            .unwrap()
            .into_iter()
            .map(|e| e.event.id)
            .collect();
        assert!(ids.contains(&"c1/0".to_string()) && ids.contains(&"c1/1".to_string()));
    }

    #[test]
    fn bad_commands_store_nothing() {
        let (store, p) = principals();
        add(&p, "robot:a", &[Role::Robot], None);
        let head = store.head();
        let bad = [
            PrincipalCommand::Add {
                name: "robot:a".into(),
                roles: [Role::Robot].into(),
                expires_at_us: None,
            },
            PrincipalCommand::Add {
                name: "has space".into(),
                roles: [Role::Robot].into(),
                expires_at_us: None,
            },
            PrincipalCommand::Add {
                name: "robot:b".into(),
                roles: BTreeSet::new(),
                expires_at_us: None,
            },
            PrincipalCommand::Issue {
                name: "robot:a".into(),
                expires_at_us: Some(1),
            },
            PrincipalCommand::Issue {
                name: "robot:nobody".into(),
                expires_at_us: None,
            },
            PrincipalCommand::Grant {
                name: "robot:a".into(),
                role: Role::Robot,
            },
            PrincipalCommand::RevokeToken { id: "nope".into() },
        ];
        for cmd in bad {
            assert!(p.execute(cmd.clone(), "admin:test").is_err(), "{cmd:?}");
        }
        assert_eq!(store.head(), head);
    }

    #[test]
    fn a_revoked_principal_is_refused_whatever_it_presents_and_takes_no_changes() {
        let (store, p) = principals();
        let t = add(&p, "robot:arm-1", &[Role::Robot], None);
        assert_eq!(
            p.authenticate_certificate("robot:arm-1").unwrap().name,
            "robot:arm-1"
        );
        let revoke = PrincipalCommand::RevokePrincipal {
            name: "robot:arm-1".into(),
        };
        assert!(
            p.execute(revoke.clone(), "admin:test")
                .unwrap()
                .principal
                .revoked
        );
        let refused = || Err(AuthError::PrincipalRevoked("robot:arm-1".into()));
        assert_eq!(p.authenticate(&t.token), refused());
        assert_eq!(p.authenticate_certificate("robot:arm-1"), refused());
        assert_eq!(
            p.authenticate_certificate("robot:nobody"),
            Err(AuthError::UnknownPrincipal("robot:nobody".into()))
        );
        let head = store.head();
        let issue = PrincipalCommand::Issue {
            name: "robot:arm-1".into(),
            expires_at_us: None,
        };
        assert!(matches!(
            p.execute(issue, "admin:test"),
            Err(PrincipalError::Revoked(_))
        ));
        assert!(matches!(
            p.execute(revoke, "admin:test"),
            Err(PrincipalError::NoChange(_))
        ));
        assert_eq!(store.head(), head);
        // Still listed: the log names it as an actor.
        let other = Principals::new(store);
        let listed = other.list().unwrap();
        assert!(listed[0].0.revoked, "{listed:?}");
    }

    /// A certificate with these subject alternative names, signed by itself (the TLS
    /// handshake checks signatures; the name is all that is read here).
    fn certificate(sans: Vec<rcgen::SanType>) -> Vec<u8> {
        let mut params = rcgen::CertificateParams::default();
        params.subject_alt_names = sans;
        let key = rcgen::KeyPair::generate().unwrap();
        params.self_signed(&key).unwrap().der().to_vec()
    }

    fn uri(s: &str) -> rcgen::SanType {
        rcgen::SanType::URI(s.try_into().unwrap())
    }

    #[test]
    fn a_certificate_names_its_principal_by_uri_only() {
        let named = certificate(vec![
            rcgen::SanType::DnsName("arm-1.lab".try_into().unwrap()),
            uri(&certificate_uri("robot:arm-1")),
        ]);
        assert_eq!(
            certificate_principal(&named).unwrap().as_deref(),
            Some("robot:arm-1")
        );
        assert_eq!(certificate_principal(&certificate(vec![])).unwrap(), None);
        let other_uri = certificate(vec![uri("https://lab.example/robot:arm-1")]);
        assert_eq!(certificate_principal(&other_uri).unwrap(), None);
        let two = certificate(vec![
            uri(&certificate_uri("robot:arm-1")),
            uri(&certificate_uri("admin:root")),
        ]);
        assert!(matches!(
            certificate_principal(&two),
            Err(AuthError::BadCertificate(_))
        ));
        let bad_name = certificate(vec![uri(&certificate_uri("a/b"))]);
        assert!(certificate_principal(&bad_name).is_err());
        assert!(certificate_principal(b"not a certificate").is_err());
    }

    #[test]
    fn every_event_round_trips_through_its_payload() {
        let events = [
            PrincipalEvent::Added {
                name: "a:b".into(),
                roles: [Role::Robot, Role::Admin].into(),
            },
            PrincipalEvent::RoleGranted {
                name: "a:b".into(),
                role: Role::Auditor,
            },
            PrincipalEvent::RoleRevoked {
                name: "a:b".into(),
                role: Role::Teacher,
            },
            PrincipalEvent::TokenIssued {
                principal: "a:b".into(),
                id: "0011".into(),
                hash: [7; 32],
                expires_at_us: Some(5),
            },
            PrincipalEvent::TokenRevoked { id: "0011".into() },
            PrincipalEvent::PrincipalRevoked { name: "a:b".into() },
        ];
        let schema = Schema::seeswitch();
        for e in events {
            let (t, payload) = encode(&e);
            let v = schema.current_version(t).unwrap();
            assert_eq!(decode_stored(&schema, t, v, &payload).unwrap(), e);
        }
        assert!(decode("TaskCreated", b"").is_err());
        assert!(decode("TokenIssued", b"\x1a\x01\x00").is_err());
    }
}
