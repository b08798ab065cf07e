//! Where a command (`graph`, `history`, `replay`, `import mcap`) reads or writes: a running
//! server, as a principal with a token, or a stopped server's store.

use std::path::PathBuf;

use anyhow::Context;
use seeswitch_client::Endpoint;

/// Where a command reads from: a running server or a stopped server's store.
#[derive(Clone, Debug, clap::Args)]
pub struct Source {
    /// A stopped server's store directory.
    #[arg(long, conflicts_with = "server", required_unless_present = "server")]
    pub store: Option<PathBuf>,
    /// A running server, e.g. https://lab-server:50051.
    #[arg(long)]
    pub server: Option<String>,
    /// The bearer token of the principal the command acts as (reading graphs: any role;
    /// history: an auditor, admin or teacher; importing a demonstration: a teacher).
    #[arg(long, env = "SEESWITCH_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// CA certificate (PEM) of the server's TLS certificate.
    #[arg(long)]
    pub ca: Option<PathBuf>,
}

impl Source {
    /// The server's endpoint, with its token and CA.
    pub fn endpoint(&self, server: &str) -> anyhow::Result<Endpoint> {
        let token = self.token.clone().context(
            "give the token of a principal allowed to read (--token or SEESWITCH_TOKEN)",
        )?;
        let mut endpoint = Endpoint::new(server.to_string(), token);
        if let Some(ca) = &self.ca {
            let ca_pem = std::fs::read(ca).with_context(|| format!("reading {}", ca.display()))?;
            endpoint = endpoint.with_tls(seeswitch_client::ClientTls {
                ca_pem,
                domain: None,
                identity: None,
            });
        }
        Ok(endpoint)
    }
}
