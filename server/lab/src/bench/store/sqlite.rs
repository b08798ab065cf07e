//! The comparison store: the event log on SQLite as a user would otherwise build it. WAL mode,
//! `synchronous=FULL` (every commit fsyncs the WAL), one `BEGIN IMMEDIATE` transaction per
//! append that checks the expected stream version and inserts, one connection per writer
//! thread with a busy timeout, blobs in a table keyed by digest.
//!
//! It keeps the semantics the workload relies on from `EventStore`: gap-free global positions
//! from 0, contiguous stream versions, unique event ids with idempotent retries, blob
//! references checked at append, timestamps that never decrease, digests checked on read.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;
use rusqlite::{params, Connection, OptionalExtension as _, TransactionBehavior};
use seeswitch_digest::Digest;
use seeswitch_store::{AppendResult, ExpectedVersion, NewEvent, RecordedEvent};

use super::{Backend, Conn};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS events (
    position       INTEGER PRIMARY KEY,
    stream         TEXT    NOT NULL,
    version        INTEGER NOT NULL,
    id             TEXT    NOT NULL UNIQUE,
    type           TEXT    NOT NULL,
    schema_version INTEGER NOT NULL,
    recorded_at_us INTEGER NOT NULL,
    actor          TEXT    NOT NULL,
    correlation_id TEXT    NOT NULL,
    payload        BLOB    NOT NULL,
    blob_refs      BLOB    NOT NULL, -- the 32-byte digests, concatenated
    UNIQUE (stream, version)
);
CREATE TABLE IF NOT EXISTS blobs (
    digest BLOB PRIMARY KEY,
    bytes  BLOB NOT NULL
);
";

/// How long a writer waits for the write lock. SQLite's busy handler is not fair: under load
/// one writer can wait behind the others for tens of seconds, so wait long rather than fail
/// the run; the waiting is part of the figure.
const BUSY_TIMEOUT: Duration = Duration::from_secs(600);

/// A SQLite event store file; each [`Backend::connect`] opens a fresh connection to it.
pub struct SqliteStore {
    path: PathBuf,
}

impl SqliteStore {
    /// Creates the database at `path` in WAL mode with its schema.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let store = SqliteStore {
            path: path.to_path_buf(),
        };
        let conn = store.open()?;
        // WAL is a property of the file, so setting it once holds for every connection.
        let mode: String = conn.query_row("PRAGMA journal_mode=WAL", [], |r| r.get(0))?;
        anyhow::ensure!(
            mode.eq_ignore_ascii_case("wal"),
            "SQLite refused WAL mode: {mode}"
        );
        conn.execute_batch(SCHEMA)
            .context("cannot create the SQLite schema")?;
        Ok(store)
    }

    fn open(&self) -> anyhow::Result<Connection> {
        let conn = Connection::open(&self.path)
            .with_context(|| format!("cannot open {}", self.path.display()))?;
        conn.busy_timeout(BUSY_TIMEOUT)?;
        // Per connection, so set on every one.
        conn.pragma_update(None, "synchronous", "FULL")?;
        Ok(conn)
    }
}

impl Backend for SqliteStore {
    fn connect(&self) -> anyhow::Result<Box<dyn Conn + '_>> {
        Ok(Box::new(SqliteConn {
            conn: self.open()?,
            full: true,
        }))
    }
}

struct SqliteConn {
    conn: Connection,
    /// Whether the connection is at `synchronous=FULL` (blob puts lower it, see `put_blob`).
    full: bool,
}

impl SqliteConn {
    fn set_full(&mut self, full: bool) -> anyhow::Result<()> {
        if self.full != full {
            let mode = if full { "FULL" } else { "NORMAL" };
            self.conn.pragma_update(None, "synchronous", mode)?;
            self.full = full;
        }
        Ok(())
    }
}

fn now_us() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0)
}

fn refs_bytes(refs: &[Digest]) -> Vec<u8> {
    refs.iter().flat_map(|d| d.0).collect()
}

impl Conn for SqliteConn {
    fn append(
        &mut self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> anyhow::Result<AppendResult> {
        anyhow::ensure!(!events.is_empty(), "an append needs at least one event");
        self.set_full(true)?;
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let actual: Option<i64> = tx
            .prepare_cached("SELECT MAX(version) FROM events WHERE stream = ?1")?
            .query_row([stream], |r| r.get(0))?;
        let actual = actual.map(|v| v as u64);
        if let Some(done) = earlier_append(&tx, stream, &events)? {
            return Ok(done);
        }
        let ok = match expected {
            ExpectedVersion::Any => true,
            ExpectedVersion::NoStream => actual.is_none(),
            ExpectedVersion::Exact(v) => actual == Some(v),
        };
        anyhow::ensure!(
            ok,
            "stream '{stream}' is at version {actual:?}, the append expected {expected:?}"
        );
        check_blob_refs(&tx, &events)?;
        let at = Placement::after_last(&tx, actual)?;
        insert(&tx, stream, &at, &events)?;
        tx.commit()?;
        let count = events.len() as u64;
        Ok(AppendResult {
            first_position: at.next as u64,
            last_version: at.first_version + count - 1,
            count,
        })
    }

    fn read_all(&mut self, from: u64, max: usize) -> anyhow::Result<Vec<RecordedEvent>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT position, stream, version, id, type, schema_version, recorded_at_us,
                    actor, correlation_id, payload, blob_refs
             FROM events WHERE position >= ?1 ORDER BY position LIMIT ?2",
        )?;
        let rows = stmt.query_map(params![from as i64, max as i64], |r| {
            let refs: Vec<u8> = r.get(10)?;
            Ok(RecordedEvent {
                position: r.get::<_, i64>(0)? as u64,
                stream: r.get(1)?,
                version: r.get::<_, i64>(2)? as u64,
                recorded_at_us: r.get(6)?,
                event: NewEvent {
                    id: r.get(3)?,
                    event_type: r.get(4)?,
                    schema_version: r.get(5)?,
                    actor: r.get(7)?,
                    correlation_id: r.get(8)?,
                    payload: r.get(9)?,
                    blob_refs: refs
                        .chunks_exact(32)
                        .map(|c| Digest(c.try_into().expect("chunks of 32")))
                        .collect(),
                },
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Commits at `synchronous=NORMAL`: like sled's `put_blob`, not durable by itself but by
    /// the next durable append, whose FULL commit syncs the WAL up to its end.
    fn put_blob(&mut self, bytes: &[u8]) -> anyhow::Result<Digest> {
        let d = Digest::of(bytes);
        self.set_full(false)?;
        self.conn
            .prepare_cached("INSERT OR IGNORE INTO blobs (digest, bytes) VALUES (?1, ?2)")?
            .execute(params![&d.0[..], bytes])?;
        Ok(d)
    }

    fn get_blob(&mut self, digest: &Digest) -> anyhow::Result<Option<Vec<u8>>> {
        let bytes: Option<Vec<u8>> = self
            .conn
            .prepare_cached("SELECT bytes FROM blobs WHERE digest = ?1")?
            .query_row([&digest.0[..]], |r| r.get(0))
            .optional()?;
        if let Some(b) = &bytes {
            anyhow::ensure!(
                Digest::of(b) == *digest,
                "blob {digest} does not match its digest"
            );
        }
        Ok(bytes)
    }
}

/// Idempotent retry: the first id already stored means the whole append must be, in order
/// and on `stream`; then the append's result as it was. Otherwise none of the ids may be
/// stored.
fn earlier_append(
    conn: &Connection,
    stream: &str,
    events: &[NewEvent],
) -> anyhow::Result<Option<AppendResult>> {
    let mut lookup =
        conn.prepare_cached("SELECT position, stream, version FROM events WHERE id = ?1")?;
    let first: Option<(i64, String, i64)> = lookup
        .query_row([&events[0].id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .optional()?;
    if let Some((first_pos, first_stream, first_version)) = first {
        for (i, e) in events.iter().enumerate() {
            let at: Option<(i64, String)> = lookup
                .query_row([&e.id], |r| Ok((r.get(0)?, r.get(1)?)))
                .optional()?;
            anyhow::ensure!(
                at == Some((first_pos + i as i64, first_stream.clone())) && first_stream == stream,
                "event id '{}' was already appended elsewhere",
                e.id
            );
        }
        let count = events.len() as u64;
        return Ok(Some(AppendResult {
            first_position: first_pos as u64,
            last_version: first_version as u64 + count - 1,
            count,
        }));
    }
    for e in &events[1..] {
        let at: Option<i64> = lookup.query_row([&e.id], |r| r.get(0)).optional()?;
        anyhow::ensure!(at.is_none(), "event id '{}' was already appended", e.id);
    }
    Ok(None)
}

/// Fails unless every blob the events reference is stored.
fn check_blob_refs(conn: &Connection, events: &[NewEvent]) -> anyhow::Result<()> {
    let mut has = conn.prepare_cached("SELECT 1 FROM blobs WHERE digest = ?1")?;
    for e in events {
        for d in &e.blob_refs {
            anyhow::ensure!(
                has.exists([&d.0[..]])?,
                "event '{}' references blob {d} that is not stored",
                e.id
            );
        }
    }
    Ok(())
}

/// Where an append's events go: the next global position, the stream's next version and
/// the timestamp they all get.
struct Placement {
    next: i64,
    first_version: u64,
    stamp: i64,
}

impl Placement {
    /// After the log's last event (its timestamp the floor of this one) and the stream's
    /// version `actual`.
    fn after_last(conn: &Connection, actual: Option<u64>) -> anyhow::Result<Self> {
        let last: Option<(i64, i64)> = conn
            .prepare_cached(
                "SELECT position, recorded_at_us FROM events ORDER BY position DESC LIMIT 1",
            )?
            .query_row([], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let (next, floor) = last.map_or((0, 0), |(p, t)| (p + 1, t));
        Ok(Placement {
            next,
            first_version: actual.map_or(0, |v| v + 1),
            stamp: now_us().max(floor),
        })
    }
}

/// Inserts the events of `stream` at `at`.
fn insert(
    conn: &Connection,
    stream: &str,
    at: &Placement,
    events: &[NewEvent],
) -> anyhow::Result<()> {
    let mut insert = conn.prepare_cached(
        "INSERT INTO events (position, stream, version, id, type, schema_version,
             recorded_at_us, actor, correlation_id, payload, blob_refs)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
    )?;
    for (i, e) in events.iter().enumerate() {
        insert.execute(params![
            at.next + i as i64,
            stream,
            (at.first_version + i as u64) as i64,
            e.id,
            e.event_type,
            e.schema_version,
            at.stamp,
            e.actor,
            e.correlation_id,
            e.payload,
            refs_bytes(&e.blob_refs),
        ])?;
    }
    Ok(())
}
