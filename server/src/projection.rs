//! Task graphs as projections of the log: rebuilt by replaying a task's stream, as of its
//! latest version, an earlier version, or a moment in time (time travel).
//!
//! Snapshots are in-memory copies of a graph every `snapshot_every` events; they are derived
//! data (a restart rebuilds them on first use), so nothing here is ever written to the store.
//!
//! Invariant: a graph at version `v` is exactly the fold of the stream's first `v` events,
//! whichever snapshot it was started from (proptested in `graph`, checked again here).

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use seeswitch_migrations::Schema;

use crate::codec::{self, CodecError};
use seeswitch_domain::graph::{
    diff_events, EventMeta, GraphDiff, GraphError, TaskEvent, TaskGraph, TaskId,
};
use seeswitch_store::{try_visit_stream, Direction, EventStore, EventView, StoreError};

/// Which state of a task to rebuild.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AsOf {
    /// Everything appended so far.
    Latest,
    /// After the first `n` events of the task's stream (`TaskGraph::version == n`).
    Version(u64),
    /// After every event recorded at or before this time (µs since the Unix epoch).
    Time(i64),
}

/// Why a graph could not be rebuilt.
#[derive(Debug, thiserror::Error)]
pub enum ProjectionError {
    /// No such task stream.
    #[error("task '{0}' does not exist: list tasks to find its id")]
    UnknownTask(String),
    /// A version the task has not reached.
    #[error("task '{task}' has {latest} events; version {asked} does not exist yet")]
    VersionAhead {
        /// The task.
        task: String,
        /// The version asked for.
        asked: u64,
        /// The newest version.
        latest: u64,
    },
    /// A time before the task was created.
    #[error("task '{task}' did not exist yet at {at_us} µs since the epoch")]
    BeforeCreation {
        /// The task.
        task: String,
        /// The time asked for.
        at_us: i64,
    },
    /// A task id that is not a valid id.
    #[error("invalid task id: {0}")]
    InvalidTask(String),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stored event does not decode.
    #[error("event at position {position} does not decode: {source}")]
    Codec {
        /// Its global position.
        position: u64,
        /// Why.
        source: CodecError,
    },
    /// A stored event the domain refuses: the log contradicts itself.
    #[error("event at position {position} cannot be applied: {source}")]
    Graph {
        /// Its global position.
        position: u64,
        /// Why.
        source: GraphError,
    },
}

/// The threads [`Projection::rebuild_all`] needs to use every core (1 where unknown).
pub fn every_core() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Rebuilds task graphs from a store, keeping snapshots every `snapshot_every` events.
pub struct Projection {
    store: Arc<dyn EventStore>,
    schema: Schema,
    snapshot_every: u64,
    /// Per task: version → graph at that version.
    snapshots: Mutex<HashMap<String, BTreeMap<u64, Arc<TaskGraph>>>>,
}

impl Projection {
    /// A projection over `store`; `snapshot_every == 0` disables snapshots (replay from the
    /// start every time — what the benchmark compares against).
    pub fn new(store: Arc<dyn EventStore>, snapshot_every: u64) -> Self {
        Projection {
            store,
            schema: Schema::seeswitch(),
            snapshot_every,
            snapshots: Mutex::default(),
        }
    }

    /// The number of events in the task's stream (its latest graph version).
    pub fn latest_version(&self, task: &str) -> Result<u64, ProjectionError> {
        self.store
            .stream_version(task)?
            .map(|v| v + 1)
            .ok_or_else(|| ProjectionError::UnknownTask(task.to_string()))
    }

    /// The graph of `task` as of `as_of`.
    pub fn graph(&self, task: &str, as_of: AsOf) -> Result<Arc<TaskGraph>, ProjectionError> {
        let latest = self.latest_version(task)?;
        let target = match as_of {
            AsOf::Latest => latest,
            AsOf::Version(v) if v > latest => {
                return Err(ProjectionError::VersionAhead {
                    task: task.to_string(),
                    asked: v,
                    latest,
                })
            }
            AsOf::Version(v) => v,
            AsOf::Time(at_us) => match self.version_at(task, latest, at_us)? {
                0 => {
                    return Err(ProjectionError::BeforeCreation {
                        task: task.to_string(),
                        at_us,
                    })
                }
                v => v,
            },
        };
        self.rebuild(task, target)
    }

    /// Rebuilds the latest graph of every task stream in the store by replay, on `threads`
    /// threads at once (at least one), and returns (tasks, events) replayed. A projection
    /// with snapshots keeps them, so the graphs are warm for the requests that follow.
    ///
    /// Why threads: each task is its own stream and its own fold, so tasks replay
    /// independently; the largest are handed out first, so one long stream is not left to a
    /// single thread at the end. `progress` is called with each finished task's event count.
    pub fn rebuild_all(
        &self,
        threads: usize,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<(usize, u64), ProjectionError> {
        let mut tasks: Vec<(String, u64)> = self
            .store
            .streams()?
            .into_iter()
            .filter(|(s, _)| !crate::principals::is_system_stream(s))
            .map(|(s, last)| (s, last + 1))
            .collect();
        tasks.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let next = AtomicUsize::new(0);
        let failed = Mutex::new(None);
        let worker = || loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some((task, version)) = tasks.get(i) else {
                return;
            };
            match self.rebuild(task, *version) {
                Ok(_) => progress(*version),
                Err(e) => {
                    failed
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .get_or_insert(e);
                    // Stop the others at their next task: the first error is the answer.
                    next.store(tasks.len(), Ordering::Relaxed);
                    return;
                }
            }
        };
        std::thread::scope(|s| {
            for _ in 1..threads.max(1) {
                s.spawn(worker);
            }
            worker();
        });
        match failed.into_inner().unwrap_or_else(|p| p.into_inner()) {
            Some(e) => Err(e),
            None => Ok((tasks.len(), tasks.iter().map(|(_, v)| v).sum())),
        }
    }

    /// The changes between versions `from` and `to` of `task`, each attributed to the event
    /// (actor, modality, time) that made it.
    pub fn diff(&self, task: &str, from: u64, to: u64) -> Result<GraphDiff, ProjectionError> {
        let base = self.graph(task, AsOf::Version(from))?;
        let latest = self.latest_version(task)?;
        if to > latest {
            return Err(ProjectionError::VersionAhead {
                task: task.to_string(),
                asked: to,
                latest,
            });
        }
        let mut events = Vec::new();
        self.for_each_event(task, from, to, |e, event| {
            events.push((meta_of(e, &event), event));
            Ok(())
        })?;
        diff_events(&base, &events).map_err(|source| ProjectionError::Graph {
            position: u64::MAX,
            source,
        })
    }

    /// How many events of the stream were recorded at or before `at_us` (binary search: the
    /// store's timestamps never decrease along the log).
    fn version_at(&self, task: &str, latest: u64, at_us: i64) -> Result<u64, ProjectionError> {
        let (mut lo, mut hi) = (0u64, latest);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            let e = self.store.read_stream(task, mid, Direction::Forward, 1)?;
            match e.first() {
                Some(e) if e.recorded_at_us <= at_us => lo = mid + 1,
                _ => hi = mid,
            }
        }
        Ok(lo)
    }

    fn rebuild(&self, task: &str, target: u64) -> Result<Arc<TaskGraph>, ProjectionError> {
        let start = {
            let snaps = self.snapshots.lock().unwrap_or_else(|p| p.into_inner());
            snaps
                .get(task)
                .and_then(|m| m.range(..=target).next_back())
                .map(|(_, g)| g.clone())
        };
        if let Some(g) = &start {
            if g.version() == target {
                return Ok(g.clone());
            }
        }
        let mut graph = match start {
            Some(g) => (*g).clone(),
            None => TaskGraph::new(
                TaskId::new(task.to_string())
                    .map_err(|e| ProjectionError::InvalidTask(e.to_string()))?,
            ),
        };
        let mut new_snapshots = Vec::new();
        let every = self.snapshot_every;
        self.for_each_event(task, graph.version(), target, |e, event| {
            graph
                .apply(&event)
                .map_err(|source| ProjectionError::Graph {
                    position: e.position,
                    source,
                })?;
            if every > 0 && graph.version() % every == 0 {
                new_snapshots.push(Arc::new(graph.clone()));
            }
            Ok(())
        })?;
        let graph = Arc::new(graph);
        if every > 0 {
            let mut snaps = self.snapshots.lock().unwrap_or_else(|p| p.into_inner());
            let per_task = snaps.entry(task.to_string()).or_default();
            for s in new_snapshots {
                per_task.insert(s.version(), s);
            }
        }
        Ok(graph)
    }

    /// Decodes and hands over the events of `task` with versions `from..to`, in order. The
    /// store lends each event (no copy of its envelope is made or kept), and only its
    /// payload becomes a [`TaskEvent`].
    fn for_each_event(
        &self,
        task: &str,
        from: u64,
        to: u64,
        mut f: impl FnMut(&EventView<'_>, TaskEvent) -> Result<(), ProjectionError>,
    ) -> Result<(), ProjectionError> {
        try_visit_stream(&*self.store, task, from, to, |e| {
            codec::decode_stored(&self.schema, e.event_type, e.schema_version, e.payload)
                .map_err(|source| ProjectionError::Codec {
                    position: e.position,
                    source,
                })
                .and_then(|event| f(e, event))
        })
    }
}

/// What the domain sees of an event's envelope. The modality is the recording's, where the
/// event carries one: who taught it, and how.
fn meta_of(e: &EventView<'_>, event: &TaskEvent) -> EventMeta {
    EventMeta {
        version: e.version,
        actor: e.actor.to_string(),
        modality: event.modality(),
        recorded_at_us: e.recorded_at_us,
    }
}
