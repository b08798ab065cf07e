//! `seeswitch`: the command line of the See & Switch service.
//!
//! Errors are `anyhow` here, at the binary's edge; the libraries use typed `thiserror` errors.

mod cert;
mod child_server;
mod demo;
mod doctor;
mod eval_execution;
mod eval_teaching;
mod export_cmd;
mod graph_cmd;
mod history_cmd;
mod import_cmd;
mod import_mcap;
mod principal_cmd;
mod replay_cmd;
mod robot_cmd;
mod serve;
mod source;
mod store_cmd;
mod store_growth;
mod store_location;
mod switcher_files;
mod teaching_summary;

use clap::{Parser, Subcommand};

/// mimalloc, not glibc's malloc: with glibc, a thread that has appended a million events to
/// the store (sled's pages and caches, freed and reallocated as it goes) leaves its arena so
/// fragmented that folding task graphs on that thread afterwards ran 3–5× slower
/// (`bench graph`: `apply` 2.98 s after writing on the same thread, 0.55 s after writing on
/// another; docs/performance.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// See & Switch: interactive robot-skill programming with vision-based branching.
#[derive(Parser)]
#[command(name = "seeswitch", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gRPC server on an embedded store.
    Serve(Box<serve::ServeArgs>),
    /// The main job, end to end against a real server on loopback.
    Demo(demo::DemoArgs),
    /// Inspect and check a store.
    #[command(subcommand)]
    Store(store_cmd::StoreCommand),
    /// Benchmarks; with `--json` the last line printed is one JSON object of the figures.
    #[command(subcommand)]
    Bench(seeswitch_lab::bench::BenchCommand),
    /// Import recordings made elsewhere.
    #[command(subcommand)]
    Import(import_cmd::ImportCommand),
    /// The DS-window datasets of every task.
    DsWindows(seeswitch_lab::ds_windows::DsWindowsArgs),
    /// A task graph as of a version, as DOT, SVG or JSON, with what changed since another
    /// version coloured in; from a server (--server) or a stopped server's store (--store).
    Graph(graph_cmd::GraphArgs),
    /// Who taught what, and when: one line per task event, as a table or JSON lines, from a
    /// server (--server, --follow tails live) or a stopped server's store (--store).
    History(history_cmd::HistoryArgs),
    /// A recorded session decided again through the policy and the Switcher as of a graph
    /// version (default: its own): the steps whose decision changes, and a summary; from a
    /// server (--server) or a stopped server's store (--store).
    Replay(replay_cmd::ReplayArgs),
    /// Export recorded sessions and tasks (MCAP, for Foxglove; LeRobot datasets).
    #[command(subcommand)]
    Export(export_cmd::ExportCommand),
    /// The paper's experiments: JSON, PNG plots and a table in `--out`.
    #[command(subcommand)]
    Eval(EvalCli),
    /// Principals, roles and tokens of a store (its server stopped): the first admin.
    #[command(subcommand)]
    Principal(principal_cmd::PrincipalCommandArgs),
    /// A local CA and TLS certificates for the server and for clients.
    #[command(subcommand)]
    Cert(cert::CertCommand),
    /// A robot against a server: the simulated FR3 executes a task.
    #[command(subcommand)]
    Robot(robot_cmd::RobotCommand),
    /// What this binary finds of the files it needs (ONNX Runtime, the model, MuJoCo's FR3),
    /// and whether the Switcher loads.
    Doctor,
}

/// The experiments: the lab's, and the one that runs the service.
#[derive(Subcommand)]
enum EvalCli {
    #[command(flatten)]
    Lab(seeswitch_lab::eval::EvalCommand),
    /// Decision quality in execution, through `seeswitch serve`: the demo's lessons, then
    /// varied changed scenes before each recovery and varied repeats of both scenes after it;
    /// right-branch rate, false alarms per run, changed-scene detection, decision and
    /// session-start times, store growth per retraining (`--out`/execution.json and .png).
    Execution(eval_execution::ExecutionArgs),
    /// Teaching effort per modality, as the paper's Table II: duration, path length and SPARC
    /// smoothness of a stopped store's demonstrations (`--out`/teaching.json and a table).
    Teaching(eval_teaching::TeachingArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(a) => serve::run(*a),
        Command::Demo(a) => demo::run(a),
        Command::Store(c) => store_cmd::run(c),
        Command::Bench(c) => seeswitch_lab::bench::run(c, &lab_host()),
        Command::Import(c) => import_cmd::run(c),
        Command::DsWindows(a) => seeswitch_lab::ds_windows::run(a, &lab_host()),
        Command::Export(c) => export_cmd::run(c),
        Command::Eval(EvalCli::Lab(c)) => seeswitch_lab::eval::run(c, &lab_host()),
        Command::Eval(EvalCli::Execution(a)) => eval_execution::run(a),
        Command::Eval(EvalCli::Teaching(a)) => eval_teaching::run(a),
        Command::Principal(c) => principal_cmd::run(c),
        Command::Cert(c) => cert::run(c),
        Command::Doctor => doctor::run(),
        Command::Robot(c) => robot_cmd::run(c),
        Command::Graph(a) => graph_cmd::run(a),
        Command::History(a) => history_cmd::run(a),
        Command::Replay(a) => replay_cmd::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// How the lab's commands find the model and open a store: as `serve` and `store` do.
fn lab_host() -> seeswitch_lab::Host<'static> {
    seeswitch_lab::Host {
        load_embedder: &|threads| switcher_files::SwitcherFiles::from_env().load(threads),
        open_store: &|dir| store_cmd::open_existing(dir),
    }
}
