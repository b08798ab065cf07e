//! `seeswitch bench graph`: rebuilding task graphs from a log (the log store, or `--backend
//! sled`) by replay, and time travel to random versions with and without snapshots.
//!
//! The log: `--events` events over task streams of `--stream-events` each. Every stream is
//! the same teaching session, decided by the domain (`TaskGraph::handle`): an initial
//! demonstration, then rounds of a Branch that inserts a DS, a second recovery that joins it,
//! and rollouts on the successors, most refined into training data (raise + dismiss). Streams
//! are kept to thousands of events because projection snapshots are whole in-memory graphs:
//! one stream of a million such events would hold ~1000 snapshots of a graph of ~10^5
//! recordings (tens of GB). Events are written in big batches (`--append-events`), not one
//! command per append; the sled store packs them alike either way (`--pack-events`).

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
    try_visit_stream, EventStore, ExpectedVersion, NewEvent, SledStore, Store, StoreError,
    StoreOptions,
};
use seeswitch_store_log::{LogOptions, LogStore};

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
    /// Versions of a stream per replay pack of the sled store (0: no packs; default: the
    /// store's).
    #[arg(long, default_value_t = StoreOptions::default().pack_events)]
    pub pack_events: u64,
    /// The store under test: `log` (the default store) or `sled`.
    #[arg(long, value_parser = ["log", "sled"], default_value = "log")]
    pub backend: String,
}

/// The store under test and how to read its size on disk.
type Opened = (Arc<dyn Store>, Box<dyn Fn() -> Result<u64, StoreError>>);

/// Opens the `--backend` store in `dir`.
fn open_store(a: &GraphBenchArgs, dir: &std::path::Path) -> anyhow::Result<Opened> {
    Ok(match a.backend.as_str() {
        "sled" => {
            let options = StoreOptions {
                pack_events: a.pack_events,
                ..StoreOptions::default()
            };
            let store = Arc::new(SledStore::open(dir, options)?);
            let sized = store.clone();
            (store, Box::new(move || sized.size_on_disk()))
        }
        _ => {
            let store = Arc::new(LogStore::open(dir, LogOptions::default())?);
            let sized = store.clone();
            (store, Box::new(move || sized.size_on_disk()))
        }
    })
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
    let (store, size_on_disk) = open_store(&a, dir.path())?;
    let events: Arc<dyn EventStore> = store.clone();

    let log = Log::write(&*store, &*size_on_disk, &a, total)?;
    let plain = Projection::new(events.clone(), 0);
    let replay = Replay::measure(&plain, &*events, &log)?;
    let travel = TimeTravel::measure(&plain, &events, &log.tasks, versions, a.snapshot_every)?;
    let size = Size {
        logical: log.logical_bytes,
        after_write: log.disk_bytes,
        at_end: size_on_disk()?,
    };
    drop((plain, events, store, size_on_disk));
    let reopen_s = reopen(&a, dir.path(), log.written)?;
    print_figures(&a, &log, &replay, &travel);
    println!("{}", size.line());
    println!("  reopen (the store opened again on its files) {reopen_s:>8.3} s");
    if a.json {
        let mut figures = figures_json(&a, &log, &replay, &travel);
        size.add_to(&mut figures);
        figures["reopen_s"] = reopen_s.into();
        println!("{figures}");
    }
    Ok(())
}

/// Seconds the store in `dir` takes to open again (the log store rebuilds its index from
/// every frame); it must hold the `written` events.
fn reopen(a: &GraphBenchArgs, dir: &std::path::Path, written: u64) -> anyhow::Result<f64> {
    let t = Instant::now();
    let (store, _) = open_store(a, dir)?;
    let secs = t.elapsed().as_secs_f64();
    anyhow::ensure!(
        store.head() == written,
        "the store opened again with {} events, not {written}",
        store.head()
    );
    Ok(secs)
}

/// Bytes on disk against the logical bytes of what was stored: every event's id, type,
/// actor, correlation id, payload and blob references (32 bytes each), and the blobs.
struct Size {
    logical: u64,
    /// Bytes on disk right after writing the log.
    after_write: u64,
    /// At the end of the run (sled having had the replays' and time travel's time to
    /// compact).
    at_end: u64,
}

impl Size {
    fn ratio(&self, disk: u64) -> f64 {
        disk as f64 / self.logical as f64
    }

    fn line(&self) -> String {
        format!(
            "  size: {:.1} MB on disk for {:.1} MB of events and blobs: {:.2}× after writing, \
             {:.2}× at the end (goal ≤ 1.5×)",
            self.after_write as f64 / 1e6,
            self.logical as f64 / 1e6,
            self.ratio(self.after_write),
            self.ratio(self.at_end)
        )
    }

    fn add_to(&self, figures: &mut serde_json::Value) {
        figures["logical_bytes"] = self.logical.into();
        figures["disk_bytes_after_write"] = self.after_write.into();
        figures["disk_bytes_at_end"] = self.at_end.into();
        figures["disk_per_logical_byte_after_write"] = self.ratio(self.after_write).into();
        figures["disk_per_logical_byte_at_end"] = self.ratio(self.at_end).into();
    }
}

/// The logical bytes of `e` ([`Size`]).
fn logical_bytes(e: &NewEvent) -> u64 {
    let strings = e.id.len() + e.event_type.len() + e.actor.len() + e.correlation_id.len();
    (strings + e.payload.len() + 32 * e.blob_refs.len()) as u64
}

/// The log as written.
struct Log {
    /// Events written.
    written: u64,
    /// Task streams.
    streams: usize,
    /// Seconds writing took.
    write_s: f64,
    /// Every stream with its last version.
    tasks: Vec<(String, u64)>,
    /// The logical bytes written ([`Size`]).
    logical_bytes: u64,
    /// The store's bytes on disk after writing.
    disk_bytes: u64,
}

impl Log {
    /// Writes `total` events of teaching sessions, `a.stream_events` per stream.
    fn write(
        store: &dyn Store,
        size_on_disk: &dyn Fn() -> Result<u64, StoreError>,
        a: &GraphBenchArgs,
        total: u64,
    ) -> anyhow::Result<Self> {
        let session = teaching_session(a.stream_events as usize)?;
        let streams = total.div_ceil(a.stream_events) as usize;
        let t = Instant::now();
        let (written, logical_bytes) = write_log(store, &session, streams, total, a.append_events)?;
        let write_s = t.elapsed().as_secs_f64();
        let disk_bytes = size_on_disk()?;
        let tasks: Vec<(String, u64)> = store.streams()?;
        eprintln!(
            "wrote {written} events in {streams} streams in {write_s:.1} s ({:.0} events/s)",
            written as f64 / write_s
        );
        Ok(Self {
            written,
            streams,
            write_s,
            tasks,
            logical_bytes,
            disk_bytes,
        })
    }
}

/// Replay of the whole log: its times on one thread and on every core, and where one
/// replay's time goes.
struct Replay {
    threads: usize,
    replay_s: f64,
    replay_rate: f64,
    parallel_s: f64,
    parallel_rate: f64,
    split: Breakdown,
}

impl Replay {
    /// Replays the whole of every stream through the projection `plain` (read + decode +
    /// apply), on one thread and then on every core (tasks are independent folds).
    fn measure(plain: &Projection, events: &dyn EventStore, log: &Log) -> anyhow::Result<Self> {
        let written = log.written;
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
        let parallel_s = replay(threads)?;
        let split = replay_breakdown(events, &log.tasks)?;
        eprintln!(
            "  of which: store read + envelope {:.2} s, payload decode {:.2} s, apply {:.2} s",
            split.read_s, split.decode_s, split.apply_s
        );
        Ok(Self {
            threads,
            replay_s,
            replay_rate: written as f64 / replay_s,
            parallel_s,
            parallel_rate: written as f64 / parallel_s,
            split,
        })
    }
}

/// Time travel to random versions of random tasks, without and with snapshots.
struct TimeTravel {
    /// Versions timed without snapshots.
    without: usize,
    no_snap: Percentiles,
    /// Versions timed with snapshots.
    with: usize,
    snap: Percentiles,
    /// Seconds building every task's snapshots.
    snapshot_build_s: f64,
}

impl TimeTravel {
    /// Times `versions` random versions with snapshots every `snapshot_every` (a tenth of
    /// them, at least 10, on `plain`, without).
    fn measure(
        plain: &Projection,
        events: &Arc<dyn EventStore>,
        tasks: &[(String, u64)],
        versions: usize,
        snapshot_every: u64,
    ) -> anyhow::Result<Self> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(0x9a4f);
        let mut pick = || {
            let (task, last) = &tasks[rng.gen_range(0..tasks.len())];
            (task.clone(), rng.gen_range(1..=last + 1))
        };
        let without: Vec<(String, u64)> = (0..(versions / 10).max(10)).map(|_| pick()).collect();
        let with: Vec<(String, u64)> = (0..versions).map(|_| pick()).collect();
        let no_snap = time_travel(plain, &without)?;
        let snapshots = Projection::new(events.clone(), snapshot_every);
        let t = Instant::now();
        for (task, _) in tasks {
            snapshots.graph(task, AsOf::Latest)?;
        }
        let snapshot_build_s = t.elapsed().as_secs_f64();
        let snap = time_travel(&snapshots, &with)?;
        Ok(Self {
            without: without.len(),
            no_snap,
            with: with.len(),
            snap,
            snapshot_build_s,
        })
    }
}

/// Prints the figures as a table.
fn print_figures(a: &GraphBenchArgs, log: &Log, replay: &Replay, travel: &TimeTravel) {
    let (written, threads, split) = (log.written, replay.threads, &replay.split);
    println!(
        "bench graph: {written} events, {} streams of ≤{} events, {} store",
        log.streams, a.stream_events, a.backend
    );
    println!(
        "  write (appends of {:<5}, packs of {:<3}) {:>7.0} events/s",
        a.append_events,
        a.pack_events,
        written as f64 / log.write_s
    );
    println!(
        "  replay, 1 thread                 {:>12.0} events/s",
        replay.replay_rate
    );
    println!(
        "  replay, {threads} threads (goal ≥ 1 000 000/s) {:>7.0} events/s",
        replay.parallel_rate
    );
    println!(
        "    read + envelope {:.3} s, payload decode {:.3} s, apply {:.3} s",
        split.read_s, split.decode_s, split.apply_s
    );
    println!(
        "  time travel, no snapshots        p50 {:>8.3} ms  p99 {:>8.3} ms  ({} versions)",
        travel.no_snap.p50_ms, travel.no_snap.p99_ms, travel.without
    );
    println!(
        "  time travel, snapshots every {:<5} p50 {:>7.3} ms  p99 {:>8.3} ms  ({} versions; goal ≤ 10 ms)",
        a.snapshot_every,
        travel.snap.p50_ms,
        travel.snap.p99_ms,
        travel.with
    );
    println!(
        "  building the snapshots           {:>12.2} s",
        travel.snapshot_build_s
    );
}

/// The figures as one JSON object.
fn figures_json(
    a: &GraphBenchArgs,
    log: &Log,
    replay: &Replay,
    travel: &TimeTravel,
) -> serde_json::Value {
    serde_json::json!({
        "backend": a.backend,
        "events": log.written,
        "streams": log.streams,
        "stream_events": a.stream_events,
        "append_events": a.append_events,
        "pack_events": a.pack_events,
        "write_s": log.write_s,
        "write_events_per_s": log.written as f64 / log.write_s,
        "replay_s": replay.replay_s,
        "replay_events_per_s": replay.replay_rate,
        "replay_threads": replay.threads,
        "replay_parallel_s": replay.parallel_s,
        "replay_parallel_events_per_s": replay.parallel_rate,
        "replay_read_s": replay.split.read_s,
        "replay_decode_s": replay.split.decode_s,
        "replay_apply_s": replay.split.apply_s,
        "time_travel_no_snapshots_p50_ms": travel.no_snap.p50_ms,
        "time_travel_no_snapshots_p99_ms": travel.no_snap.p99_ms,
        "time_travel_no_snapshots_versions": travel.without,
        "snapshot_every": a.snapshot_every,
        "snapshot_build_s": travel.snapshot_build_s,
        "time_travel_snapshots_p50_ms": travel.snap.p50_ms,
        "time_travel_snapshots_p99_ms": travel.snap.p99_ms,
        "time_travel_snapshots_versions": travel.with,
    })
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
    // Rounds of 7 branch events and 12 rollouts (8 refined: 4 events each, 4 plain).
    let rounds = n.saturating_sub(2) / (7 + 8 * 4 + 4) + 1;
    let mut s = Session {
        g: TaskGraph::new(id(TaskId::new, "bench".into())),
        events: Vec::with_capacity(n + 64),
    };
    s.run(Command::CreateTask {
        name: "bench".into(),
        context_window: 10,
    })?;
    let root_len = (rounds as u32 + 2) * STEP;
    s.run(Command::RecordDemonstration {
        recording: recording("d0".into(), root_len, Modality::Kinesthetic),
        part: id(PartId::new, "s0".into()),
        recovery: None,
    })?;
    let mut tail = id(PartId::new, "s0".into());
    for r in 0..rounds {
        let t = (r as u32 + 1) * STEP;
        let new_tail = id(PartId::new, format!("s0@{t}"));
        let successors = s.branch(r, t, tail, &new_tail)?;
        tail = new_tail;
        s.rollouts(r, t, &successors)?;
    }
    let mut events = s.events;
    events.truncate(n);
    Ok(events)
}

/// Task time between the DSs of the teaching session's rounds.
const STEP: u32 = 20;
/// Rollouts per round of the teaching session.
const ROLLOUTS: usize = 12;

/// A teaching session under way: the graph, and every event its commands decided.
struct Session {
    g: TaskGraph,
    events: Vec<TaskEvent>,
}

impl Session {
    /// Decides `c` on the graph, applies its events and keeps them.
    fn run(&mut self, c: Command) -> anyhow::Result<()> {
        let evs = self.g.handle(c)?;
        for e in &evs {
            self.g.apply(e)?;
        }
        self.events.extend(evs);
        Ok(())
    }

    /// Round `r` at time `t`: a Branch on `tail` that inserts a DS (the continuation
    /// `new_tail`), then a second recovery 4 steps later that joins it; the DS's successors.
    fn branch(
        &mut self,
        r: usize,
        t: u32,
        tail: PartId,
        new_tail: &PartId,
    ) -> anyhow::Result<Vec<PartId>> {
        let mut successors = vec![new_tail.clone()];
        for (k, (on, at)) in [(tail, t), (new_tail.clone(), t + 4)]
            .into_iter()
            .enumerate()
        {
            let anomaly = id(AnomalyId::new, format!("a{r}.{k}"));
            self.run(Command::RaiseAnomaly {
                anomaly: anomaly.clone(),
                part: on,
                t: at,
                score: 0.9,
                rollout: None,
            })?;
            let part = id(PartId::new, format!("b{r}.{k}"));
            successors.push(part.clone());
            self.run(Command::ConfirmAnomaly {
                anomaly,
                recovery: Some(RecoveryDemonstration {
                    recording: recording(format!("rb{r}.{k}"), 30, Modality::Joystick),
                    part,
                    ids: BranchIds {
                        ds: id(DsId::new, format!("d{t}")),
                        tail: new_tail.clone(),
                    },
                }),
            })?;
        }
        Ok(successors)
    }

    /// Round `r`'s rollouts, spread over the DS's `successors`.
    fn rollouts(&mut self, r: usize, t: u32, successors: &[PartId]) -> anyhow::Result<()> {
        for i in 0..ROLLOUTS {
            let on = successors[i % successors.len()].clone();
            let ro = recording(format!("ro{r}.{i}"), 50, Modality::Scripted);
            let ro_id = ro.id.clone();
            self.run(Command::RecordRollout {
                recording: ro,
                part: on.clone(),
            })?;
            // Rollouts on the recoveries are refined into training data; those on the
            // continuation are kept as recorded (a split would copy its growing list).
            if i % successors.len() != 0 {
                let anomaly = id(AnomalyId::new, format!("f{r}.{i}"));
                let start = self.g.part(&on).map_or(t, |p| p.offset);
                self.run(Command::RaiseAnomaly {
                    anomaly: anomaly.clone(),
                    part: on,
                    t: start,
                    score: 0.2,
                    rollout: Some(ro_id),
                })?;
                self.run(Command::DismissAnomaly {
                    anomaly,
                    rollout: None,
                })?;
            }
        }
        Ok(())
    }
}

/// Appends the session to `streams` task streams (the last one cut so the log holds `total`
/// events) in appends of `append_events`; returns the number of events written.
fn write_log(
    store: &dyn Store,
    session: &[TaskEvent],
    streams: usize,
    total: u64,
    append_events: usize,
) -> anyhow::Result<(u64, u64)> {
    let schema = Schema::seeswitch();
    let blob_bytes = b"trajectory";
    let blob = store.put_blob(blob_bytes)?;
    let mut logical = blob_bytes.len() as u64;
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
            logical += batch.iter().map(logical_bytes).sum::<u64>();
            let expected = version.map_or(ExpectedVersion::NoStream, ExpectedVersion::Exact);
            version = Some(store.append(&task, expected, batch)?.last_version);
        }
        written += n as u64;
    }
    Ok((written, logical))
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
