//! `seeswitch bench faults --servers 2`: the fault test through servers, round after round.
//! Each round, on a fresh 3-node R3 cluster on loopback, two `seeswitch serve` processes
//! (this binary) serve one log; four simulated FR3s execute through them (two each, each
//! failing over to the other server) while a teacher teaches through the second; the stream's
//! JetStream leader and then the first server are killed with SIGKILL mid-round. After the
//! round every session must have ended once, with each observation recorded once; the first
//! server's sessions must have been taken over by the second and resumed there by their
//! robots; every acknowledged teaching command must be in the log, every event id once, and
//! `verify` must find no fault.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use seeswitch_client::{Answer, Endpoint, Supervisor, TeachClient};
use seeswitch_domain::session::{SessionEvent, SessionRecord};
use seeswitch_proto::v1::{RecordingHeader, TeachingModality};
use seeswitch_server::api::AppState;
use seeswitch_store::EventStore;
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

use super::exec::{demonstration, robot_failing_over, RobotRun, Tokens};
use super::served::Served;

/// Robots per round, half on each server.
const ROBOTS: usize = 4;
/// The servers' ids; the first is killed.
const SERVERS: [&str; 2] = ["fleet-a", "fleet-b"];
const TASK: &str = "peg-pick";
const STREAM: &str = "FLEET";

/// What one round showed.
#[derive(Debug, Default, serde::Serialize)]
pub(super) struct FleetRound {
    /// Sessions that ended (a record with `ExecutionFinished`).
    pub(super) finished: usize,
    /// Sessions whose observations are not each recorded once, in order.
    pub(super) steps_wrong: usize,
    /// Of the killed server's sessions, those the other took over and its robot resumed.
    pub(super) resumed_elsewhere: usize,
    /// Teaching commands acknowledged, and those missing from the log.
    pub(super) taught: usize,
    pub(super) taught_missing: usize,
    /// Event ids found more than once.
    pub(super) duplicates: u64,
    /// `verify`'s faults.
    pub(super) verify_faults: usize,
    /// Of the killed server's sessions, the longest a robot stood still: from the last step
    /// its record holds before the takeover to its resume on the other server, seconds.
    pub(super) failover_s: f64,
}

impl FleetRound {
    /// Everything that should not be.
    pub(super) fn faults(&self) -> u64 {
        (ROBOTS - self.finished) as u64
            + self.steps_wrong as u64
            + (ROBOTS / 2 - self.resumed_elsewhere) as u64
            + self.taught_missing as u64
            + self.duplicates
            + self.verify_faults as u64
    }
}

/// A round: servers up, robots and teacher at work, the leader and one server killed, the
/// log checked.
pub(super) fn round(hz: f64, steps: usize) -> anyhow::Result<FleetRound> {
    let dir = tempfile::tempdir()?;
    let mut cluster = LocalCluster::start(&dir.path().join("nats"), 3)?;
    let store = format!("{}#{STREAM}", cluster.url());
    let log = Arc::new(NatsStore::open(NatsOptions {
        stream: STREAM.into(),
        ..NatsOptions::new(&cluster.url())
    })?);
    let tokens = Tokens::ensure(&AppState::new(log.clone()), ROBOTS)?;
    let a = Served::start(&store, SERVERS[0], dir.path(), 1)?;
    let b = Served::start(&store, SERVERS[1], dir.path(), 1)?;
    let rt = tokio::runtime::Runtime::new()?;
    let samples = demonstration()?;
    let teacher = |s: &Served| s.endpoint(&tokens.teacher);
    let mut taught = Vec::new();
    rt.block_on(teach(&teacher(&a), TASK, "create", samples.clone()))?;
    // Anomalies wait on the server that runs their session: a supervisor on each approves.
    let supervisors = rt.block_on(async {
        let on_a = Supervisor::start(&teacher(&a), TASK, |_: &_| Answer::Approve).await?;
        let on_b = Supervisor::start(&teacher(&b), TASK, |_: &_| Answer::Approve).await?;
        anyhow::Ok([on_a, on_b])
    })?;
    let robots = start_robots(&tokens, [&a, &b], (hz, steps));
    rt.block_on(teach(&teacher(&b), "bolt", "bolt", samples.clone()))?;
    taught.extend(["bolt-task", "bolt-demo"]);
    executing(&log, &robots)?;
    std::thread::sleep(Duration::from_secs(3));
    if let Some(leader) = cluster.stream_leader(STREAM) {
        cluster.kill(leader);
    }
    drop(a); // SIGKILL
    rt.block_on(teach(&teacher(&b), "nut", "nut", samples))?;
    taught.extend(["nut-task", "nut-demo"]);
    let runs = robots
        .into_iter()
        .map(|h| {
            h.join()
                .map_err(|_| anyhow::anyhow!("a robot thread panicked"))?
        })
        .collect::<anyhow::Result<Vec<RobotRun>>>()?;
    for s in supervisors {
        let _ = rt.block_on(s.stop()); // the killed server's ended with it
    }
    b.stop()?;
    drop(log);
    // Read back through a replica of its own, caught up with the log as it opens.
    let log = NatsStore::open(NatsOptions {
        stream: STREAM.into(),
        ..NatsOptions::new(&cluster.url())
    })?;
    let checked = check(&log, &runs, &taught)?;
    if checked.faults() > 0 {
        let kept = dir.keep();
        eprintln!(
            "bench faults: the round's servers' logs are kept in {}",
            kept.display()
        );
    }
    Ok(checked)
}

/// Waits until every robot's session has stepped (its record holds a chunk of steps), or
/// one robot has ended (its error is then the round's).
fn executing(
    log: &NatsStore,
    robots: &[std::thread::JoinHandle<anyhow::Result<RobotRun>>],
) -> anyhow::Result<()> {
    let started = Instant::now();
    for i in 0..ROBOTS {
        let stream = seeswitch_domain::session::session_stream(&format!("fleet-{i}"));
        while log.stream_version(&stream)?.unwrap_or(0) < 1 {
            if robots.iter().any(|r| r.is_finished()) {
                return Ok(());
            }
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(300),
                "robot {i} did not start executing within 300 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    Ok(())
}

/// Creates `task` and records `samples` as its demonstration, through `teacher`, under
/// command ids `<prefix>-task` and `<prefix>-demo`.
async fn teach(
    teacher: &Endpoint,
    task: &str,
    prefix: &str,
    samples: Vec<seeswitch_proto::v1::Sample>,
) -> anyhow::Result<()> {
    let mut teach = TeachClient::connect(teacher).await?;
    teach
        .create_task(task, task, 10, &format!("{prefix}-task"))
        .await?;
    let header = RecordingHeader {
        task: task.into(),
        command_id: format!("{prefix}-demo"),
        recording: format!("{prefix}-recording"),
        modality: TeachingModality::Scripted as i32,
        part: "s0".into(),
        ..Default::default()
    };
    teach.record_demonstration(header, samples).await?;
    Ok(())
}

/// The robots, each in its own thread: robot `i` on server `i % 2`, failing over to the
/// other.
fn start_robots(
    tokens: &Tokens,
    servers: [&Served; 2],
    (hz, steps): (f64, usize),
) -> Vec<std::thread::JoinHandle<anyhow::Result<RobotRun>>> {
    (0..ROBOTS)
        .map(|i| {
            let token = &tokens.robots[i];
            let first = servers[i % 2].endpoint(token);
            let then = servers[(i + 1) % 2].endpoint(token);
            let session = format!("fleet-{i}");
            std::thread::spawn(move || {
                robot_failing_over(first, &[then], session, (20 + i as u64, hz, steps))
            })
        })
        .collect()
}

/// What the log holds after the round.
fn check(log: &NatsStore, runs: &[RobotRun], taught: &[&str]) -> anyhow::Result<FleetRound> {
    let mut ids = Vec::new();
    loop {
        let page = log.read_all(ids.len() as u64, 4096)?;
        if page.is_empty() {
            break;
        }
        ids.extend(page.into_iter().map(|e| e.event.id));
    }
    let mut round = FleetRound {
        taught: taught.len(),
        ..FleetRound::default()
    };
    let mut once = ids.clone();
    once.sort_unstable();
    once.dedup();
    round.duplicates = (ids.len() - once.len()) as u64;
    round.taught_missing = taught
        .iter()
        .filter(|c| !ids.iter().any(|id| id.starts_with(&format!("{c}/"))))
        .count();
    let schema = seeswitch_migrations::Schema::seeswitch();
    for (i, run) in runs.iter().enumerate() {
        let session = format!("fleet-{i}");
        let record = seeswitch_server::execution::read_session(log, &schema, &session)?
            .with_context(|| format!("no record of {session}"))?;
        round.finished += usize::from(record.finished().is_some());
        let seqs: Vec<u64> = record.steps().map(|s| s.seq).collect();
        round.steps_wrong += usize::from(!seqs.iter().copied().eq(0..seqs.len() as u64));
        round.resumed_elsewhere +=
            usize::from(i % 2 == 0 && taken_over(&record) && run.resumed > 0);
        if i % 2 == 0 {
            round.failover_s = round.failover_s.max(stood_still_s(&record));
        }
    }
    let report = seeswitch_store::verify(log, log, &|_| Ok(()));
    round.verify_faults = report.faults.len();
    Ok(round)
}

/// From the last step before the session was taken over to its resume on the other server.
fn stood_still_s(record: &SessionRecord) -> f64 {
    let mut last_step_us = None;
    for (at, e) in &record.events {
        match e {
            SessionEvent::StepsRecorded { steps } => {
                last_step_us = steps.last().map(|s| s.received_us).or(last_step_us);
            }
            SessionEvent::ExecutionResumed { server, .. } if server == SERVERS[1] => {
                let step = last_step_us.unwrap_or(*at);
                return at.saturating_sub(step) as f64 / 1e6;
            }
            _ => {}
        }
    }
    0.0
}

/// Whether the first server's session was taken over by the second.
fn taken_over(record: &SessionRecord) -> bool {
    record.events.iter().any(|(_, e)| {
        matches!(e, SessionEvent::ExecutionTakenOver { server, from }
            if server == SERVERS[1] && from == SERVERS[0])
    })
}
