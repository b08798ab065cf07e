//! `seeswitch store …`.

/// Store subcommands.
#[derive(clap::Subcommand)]
pub enum StoreCommand {}

/// Runs a store subcommand.
pub fn run(c: StoreCommand) -> anyhow::Result<()> {
    match c {}
}
