//! `seeswitch bench …`: benchmarks that measure, never assert. Each prints a table and, with
//! `--json`, ends with one line holding a JSON object of all its figures.

pub mod exec;
mod exec_fleet;
pub mod faults;
mod fleet;
pub mod graph;
pub mod replay;
mod served;
pub mod sim;
pub mod store;
pub mod switcher;

use clap::Subcommand;

/// The benchmarks.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Durable appends, reads and blobs on the sled store, against SQLite on the same workload.
    Store(store::StoreBenchArgs),
    /// The Switcher: heads' training and inference, the backbone's forward time.
    Switcher(switcher::SwitcherBenchArgs),
    /// Task-graph replay from a sled log and time travel, with and without snapshots.
    Graph(graph::GraphBenchArgs),
    /// N simulated robots executing at once over gRPC: decision latency against the bare
    /// Switcher, the most robots sustained at a rate.
    Exec(exec::ExecBenchArgs),
    /// A recorded session decided again: replayed steps/s, embedding cache cold and warm,
    /// against the bare decide on the same frames.
    Replay(replay::ReplayBenchArgs),
    /// The JetStream log through kill -9 of its stream's leader and of one of two servers,
    /// round after round: every acknowledged event present once, the killed server's
    /// sessions resumed on the other, verify clean.
    Faults(faults::FaultsBenchArgs),
    /// The MuJoCo task board: ms per eye-in-hand frame, physics steps/s, a demo episode's wall time.
    Sim(sim::SimBenchArgs),
}

/// Runs one benchmark.
pub fn run(cmd: BenchCommand, host: &crate::Host<'_>) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Store(a) => store::run(a),
        BenchCommand::Switcher(a) => switcher::run(a, host),
        BenchCommand::Graph(a) => graph::run(a),
        BenchCommand::Sim(a) => sim::run(a),
        BenchCommand::Faults(a) => faults::run(a),
        BenchCommand::Exec(a) => exec::run(a, host),
        BenchCommand::Replay(a) => replay::run(a, host),
    }
}
