//! `seeswitch bench store`.

/// Options of `bench store`.
#[derive(clap::Args)]
pub struct StoreBenchArgs {
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

/// Runs the store benchmark.
pub fn run(_args: StoreBenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench store: not written yet")
}
