//! Principals as a service: [`Principals`] keeps the domain's [`Directory`] (the fold of
//! [`PRINCIPALS_STREAM`], in `seeswitch_domain::principal`) current against the store and
//! appends each change it decides, with ids `<command id>/<n>` like every command; the wire
//! form of principal events; and client certificates that name a principal
//! ([`certificate_principal`]). The domain's types are re-exported here.
//!
//! Transport-free: the gRPC layer (`api::auth`, `api::principals`) maps its errors to
//! statuses.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex, MutexGuard};

use prost::Message;
use rand::RngCore;
use seeswitch_migrations::{MigrationError, Schema};
use seeswitch_proto::v1 as pb;

use crate::command_ids;
pub use seeswitch_domain::principal::*;
use seeswitch_store::{Direction, EventStore, ExpectedVersion, NewEvent, StoreError};

pub use seeswitch_domain::streams::{is_system_stream, PRINCIPALS_STREAM};

/// How a client certificate names its principal: a subject-alternative-name URI of this
/// prefix followed by the name (`seeswitch:principal:robot:fr3-1`), as `seeswitch cert
/// client` writes it. A URI rather than the subject's common name, so that a certificate made
/// for something else (a host, a person's e-mail) never happens to name a principal.
pub const CERTIFICATE_URI_PREFIX: &str = "seeswitch:principal:";

/// Events read per page while catching up.
const PAGE: usize = 1024;

/// Role values on the wire.
pub trait RoleWire: Sized {
    /// The wire value.
    fn to_pb(self) -> pb::Role;
    /// The role of wire value `v`.
    fn from_pb(v: i32) -> Result<Self, Refusal>;
}

impl RoleWire for Role {
    /// The wire value.
    fn to_pb(self) -> pb::Role {
        match self {
            Role::Robot => pb::Role::Robot,
            Role::Teacher => pb::Role::Teacher,
            Role::Auditor => pb::Role::Auditor,
            Role::Admin => pb::Role::Admin,
        }
    }

    /// The role of wire value `v`.
    fn from_pb(v: i32) -> Result<Role, Refusal> {
        match pb::Role::try_from(v) {
            Ok(pb::Role::Robot) => Ok(Role::Robot),
            Ok(pb::Role::Teacher) => Ok(Role::Teacher),
            Ok(pb::Role::Auditor) => Ok(Role::Auditor),
            Ok(pb::Role::Admin) => Ok(Role::Admin),
            _ => Err(Refusal::UnknownRole(format!("wire value {v}"))),
        }
    }
}

/// Why a directory change or read failed.
#[derive(Debug, thiserror::Error)]
pub enum PrincipalError {
    /// The directory refused the change.
    #[error(transparent)]
    Refused(#[from] Refusal),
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
            let from = guard.0.version();
            let page = self
                .store
                .read_stream(PRINCIPALS_STREAM, from, Direction::Forward, PAGE);
            let page = match page {
                Ok(p) => p,
                Err(StoreError::StreamNotFound(_)) => Vec::new(),
                Err(e) => return Err(e.into()),
            };
            let n = page.len();
            for e in &page {
                guard.0.apply(&self.decode(e)?);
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
        Ok(self.current()?.0.is_empty())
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
                .ok_or_else(|| PrincipalError::from(Refusal::NoChange("no token issued".into())));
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
            .ok_or_else(|| PrincipalError::from(Refusal::NoChange("no token issued".into())))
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
        let mut secret = || {
            let mut secret = [0u8; 32];
            rand::rngs::OsRng.fill_bytes(&mut secret);
            secret
        };
        let mut now = Now {
            us: now_us(),
            secret: &mut secret,
        };
        let decided = guard.0.decide(cmd, &mut now)?;
        let expected = ExpectedVersion::after(guard.0.version());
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
        Ok(guard.0.outcome(&decided.principal, decided.issued)?)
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
            dir.version(),
            command_id,
        )?;
        if stored.is_empty() {
            return Ok(None);
        }
        let events = stored
            .iter()
            .map(|e| self.decode(e))
            .collect::<Result<Vec<_>, _>>()?;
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

    /// The principal event `e` holds, lifted to the current schema.
    fn decode(&self, e: &seeswitch_store::RecordedEvent) -> Result<PrincipalEvent, PrincipalError> {
        decode_stored(
            &self.schema,
            &e.event.event_type,
            e.event.schema_version,
            &e.event.payload,
        )
        .map_err(|reason| PrincipalError::Corrupt {
            version: e.version,
            reason,
        })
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
                Err(PrincipalError::Refused(e @ Refusal::LastAdmin(_))) => {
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
            Err(PrincipalError::Refused(Refusal::LastAdmin(_)))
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
                Err(PrincipalError::Refused(e @ Refusal::ReservedName(_))) => {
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
            Err(PrincipalError::Refused(Refusal::Revoked(_)))
        ));
        assert!(matches!(
            p.execute(revoke, "admin:test"),
            Err(PrincipalError::Refused(Refusal::NoChange(_)))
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
