//! The servers over one log, as execution sees them: this server's id, and which servers are
//! alive now with the address each is reached at. A session lives on the server that opened
//! it (or last resumed or took it over, as its record says: [`SessionRecord::server`]); when
//! that server is no longer alive, another takes the session over ([`Engine::take_over`]).
//!
//! Transport-free: who is alive is told through a watch channel — by the JetStream log's
//! presence bucket on a fleet, or fixed to this one server over a log of its own.
//!
//! [`SessionRecord::server`]: seeswitch_domain::session::SessionRecord::server
//! [`Engine::take_over`]: super::Engine::take_over

use std::collections::BTreeMap;
use std::sync::Arc;

use tokio::sync::watch;

/// The servers alive, by id: each one's address.
pub type Servers = BTreeMap<String, String>;

/// Work that one server of the fleet does for all (retraining a DS after a change): the
/// first to claim a key does it. Claims are named by what they cover, so retrying work that
/// was claimed finds the claim.
pub trait Claims: Send + Sync {
    /// Whether this server won `key` (a name of `[A-Za-z0-9_-]`); `false`: another did.
    fn claim(&self, key: &str) -> bool;
    /// Gives `key` up: the work failed, and may be claimed again.
    fn release(&self, key: &str);
}

/// This server among the servers over its log.
#[derive(Clone)]
pub struct Fleet {
    server: String,
    servers: watch::Receiver<Servers>,
    /// `None`: one server alone, which does all the work.
    claims: Option<Arc<dyn Claims>>,
}

impl std::fmt::Debug for Fleet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fleet")
            .field("server", &self.server)
            .field("servers", &*self.servers.borrow())
            .field("claims", &self.claims.is_some())
            .finish()
    }
}

impl Fleet {
    /// This server (`server`) among those `servers` says are alive.
    pub fn new(server: &str, servers: watch::Receiver<Servers>) -> Self {
        Fleet {
            server: server.to_string(),
            servers,
            claims: None,
        }
    }

    /// The same, claiming shared work through `claims`.
    pub fn with_claims(mut self, claims: Arc<dyn Claims>) -> Self {
        self.claims = Some(claims);
        self
    }

    /// Whether this server is the one to do the work `what` names (any text: it is digested
    /// into a key): always, alone.
    pub fn claim(&self, what: &str) -> bool {
        match &self.claims {
            None => true,
            Some(claims) => claims.claim(&claim_key(what)),
        }
    }

    /// Gives up the claim on `what` (its work failed).
    pub fn release(&self, what: &str) {
        if let Some(claims) = &self.claims {
            claims.release(&claim_key(what));
        }
    }

    /// One server alone over its log, reached at `address`.
    pub fn alone(server: &str, address: &str) -> Self {
        let servers = Servers::from([(server.to_string(), address.to_string())]);
        // The sender may go: a receiver keeps the last value.
        Fleet::new(server, watch::channel(servers).1)
    }

    /// This server's id (recorded in the sessions it opens, resumes or takes over).
    pub fn server(&self) -> &str {
        &self.server
    }

    /// Where `server` is reached, if it is alive.
    pub fn address(&self, server: &str) -> Option<String> {
        self.servers.borrow().get(server).cloned()
    }

    /// Whether `server` is alive: this one always is.
    pub fn is_alive(&self, server: &str) -> bool {
        server == self.server || self.servers.borrow().contains_key(server)
    }

    /// Whether other servers serve the log now: a session this one lets go is taken over.
    pub fn has_others(&self) -> bool {
        self.servers.borrow().keys().any(|s| *s != self.server)
    }

    /// Changes to the servers alive.
    pub fn changes(&self) -> watch::Receiver<Servers> {
        self.servers.clone()
    }
}

/// The key of a claim on `what`: its digest, as a key may not hold every character.
fn claim_key(what: &str) -> String {
    blake3::hash(what.as_bytes()).to_hex().to_string()
}

impl Default for Fleet {
    /// An unnamed server alone over its log (the id records written before servers had ids
    /// carry).
    fn default() -> Self {
        Fleet::alone("", "")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_is_alive_to_itself_and_others_while_present() {
        let (tx, rx) = watch::channel(Servers::from([("a".into(), "10.0.0.1:50051".into())]));
        let fleet = Fleet::new("b", rx);
        assert!(fleet.is_alive("b"), "present or not, this server is alive");
        assert!(fleet.is_alive("a"));
        assert_eq!(fleet.address("a").as_deref(), Some("10.0.0.1:50051"));
        tx.send_replace(Servers::new());
        assert!(!fleet.is_alive("a"));
        assert!(
            !fleet.is_alive(""),
            "records without a server belong to no live server"
        );
        assert!(Fleet::default().is_alive(""));
        assert!(!fleet.has_others());
        tx.send_replace(Servers::from([("a".into(), String::new())]));
        assert!(fleet.has_others());
        assert!(!Fleet::alone("a", "").has_others());
    }

    /// Claims kept in this process: what one process's servers share.
    struct Local(std::sync::Mutex<std::collections::BTreeSet<String>>);

    impl Claims for Local {
        fn claim(&self, key: &str) -> bool {
            self.0.lock().unwrap().insert(key.to_string())
        }
        fn release(&self, key: &str) {
            self.0.lock().unwrap().remove(key);
        }
    }

    #[test]
    fn of_servers_claiming_the_same_work_one_does_it_and_alone_a_server_does_all() {
        let claims: Arc<dyn Claims> = Arc::new(Local(Default::default()));
        let a = Fleet::alone("a", "").with_claims(claims.clone());
        let b = Fleet::alone("b", "").with_claims(claims);
        assert!(a.claim("retrain peg d1 v7"));
        assert!(!b.claim("retrain peg d1 v7"), "claimed once");
        assert!(b.claim("retrain peg d1 v8"));
        b.release("retrain peg d1 v8");
        assert!(a.claim("retrain peg d1 v8"), "a released claim is free");
        assert!(Fleet::alone("c", "").claim("retrain peg d1 v7"));
    }
}
