//! `seeswitch serve`.

/// Options of `serve`.
#[derive(clap::Args)]
pub struct ServeArgs {}

/// Runs the server.
pub fn run(_a: ServeArgs) -> anyhow::Result<()> {
    anyhow::bail!("serve: not written yet")
}
