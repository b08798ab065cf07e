//! `seeswitch bench replay`: a recorded session decided again (`Engine::replay`, what
//! `seeswitch replay` and `History.ReplaySession` run) — replayed steps/s with the embedding
//! cache cold (the backbone embeds every frame, as execution did) and warm (a second replay,
//! as a teacher comparing versions runs it) — against the bare decide (embed + monitor, as
//! `bench exec` measures it) on the same frames, in the same run. It also reports how many
//! steps the replay reproduced bit for bit (all of them, or the log is incomplete).

use std::time::Instant;

use seeswitch_server::execution::{Engine, ReplaySummary};
use serde_json::json;

use super::exec::{bare_switcher, percentile, robot, teach, BenchServer};

/// Options of `bench replay`.
#[derive(clap::Args)]
pub struct ReplayBenchArgs {
    /// Observations of the session recorded, then replayed.
    #[arg(long, default_value_t = 120)]
    pub steps: usize,
    /// Intra-op threads of the embedder.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

/// The session the bench records.
const SESSION: &str = "bench-replayed";

/// One replay's figures: its summary and its wall time.
struct Timed {
    summary: ReplaySummary,
    wall_s: f64,
}

impl Timed {
    fn steps_per_s(&self) -> f64 {
        self.summary.steps as f64 / self.wall_s.max(1e-9)
    }
}

fn replay_once(engine: &Engine) -> anyhow::Result<Timed> {
    let record = engine.recorded_session(SESSION)?;
    let started = Instant::now();
    let summary = engine.replay(&record, None, |_| true)?;
    Ok(Timed {
        summary,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Runs the benchmark.
pub fn run(a: ReplayBenchArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    let served = BenchServer::start(host, a.threads, 1, "replay")?;
    let (demo_frames, supervisor) = teach(&served.rt, &served.teacher())?;
    eprintln!("bench replay: recording a session of {} steps…", a.steps);
    let live = robot(served.robot(0), SESSION.into(), 10, 0.0, a.steps)?;
    served.rt.block_on(supervisor.stop())?;
    let (embedder, engine) = served.stop()?;

    eprintln!("bench replay: replaying, cache cold then warm…");
    let cold = replay_once(&engine)?;
    let warm = replay_once(&engine)?;
    eprintln!("bench replay: the bare decide on the same frames…");
    let bare = bare_switcher(&embedder, &demo_frames, &live.frames)?;
    report(&a, &live.decision_us, &cold, &warm, &bare);
    Ok(())
}

fn report(a: &ReplayBenchArgs, live_us: &[u64], cold: &Timed, warm: &Timed, bare_us: &[u64]) {
    let per_s = |us: u64| 1e6 / us.max(1) as f64;
    let bare50 = percentile(bare_us, 0.5);
    let (bare_hz, live_hz) = (per_s(bare50), per_s(percentile(live_us, 0.5)));
    let s = &warm.summary;
    println!("{:<34} {:>10} {:>12}", "", "steps/s", "× bare decide");
    for (what, hz) in [
        ("bare decide (embed + monitor) p50", bare_hz),
        ("live, server's decide p50", live_hz),
        ("replay, embedding cache cold", cold.steps_per_s()),
        ("replay, embedding cache warm", warm.steps_per_s()),
    ] {
        println!("{what:<34} {hz:>10.1} {:>12.2}", hz / bare_hz);
    }
    println!(
        "{} steps replayed; bit for bit: {} cold, {} warm; changed decisions {}",
        s.steps, cold.summary.identical_steps, s.identical_steps, s.changed_decisions
    );
    if a.json {
        println!(
            "{}",
            json!({
                "bench": "replay", "steps": s.steps, "embedder_threads": a.threads,
                "bare_decide_us_p50": bare50, "bare_steps_per_s": bare_hz,
                "live_decide_us_p50": percentile(live_us, 0.5), "live_steps_per_s": live_hz,
                "replay_cold_steps_per_s": cold.steps_per_s(),
                "replay_warm_steps_per_s": warm.steps_per_s(),
                "replay_warm_over_bare": warm.steps_per_s() / bare_hz,
                "identical_steps_cold": cold.summary.identical_steps,
                "identical_steps_warm": s.identical_steps,
                "changed_decisions": s.changed_decisions,
            })
        );
    }
}
