//! `seeswitch principal …`: manage principals directly in a store whose server is stopped —
//! the bootstrap path for the first admin (later changes can go through the Principals API).

use std::collections::BTreeSet;

use anyhow::Context;
use seeswitch_server::principals::{now_us, PrincipalCommand, Principals, Role, LOCAL_ACTOR};

use crate::store_location::{OpenStore, StoreLocation};

/// `principal` subcommands.
#[derive(clap::Subcommand)]
pub enum PrincipalCommandArgs {
    /// Add a principal and print its first token (shown once; only its hash is stored).
    Add {
        /// The store: a directory (its server stopped) or `nats://…` (servers may run).
        #[arg(long)]
        store: String,
        /// e.g. `admin:root`, `robot:fr3-1`, `teacher:alice`.
        #[arg(long)]
        name: String,
        /// robot, teacher, auditor or admin (repeat the flag for several).
        #[arg(long = "role", required = true)]
        roles: Vec<String>,
        /// The token stops working after this many days; omitted: never.
        #[arg(long)]
        expires_in_days: Option<u32>,
    },
    /// Issue another token for a principal.
    Issue {
        /// The store: a directory (its server stopped) or `nats://…` (servers may run).
        #[arg(long)]
        store: String,
        /// The principal.
        #[arg(long)]
        name: String,
        /// The token stops working after this many days; omitted: never.
        #[arg(long)]
        expires_in_days: Option<u32>,
    },
    /// Revoke a token by its id (see `list`).
    RevokeToken {
        /// The store: a directory (its server stopped) or `nats://…` (servers may run).
        #[arg(long)]
        store: String,
        /// The token's id.
        #[arg(long)]
        id: String,
    },
    /// Revoke a principal: none of its tokens or client certificates authenticates any more.
    Revoke {
        /// The store: a directory (its server stopped) or `nats://…` (servers may run).
        #[arg(long)]
        store: String,
        /// The principal.
        #[arg(long)]
        name: String,
    },
    /// List principals, roles and token ids.
    List {
        /// The store: a directory (its server stopped) or `nats://…` (servers may run).
        #[arg(long)]
        store: String,
    },
}

fn open(store: &str) -> anyhow::Result<Principals> {
    let location = StoreLocation::parse(store, std::env::var("SEESWITCH_NATS_STREAM").ok());
    let store = OpenStore::open(&location)
        .context("if a server is running on this sled store, stop it or use the Principals API")?;
    Ok(Principals::new(store.events()))
}

/// The expiry `--expires-in-days` asks for; on the command line "never" is leaving the flag
/// out, so 0 (an expiry of now) is refused here with that advice.
fn expiry(days: Option<u32>) -> anyhow::Result<Option<i64>> {
    match days {
        Some(0) => anyhow::bail!(
            "--expires-in-days 0 would expire the token at once: give 1 or more days, or leave the flag out for a token that never expires"
        ),
        days => Ok(days.map(|d| now_us() + i64::from(d) * 86_400 * 1_000_000)),
    }
}

/// Runs a `principal` subcommand.
pub fn run(c: PrincipalCommandArgs) -> anyhow::Result<()> {
    let (store, cmd) = match c {
        PrincipalCommandArgs::List { store } => {
            for (p, tokens) in open(&store)?.list()? {
                let roles: Vec<&str> = p.roles.iter().map(|r| r.name()).collect();
                let revoked = if p.revoked { "  (revoked)" } else { "" };
                println!("{}  roles: {}{revoked}", p.name, roles.join(","));
                for t in tokens {
                    let state = if t.revoked {
                        "revoked".to_string()
                    } else if let Some(e) = t.expires_at_us {
                        format!("expires at {e} µs")
                    } else {
                        "no expiry".to_string()
                    };
                    println!("  token {}  {state}", t.id);
                }
            }
            return Ok(());
        }
        PrincipalCommandArgs::Add {
            store,
            name,
            roles,
            expires_in_days,
        } => {
            let roles = roles
                .iter()
                .map(|r| Role::parse(r))
                .collect::<Result<BTreeSet<_>, _>>()?;
            let cmd = PrincipalCommand::Add {
                name,
                roles,
                expires_at_us: expiry(expires_in_days)?,
            };
            (store, cmd)
        }
        PrincipalCommandArgs::Issue {
            store,
            name,
            expires_in_days,
        } => (
            store,
            PrincipalCommand::Issue {
                name,
                expires_at_us: expiry(expires_in_days)?,
            },
        ),
        PrincipalCommandArgs::RevokeToken { store, id } => {
            (store, PrincipalCommand::RevokeToken { id })
        }
        PrincipalCommandArgs::Revoke { store, name } => {
            (store, PrincipalCommand::RevokePrincipal { name })
        }
    };
    let out = open(&store)?.execute(cmd, LOCAL_ACTOR)?;
    match out.issued {
        Some(t) => {
            eprintln!(
                "token {} for {} (shown once; send it as `authorization: Bearer <token>`):",
                t.id, t.principal
            );
            println!("{}", t.token);
        }
        None => println!("{}: done", out.principal.name),
    }
    Ok(())
}
