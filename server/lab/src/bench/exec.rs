//! `seeswitch bench exec`: N simulated robots executing one task at once against one server
//! over gRPC on loopback, each streaming at H Hz. Reports, per robot count, the decision
//! latency the robots see (send → directive) and the server's own decide time, the rate each
//! robot achieved, and — in the same run, on the frames robot 0 streamed — the bare Switcher
//! (embed + anomaly monitor, in-process, no gRPC), so the service's overhead is a ratio.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use seeswitch_client::{Answer, Endpoint, Executor, Supervisor, TeachClient};
use seeswitch_proto::v1::{ExecuteOpen, RecordingHeader, TeachingModality};
use seeswitch_server::api::{serve, AppState};
use seeswitch_server::execution::Engine;
use seeswitch_server::principals::Role;
use seeswitch_sim::{BoardState, Demonstrator, NoiseConfig, SceneConfig, Sim, Slot};
use seeswitch_store_log::{LogOptions, LogStore};
use seeswitch_switcher::{Embedder, Monitor, SwitcherConfig};
use serde_json::json;

use seeswitch_sim::robot::{samples, SimRobot};

/// Options of `bench exec`.
#[derive(clap::Args)]
pub struct ExecBenchArgs {
    /// Robot counts to run, one after another (each all at once).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub robots: Vec<usize>,
    /// Observations per second each robot streams.
    #[arg(long, default_value_t = 10.0)]
    pub hz: f64,
    /// Observations per robot.
    #[arg(long, default_value_t = 60)]
    pub steps: usize,
    /// Intra-op threads of the server's embedder.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Instead: decisions/s with this many `seeswitch serve` processes on one JetStream log
    /// (e.g. `1,2,3`; a 3-node cluster started on loopback), the most of `--robots` robots
    /// streaming unpaced, spread over the servers.
    #[arg(long, value_delimiter = ',')]
    pub servers: Vec<usize>,
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

const TASK: &str = "peg-pick";
/// The monitor's half-width, as the server's (`execution::MONITOR_K`).
const K: u64 = seeswitch_server::execution::MONITOR_K;

pub(super) fn percentile(v: &[u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    let mut v = v.to_vec();
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What one robot measured.
pub(super) struct RobotRun {
    pub(super) steps: usize,
    pub(super) wall_s: f64,
    /// Times its connection dropped and it resumed.
    pub(super) resumed: usize,
    round_trip_us: Vec<u64>,
    pub(super) decision_us: Vec<u64>,
    pub(super) frames: Vec<Vec<u8>>,
}

/// One robot in its own thread: its own simulator and runtime, like a separate machine.
pub(super) fn robot(
    endpoint: Endpoint,
    session: String,
    seed: u64,
    hz: f64,
    steps: usize,
) -> anyhow::Result<RobotRun> {
    robot_failing_over(endpoint, &[], session, (seed, hz, steps))
}

/// Like [`robot`], resuming on the servers `then` (in turn) when its server drops.
pub(super) fn robot_failing_over(
    endpoint: Endpoint,
    then: &[Endpoint],
    session: String,
    (seed, hz, steps): (u64, f64, usize),
) -> anyhow::Result<RobotRun> {
    let board = BoardState {
        door_open: false,
        peg: Some(Slot::A),
        probe: None,
    };
    let mut sim = Sim::new(&SceneConfig {
        seed,
        board,
        ..SceneConfig::default()
    })?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut exec = Executor::connect(&endpoint).await?.rate(hz);
        for other in then {
            exec = exec.fallback(other)?;
        }
        let mut r = SimRobot::new(&mut sim, steps);
        let started = Instant::now();
        let open = ExecuteOpen {
            task: TASK.into(),
            robot: session.clone(),
            session,
            ..Default::default()
        };
        let report = exec.run(open, &mut r, steps).await?;
        let wall_s = started.elapsed().as_secs_f64();
        Ok(RobotRun {
            resumed: report.resumed,
            steps: report.steps,
            wall_s,
            round_trip_us: report.round_trip_us,
            decision_us: report.decision_us,
            frames: std::mem::take(&mut r.encoded),
        })
    })
}

/// A bench's server: a log store in a temporary directory with the Switcher, its
/// principals (one teacher, `robots` robots), served on loopback.
pub(super) struct BenchServer {
    pub(super) embedder: Arc<Embedder>,
    /// The engine the server executes with (and a replay can run on).
    pub(super) engine: Arc<Engine>,
    pub(super) tokens: Tokens,
    /// `http://127.0.0.1:PORT`.
    pub(super) addr: String,
    pub(super) rt: tokio::runtime::Runtime,
    stop: tokio::sync::oneshot::Sender<()>,
    server: tokio::task::JoinHandle<Result<(), seeswitch_server::api::ServeError>>,
    _dir: tempfile::TempDir,
}

impl BenchServer {
    /// Starts it, the embedder with `threads` intra-op threads; `bench` names the benchmark
    /// in errors.
    pub(super) fn start(
        host: &crate::Host<'_>,
        threads: usize,
        robots: usize,
        bench: &str,
    ) -> anyhow::Result<Self> {
        let dir = tempfile::tempdir()?;
        let embedder = Arc::new(
            (host.load_embedder)(threads)
                .with_context(|| format!("bench {bench} needs the model: run .ci/setup.sh"))?,
        );
        let store = Arc::new(LogStore::open(
            dir.path().join("store"),
            LogOptions::default(),
        )?);
        let state = AppState::new(store).with_switcher(
            embedder.clone(),
            &dir.path().join("embeddings"),
            SwitcherConfig::default(),
        )?;
        let engine = state
            .engine
            .clone()
            .context("a state with the Switcher has an engine")?;
        let tokens = Tokens::ensure(&state, robots)?;
        let rt = tokio::runtime::Runtime::new()?;
        let listener = rt.block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))?;
        let addr = format!("http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = rt.spawn(serve(state, listener, async {
            let _ = stopped.await;
        }));
        Ok(BenchServer {
            embedder,
            engine,
            tokens,
            addr,
            rt,
            stop,
            server,
            _dir: dir,
        })
    }

    /// The teacher's endpoint.
    pub(super) fn teacher(&self) -> Endpoint {
        Endpoint::new(self.addr.clone(), &self.tokens.teacher)
    }

    /// Robot `i`'s endpoint.
    pub(super) fn robot(&self, i: usize) -> Endpoint {
        Endpoint::new(self.addr.clone(), &self.tokens.robots[i])
    }

    /// Stops the server, waiting for what it runs in the background; the engine stays usable.
    pub(super) fn stop(self) -> anyhow::Result<(Arc<Embedder>, Arc<Engine>)> {
        let _ = self.stop.send(());
        self.rt.block_on(self.server)??;
        Ok((self.embedder, self.engine))
    }
}

/// Runs the benchmark.
pub fn run(a: ExecBenchArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    if !a.servers.is_empty() {
        anyhow::ensure!(
            a.servers.iter().all(|&n| n > 0),
            "--servers: give server counts of at least 1, e.g. 1,2,3"
        );
        return super::exec_fleet::run(&a);
    }
    let most = a.robots.iter().copied().max().unwrap_or(1);
    let served = BenchServer::start(host, a.threads, most, "exec")?;
    let (demo_frames, supervisor) = teach(&served.rt, &served.teacher())?;
    // One short session first: the server builds the part's anomaly monitor (embedding
    // every demonstration frame once) when the first session opens; the runs measure steady
    // execution, not that.
    eprintln!("bench exec: warming up (the first session builds the monitor)…");
    robot(served.robot(0), "bench-warm-up".into(), 9, 0.0, 2)?;
    let counts = run_counts(&a, &served.addr, &served.tokens.robots)?;
    served.rt.block_on(supervisor.stop())?;
    let (embedder, _) = served.stop()?;

    let first = counts.first.context("no robot ran")?;
    let bare = bare_switcher(&embedder, &demo_frames, &first.frames)?;
    report(&a, &counts.rows, counts.sustained, &first, &bare);
    Ok(())
}

/// The bench's principals' bearer tokens.
pub(super) struct Tokens {
    /// The teacher's.
    pub(super) teacher: String,
    /// One per simulated arm.
    pub(super) robots: Vec<String>,
}

impl Tokens {
    /// Principals: one teacher, and one robot per simulated arm (`most`, the most any run
    /// uses).
    pub(super) fn ensure(state: &AppState, most: usize) -> anyhow::Result<Self> {
        let token = |name: &str, role: Role| {
            state
                .principals
                .ensure(name, &[role], "local:bench")
                .map(|t| t.token)
        };
        let teacher = token("teacher:bench", Role::Teacher)?;
        let robots = (0..most)
            .map(|i| token(&format!("robot:bench-{i}"), Role::Robot))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { teacher, robots })
    }
}

/// A scripted peg pick in the simulator (board seed 1, peg in slot A), as samples.
pub(super) fn demonstration() -> anyhow::Result<Vec<seeswitch_proto::v1::Sample>> {
    let board = BoardState {
        door_open: false,
        peg: Some(Slot::A),
        probe: None,
    };
    let mut sim = Sim::new(&SceneConfig {
        seed: 1,
        board,
        ..SceneConfig::default()
    })?;
    let demo = Demonstrator::new(1, NoiseConfig::default())
        .recording(true)
        .peg_pick(&mut sim, Slot::A)?;
    Ok(samples(&demo)?)
}

/// Teaches the task once, a scripted peg pick in the simulator, with a supervisor that
/// approves every anomaly; the demonstration's frames and the supervisor.
pub(super) fn teach(
    rt: &tokio::runtime::Runtime,
    teacher_at: &Endpoint,
) -> anyhow::Result<(Vec<Vec<u8>>, Supervisor)> {
    eprintln!("bench: teaching {TASK}…");
    let samples = demonstration()?;
    let demo_frames: Vec<Vec<u8>> = samples.iter().map(|s| s.frame.clone()).collect();
    // The teacher approves every anomaly through Teaching, so a false alarm does not end a
    // robot's run early (the robot holds until the answer comes).
    let supervisor = rt.block_on(Supervisor::start(teacher_at, TASK, |_: &_| Answer::Approve))?;
    rt.block_on(async {
        let mut teacher = TeachClient::connect(teacher_at).await?;
        teacher.create_task(TASK, TASK, 10, "bench-create").await?;
        let header = RecordingHeader {
            task: TASK.into(),
            command_id: "bench-teach".into(),
            recording: "bench-demo".into(),
            modality: TeachingModality::Scripted as i32,
            part: "s0".into(),
            ..Default::default()
        };
        teacher.record_demonstration(header, samples).await?;
        anyhow::Ok(())
    })?;
    Ok((demo_frames, supervisor))
}

/// What the runs at every robot count measured.
struct CountRuns {
    /// Per robot count, its figures.
    rows: Vec<serde_json::Value>,
    /// The most robots that all kept at least 90 % of the asked rate.
    sustained: usize,
    /// Robot 0 of the first run.
    first: Option<RobotRun>,
}

/// Runs every robot count of `a` in turn, printing a table row for each.
fn run_counts(a: &ExecBenchArgs, addr: &str, robot_tokens: &[String]) -> anyhow::Result<CountRuns> {
    let mut counts = CountRuns {
        rows: Vec::new(),
        sustained: 0,
        first: None,
    };
    println!(
        "{:>6} {:>9} {:>12} {:>12} {:>12} {:>12}",
        "robots", "min Hz", "rtt p50 ms", "rtt p99 ms", "server p50", "server p99"
    );
    for (row, &n) in a.robots.iter().enumerate() {
        eprintln!(
            "bench exec: {n} robot(s) at {} Hz, {} steps each…",
            a.hz, a.steps
        );
        let runs = run_robots(a, addr, robot_tokens, row, n)?;
        let (figures, min_hz) = summarise(n, &runs);
        // Sustained: every robot kept at least 90 % of the asked rate.
        if min_hz >= 0.9 * a.hz {
            counts.sustained = counts.sustained.max(n);
        }
        counts.rows.push(figures);
        if counts.first.is_none() {
            counts.first = runs.into_iter().next();
        }
    }
    Ok(counts)
}

/// `n` robots at once, each in its own thread, in row `row` of the table.
fn run_robots(
    a: &ExecBenchArgs,
    addr: &str,
    robot_tokens: &[String],
    row: usize,
    n: usize,
) -> anyhow::Result<Vec<RobotRun>> {
    let handles: Vec<_> = (0..n)
        .map(|i| {
            let endpoint = Endpoint::new(addr.to_string(), &robot_tokens[i]);
            let (hz, steps) = (a.hz, a.steps);
            // Unique per row: the same robot count may be asked twice.
            let session = format!("bench-{row}-{n}-{i}");
            std::thread::spawn(move || robot(endpoint, session, 10 + i as u64, hz, steps))
        })
        .collect();
    let mut runs = Vec::new();
    for h in handles {
        runs.push(
            h.join()
                .map_err(|_| anyhow::anyhow!("a robot thread panicked"))??,
        );
    }
    Ok(runs)
}

/// One robot count's table row, printed, and its figures with the slowest robot's rate.
fn summarise(n: usize, runs: &[RobotRun]) -> (serde_json::Value, f64) {
    let rates: Vec<f64> = runs.iter().map(|r| r.steps as f64 / r.wall_s).collect();
    let min_hz = rates.iter().copied().fold(f64::INFINITY, f64::min);
    let rtt: Vec<u64> = runs.iter().flat_map(|r| r.round_trip_us.clone()).collect();
    let dec: Vec<u64> = runs.iter().flat_map(|r| r.decision_us.clone()).collect();
    let ms = |us: u64| us as f64 / 1e3;
    println!(
        "{:>6} {:>9.2} {:>12.1} {:>12.1} {:>12.1} {:>12.1}",
        n,
        min_hz,
        ms(percentile(&rtt, 0.5)),
        ms(percentile(&rtt, 0.99)),
        ms(percentile(&dec, 0.5)),
        ms(percentile(&dec, 0.99))
    );
    let figures = json!({
        "robots": n, "min_hz": min_hz, "rates_hz": rates,
        "round_trip_us_p50": percentile(&rtt, 0.5), "round_trip_us_p99": percentile(&rtt, 0.99),
        "server_decide_us_p50": percentile(&dec, 0.5), "server_decide_us_p99": percentile(&dec, 0.99),
    });
    (figures, min_hz)
}

/// The bare Switcher on `frames` (those robot 0 of the first run streamed): embed + monitor
/// built on the demonstration, as the server does per observation, without gRPC, tokio or
/// the store; the time of each, in µs.
pub(super) fn bare_switcher(
    embedder: &seeswitch_switcher::Embedder,
    demo_frames: &[Vec<u8>],
    frames: &[Vec<u8>],
) -> anyhow::Result<Vec<u64>> {
    eprintln!("bench: the bare Switcher on {} frames…", frames.len());
    let refs: Vec<&[u8]> = demo_frames.iter().map(Vec::as_slice).collect();
    let input = SwitcherConfig::default().input;
    let embedded = embedder.embed(&refs, input)?;
    let pairs: Vec<(u64, &_)> = embedded
        .iter()
        .enumerate()
        .map(|(t, e)| (t as u64, e))
        .collect();
    let monitor = Monitor::new(&SwitcherConfig::default(), &pairs, K)?;
    let mut bare = Vec::new();
    // The robot advances about one timestep per observation; the monitor's cost does not
    // depend on which `t` it looks at, only on the frames near it.
    let last_t = demo_frames.len() as u64 - 1;
    for (i, f) in frames.iter().enumerate() {
        let t = (i as u64).min(last_t);
        let started = Instant::now();
        let e = embedder.embed(&[f.as_slice()], input)?;
        monitor.check(&e[0], t)?;
        bare.push(started.elapsed().as_micros() as u64);
    }
    Ok(bare)
}

/// Prints the bare Switcher against the 1-robot round trip and the most robots sustained,
/// and with `--json` every figure.
fn report(
    a: &ExecBenchArgs,
    rows: &[serde_json::Value],
    sustained: usize,
    first: &RobotRun,
    bare: &[u64],
) {
    let (bare50, bare99) = (percentile(bare, 0.5), percentile(bare, 0.99));
    let (rtt50, dec50) = (
        percentile(&first.round_trip_us, 0.5),
        percentile(&first.decision_us, 0.5),
    );
    let ratio = rtt50 as f64 / bare50.max(1) as f64;
    println!(
        "bare Switcher (embed + monitor) p50 {:.1} ms p99 {:.1} ms; 1-robot round trip p50 {:.1} ms \
         → service overhead ×{ratio:.3} (server-side decide p50 {:.1} ms)",
        bare50 as f64 / 1e3,
        bare99 as f64 / 1e3,
        rtt50 as f64 / 1e3,
        dec50 as f64 / 1e3
    );
    println!("most robots sustained at {} Hz: {sustained}", a.hz);
    if a.json {
        println!(
            "{}",
            json!({
                "bench": "exec", "hz": a.hz, "steps": a.steps, "embedder_threads": a.threads,
                "runs": rows, "bare_decide_us_p50": bare50, "bare_decide_us_p99": bare99,
                "round_trip_over_bare_p50": ratio, "robots_sustained": sustained,
            })
        );
    }
}
