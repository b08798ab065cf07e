//! `seeswitch bench graph`: rebuilding task graphs from a sled log by replay, and time travel
//! to random versions with and without snapshots.
//!
//! The log: `--events` events over task streams of `--stream-events` each. Every stream is
//! the same teaching session, decided by the domain (`TaskGraph::handle`): an initial
//! demonstration, then rounds of a Branch that inserts a DS, a second recovery that joins it,
//! and rollouts on the successors, most refined into training data (raise + dismiss). Streams
//! are kept to thousands of events because projection snapshots are whole in-memory graphs:
//! one stream of a million such events would hold ~1000 snapshots of a graph of ~10^5
//! recordings (tens of GB). Events are written in big batches (`--append-events`), not one
//! command per append; the store packs them alike either way (`--pack-events`).

use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{
    AnomalyId, BranchIds, Command, DsId, Modality, PartId, Recording, RecordingId,
    RecoveryDemonstration, TaskEvent, TaskGraph, TaskId,
};
use seeswitch_migrations::Schema;
use seeswitch_server::codec::{self, Envelope};
use seeswitch_server::projection::{every_core, AsOf, Projection};
use seeswitch_store::{
    try_visit_stream, BlobStore, EventStore, ExpectedVersion, NewEvent, SledStore, StoreOptions,
};

/// Options of `bench graph`.
#[derive(clap::Args)]
pub struct GraphBenchArgs {
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
    /// Events in the log, over all streams.
    #[arg(long, default_value_t = 1_000_000)]
    pub events: u64,
    /// Events per task stream.
    #[arg(long, default_value_t = 10_000)]
    pub stream_events: u64,
    /// Snapshot interval of the snapshotting projection (default: the server's).
    #[arg(long, default_value_t = seeswitch_server::api::SNAPSHOT_EVERY)]
    pub snapshot_every: u64,
    /// Random versions timed with snapshots (a tenth of them, at least 10, without).
    #[arg(long, default_value_t = 200)]
    pub versions: usize,
    /// A small run (50 000 events, 50 versions) to check the benchmark itself.
    #[arg(long)]
    pub quick: bool,
    /// Events per append while writing the log (at most 10 000). A live server's appends
    /// carry 1–4; each append waits for its own flush, so small ones write slowly.
    #[arg(long, default_value_t = BATCH)]
    pub append_events: usize,
    /// Versions of a stream per replay pack of the store (0: no packs; default: the store's).
    #[arg(long, default_value_t = StoreOptions::default().pack_events)]
    pub pack_events: u64,
}

/// Largest append the store takes, and the benchmark's default.
const BATCH: usize = 10_000;

/// Runs the graph benchmark.
pub fn run(a: GraphBenchArgs) -> anyhow::Result<()> {
    let (total, versions) = if a.quick {
        (50_000, 50)
    } else {
        (a.events, a.versions)
    };
    anyhow::ensure!(
        a.stream_events >= 2 && total >= a.stream_events,
        "--events must be at least --stream-events, which must be at least 2"
    );
    anyhow::ensure!(
        (1..=BATCH).contains(&a.append_events),
        "--append-events must be in 1..={BATCH}"
    );
    let dir = tempfile::tempdir().context("creating a temporary store directory")?;
    let options = StoreOptions {
        pack_events: a.pack_events,
        ..StoreOptions::default()
    };
    let store = Arc::new(SledStore::open(dir.path(), options)?);
    let events: Arc<dyn EventStore> = store.clone();

    let session = teaching_session(a.stream_events as usize)?;
    let streams = total.div_ceil(a.stream_events) as usize;
    let t = Instant::now();
    let written = write_log(&store, &session, streams, total, a.append_events)?;
    let write_s = t.elapsed().as_secs_f64();
    let tasks: Vec<(String, u64)> = events.streams()?;
    eprintln!(
        "wrote {written} events in {streams} streams in {write_s:.1} s ({:.0} events/s)",
        written as f64 / write_s
    );

    // Replay: the whole of every stream, through the projection (read + decode + apply), on
    // one thread and then on every core (tasks are independent folds).
    let plain = Projection::new(events.clone(), 0);
    let threads = every_core();
    let replay = |threads: usize| -> anyhow::Result<f64> {
        let t = Instant::now();
        let (_, replayed) = plain.rebuild_all(threads, &|_| {})?;
        let s = t.elapsed().as_secs_f64();
        anyhow::ensure!(
            replayed == written,
            "replayed {replayed} of {written} events"
        );
        eprintln!(
            "replay on {threads} thread(s): {:.0} events/s ({s:.2} s)",
            written as f64 / s
        );
        Ok(s)
    };
    let replay_s = replay(1)?;
    let replay_rate = written as f64 / replay_s;
    let parallel_s = replay(threads)?;
    let parallel_rate = written as f64 / parallel_s;
    let split = replay_breakdown(&*events, &tasks)?;
    eprintln!(
        "  of which: sled read + envelope {:.2} s, payload decode {:.2} s, apply {:.2} s",
        split.read_s, split.decode_s, split.apply_s
    );

    // Time travel to random versions of random tasks.
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x9a4f);
    let mut pick = || {
        let (task, last) = &tasks[rng.gen_range(0..tasks.len())];
        (task.clone(), rng.gen_range(1..=last + 1))
    };
    let without: Vec<(String, u64)> = (0..(versions / 10).max(10)).map(|_| pick()).collect();
    let with: Vec<(String, u64)> = (0..versions).map(|_| pick()).collect();
    let no_snap = time_travel(&plain, &without)?;
    let snapshots = Projection::new(events.clone(), a.snapshot_every);
    let t = Instant::now();
    for (task, _) in &tasks {
        snapshots.graph(task, AsOf::Latest)?;
    }
    let snapshot_build_s = t.elapsed().as_secs_f64();
    let snap = time_travel(&snapshots, &with)?;

    println!(
        "bench graph: {written} events, {streams} streams of ≤{} events",
        a.stream_events
    );
    println!(
        "  write (appends of {:<5}, packs of {:<3}) {:>7.0} events/s",
        a.append_events,
        a.pack_events,
        written as f64 / write_s
    );
    println!("  replay, 1 thread                 {replay_rate:>12.0} events/s");
    println!("  replay, {threads} threads (goal ≥ 1 000 000/s) {parallel_rate:>7.0} events/s");
    println!(
        "    sled read + envelope {:.3} s, payload decode {:.3} s, apply {:.3} s",
        split.read_s, split.decode_s, split.apply_s
    );
    println!(
        "  time travel, no snapshots        p50 {:>8.3} ms  p99 {:>8.3} ms  ({} versions)",
        no_snap.p50_ms,
        no_snap.p99_ms,
        without.len()
    );
    println!(
        "  time travel, snapshots every {:<5} p50 {:>7.3} ms  p99 {:>8.3} ms  ({} versions; goal ≤ 10 ms)",
        a.snapshot_every,
        snap.p50_ms,
        snap.p99_ms,
        with.len()
    );
    println!("  building the snapshots           {snapshot_build_s:>12.2} s");
    if a.json {
        let figures = serde_json::json!({
            "events": written,
            "streams": streams,
            "stream_events": a.stream_events,
            "append_events": a.append_events,
            "pack_events": a.pack_events,
            "write_s": write_s,
            "write_events_per_s": written as f64 / write_s,
            "replay_s": replay_s,
            "replay_events_per_s": replay_rate,
            "replay_threads": threads,
            "replay_parallel_s": parallel_s,
            "replay_parallel_events_per_s": parallel_rate,
            "replay_read_s": split.read_s,
            "replay_decode_s": split.decode_s,
            "replay_apply_s": split.apply_s,
            "time_travel_no_snapshots_p50_ms": no_snap.p50_ms,
            "time_travel_no_snapshots_p99_ms": no_snap.p99_ms,
            "time_travel_no_snapshots_versions": without.len(),
            "snapshot_every": a.snapshot_every,
            "snapshot_build_s": snapshot_build_s,
            "time_travel_snapshots_p50_ms": snap.p50_ms,
            "time_travel_snapshots_p99_ms": snap.p99_ms,
            "time_travel_snapshots_versions": with.len(),
        });
        println!("{figures}");
    }
    Ok(())
}

fn id<T>(make: fn(String) -> Result<T, seeswitch_domain::graph::InvalidId>, s: String) -> T {
    make(s).expect("benchmark ids are valid")
}

fn recording(name: String, len: u32, modality: Modality) -> Recording {
    Recording {
        trajectory: Digest::of(name.as_bytes()),
        id: id(RecordingId::new, name),
        len,
        modality,
    }
}

/// The events of one teaching session of about `n` events, as the domain decides them.
fn teaching_session(n: usize) -> anyhow::Result<Vec<TaskEvent>> {
    const STEP: u32 = 20;
    const ROLLOUTS: usize = 12;
    // Rounds of 7 branch events and 12 rollouts (8 refined: 4 events each, 4 plain).
    let rounds = n.saturating_sub(2) / (7 + 8 * 4 + 4) + 1;
    let mut g = TaskGraph::new(id(TaskId::new, "bench".into()));
    let mut events = Vec::with_capacity(n + 64);
    let mut run = |g: &mut TaskGraph, c: Command| -> anyhow::Result<()> {
        let evs = g.handle(c)?;
        for e in &evs {
            g.apply(e)?;
        }
        events.extend(evs);
        Ok(())
    };
    run(
        &mut g,
        Command::CreateTask {
            name: "bench".into(),
            e: 10,
        },
    )?;
    let root_len = (rounds as u32 + 2) * STEP;
    run(
        &mut g,
        Command::RecordDemonstration {
            recording: recording("d0".into(), root_len, Modality::Kinesthetic),
            part: id(PartId::new, "s0".into()),
            recovery: None,
        },
    )?;
    let mut tail = id(PartId::new, "s0".into());
    for r in 0..rounds {
        let t = (r as u32 + 1) * STEP;
        let new_tail = id(PartId::new, format!("s0@{t}"));
        let mut successors = vec![new_tail.clone()];
        // A Branch that inserts a DS, then a second recovery 4 steps later that joins it.
        for (k, (on, at)) in [(tail.clone(), t), (new_tail.clone(), t + 4)]
            .into_iter()
            .enumerate()
        {
            let anomaly = id(AnomalyId::new, format!("a{r}.{k}"));
            run(
                &mut g,
                Command::RaiseAnomaly {
                    anomaly: anomaly.clone(),
                    part: on,
                    t: at,
                    score: 0.9,
                    rollout: None,
                },
            )?;
            let part = id(PartId::new, format!("b{r}.{k}"));
            successors.push(part.clone());
            run(
                &mut g,
                Command::ConfirmAnomaly {
                    anomaly,
                    recovery: Some(RecoveryDemonstration {
                        recording: recording(format!("rb{r}.{k}"), 30, Modality::Joystick),
                        part,
                        ids: BranchIds {
                            ds: id(DsId::new, format!("d{t}")),
                            tail: new_tail.clone(),
                        },
                    }),
                },
            )?;
        }
        tail = new_tail;
        for i in 0..ROLLOUTS {
            let on = successors[i % successors.len()].clone();
            let ro = recording(format!("ro{r}.{i}"), 50, Modality::Scripted);
            let ro_id = ro.id.clone();
            run(
                &mut g,
                Command::RecordRollout {
                    recording: ro,
                    part: on.clone(),
                },
            )?;
            // Rollouts on the recoveries are refined into training data; those on the
            // continuation are kept as recorded (a split would copy its growing list).
            if i % successors.len() != 0 {
                let anomaly = id(AnomalyId::new, format!("f{r}.{i}"));
                let start = g.part(&on).map_or(t, |p| p.offset);
                run(
                    &mut g,
                    Command::RaiseAnomaly {
                        anomaly: anomaly.clone(),
                        part: on,
                        t: start,
                        score: 0.2,
                        rollout: Some(ro_id),
                    },
                )?;
                run(
                    &mut g,
                    Command::DismissAnomaly {
                        anomaly,
                        rollout: None,
                    },
                )?;
            }
        }
    }
    events.truncate(n);
    Ok(events)
}

/// Appends the session to `streams` task streams (the last one cut so the log holds `total`
/// events) in appends of `append_events`; returns the number of events written.
fn write_log(
    store: &SledStore,
    session: &[TaskEvent],
    streams: usize,
    total: u64,
    append_events: usize,
) -> anyhow::Result<u64> {
    let schema = Schema::seeswitch();
    let blob = store.put_blob(b"trajectory")?;
    let templates: Vec<NewEvent> = session
        .iter()
        .map(|e| {
            let refs = match e {
                TaskEvent::DemonstrationRecorded { .. }
                | TaskEvent::RolloutRecorded { .. }
                | TaskEvent::BranchAdded { .. } => vec![blob],
                _ => Vec::new(),
            };
            codec::to_new_event(
                &schema,
                e,
                Envelope {
                    id: "",
                    actor: "bench",
                    correlation_id: "bench",
                    blob_refs: refs,
                },
            )
        })
        .collect::<Result<_, _>>()?;
    let mut written = 0u64;
    for s in 0..streams {
        let task = format!("bench-{s:05}");
        let n = (total - written).min(templates.len() as u64) as usize;
        let mut version: Option<u64> = None;
        for (b, chunk) in templates[..n].chunks(append_events).enumerate() {
            let batch: Vec<NewEvent> = chunk
                .iter()
                .enumerate()
                .map(|(i, e)| NewEvent {
                    id: format!("{task}/{}", b * append_events + i),
                    ..e.clone()
                })
                .collect();
            let expected = version.map_or(ExpectedVersion::NoStream, ExpectedVersion::Exact);
            version = Some(store.append(&task, expected, batch)?.last_version);
        }
        written += n as u64;
    }
    Ok(written)
}

/// Seconds spent in each stage of a replay of every stream: the store's visit alone (read
/// and envelope), then visit and payload decode, then the whole fold; each stage is the
/// difference between two of those runs, since the projection never holds decoded events.
struct Breakdown {
    read_s: f64,
    decode_s: f64,
    apply_s: f64,
}

fn replay_breakdown(store: &dyn EventStore, tasks: &[(String, u64)]) -> anyhow::Result<Breakdown> {
    let schema = Schema::seeswitch();
    let stage = |decode: bool, apply: bool| -> anyhow::Result<f64> {
        let t = Instant::now();
        for (task, last) in tasks {
            let mut g = TaskGraph::new(id(TaskId::new, task.clone()));
            let mut bytes = 0usize;
            try_visit_stream(store, task, 0, last + 1, |e| {
                bytes += e.payload.len();
                if !decode {
                    return Ok(());
                }
                let ev = codec::decode_stored(&schema, e.event_type, e.schema_version, e.payload)?;
                if apply {
                    g.apply(&ev)?;
                }
                Ok::<(), anyhow::Error>(())
            })?;
            anyhow::ensure!(bytes > 0, "stream {task} is empty");
        }
        Ok(t.elapsed().as_secs_f64())
    };
    let read = stage(false, false)?;
    let decoded = stage(true, false)?;
    let applied = stage(true, true)?;
    Ok(Breakdown {
        read_s: read,
        decode_s: (decoded - read).max(0.0),
        apply_s: (applied - decoded).max(0.0),
    })
}

struct Percentiles {
    p50_ms: f64,
    p99_ms: f64,
}

fn time_travel(p: &Projection, asks: &[(String, u64)]) -> anyhow::Result<Percentiles> {
    let mut ms = Vec::with_capacity(asks.len());
    for (task, v) in asks {
        let t = Instant::now();
        let g = p.graph(task, AsOf::Version(*v))?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        anyhow::ensure!(
            g.version() == *v,
            "asked for version {v}, got {}",
            g.version()
        );
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    Ok(Percentiles {
        p50_ms: at(0.5),
        p99_ms: at(0.99),
    })
}
