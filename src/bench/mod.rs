//! `seeswitch bench …`: benchmarks that measure, never assert. Each prints a table and, with
//! `--json`, ends with one line holding a JSON object of all its figures.

pub mod sim;
pub mod store;

use clap::Subcommand;

/// The benchmarks.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Durable appends, reads and blobs on the sled store, against SQLite on the same workload.
    Store(store::StoreBenchArgs),
    /// The MuJoCo task board: ms per eye-in-hand frame, physics steps/s, a demo episode's wall time.
    Sim(sim::SimBenchArgs),
}

/// Runs one benchmark.
pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Store(a) => store::run(a),
        BenchCommand::Sim(a) => sim::run(a),
    }
}
