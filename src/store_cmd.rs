//! `seeswitch store …`: check, back up, restore and migrate a store (sled or JetStream), and
//! the crash test's appending child.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use rand::{Rng, SeedableRng};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Modality, PartId, Recording, RecordingId, TaskEvent};
use seeswitch_migrations::Schema;
use seeswitch_server::codec::{self, Envelope};
use seeswitch_server::principals;
use seeswitch_server::projection::{every_core, Projection};
use seeswitch_store::backup;

use crate::store_location::{OpenStore, StoreLocation};
use seeswitch_store::{
    verify, EventStore, ExpectedVersion, RecordedEvent, SledStore, Store, StoreOptions,
};
use seeswitch_store_log::{LogOptions, LogStore};

/// Store subcommands.
#[derive(clap::Subcommand)]
pub enum StoreCommand {
    /// Check a store: every event decodes, positions and versions are contiguous, every
    /// referenced blob exists. Exits non-zero on any fault.
    Verify {
        /// The store: a directory (its server stopped) or `nats://HOST:PORT[#STREAM]`.
        #[arg(long)]
        store: String,
    },
    /// Back up a store: offline with --store (server stopped) --to DIR, or live with --server
    /// (the running server backs itself up under its --backup-dir as --name, while writers
    /// go on appending).
    Backup {
        /// A stopped server's store directory, or a JetStream log (`nats://…`).
        #[arg(long, requires = "to", conflicts_with = "server")]
        store: Option<String>,
        /// Directory to write the offline backup to (must not exist or be empty).
        #[arg(long)]
        to: Option<PathBuf>,
        /// A running server, e.g. https://lab-server:50051.
        #[arg(long, requires = "name")]
        server: Option<String>,
        /// The backup's name under the server's backup directory.
        #[arg(long)]
        name: Option<String>,
        /// An admin's bearer token (not needed with --client-cert).
        #[arg(long, env = "SEESWITCH_TOKEN", hide_env_values = true)]
        token: Option<String>,
        /// CA certificate of the server's TLS certificate (PEM).
        #[arg(long)]
        ca: Option<PathBuf>,
        /// A client certificate naming an admin (`seeswitch cert client`), for a server that
        /// requires mutual TLS; it authenticates the admin, so --token may be left out.
        #[arg(long, requires_all = ["client_key", "ca"])]
        client_cert: Option<PathBuf>,
        /// The client certificate's private key.
        #[arg(long, requires = "client_cert")]
        client_key: Option<PathBuf>,
    },
    /// Restore a backup into a new store directory, then verify it.
    Restore {
        /// The backup directory.
        #[arg(long)]
        from: PathBuf,
        /// The new store's directory (must not exist or be empty): `log:DIR` (the default
        /// for a bare directory) or `sled:DIR`.
        #[arg(long)]
        to: String,
    },
    /// Copy a log with every position, event id, time and blob into a new store of any
    /// backend (`--to` must hold no events), then verify the copy: e.g. `--from sled:DIR
    /// --to log:NEWDIR`, or `--to nats://HOST:4222#STREAM`. Stop the servers of both first.
    Migrate {
        /// The store to copy: a directory or `nats://…[#STREAM]`.
        #[arg(long)]
        from: String,
        /// The new store: a directory (missing or empty) or `nats://…[#STREAM]` (a stream
        /// with no events).
        #[arg(long)]
        to: String,
    },
    /// Append in a loop to one task stream, printing `ACK <position> <event id> <blob
    /// digest>` for each durable append: the child process the crash test kills.
    #[command(hide = true)]
    AppendLoop {
        /// The store: a directory (`log:DIR`, `sled:DIR`).
        #[arg(long)]
        store: String,
        /// Stop after this many appends.
        #[arg(long, default_value_t = u64::MAX)]
        count: u64,
    },
}

/// Runs a store subcommand.
pub fn run(c: StoreCommand) -> anyhow::Result<()> {
    match c {
        StoreCommand::Verify { store } => run_verify(&location(&store)),
        StoreCommand::Migrate { from, to } => migrate(&location(&from), &location(&to)),
        StoreCommand::AppendLoop { store, count } => append_loop(&store, count),
        StoreCommand::Backup {
            store: Some(store),
            to: Some(to),
            ..
        } => offline_backup(&store, &to),
        StoreCommand::Backup {
            server: Some(server),
            name: Some(name),
            token,
            ca,
            client_cert,
            client_key,
            ..
        } => live_backup(server, name, token, ca, client_cert.zip(client_key)),
        StoreCommand::Backup { .. } => {
            anyhow::bail!("give --store DIR --to DIR (offline) or --server ADDR --name NAME (live)")
        }
        StoreCommand::Restore { from, to } => restore(&from, &to),
    }
}

/// A store location as the commands take it (`SEESWITCH_NATS_STREAM` names the stream of a
/// `nats://` one without `#STREAM`).
fn location(text: &str) -> StoreLocation {
    StoreLocation::parse(text, std::env::var("SEESWITCH_NATS_STREAM").ok())
}

fn offline_backup(store: &str, to: &Path) -> anyhow::Result<()> {
    let s = OpenStore::open_existing(&location(store))?;
    let (events, blobs) = (s.events(), s.blobs());
    let bar = indicatif::ProgressBar::new(events.head()).with_message("events backed up");
    let m = backup::backup(&*events, &*blobs, to, &mut |done, _| bar.set_position(done))?;
    bar.finish_and_clear();
    println!(
        "backed up {} events and {} blobs to {}",
        m.position,
        m.blobs,
        to.display()
    );
    Ok(())
}

fn live_backup(
    server: String,
    name: String,
    token: Option<String>,
    ca: Option<PathBuf>,
    identity: Option<(PathBuf, PathBuf)>,
) -> anyhow::Result<()> {
    let read = |p: &Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let tls = match &ca {
        Some(ca) => Some(seeswitch_client::ClientTls {
            ca_pem: read(ca)?,
            domain: None,
            identity: match &identity {
                Some((cert, key)) => Some((read(cert)?, read(key)?)),
                None => None,
            },
        }),
        None => None,
    };
    let endpoint = match (token, tls) {
        (Some(token), None) => seeswitch_client::Endpoint::new(server, token),
        (Some(token), Some(tls)) => seeswitch_client::Endpoint::new(server, token).with_tls(tls),
        (None, Some(tls)) if identity.is_some() => seeswitch_client::Endpoint::certificate(server, tls),
        (None, _) => anyhow::bail!(
            "give an admin's token (--token or SEESWITCH_TOKEN) or client certificate (--client-cert, --client-key)"
        ),
    };
    let rt = tokio::runtime::Runtime::new()?;
    let r = rt.block_on(async {
        let channel = seeswitch_client::connect(&endpoint).await?;
        let mut admin = seeswitch_proto::v1::admin_client::AdminClient::new(channel);
        let r = admin
            .backup(seeswitch_proto::v1::BackupRequest { name })
            .await
            .map_err(seeswitch_client::ClientError::from)?;
        anyhow::Ok(r.into_inner())
    })?;
    println!(
        "the server backed up {} events and {} blobs to {} (on its machine)",
        r.position, r.blobs, r.path
    );
    Ok(())
}

fn restore(from: &Path, to: &str) -> anyhow::Result<()> {
    let to = location(to);
    let m = match &to {
        StoreLocation::Sled(dir) => backup::restore(from, dir, StoreOptions::default())?,
        StoreLocation::Log(dir) => {
            let b = backup::read_backup(from)?;
            backup::check_empty(dir)?;
            let (blobs, events) = (b.blobs.into_iter().map(Ok), b.events.into_iter().map(Ok));
            LogStore::restore_log(dir, LogOptions::default(), blobs, events)?;
            b.manifest
        }
        StoreLocation::Nats { .. } => anyhow::bail!(
            "restore into a directory; to put a backup on a JetStream log, restore it into a \
             directory, then `store migrate --from DIR --to {to}`"
        ),
    };
    println!(
        "restored {} events and {} blobs into {to}",
        m.position, m.blobs
    );
    run_verify(&to)
}

/// Events read from the source per page while migrating.
const MIGRATE_PAGE: usize = 1024;

fn migrate(from: &StoreLocation, to: &StoreLocation) -> anyhow::Result<()> {
    anyhow::ensure!(from != to, "--from and --to are the same store ({from})");
    let source = OpenStore::open_existing(from)?;
    let (events, blobs) = (source.events(), source.blobs());
    let head = events.head();
    // The blobs first (a copied event may reference only blobs already there): those the
    // log references, found in a first pass over it.
    let mut digests = std::collections::BTreeSet::new();
    for event in source_events(&*events, head) {
        digests.extend(event?.event.blob_refs);
    }
    let blob_bytes = digests.into_iter().map(|d| {
        blobs
            .get_blob(&d)?
            .ok_or_else(|| seeswitch_store::StoreError::Corrupt {
                location: format!("blob {d}"),
                reason: "referenced by the log but not stored".into(),
            })
    });
    if let Some(dir) = to.dir() {
        if dir.exists() {
            anyhow::ensure!(
                std::fs::read_dir(dir)?.next().is_none(),
                "{} is not empty: migrate into a new directory",
                dir.display()
            );
        }
    }
    let copied = match to {
        StoreLocation::Log(dir) => LogStore::restore_log(
            dir,
            LogOptions::default(),
            blob_bytes,
            source_events(&*events, head),
        )?,
        StoreLocation::Sled(dir) => SledStore::restore_log(
            dir,
            StoreOptions::default(),
            blob_bytes,
            source_events(&*events, head),
        )?,
        StoreLocation::Nats { .. } => {
            let OpenStore::Nats(dest) = OpenStore::open(to)? else {
                unreachable!("a nats:// location opens as JetStream")
            };
            let bar = indicatif::ProgressBar::new(head).with_message("events copied");
            let copied =
                dest.import_log(blob_bytes, source_events(&*events, head), &mut |done| {
                    bar.set_position(done)
                })?;
            bar.finish_and_clear();
            copied
        }
    };
    println!("copied {copied} events from {from} to {to}");
    run_verify(to)
}

/// The events `0..head` of `store`, a page at a time.
fn source_events(
    store: &dyn EventStore,
    head: u64,
) -> impl Iterator<Item = Result<RecordedEvent, seeswitch_store::StoreError>> + '_ {
    let mut next = 0u64;
    let mut page = std::collections::VecDeque::new();
    std::iter::from_fn(move || {
        if page.is_empty() && next < head {
            let max = MIGRATE_PAGE.min((head - next) as usize);
            match seeswitch_store::read_all_within(store, next, max, 4 << 20) {
                Ok(events) if events.is_empty() => return None,
                Ok(events) => {
                    next += events.len() as u64;
                    page.extend(events);
                }
                Err(e) => {
                    next = head;
                    return Some(Err(e));
                }
            }
        }
        page.pop_front().map(Ok)
    })
}

/// Opens the existing store in `dir` (either embedded backend), saying what to do when it is
/// missing or in use.
pub fn open_existing(dir: &Path) -> anyhow::Result<Arc<dyn Store>> {
    Ok(OpenStore::open_existing(&StoreLocation::directory(dir))?.into_store())
}

/// Decodes an event through the upcasters and the codec of its stream (principal events in
/// `$principals`, session records and task events elsewhere): the check `verify` applies to each.
pub fn decode_check(schema: &Schema, e: &RecordedEvent) -> Result<(), String> {
    if e.stream == principals::PRINCIPALS_STREAM {
        return principals::decode_stored(
            schema,
            &e.event.event_type,
            e.event.schema_version,
            &e.event.payload,
        )
        .map(|_| ());
    }
    codec::session::check_stored(
        schema,
        &e.event.event_type,
        e.event.schema_version,
        &e.event.payload,
    )
    .map_err(|err| err.to_string())
}

fn run_verify(at: &StoreLocation) -> anyhow::Result<()> {
    let opened = OpenStore::open_existing(at)?;
    let (store, blobs) = (opened.events(), opened.blobs());
    let schema = Schema::seeswitch();
    let report = verify(&*store, &*blobs, &|e| decode_check(&schema, e));
    // Decoding each event alone does not show that the domain accepts them in order: fold
    // every task too, on every core (no snapshots are kept), with a log line every few
    // seconds on a large store.
    let (done, last_line) = (AtomicU64::new(0), Mutex::new(Instant::now()));
    let progress = |events: u64| {
        let done = done.fetch_add(events, Ordering::Relaxed) + events;
        let mut last = last_line.lock().unwrap_or_else(|p| p.into_inner());
        if last.elapsed() >= Duration::from_secs(5) {
            *last = Instant::now();
            tracing::info!(done, of = report.events, "folding every task graph");
        }
    };
    let folded = Projection::new(store.clone(), 0).rebuild_all(every_core(), &progress);
    println!("store {at}");
    println!("  events  {}", report.events);
    println!("  streams {}", report.streams);
    println!(
        "  blobs   {} (each checked against its digest)",
        report.blobs
    );
    for (t, n) in &report.by_type {
        println!("    {t:<24} {n}");
    }
    let mut faults = report.faults.len();
    match &folded {
        Ok((tasks, events)) => {
            println!("  tasks   {tasks} (each rebuilt by replay, {events} events)")
        }
        Err(_) => faults += 1,
    }
    if faults == 0 {
        println!("OK: no faults");
        return Ok(());
    }
    for f in &report.faults {
        println!("FAULT {f}");
    }
    if let Err(e) = &folded {
        println!("FAULT a task graph does not rebuild: {e}");
    }
    anyhow::bail!("{faults} fault(s) in {at}")
}

/// The task stream of `append-loop`, continued run after run: it grows past many multiples
/// of the store's pack size, so packs are written, and cut, by SIGKILL too.
const CRASH_STREAM: &str = "task-crash-probe";

/// A one-sample recording whose trajectory is the blob `trajectory`.
fn probe_recording(id: &str, trajectory: Digest) -> anyhow::Result<Recording> {
    Ok(Recording {
        id: RecordingId::new(id)?,
        trajectory,
        len: 1,
        modality: Modality::Scripted,
    })
}

fn append_loop(store: &str, count: u64) -> anyhow::Result<()> {
    let opened = OpenStore::open(&location(store))?;
    let (store, blobs) = (opened.events(), opened.blobs());
    let mut rng = rand::rngs::StdRng::from_entropy();
    let run: u64 = rng.gen();
    let schema = Schema::seeswitch();
    let correlation = format!("{run:016x}");
    let part = PartId::new("s0")?;
    if store.stream_version(CRASH_STREAM)?.is_none() {
        // The task and its root part, once: every later event is a rollout on that part.
        let digest = blobs.put_blob(b"crash probe demonstration")?;
        let events = [
            TaskEvent::TaskCreated {
                name: "crash probe".into(),
                context_window: 10,
            },
            TaskEvent::DemonstrationRecorded {
                recording: probe_recording("demonstration", digest)?,
                part: part.clone(),
            },
        ];
        let mut new = Vec::new();
        for (k, e) in events.iter().enumerate() {
            let id = format!("create-{run:016x}-{k}");
            let meta = Envelope {
                id: &id,
                actor: "crash-test",
                correlation_id: &correlation,
                blob_refs: vec![digest],
            };
            new.push(codec::to_new_event(&schema, e, meta)?);
        }
        store.append(CRASH_STREAM, ExpectedVersion::NoStream, new)?;
    }
    let mut out = std::io::stdout().lock();
    for i in 0..count {
        // A frame-sized blob, then an event that references it: the pair a robot writes.
        // Every 16th is a classifier-sized blob instead, which the store keeps as a file.
        let len = if i % 16 == 15 {
            let large = StoreOptions::default().large_blob_bytes;
            rng.gen_range(large + 1..2 * large)
        } else {
            rng.gen_range(1024..32 * 1024)
        };
        let mut frame = vec![0u8; len];
        rng.fill(&mut frame[..]);
        let digest = blobs.put_blob(&frame)?;
        // Every third append is of three rollouts (`ID.0`..`ID.2`), all or none of which a
        // crash may keep.
        let ids: Vec<String> = match i % 3 {
            2 => (0..3)
                .map(|k| format!("probe-{run:016x}-{i}.{k}"))
                .collect(),
            _ => vec![format!("probe-{run:016x}-{i}")],
        };
        let mut events = Vec::with_capacity(ids.len());
        for id in &ids {
            let rollout = TaskEvent::RolloutRecorded {
                recording: probe_recording(id, digest)?,
                part: part.clone(),
            };
            let meta = Envelope {
                id,
                actor: "crash-test",
                correlation_id: &correlation,
                blob_refs: vec![digest],
            };
            events.push(codec::to_new_event(&schema, &rollout, meta)?);
        }
        let r = store.append(CRASH_STREAM, ExpectedVersion::Any, events)?;
        // Printed only after append returned, i.e. once durable: these lines are the ack.
        for (position, id) in (r.first_position..).zip(&ids) {
            writeln!(out, "ACK {position} {id} {digest}")?;
        }
        out.flush()?;
    }
    Ok(())
}
