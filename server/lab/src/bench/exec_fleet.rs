//! `seeswitch bench exec --servers 1,2,3`: decisions per second with that many `seeswitch
//! serve` processes on one JetStream log (a 3-node R3 cluster on loopback it starts and
//! stops). The same simulated robots stream unpaced each time, spread over the servers in
//! turn; every server runs its Switcher on one thread. On one machine the servers share its
//! cores, so the figure shows what the fleet costs over one server, not what added machines
//! give.

use std::time::Instant;

use seeswitch_client::{Answer, Supervisor};
use seeswitch_server::api::AppState;
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};
use serde_json::json;

use super::exec::{robot_failing_over, teach, ExecBenchArgs, RobotRun, Tokens};
use super::served::Served;

const TASK: &str = "peg-pick";

/// What one server count gave.
struct Row {
    servers: usize,
    decisions: usize,
    wall_s: f64,
}

/// Runs every server count of `a.servers` with the most robots `a.robots` names.
pub(super) fn run(a: &ExecBenchArgs) -> anyhow::Result<()> {
    let most = a.servers.iter().copied().max().unwrap_or(1);
    let robots = a.robots.iter().copied().max().unwrap_or(1);
    let dir = tempfile::tempdir()?;
    let cluster = LocalCluster::start(&dir.path().join("nats"), 3)?;
    let store = format!("{}#EXEC", cluster.url());
    let log = std::sync::Arc::new(NatsStore::open(NatsOptions {
        stream: "EXEC".into(),
        ..NatsOptions::new(&cluster.url())
    })?);
    let tokens = Tokens::ensure(&AppState::new(log), robots)?;
    eprintln!("bench exec: starting {most} servers on one JetStream log…");
    let servers = (0..most)
        .map(|i| Served::start(&store, &format!("exec-{i}"), dir.path(), 1))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let rt = tokio::runtime::Runtime::new()?;
    let (_, first) = teach(&rt, &servers[0].endpoint(&tokens.teacher))?;
    let mut supervisors = vec![first];
    for s in &servers[1..] {
        let teacher = s.endpoint(&tokens.teacher);
        let on = Supervisor::start(&teacher, TASK, |_: &_| Answer::Approve);
        supervisors.push(rt.block_on(on)?);
    }
    // Each server builds the part's monitor on its first session: not measured.
    for (i, s) in servers.iter().enumerate() {
        let warm = (100 + i as u64, 0.0, 2);
        robot_failing_over(
            s.endpoint(&tokens.robots[0]),
            &[],
            format!("warm-{i}"),
            warm,
        )?;
    }
    println!(
        "{:>8} {:>7} {:>12} {:>14}",
        "servers", "robots", "decisions/s", "per server"
    );
    let mut rows = Vec::new();
    for &n in &a.servers {
        eprintln!(
            "bench exec: {robots} robots unpaced over {n} server(s), {} steps each…",
            a.steps
        );
        let row = one_count(a, &servers[..n], &tokens, robots)?;
        let per_s = row.decisions as f64 / row.wall_s;
        println!(
            "{:>8} {:>7} {:>12.1} {:>14.1}",
            n,
            robots,
            per_s,
            per_s / n as f64
        );
        rows.push(row);
    }
    for s in supervisors {
        rt.block_on(s.stop())?;
    }
    for s in servers {
        s.stop()?;
    }
    report(a, robots, &rows);
    Ok(())
}

/// `robots` robots at once, robot `i` on server `i % n`, each for `a.steps` observations.
fn one_count(
    a: &ExecBenchArgs,
    servers: &[Served],
    tokens: &Tokens,
    robots: usize,
) -> anyhow::Result<Row> {
    let started = Instant::now();
    let handles: Vec<_> = (0..robots)
        .map(|i| {
            let endpoint = servers[i % servers.len()].endpoint(&tokens.robots[i]);
            let session = format!("fleet-{}-{i}", servers.len());
            let run = (10 + i as u64, 0.0, a.steps);
            std::thread::spawn(move || robot_failing_over(endpoint, &[], session, run))
        })
        .collect();
    let mut decisions = 0;
    for h in handles {
        let run: RobotRun = h
            .join()
            .map_err(|_| anyhow::anyhow!("a robot thread panicked"))??;
        decisions += run.steps;
    }
    Ok(Row {
        servers: servers.len(),
        decisions,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn report(a: &ExecBenchArgs, robots: usize, rows: &[Row]) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rate = |r: &Row| r.decisions as f64 / r.wall_s;
    let most = rows.iter().map(rate).fold(0.0, f64::max);
    println!(
        "on {cores} cores the servers share the same CPUs (one Switcher thread each): this \
         machine's most, {most:.1} decisions/s, is what each added machine of its kind would add"
    );
    if a.json {
        let rows: Vec<_> = rows
            .iter()
            .map(|r| {
                json!({
                    "servers": r.servers, "decisions": r.decisions, "wall_s": r.wall_s,
                    "decisions_per_s": r.decisions as f64 / r.wall_s,
                })
            })
            .collect();
        println!(
            "{}",
            json!({
                "bench": "exec", "nats": {
                    "replicas": 3, "robots": robots, "steps": a.steps, "cores": cores,
                    "switcher_threads_per_server": 1, "servers": rows,
                    "decisions_per_s_per_added_machine": most,
                }
            })
        );
    }
}
