//! `seeswitch bench store`: durable appends, read-all and blobs on the log store (the default
//! store), each figure measured in the same run, on the same workload, beside the sled store
//! and SQLite (WAL, `synchronous=FULL`) implementing the same semantics; optionally kill -9
//! cycles against the log store, and (`--backend nats`) the JetStream store beside them
//! (`nats.rs`).
//!
//! The workload is written once against the small [`Backend`]/[`Conn`] pair below, so that
//! every store runs exactly the same loops. The stores are opened side by side and alternate
//! figure by figure, so that drift on a shared machine hits them alike.

mod crash;
mod disk;
mod nats;
mod sqlite;

use disk::DiskRates;

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Barrier;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use rand::RngCore as _;
use seeswitch_digest::Digest;
use seeswitch_store::{
    AppendResult, BlobStore, EventStore, ExpectedVersion, NewEvent, RecordedEvent, SledStore,
    StoreOptions,
};
use seeswitch_store_log::{LogOptions, LogStore};

/// Options of `bench store`.
#[derive(clap::Args)]
pub struct StoreBenchArgs {
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
    /// Scale every count down about 10× (a smoke run for CI).
    #[arg(long)]
    pub quick: bool,
    /// Also run this many kill -9 cycles against the log store and count lost events.
    #[arg(long, default_value_t = 0)]
    pub crash_cycles: u32,
    /// `nats`: also measure the JetStream store beside the others (the JSON's `nats` object).
    #[arg(long, value_parser = ["sled", "nats"], default_value = "sled")]
    pub backend: String,
    /// The JetStream cluster for `--backend nats` (comma-separated URLs); without it the
    /// bench starts a 3-node R3 cluster on loopback (`sync_interval: always`) and stops it.
    #[arg(long)]
    pub nats: Option<String>,
}

/// One writer's connection to a store under test: what the workload needs, no more.
///
/// Errors are `anyhow` because the two backends fail in unrelated ways and the benchmark only
/// reports them.
trait Conn {
    /// A durable append with optimistic concurrency (returns once the events are durable).
    fn append(
        &mut self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> anyhow::Result<AppendResult>;
    /// Up to `max` events from global position `from`, decoded.
    fn read_all(&mut self, from: u64, max: usize) -> anyhow::Result<Vec<RecordedEvent>>;
    /// Stores a blob; durable no later than the next durable append (as in `BlobStore`).
    fn put_blob(&mut self, bytes: &[u8]) -> anyhow::Result<Digest>;
    /// A blob's bytes, checked against the digest.
    fn get_blob(&mut self, digest: &Digest) -> anyhow::Result<Option<Vec<u8>>>;
}

/// A store under test, shared by the writer threads; each thread connects on its own.
trait Backend: Sync {
    /// A connection for the calling thread (SQLite: its own connection; the others: the
    /// shared store).
    fn connect(&self) -> anyhow::Result<Box<dyn Conn + '_>>;
}

/// A connection to a store of this crate's traits (log, sled, JetStream): the store itself.
struct StoreConn<'a, S>(&'a S);

impl<S: EventStore + BlobStore> Conn for StoreConn<'_, S> {
    fn append(
        &mut self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> anyhow::Result<AppendResult> {
        Ok(self.0.append(stream, expected, events)?)
    }
    fn read_all(&mut self, from: u64, max: usize) -> anyhow::Result<Vec<RecordedEvent>> {
        Ok(self.0.read_all(from, max)?)
    }
    fn put_blob(&mut self, bytes: &[u8]) -> anyhow::Result<Digest> {
        Ok(self.0.put_blob(bytes)?)
    }
    fn get_blob(&mut self, digest: &Digest) -> anyhow::Result<Option<Vec<u8>>> {
        Ok(self.0.get_blob(digest)?)
    }
}

impl Backend for SledStore {
    fn connect(&self) -> anyhow::Result<Box<dyn Conn + '_>> {
        Ok(Box::new(StoreConn(self)))
    }
}

impl Backend for LogStore {
    fn connect(&self) -> anyhow::Result<Box<dyn Conn + '_>> {
        Ok(Box::new(StoreConn(self)))
    }
}

/// Sizes of the run; `--quick` divides the counts by 10.
struct Plan {
    /// Appends per writer with 1 writer.
    single_appends: usize,
    /// Appends per writer with 16 writers.
    multi_appends: usize,
    blob_count: usize,
}

const PAYLOAD_BYTES: usize = 256;
const READ_PAGE: usize = 1000;
const BLOB_BYTES: usize = 64 << 10;
const MULTI_WRITERS: usize = 16;

impl Plan {
    fn new(quick: bool) -> Self {
        let div = if quick { 10 } else { 1 };
        Plan {
            single_appends: 5000 / div,
            multi_appends: 600 / div,
            // 32 MiB of 64 KiB blobs.
            blob_count: 512 / div,
        }
    }
}

/// The stores measured, in the order of [`Figure::rates`]: the log store (the default), the
/// sled store, SQLite.
const STORES: [&str; 3] = ["log", "sled", "sqlite"];
const LOG: usize = 0;
const SLED: usize = 1;
const SQLITE: usize = 2;

/// One measured quantity on every store.
struct Figure {
    key: String,
    what: String,
    unit: &'static str,
    /// By [`STORES`].
    rates: [f64; 3],
}

impl Figure {
    /// The log store's over SQLite's.
    fn ratio(&self) -> f64 {
        self.rates[LOG] / self.rates[SQLITE]
    }

    /// For an append rate, store `store`'s rate over the disk's `fdatasync` rate `anchor`:
    /// 1 is one synchronous writer's limit, above it group commit shares syncs.
    fn disk_ratio(&self, store: usize, anchor: f64) -> Option<f64> {
        (self.unit == "appends/s").then(|| self.rates[store] / anchor)
    }
}

/// How the sled store's journal was used over the run: its size and how often it filled,
/// each time a checkpoint (a flush of sled) inside one of the appends or puts timed.
struct JournalUse {
    bytes: u64,
    checkpoints: u64,
    events: u64,
}

/// Outcome of the kill -9 cycles.
struct CrashReport {
    cycles: u32,
    acked: u64,
    lost: u64,
}

fn event(id: String, payload: &[u8], blob_refs: Vec<Digest>) -> NewEvent {
    NewEvent {
        id,
        event_type: "BenchEvent".into(),
        schema_version: 1,
        actor: "bench".into(),
        correlation_id: "bench".into(),
        payload: payload.to_vec(),
        blob_refs,
    }
}

fn progress(len: u64, label: String) -> ProgressBar {
    let bar = ProgressBar::new(len).with_message(label);
    bar.set_style(
        ProgressStyle::with_template("{msg:32} [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
            .expect("static template")
            .progress_chars("=> "),
    );
    bar
}

/// Runs `writers` threads, each appending `appends` times `batch` events to its own stream with
/// `Exact` version tracking; returns the wall time from a common start to the last ack.
fn append_phase(
    backend: &dyn Backend,
    tag: &str,
    writers: usize,
    appends: usize,
    batch: usize,
    bar: &ProgressBar,
) -> anyhow::Result<Duration> {
    let start = Barrier::new(writers + 1);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..writers)
            .map(|w| {
                let start = &start;
                s.spawn(move || -> anyhow::Result<()> {
                    // Connect before the barrier so set-up is not timed; a failed connect
                    // still meets the barrier so the others are not left waiting.
                    let conn = backend.connect();
                    let mut payload = vec![0u8; PAYLOAD_BYTES];
                    rand::thread_rng().fill_bytes(&mut payload);
                    start.wait();
                    let mut conn = conn?;
                    let stream = format!("{tag}-w{w}");
                    let mut expected = ExpectedVersion::NoStream;
                    for a in 0..appends {
                        let events = (0..batch)
                            .map(|i| event(format!("{stream}-{a}-{i}"), &payload, Vec::new()))
                            .collect();
                        let r = conn
                            .append(&stream, expected, events)
                            .with_context(|| format!("append {a} to {stream}"))?;
                        let want = ((a + 1) * batch - 1) as u64;
                        anyhow::ensure!(
                            r.last_version == want,
                            "{stream}: append {a} landed at version {}, expected {want}",
                            r.last_version
                        );
                        expected = ExpectedVersion::Exact(r.last_version);
                        bar.inc(1);
                    }
                    Ok(())
                })
            })
            .collect();
        start.wait();
        let t0 = Instant::now();
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a writer thread panicked"))??;
        }
        Ok(t0.elapsed())
    })
}

/// Reads the whole log in pages; returns the event count and the time taken.
fn read_phase(backend: &dyn Backend, bar: &ProgressBar) -> anyhow::Result<(u64, Duration)> {
    let mut conn = backend.connect()?;
    let t0 = Instant::now();
    let mut from = 0u64;
    loop {
        let page = conn.read_all(from, READ_PAGE)?;
        if page.is_empty() {
            break;
        }
        // Touch the payloads so that nothing decoded can be skipped as unused.
        let bytes: usize = page.iter().map(|e| e.event.payload.len()).sum();
        std::hint::black_box(bytes);
        anyhow::ensure!(
            page[0].position == from,
            "read_all from {from} skipped ahead"
        );
        from += page.len() as u64;
        bar.inc(page.len() as u64);
    }
    Ok((from, t0.elapsed()))
}

/// Puts `blobs` then makes them durable with one append that references them all; then reads
/// them all back. Returns (put + durable append time, get time).
fn blob_phase(
    backend: &dyn Backend,
    blobs: &[Vec<u8>],
    bar: &ProgressBar,
) -> anyhow::Result<(Duration, Duration)> {
    let mut conn = backend.connect()?;
    let t0 = Instant::now();
    let mut digests = Vec::with_capacity(blobs.len());
    for b in blobs {
        digests.push(conn.put_blob(b)?);
        bar.inc(1);
    }
    conn.append(
        "blobs",
        ExpectedVersion::NoStream,
        vec![event("blobs-0".into(), b"", digests.clone())],
    )?;
    let put = t0.elapsed();
    let t1 = Instant::now();
    for (d, b) in digests.iter().zip(blobs) {
        let got = conn.get_blob(d)?.context("a blob put before is missing")?;
        anyhow::ensure!(
            got.len() == b.len(),
            "blob {d} came back with another length"
        );
        bar.inc(1);
    }
    Ok((put, t1.elapsed()))
}

/// Runs the store benchmark and prints its table (and, with `--json`, the JSON line last).
pub fn run(args: StoreBenchArgs) -> anyhow::Result<()> {
    let plan = Plan::new(args.quick);
    let dir = tempfile::tempdir().context("cannot create a temporary directory")?;
    let log = LogStore::open(dir.path().join("log"), LogOptions::default())
        .context("cannot open the log store")?;
    let sled = SledStore::open(dir.path().join("sled"), StoreOptions::default())
        .context("cannot open the sled store")?;
    let sqlite = sqlite::SqliteStore::create(&dir.path().join("sqlite.db"))?;
    let disk_before = DiskRates::measure(dir.path())?;
    let backends: Backends<'_> = [
        (STORES[LOG], &log),
        (STORES[SLED], &sled),
        (STORES[SQLITE], &sqlite),
    ];
    let mut figures = Vec::new();
    let written = append_figures(&plan, &backends, &mut figures)?;
    figures.push(read_figure(&backends, written)?);
    figures.extend(blob_figures(&plan, &backends)?);
    let journal = JournalUse {
        bytes: StoreOptions::default().journal_bytes,
        checkpoints: sled.checkpoints(),
        events: written,
    };
    drop((log, sled));

    // 5. Kill -9 cycles (the log store only: the default store, whose claim is tested).
    let crash = if args.crash_cycles > 0 {
        Some(crash::run(&dir.path().join("crash"), args.crash_cycles)?)
    } else {
        None
    };

    let nats = if args.backend == "nats" {
        Some(nats_figures(
            &plan,
            args.nats,
            &dir.path().join("nats"),
            &figures,
        )?)
    } else {
        None
    };

    let disk = [disk_before, DiskRates::measure(dir.path())?];
    print!("{}", table(&figures, crash.as_ref(), disk, &journal));
    if let Some(n) = &nats {
        print!("{}", n.table());
    }
    if args.json {
        let mut out = json(&figures, crash.as_ref(), disk, &journal);
        if let (Some(n), serde_json::Value::Object(o)) = (&nats, &mut out) {
            o.insert("nats".into(), n.json());
        }
        println!("{out}");
    }
    Ok(())
}

/// The JetStream store's figures, each beside the log store's of the same key from this run.
struct NatsFigures {
    /// (key, unit, nats, log).
    rows: Vec<(String, &'static str, f64, f64)>,
    /// Sequential JetStream publish + ack per second: one writer's floor.
    publish_ack: f64,
    lag_ms: (f64, f64),
    replicas: usize,
    sync: &'static str,
}

impl NatsFigures {
    fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "JetStream ({} replicas, sync {}); anchor: one writer's publish + ack {:.0}/s \
             (append_1w_1e is {:.2}× of it):",
            self.replicas,
            self.sync,
            self.publish_ack,
            self.rows.first().map_or(f64::NAN, |r| r.2) / self.publish_ack
        );
        for (key, unit, nats, log) in &self.rows {
            let _ = writeln!(
                out,
                "  {key:24}  {nats:>12.1}  log {log:>12.1}  {:>7.3}×  {unit}",
                nats / log
            );
        }
        let _ = writeln!(
            out,
            "  subscription lag on another server's replica: p50 {:.2} ms, p99 {:.2} ms",
            self.lag_ms.0, self.lag_ms.1
        );
        out
    }

    fn json(&self) -> serde_json::Value {
        let mut obj = serde_json::Map::new();
        for (key, unit, nats, log) in &self.rows {
            obj.insert(
                key.clone(),
                serde_json::json!({ "nats": nats, "log": log, "ratio": nats / log, "unit": unit }),
            );
        }
        obj.insert(
            "subscription_lag_ms".into(),
            serde_json::json!({ "p50": self.lag_ms.0, "p99": self.lag_ms.1 }),
        );
        obj.insert(
            "publish_ack_per_s".into(),
            serde_json::json!({
                "rate": self.publish_ack,
                "append_1w_1e_ratio": self.rows.first().map(|r| r.2 / self.publish_ack),
            }),
        );
        obj.insert("replicas".into(), self.replicas.into());
        obj.insert("sync".into(), self.sync.into());
        serde_json::Value::Object(obj)
    }
}

/// The append cases, read-all and blobs on a JetStream log, then the subscription lag.
fn nats_figures(
    plan: &Plan,
    url: Option<String>,
    dir: &Path,
    figures: &[Figure],
) -> anyhow::Result<NatsFigures> {
    let nats = nats::Nats::start(url, dir)?;
    let store = std::sync::Arc::new(nats.open()?);
    let log_rate = |key: &str| {
        figures
            .iter()
            .find(|f| f.key == key)
            .map_or(f64::NAN, |f| f.rates[LOG])
    };
    let mut rows = Vec::new();
    let mut written = 0u64;
    for (writers, batch, appends) in [
        (1, 1, plan.single_appends / 5),
        (1, 10, plan.single_appends / 5),
        (MULTI_WRITERS, 1, plan.multi_appends),
        (MULTI_WRITERS, 10, plan.multi_appends),
    ] {
        let tag = format!("{writers}w{batch}e");
        let bar = progress((writers * appends) as u64, format!("nats: append {tag}"));
        let t = append_phase(&*store, &tag, writers, appends, batch, &bar)?;
        bar.finish_and_clear();
        written += (writers * appends * batch) as u64;
        let key = format!("append_{writers}w_{batch}e");
        let rate = (writers * appends) as f64 / t.as_secs_f64();
        rows.push((key.clone(), "appends/s", rate, log_rate(&key)));
    }
    let bar = progress(written, "nats: read all".into());
    let (n, t) = read_phase(&*store, &bar)?;
    bar.finish_and_clear();
    rows.push((
        "read_all".into(),
        "events/s",
        n as f64 / t.as_secs_f64(),
        log_rate("read_all"),
    ));
    let blobs: Vec<Vec<u8>> = (0..plan.blob_count / 4)
        .map(|_| {
            let mut b = vec![0u8; BLOB_BYTES];
            rand::thread_rng().fill_bytes(&mut b);
            b
        })
        .collect();
    let mib = (blobs.len() * BLOB_BYTES) as f64 / (1 << 20) as f64;
    let bar = progress(2 * blobs.len() as u64, "nats: blobs put/get".into());
    let (put, get) = blob_phase(&*store, &blobs, &bar)?;
    bar.finish_and_clear();
    rows.push((
        "blob_put".into(),
        "MiB/s",
        mib / put.as_secs_f64(),
        log_rate("blob_put"),
    ));
    rows.push((
        "blob_get".into(),
        "MiB/s",
        mib / get.as_secs_f64(),
        log_rate("blob_get"),
    ));
    let other_server = std::sync::Arc::new(nats.open()?);
    let lag_ms = nats::subscription_lag(&store, other_server)?;
    let publish_ack = nats.publish_ack_rate(plan.single_appends / 5)?;
    Ok(NatsFigures {
        rows,
        publish_ack,
        lag_ms,
        replicas: nats.replicas,
        sync: nats.sync,
    })
}

/// The stores under test, by name, in the order of [`STORES`].
type Backends<'a> = [(&'a str, &'a dyn Backend); 3];

/// Durable appends (figure group 1): each case of writers × events per append on both
/// stores, two figures per case (appends/s and events/s) added to `figures`; the events
/// written.
fn append_figures(
    plan: &Plan,
    backends: &Backends<'_>,
    figures: &mut Vec<Figure>,
) -> anyhow::Result<u64> {
    let cases = [
        (1, 1, plan.single_appends),
        (1, 10, plan.single_appends),
        (MULTI_WRITERS, 1, plan.multi_appends),
        (MULTI_WRITERS, 10, plan.multi_appends),
    ];
    let written: u64 = cases.iter().map(|(w, b, a)| (w * b * a) as u64).sum();
    for (writers, batch, appends) in cases {
        let secs = time_appends(backends, writers, batch, appends)?;
        let appends_total = (writers * appends) as f64;
        let events_total = appends_total * batch as f64;
        let what = format!("durable appends, {writers} writer(s), {batch} event(s)/append");
        figures.push(Figure {
            key: format!("append_{writers}w_{batch}e"),
            what: what.clone(),
            unit: "appends/s",
            rates: secs.map(|s| appends_total / s),
        });
        figures.push(Figure {
            key: format!("append_{writers}w_{batch}e_events"),
            what,
            unit: "events/s",
            rates: secs.map(|s| events_total / s),
        });
    }
    Ok(written)
}

/// Seconds each store took for `writers` writers' `appends` appends of `batch` events.
fn time_appends(
    backends: &Backends<'_>,
    writers: usize,
    batch: usize,
    appends: usize,
) -> anyhow::Result<[f64; 3]> {
    let tag = format!("{writers}w{batch}e");
    let mut secs = [0f64; 3];
    for (i, (name, backend)) in backends.iter().enumerate() {
        let total = (writers * appends) as u64;
        let bar = progress(total, format!("{name}: append {writers}w × {batch}e"));
        let t = append_phase(*backend, &tag, writers, appends, batch, &bar)
            .with_context(|| format!("{name}: appends {tag}"))?;
        bar.finish_and_clear();
        secs[i] = t.as_secs_f64();
        tracing::info!(store = name, case = %tag, appends = total, secs = secs[i], "appended");
    }
    Ok(secs)
}

/// Read-all (figure group 2) over everything written (`written` events) on both stores.
fn read_figure(backends: &Backends<'_>, written: u64) -> anyhow::Result<Figure> {
    let mut rate = [0f64; 3];
    for (i, (name, backend)) in backends.iter().enumerate() {
        let bar = progress(written, format!("{name}: read all"));
        let (n, t) = read_phase(*backend, &bar).with_context(|| format!("{name}: read all"))?;
        bar.finish_and_clear();
        tracing::info!(store = name, events = n, secs = t.as_secs_f64(), "read all");
        rate[i] = n as f64 / t.as_secs_f64();
    }
    Ok(Figure {
        key: "read_all".into(),
        what: format!("read-all, pages of {READ_PAGE}"),
        unit: "events/s",
        rates: rate,
    })
}

/// Blobs (figure group 3), the same random bytes for both stores: put (with one durable
/// append referencing them) and get, in MiB/s.
fn blob_figures(plan: &Plan, backends: &Backends<'_>) -> anyhow::Result<[Figure; 2]> {
    let blobs: Vec<Vec<u8>> = (0..plan.blob_count)
        .map(|_| {
            let mut b = vec![0u8; BLOB_BYTES];
            rand::thread_rng().fill_bytes(&mut b);
            b
        })
        .collect();
    let mib = (plan.blob_count * BLOB_BYTES) as f64 / (1 << 20) as f64;
    let mut put = [0f64; 3];
    let mut get = [0f64; 3];
    for (i, (name, backend)) in backends.iter().enumerate() {
        let bar = progress(2 * plan.blob_count as u64, format!("{name}: blobs put/get"));
        let (p, g) =
            blob_phase(*backend, &blobs, &bar).with_context(|| format!("{name}: blobs"))?;
        bar.finish_and_clear();
        tracing::info!(
            store = name,
            mib,
            put_secs = p.as_secs_f64(),
            get_secs = g.as_secs_f64(),
            "blobs"
        );
        put[i] = mib / p.as_secs_f64();
        get[i] = mib / g.as_secs_f64();
    }
    Ok([
        Figure {
            key: "blob_put".into(),
            what: format!(
                "blob put, {} KiB × {}, + 1 durable append referencing them",
                BLOB_BYTES >> 10,
                plan.blob_count
            ),
            unit: "MiB/s",
            rates: put,
        },
        Figure {
            key: "blob_get".into(),
            what: format!("blob get, {} KiB, digest checked", BLOB_BYTES >> 10),
            unit: "MiB/s",
            rates: get,
        },
    ])
}

/// Renders the figures as an aligned text table, with the notes a reader needs.
fn table(
    figures: &[Figure],
    crash: Option<&CrashReport>,
    disk: [DiskRates; 2],
    journal: &JournalUse,
) -> String {
    let mut out = String::new();
    let anchor = DiskRates::lower(disk[0], disk[1]).fdatasync;
    let w = figures.iter().map(|f| f.key.len()).max().unwrap_or(0);
    let _ = writeln!(
        out,
        "{:w$}  {:>12}  {:>12}  {:>12}  {:>10}  {:>8}  {:>9}  {:<10}  what",
        "figure", "log", "sled", "sqlite", "log/sqlite", "log/disk", "sled/disk", "unit"
    );
    for f in figures {
        let to_disk = |store| {
            f.disk_ratio(store, anchor)
                .map_or_else(|| "".to_string(), |r| format!("{r:.2}×"))
        };
        let _ = writeln!(
            out,
            "{:w$}  {:>12.1}  {:>12.1}  {:>12.1}  {:>9.2}×  {:>8}  {:>9}  {:<10}  {}",
            f.key,
            f.rates[LOG],
            f.rates[SLED],
            f.rates[SQLITE],
            f.ratio(),
            to_disk(LOG),
            to_disk(SLED),
            f.unit,
            f.what
        );
    }
    let _ = writeln!(
        out,
        "sled's journal: {} MiB, {} checkpoints (flushes of sled) over {} events and the blobs",
        journal.bytes >> 20,
        journal.checkpoints,
        journal.events
    );
    if let Some(c) = crash {
        let _ = writeln!(
            out,
            "crash (log store, kill -9): {} cycles, {} events acknowledged, {} lost",
            c.cycles, c.acked, c.lost
        );
    }
    let _ = writeln!(
        out,
        "disk, durable 4 KiB writes/s before the run and after (log/disk is to the lower \
         fdatasync rate): overwrite + fdatasync {:.0} / {:.0}; append + fdatasync (the file \
         grows: its size is committed too) {:.0} / {:.0}; one sled flush (two appends each \
         waited by sync_file_range, then fdatasync: sled's floor) {:.0} / {:.0}",
        disk[0].fdatasync,
        disk[1].fdatasync,
        disk[0].growing,
        disk[1].growing,
        disk[0].sled_flush,
        disk[1].sled_flush
    );
    let _ = writeln!(
        out,
        "notes: every append is acknowledged only after its store's sync (log: after the \
         group commit's fdatasync of the last segment, once per group; sled: after the \
         group commit's fdatasync of the store's journal, once per group, or the checkpoint \
         that flushed sled when the journal was full; SQLite: WAL, synchronous=FULL, i.e. \
         fsync per commit, BEGIN IMMEDIATE, one connection per writer, busy timeout).\n\
         Blob puts are durable only with the next durable event (the BlobStore contract), so \
         blob_put times the puts plus one final durable append referencing them; SQLite puts \
         commit with synchronous=NORMAL, which the following FULL commit of that append makes \
         durable (the WAL is one file, synced up to its end), i.e. the same guarantee."
    );
    out
}

fn json(
    figures: &[Figure],
    crash: Option<&CrashReport>,
    disk: [DiskRates; 2],
    journal: &JournalUse,
) -> serde_json::Value {
    let finite = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    let anchor = DiskRates::lower(disk[0], disk[1]);
    let mut obj = serde_json::Map::new();
    for f in figures {
        let mut figure = serde_json::json!({
            "log": finite(f.rates[LOG]),
            "sled": finite(f.rates[SLED]),
            "sqlite": finite(f.rates[SQLITE]),
            "ratio": finite(f.ratio()),
            "unit": f.unit,
        });
        if let Some(r) = f.disk_ratio(LOG, anchor.fdatasync) {
            figure["disk_ratio"] = finite(r);
        }
        if let Some(r) = f.disk_ratio(SLED, anchor.fdatasync) {
            figure["sled_disk_ratio"] = finite(r);
        }
        obj.insert(f.key.clone(), figure);
    }
    obj.insert(
        "sled_journal".into(),
        serde_json::json!({
            "bytes": journal.bytes,
            "checkpoints": journal.checkpoints,
            "events": journal.events,
        }),
    );
    if let Some(c) = crash {
        obj.insert(
            "crash".into(),
            serde_json::json!({ "cycles": c.cycles, "acked": c.acked, "lost": c.lost }),
        );
    }
    obj.insert(
        "disk_fdatasync_per_s".into(),
        serde_json::json!({
            "before": finite(disk[0].fdatasync),
            "after": finite(disk[1].fdatasync),
            "lower": finite(anchor.fdatasync),
        }),
    );
    let rates = [
        (
            "disk_append_fdatasync_per_s",
            disk.map(|d| d.growing),
            anchor.growing,
        ),
        (
            "disk_sled_flush_per_s",
            disk.map(|d| d.sled_flush),
            anchor.sled_flush,
        ),
    ];
    for (key, [before, after], lower) in rates {
        obj.insert(
            key.into(),
            serde_json::json!({
                "before": finite(before),
                "after": finite(after),
                "lower": finite(lower),
            }),
        );
    }
    serde_json::Value::Object(obj)
}

/// Makes sure a store directory is fresh (a crash run reuses one across its cycles).
fn fresh_dir(path: &Path) -> anyhow::Result<()> {
    if path.exists() {
        std::fs::remove_dir_all(path)
            .with_context(|| format!("cannot clear {}", path.display()))?;
    }
    std::fs::create_dir_all(path).with_context(|| format!("cannot create {}", path.display()))
}
