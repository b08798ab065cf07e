//! Who may do what (the domain): principals (robots and people), their roles and their
//! tokens, as the fold of the principals' events ([`Directory`]), and the decision of each
//! change an admin asks for ([`Directory::decide`]). Tokens are 256 random bits shown once;
//! only their BLAKE3 hash is in an event (a slow password hash buys nothing for secrets of
//! that entropy). Storage, wire codecs and certificates are the service's.

use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Prefix of every bearer token, so a leaked one is recognisable (and greppable).
const TOKEN_PREFIX: &str = "sst_";

/// Longest principal name, in bytes.
const MAX_NAME_LEN: usize = 128;

/// The actor of the events the server appends by itself (retrained classifiers).
pub const SWITCHER_ACTOR: &str = "switcher";

/// The actor of every event `seeswitch import npz` writes.
pub const IMPORT_ACTOR: &str = "import:npz";

/// The actor of a demonstration `seeswitch import mcap` writes into a stopped server's store
/// (against a running server, the token's principal is the actor).
pub const IMPORT_MCAP_ACTOR: &str = "import:mcap";

/// The actor of changes made with `seeswitch principal …` on a stopped server's store.
pub const LOCAL_ACTOR: &str = "local:cli";

/// Actor names the server and its tools write events as themselves: no principal may take
/// one, or its events would pass for theirs.
pub const RESERVED_NAMES: [&str; 4] =
    [SWITCHER_ACTOR, IMPORT_ACTOR, IMPORT_MCAP_ACTOR, LOCAL_ACTOR];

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
    pub fn parse(s: &str) -> Result<Role, Refusal> {
        Role::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| Refusal::UnknownRole(s.to_string()))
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

/// One change of the directory, as stored in [`PRINCIPALS_STREAM`](crate::streams::PRINCIPALS_STREAM).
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

/// The clock and the source of token secrets a decision uses (the service passes the system
/// clock and the OS's random numbers; tests pass their own).
pub struct Now<'a> {
    /// Now, µs since the Unix epoch.
    pub us: i64,
    /// A fresh 256-bit secret for each token issued.
    pub secret: &'a mut dyn FnMut() -> [u8; 32],
}

/// Why the directory refuses a change.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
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
pub fn check_name(name: &str) -> Result<(), Refusal> {
    if name.is_empty()
        || name.len() > MAX_NAME_LEN
        || name
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || c == '/')
    {
        return Err(Refusal::InvalidName(name.to_string()));
    }
    if RESERVED_NAMES.contains(&name) {
        return Err(Refusal::ReservedName(name.to_string()));
    }
    Ok(())
}

/// The BLAKE3 hash of a token: what the directory keeps of it.
pub fn hash_token(token: &str) -> [u8; 32] {
    *blake3::hash(token.as_bytes()).as_bytes()
}

/// A token's public id: the first 8 bytes of its hash, in hex.
pub fn token_id(hash: &[u8; 32]) -> String {
    hash[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// The fold of [`PRINCIPALS_STREAM`](crate::streams::PRINCIPALS_STREAM): who exists, with which roles and tokens.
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

    /// Events folded so far: the stream version the next event gets.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Whether no principal exists (a fresh store needs its first admin).
    pub fn is_empty(&self) -> bool {
        self.principals.is_empty()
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

    fn known(&self, name: &str) -> Result<&Principal, Refusal> {
        self.principals
            .get(name)
            .ok_or_else(|| Refusal::UnknownPrincipal(name.to_string()))
    }

    /// Refuses a change that takes `name`'s admin role away (or all of its roles, revoking
    /// it) when no other unrevoked principal holds that role: nobody could manage the
    /// principals of a running server any more.
    fn keep_an_admin(&self, name: &str) -> Result<(), Refusal> {
        let admin = |p: &Principal| !p.revoked && p.roles.contains(&Role::Admin);
        let is_admin = self.principals.get(name).is_some_and(admin);
        let another = self.principals.values().any(|p| p.name != name && admin(p));
        if is_admin && !another {
            return Err(Refusal::LastAdmin(name.to_string()));
        }
        Ok(())
    }

    /// The principal `name`, if it exists and is not revoked (a revoked one takes no changes).
    fn live(&self, name: &str) -> Result<&Principal, Refusal> {
        let p = self.known(name)?;
        if p.revoked {
            return Err(Refusal::Revoked(name.to_string()));
        }
        Ok(p)
    }

    /// A new token for `principal`, with the event that records it.
    fn issue(
        &self,
        principal: &str,
        expires_at_us: Option<i64>,
        now: &mut Now<'_>,
    ) -> Result<(IssuedToken, PrincipalEvent), Refusal> {
        if let Some(t) = expires_at_us.filter(|t| *t <= now.us) {
            return Err(Refusal::ExpiredAlready(t));
        }
        let secret = (now.secret)();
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

/// A command decided on the directory: the events to append, the principal they concern,
/// and the token issued (its secret exists only here, never in an event).
pub struct Decided {
    /// The principal the change concerns.
    pub principal: String,
    /// The events to append.
    pub events: Vec<PrincipalEvent>,
    /// The token issued, with its secret.
    pub issued: Option<IssuedToken>,
}

impl Directory {
    /// The events `cmd` gives now, or why it is refused.
    pub fn decide(&self, cmd: PrincipalCommand, now: &mut Now<'_>) -> Result<Decided, Refusal> {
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
                    return Err(Refusal::NoRoles);
                }
                if self.principal(&name).is_some() {
                    return Err(Refusal::AlreadyExists(name));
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
                    return Err(Refusal::NoChange(format!(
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
                    return Err(Refusal::NoChange(format!("{name} is already revoked")));
                }
                self.keep_an_admin(&name)?;
                let e = PrincipalEvent::PrincipalRevoked { name: name.clone() };
                decided(name, vec![e], None)
            }
        })
    }

    /// The principal of token `id`, if it can be revoked.
    fn revocable_token(&self, id: &str) -> Result<String, Refusal> {
        let t = self
            .tokens
            .get(id)
            .ok_or_else(|| Refusal::UnknownToken(id.to_string()))?;
        if t.revoked {
            return Err(Refusal::NoChange(format!("token {id} is already revoked")));
        }
        Ok(t.principal.clone())
    }

    /// Refuses taking `role` from `name` when it lacks it, or when it is the last admin.
    fn check_role_revocable(&self, name: &str, role: Role) -> Result<(), Refusal> {
        if !self.live(name)?.roles.contains(&role) {
            return Err(Refusal::NoChange(format!(
                "{name} does not have the {role} role"
            )));
        }
        if role == Role::Admin {
            self.keep_an_admin(name)?;
        }
        Ok(())
    }

    /// Principal `name` with its tokens, and the token just issued.
    pub fn outcome(
        &self,
        name: &str,
        issued: Option<IssuedToken>,
    ) -> Result<PrincipalOutcome, Refusal> {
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
    pub fn decided_as(&self, events: &[PrincipalEvent], dir: &Directory) -> Option<String> {
        use PrincipalEvent as E;
        let issued_to = |e: &E, who: &str, expiry: Option<i64>| {
            matches!(e, E::TokenIssued { principal, expires_at_us, .. }
                if principal == who && *expires_at_us == expiry)
        };
        let (same, name) = match (self, events) {
            (
                PrincipalCommand::Add {
                    name,
                    roles,
                    expires_at_us,
                },
                [E::Added { name: n, roles: r }, token],
            ) => (
                n == name && r == roles && issued_to(token, name, *expires_at_us),
                name,
            ),
            (
                PrincipalCommand::Issue {
                    name,
                    expires_at_us,
                },
                [token],
            ) => (issued_to(token, name, *expires_at_us), name),
            // A token names its principal: the directory says whose it was.
            (PrincipalCommand::RevokeToken { id }, [E::TokenRevoked { id: i }]) => {
                return (i == id).then(|| dir.tokens.get(id).map(|t| t.principal.clone()))?;
            }
            (PrincipalCommand::Grant { name, role }, [E::RoleGranted { name: n, role: r }])
            | (PrincipalCommand::Revoke { name, role }, [E::RoleRevoked { name: n, role: r }]) => {
                (n == name && r == role, name)
            }
            (PrincipalCommand::RevokePrincipal { name }, [E::PrincipalRevoked { name: n }]) => {
                (n == name, name)
            }
            _ => return None,
        };
        same.then(|| name.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decides `cmd` at time 1000 with secrets 1, 2, 3… and folds its events in.
    fn run(dir: &mut Directory, cmd: PrincipalCommand) -> Result<Decided, Refusal> {
        let mut n = 0u8;
        let mut secret = || {
            n += 1;
            [n; 32]
        };
        let mut now = Now {
            us: 1000,
            secret: &mut secret,
        };
        let decided = dir.decide(cmd, &mut now)?;
        for e in &decided.events {
            dir.apply(e);
        }
        Ok(decided)
    }

    #[test]
    fn a_decided_token_authenticates_its_principal_until_it_expires_or_is_revoked() {
        let mut dir = Directory::default();
        let add = PrincipalCommand::Add {
            name: "robot:a".into(),
            roles: [Role::Robot].into(),
            expires_at_us: Some(2000),
        };
        let decided = run(&mut dir, add.clone()).unwrap();
        let token = decided.issued.unwrap();
        assert!(token.token.starts_with(TOKEN_PREFIX));
        assert_eq!(token.id, token_id(&hash_token(&token.token)));
        assert_eq!(dir.version(), 2);
        assert_eq!(
            add.decided_as(&decided.events, &dir).as_deref(),
            Some("robot:a")
        );
        assert_eq!(
            dir.authenticate(&token.token, 1500).unwrap().name,
            "robot:a"
        );
        assert!(matches!(
            dir.authenticate(&token.token, 2000),
            Err(AuthError::Expired { .. })
        ));
        assert_eq!(
            run(&mut dir, add).err(),
            Some(Refusal::AlreadyExists("robot:a".into()))
        );
        run(
            &mut dir,
            PrincipalCommand::RevokeToken {
                id: token.id.clone(),
            },
        )
        .unwrap();
        assert!(matches!(
            dir.authenticate(&token.token, 1500),
            Err(AuthError::Revoked { .. })
        ));
    }

    #[test]
    fn the_last_admin_keeps_the_role_and_reserved_names_are_refused() {
        let mut dir = Directory::default();
        let add = |name: &str, role| PrincipalCommand::Add {
            name: name.into(),
            roles: [role].into(),
            expires_at_us: None,
        };
        run(&mut dir, add("admin:root", Role::Admin)).unwrap();
        let revoke = PrincipalCommand::Revoke {
            name: "admin:root".into(),
            role: Role::Admin,
        };
        assert_eq!(
            run(&mut dir, revoke).err(),
            Some(Refusal::LastAdmin("admin:root".into()))
        );
        for name in RESERVED_NAMES {
            assert_eq!(
                run(&mut dir, add(name, Role::Teacher)).err(),
                Some(Refusal::ReservedName(name.into()))
            );
        }
        assert_eq!(dir.version(), 2);
    }
}
