//! `seeswitch demo`.

/// Options of `demo`.
#[derive(clap::Args)]
pub struct DemoArgs {}

/// Runs the demo.
pub fn run(_a: DemoArgs) -> anyhow::Result<()> {
    anyhow::bail!("demo: not written yet")
}
