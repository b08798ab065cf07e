//! `seeswitch bench faults --backend nats --rounds N`: the JetStream log through the loss of
//! machines, round after round. By default (`--servers 2`) each round runs two `seeswitch
//! serve` processes, robots and a teacher through them, and kills the stream's leader and one
//! server (`fleet.rs`). With `--servers 0` it tests the log alone: on a 3-node R3 cluster on
//! loopback (`sync_interval: always`), robots append their sessions' steps and a teacher
//! teaches on a shared task with compare-and-append, through two stores (as two servers
//! would); the stream's leader is killed with SIGKILL mid-round and started again a moment
//! later. After the round every acknowledged append must be in the log once, whole, where it
//! was acknowledged, both stores' replicas must agree, and `verify` must find no fault.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use seeswitch_store::{
    AppendResult, EventStore, ExpectedVersion, NewEvent, StoreError, VerifyReport,
};
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// Options of `bench faults`.
#[derive(clap::Args)]
pub struct FaultsBenchArgs {
    /// The log under test (only `nats`: the sled store's crashes are `bench store --crash-cycles`).
    #[arg(long, value_parser = ["nats"], default_value = "nats")]
    pub backend: String,
    /// Rounds, each with a fresh cluster and one leader killed.
    #[arg(long, default_value_t = 10)]
    pub rounds: u32,
    /// `seeswitch serve` processes per round (the first is killed): 2; or 0 for the log
    /// alone, written through two stores.
    #[arg(long, value_parser = ["0", "2"], default_value = "2")]
    pub servers: String,
    /// With servers: the observations per second each robot streams, and at most how many.
    #[arg(long, default_value_t = 2.0)]
    pub hz: f64,
    /// With servers: the most observations per robot.
    #[arg(long, default_value_t = 40)]
    pub steps: usize,
    /// Appends per writer per round at least; writers go on until the killed node is back.
    #[arg(long, default_value_t = 60)]
    pub appends: usize,
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
}

/// Robots appending steps, one task stream each.
const ROBOTS: usize = 4;

/// What one round showed.
#[derive(Default)]
struct Round {
    acked: u64,
    lost: u64,
    misplaced: u64,
    extra: u64,
    faults: usize,
    replicas_agree: bool,
    /// The longest an append waited for its ack (the failover as a writer sees it).
    longest_append: Duration,
}

/// Runs the rounds and prints what each found.
pub fn run(args: FaultsBenchArgs) -> anyhow::Result<()> {
    if args.servers == "2" {
        return run_fleet(&args);
    }
    let mut rounds = Vec::new();
    for round in 0..args.rounds {
        let r = one_round(args.appends).with_context(|| format!("round {round}"))?;
        println!(
            "round {round}: {} appends acknowledged, {} lost, {} misplaced, {} extra, \
             {} verify faults, replicas agree: {}, longest append {:.0} ms",
            r.acked,
            r.lost,
            r.misplaced,
            r.extra,
            r.faults,
            r.replicas_agree,
            r.longest_append.as_secs_f64() * 1e3
        );
        rounds.push(r);
    }
    let sum = |f: fn(&Round) -> u64| rounds.iter().map(f).sum::<u64>();
    let bad = sum(|r| r.lost + r.misplaced + r.extra + r.faults as u64)
        + rounds.iter().filter(|r| !r.replicas_agree).count() as u64;
    let longest = rounds
        .iter()
        .map(|r| r.longest_append)
        .max()
        .unwrap_or_default();
    println!(
        "{} rounds: {} appends acknowledged, {} lost, {} misplaced, {} extra; longest append {:.0} ms",
        rounds.len(),
        sum(|r| r.acked),
        sum(|r| r.lost),
        sum(|r| r.misplaced),
        sum(|r| r.extra),
        longest.as_secs_f64() * 1e3
    );
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "backend": args.backend,
                "rounds": rounds.len(),
                "acked": sum(|r| r.acked),
                "lost": sum(|r| r.lost),
                "misplaced": sum(|r| r.misplaced),
                "extra": sum(|r| r.extra),
                "verify_faults": sum(|r| r.faults as u64),
                "replicas_disagree": rounds.iter().filter(|r| !r.replicas_agree).count(),
                "longest_append_ms": longest.as_secs_f64() * 1e3,
            })
        );
    }
    anyhow::ensure!(bad == 0, "{bad} faults over the rounds");
    Ok(())
}

/// An acknowledged append and what it held.
struct Acked {
    result: AppendResult,
    ids: Vec<String>,
}

fn one_round(appends: usize) -> anyhow::Result<Round> {
    let dir = tempfile::tempdir()?;
    let mut cluster = LocalCluster::start(dir.path(), 3)?;
    let options = NatsOptions {
        stream: "FAULTS".into(),
        ..NatsOptions::new(&cluster.url())
    };
    let servers = [
        Arc::new(NatsStore::open(options.clone())?),
        Arc::new(NatsStore::open(options)?),
    ];
    let stop = AtomicBool::new(false);
    let (acked, longest) = std::thread::scope(|scope| -> anyhow::Result<_> {
        let mut writers = Vec::new();
        for w in 0..=ROBOTS {
            let store = servers[w % 2].clone();
            let stop = &stop;
            writers.push(scope.spawn(move || writer(&store, w, appends, stop)));
        }
        // Kill the leader while the writers write, start it again after a while, and let them
        // write on a little with it back.
        std::thread::sleep(Duration::from_millis(500));
        let leader = cluster
            .stream_leader("FAULTS")
            .context("the stream has no leader")?;
        cluster.kill(leader);
        std::thread::sleep(Duration::from_secs(2));
        cluster.restart(leader)?;
        std::thread::sleep(Duration::from_millis(500));
        stop.store(true, Ordering::Relaxed);
        let mut acked = Vec::new();
        let mut longest = Duration::ZERO;
        for w in writers {
            let (a, l) = w
                .join()
                .map_err(|_| anyhow::anyhow!("a writer panicked"))??;
            acked.extend(a);
            longest = longest.max(l);
        }
        Ok((acked, longest))
    })?;
    check(&servers, acked, longest)
}

/// Writer `w`, until `stop` and at least `appends` times: robots (w < ROBOTS) append one to
/// three steps at a time to their own session stream; the teacher (w == ROBOTS) appends to a
/// shared task at the version it read, re-reading when another append got there first. Every append is retried until
/// acknowledged: a retry of an append whose ack was lost is the same append (its ids).
fn writer(
    store: &NatsStore,
    w: usize,
    appends: usize,
    stop: &AtomicBool,
) -> anyhow::Result<(Vec<Acked>, Duration)> {
    let stream = if w < ROBOTS {
        format!("session-{w}")
    } else {
        "task-shared".to_string()
    };
    let mut acked = Vec::new();
    let mut longest = Duration::ZERO;
    for i in 0.. {
        if i >= appends && stop.load(Ordering::Relaxed) {
            break;
        }
        let events: Vec<NewEvent> = (0..1 + (i + w) % 3)
            .map(|k| NewEvent {
                id: format!("w{w}-{i}-{k}"),
                event_type: "FaultStep".into(),
                schema_version: 1,
                actor: format!("writer-{w}"),
                correlation_id: String::new(),
                payload: vec![w as u8; 64],
                blob_refs: Vec::new(),
            })
            .collect();
        let start = Instant::now();
        let result = loop {
            let expected = if w < ROBOTS {
                ExpectedVersion::Any
            } else {
                ExpectedVersion::after(
                    store
                        .stream_version(&stream)
                        .ok()
                        .flatten()
                        .map_or(0, |v| v + 1),
                )
            };
            match store.append(&stream, expected, events.clone()) {
                Ok(r) => break r,
                Err(StoreError::WrongExpectedVersion { .. }) => continue,
                Err(e) => {
                    anyhow::ensure!(
                        start.elapsed() < Duration::from_secs(90),
                        "no ack in 90 s: {e}"
                    );
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        };
        longest = longest.max(start.elapsed());
        acked.push(Acked {
            result,
            ids: events.into_iter().map(|e| e.id).collect(),
        });
    }
    Ok((acked, longest))
}

fn check(
    servers: &[Arc<NatsStore>; 2],
    acked: Vec<Acked>,
    longest: Duration,
) -> anyhow::Result<Round> {
    let total: u64 = acked.iter().map(|a| a.result.count).sum();
    let deadline = Instant::now() + Duration::from_secs(30);
    while servers.iter().any(|s| s.head() < total) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let log = servers[0].read_all(0, usize::MAX)?;
    let mut round = Round {
        acked: acked.len() as u64,
        longest_append: longest,
        replicas_agree: servers[1].read_all(0, usize::MAX)? == log,
        ..Round::default()
    };
    let mut seen = std::collections::HashMap::new();
    for e in &log {
        *seen.entry(e.event.id.as_str()).or_insert(0u64) += 1;
    }
    for a in &acked {
        for (k, id) in a.ids.iter().enumerate() {
            match log.get((a.result.first_position + k as u64) as usize) {
                None => round.lost += 1,
                Some(e) if e.event.id != *id => round.misplaced += 1,
                Some(_) => {}
            }
        }
    }
    round.extra = seen.values().map(|n| n.saturating_sub(1)).sum::<u64>()
        + (log.len() as u64).saturating_sub(total);
    let report: VerifyReport = seeswitch_store::verify(&*servers[0], &*servers[0], &|_| Ok(()));
    round.faults = report.faults.len();
    Ok(round)
}

/// The rounds through two servers.
fn run_fleet(args: &FaultsBenchArgs) -> anyhow::Result<()> {
    let mut rounds = Vec::new();
    for round in 0..args.rounds {
        eprintln!(
            "bench faults: round {round} of {} (two servers, four robots, a teacher)…",
            args.rounds
        );
        let r =
            super::fleet::round(args.hz, args.steps).with_context(|| format!("round {round}"))?;
        println!(
            "round {round}: {}/4 sessions ended, {} with steps not once each, {}/2 resumed on the \
             other server, {}/{} teaching commands in the log, {} duplicate ids, {} verify faults, \
             failover {:.1} s",
            r.finished,
            r.steps_wrong,
            r.resumed_elsewhere,
            r.taught - r.taught_missing,
            r.taught,
            r.duplicates,
            r.verify_faults,
            r.failover_s
        );
        rounds.push(r);
    }
    let bad: u64 = rounds.iter().map(super::fleet::FleetRound::faults).sum();
    let failover: Vec<f64> = rounds.iter().map(|r| r.failover_s).collect();
    let longest = failover.iter().copied().fold(0.0, f64::max);
    println!(
        "{} rounds through two servers: {bad} faults; failover at most {longest:.1} s",
        rounds.len()
    );
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "backend": args.backend,
                "servers": 2,
                "rounds": rounds,
                "faults": bad,
                "longest_failover_s": longest,
            })
        );
    }
    anyhow::ensure!(bad == 0, "{bad} faults over the rounds");
    Ok(())
}
