//! The write side: a teaching command against a task's current graph becomes events appended
//! at exactly the version it was decided on (optimistic concurrency), so two robots branching
//! the same task at once cannot both win.
//!
//! Event ids are `<command id>/<n>`: a client that retries a command with the same id after a
//! lost reply gets the first result back and writes nothing twice.

use std::sync::Arc;

use seeswitch_migrations::Schema;

use crate::codec::{self, CodecError, Envelope};
use crate::command_ids;
use crate::projection::{AsOf, Projection, ProjectionError};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Command, GraphError, TaskEvent, TaskGraph, TaskId};
use seeswitch_store::{EventStore, ExpectedVersion, StoreError};

/// Why a command was not carried out. Nothing was appended in any case.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// The domain refused the command.
    #[error(transparent)]
    Refused(#[from] GraphError),
    /// The client decided on a graph version that is no longer the latest.
    #[error("task '{task}' is at version {actual}, the command was decided on version {expected}: re-read the graph and retry")]
    Stale {
        /// The task.
        task: String,
        /// The version the client named.
        expected: u64,
        /// The task's version now.
        actual: u64,
    },
    /// A create for a task id that is taken.
    #[error("task '{0}' already exists: pick another id, or read it")]
    AlreadyExists(String),
    /// A command id already used for another command: only a retry of the same command may
    /// reuse it.
    #[error("command id '{command_id}' was already used for a different command (on task '{task}' or another): send a new command with a fresh command id; reuse an id only to retry the same command")]
    CommandIdReused {
        /// The task the command was sent to.
        task: String,
        /// The reused id.
        command_id: String,
    },
    /// The task does not exist.
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    /// The store refused or failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// An event could not be encoded at the current schema.
    #[error(transparent)]
    Codec(#[from] CodecError),
}

/// Who sends a command, and under which id.
#[derive(Debug, Clone)]
pub struct CommandMeta {
    /// Client-chosen, unique per command: the idempotency key.
    pub command_id: String,
    /// The authenticated principal.
    pub actor: String,
    /// The session or request it belongs to.
    pub correlation_id: String,
    /// The graph version the client decided on; `None`: whatever is latest.
    pub expected_version: Option<u64>,
    /// Blobs the command's recordings reference (stored beforehand).
    pub blob_refs: Vec<Digest>,
}

/// The outcome of a command.
#[derive(Debug, Clone)]
pub struct CommandOutcome {
    /// The graph after the command.
    pub graph: Arc<TaskGraph>,
    /// The events the command appended (or had appended, on an idempotent retry).
    pub events: Vec<TaskEvent>,
}

/// How often a command without an expected version is decided again after losing an append
/// race to another writer (many robots appending to one task at once).
pub const RACE_RETRIES: u32 = 32;

/// Runs teaching commands against a store.
pub struct Tasks {
    store: Arc<dyn EventStore>,
    projection: Arc<Projection>,
    schema: Schema,
}

impl Tasks {
    /// Commands over `store`, reading graphs through `projection`.
    pub fn new(store: Arc<dyn EventStore>, projection: Arc<Projection>) -> Self {
        Tasks {
            store,
            projection,
            schema: Schema::seeswitch(),
        }
    }

    /// The projection graphs are read through.
    pub fn projection(&self) -> &Arc<Projection> {
        &self.projection
    }

    /// The store commands append to (for readers that need the envelopes, such as an
    /// importer checking which of its command ids are already in a stream).
    pub fn store(&self) -> &Arc<dyn EventStore> {
        &self.store
    }

    /// Decides `command` on the task's graph and appends its events atomically.
    ///
    /// A command that names no `expected_version` is decided on whatever is latest: when
    /// another writer appends between our read and our append, it is decided again on the new
    /// graph (up to [`RACE_RETRIES`] times) instead of failing — its author never saw a
    /// version to be stale against. One that names a version gets [`TaskError::Stale`].
    pub fn execute(
        &self,
        task: &TaskId,
        command: Command,
        meta: &CommandMeta,
    ) -> Result<CommandOutcome, TaskError> {
        let mut races = 0;
        loop {
            match self.execute_once(task, command.clone(), meta) {
                Err(TaskError::Stale { .. })
                    if meta.expected_version.is_none() && races < RACE_RETRIES =>
                {
                    races += 1;
                    tracing::debug!(task = %task, command = meta.command_id, races, "lost an append race; deciding again");
                }
                r => return r,
            }
        }
    }

    fn execute_once(
        &self,
        task: &TaskId,
        command: Command,
        meta: &CommandMeta,
    ) -> Result<CommandOutcome, TaskError> {
        let creating = matches!(command, Command::CreateTask { .. });
        let (graph, expected) = if creating {
            (TaskGraph::new(task.clone()), ExpectedVersion::NoStream)
        } else {
            let g = self.projection.graph(task.as_str(), AsOf::Latest)?;
            if let Some(v) = meta.expected_version {
                if v != g.version() {
                    // An idempotent retry of a command that already landed is not stale.
                    if let Some(done) = self.already_applied(task, &command, meta)? {
                        return Ok(done);
                    }
                    return Err(TaskError::Stale {
                        task: task.to_string(),
                        expected: v,
                        actual: g.version(),
                    });
                }
            }
            ((*g).clone(), ExpectedVersion::after(g.version()))
        };
        let events = match graph.handle(command.clone()) {
            Ok(events) => events,
            // A new task's graph is empty: its refusal is of the content (a blank name, a bad
            // window), which no earlier attempt under this id can have stored.
            Err(refused) if creating => return Err(refused.into()),
            Err(refused) => {
                return match self.already_applied(task, &command, meta)? {
                    Some(done) => Ok(done),
                    None => Err(refused.into()),
                }
            }
        };
        let appends = self.new_events(&events, meta)?;
        let r = self.store.append(task.as_str(), expected, appends);
        match r {
            Ok(r) => {
                let graph = self
                    .projection
                    .graph(task.as_str(), AsOf::Version(r.last_version + 1))?;
                Ok(CommandOutcome { graph, events })
            }
            Err(StoreError::WrongExpectedVersion { .. }) if creating => {
                match self.already_applied(task, &command, meta)? {
                    Some(done) => Ok(done),
                    None => Err(TaskError::AlreadyExists(task.to_string())),
                }
            }
            // The store compares an id's events with what it holds; another command's events
            // under a used id are refused there.
            Err(StoreError::IdempotencyConflict { .. }) => Err(self.reused(task, meta)),
            Err(StoreError::WrongExpectedVersion { actual, .. }) => Err(TaskError::Stale {
                task: task.to_string(),
                expected: graph.version(),
                actual: actual.map_or(0, |v| v + 1),
            }),
            Err(e) => Err(e.into()),
        }
    }

    /// `events` as the store appends them: ids `<command id>/<n>`, the command's blobs
    /// referenced by the first.
    fn new_events(
        &self,
        events: &[TaskEvent],
        meta: &CommandMeta,
    ) -> Result<Vec<seeswitch_store::NewEvent>, TaskError> {
        let mut appends = Vec::with_capacity(events.len());
        for (i, e) in events.iter().enumerate() {
            let id = command_ids::event_id(&meta.command_id, i);
            let envelope = Envelope {
                id: &id,
                actor: &meta.actor,
                correlation_id: &meta.correlation_id,
                blob_refs: if i == 0 {
                    meta.blob_refs.clone()
                } else {
                    Vec::new()
                },
            };
            appends.push(codec::to_new_event(&self.schema, e, envelope)?);
        }
        Ok(appends)
    }

    /// If the command with this id is already in the task's log, its outcome; an error when
    /// the id is there for another command. A retry is the same command: decided again on
    /// the graph the first was decided on, it gives the events stored, with the same blobs.
    fn already_applied(
        &self,
        task: &TaskId,
        command: &Command,
        meta: &CommandMeta,
    ) -> Result<Option<CommandOutcome>, TaskError> {
        let latest = self.projection.latest_version(task.as_str())?;
        let mine =
            command_ids::recent_events_of(&*self.store, task.as_str(), latest, &meta.command_id)?;
        let Some(first) = mine.first() else {
            return Ok(None);
        };
        let mut events = Vec::with_capacity(mine.len());
        for e in &mine {
            events.push(codec::decode_stored(
                &self.schema,
                &e.event.event_type,
                e.event.schema_version,
                &e.event.payload,
            )?);
        }
        let same = first.event.blob_refs == meta.blob_refs
            && self.decide_at(task, first.version, command)?.as_ref() == Some(&events);
        if !same {
            return Err(self.reused(task, meta));
        }
        let last = mine.last().map_or(first.version, |e| e.version);
        let graph = self
            .projection
            .graph(task.as_str(), AsOf::Version(last + 1))?;
        Ok(Some(CommandOutcome { graph, events }))
    }
}

impl Tasks {
    /// The events `command` gives on the task's graph as of `version` (`None`: refused).
    fn decide_at(
        &self,
        task: &TaskId,
        version: u64,
        command: &Command,
    ) -> Result<Option<Vec<TaskEvent>>, TaskError> {
        let graph = if version == 0 {
            Arc::new(TaskGraph::new(task.clone()))
        } else {
            self.projection
                .graph(task.as_str(), AsOf::Version(version))?
        };
        Ok(graph.handle(command.clone()).ok())
    }

    fn reused(&self, task: &TaskId, meta: &CommandMeta) -> TaskError {
        TaskError::CommandIdReused {
            task: task.to_string(),
            command_id: meta.command_id.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_domain::graph::testkit::*;
    use seeswitch_store::{ExpectedVersion, MemoryStore, NewEvent, SledStore, StoreOptions};

    fn meta(id: &str, expected: Option<u64>) -> CommandMeta {
        CommandMeta {
            command_id: id.into(),
            actor: "teacher:alice".into(),
            correlation_id: "session-1".into(),
            expected_version: expected,
            blob_refs: vec![],
        }
    }

    /// Create, demonstrate, branch twice (a new DS, then a second successor at that DS).
    pub(crate) fn teach(tasks: &Tasks, task: &TaskId) -> Vec<u64> {
        let mut versions = Vec::new();
        let cmds = vec![
            Command::CreateTask {
                name: "peg pick".into(),
                context_window: 10,
            },
            Command::RecordDemonstration {
                recording: recording("d0", 100),
                part: part("s0"),
                recovery: None,
            },
            raise("a1", "s0", 40),
            confirm("a1", "s1", 50, "d1", "s0b"),
            raise("a2", "s0b", 43),
            confirm("a2", "s2", 30, "unused", "unused-tail"),
        ];
        for (i, c) in cmds.into_iter().enumerate() {
            let out = tasks
                .execute(task, c, &meta(&format!("cmd-{i}"), None))
                .unwrap();
            versions.push(out.graph.version());
        }
        versions
    }

    fn check_projection(store: Arc<dyn EventStore>) {
        let task = TaskId::new("task-1").unwrap();
        let tasks = Tasks::new(store.clone(), Arc::new(Projection::new(store.clone(), 2)));
        let versions = teach(&tasks, &task);
        let latest = *versions.last().unwrap();
        let g = tasks.projection().graph("task-1", AsOf::Latest).unwrap();
        assert_eq!(g.version(), latest);
        assert_eq!(g.decision_states().len(), 1);
        let d = g.decision_states().values().next().unwrap();
        assert_eq!(d.successors.len(), 3, "s0b, s1 and s2 at one DS");

        // Every version, from every snapshot interval, equals a plain fold of the log prefix.
        let log: Vec<TaskEvent> = store
            .read_stream("task-1", 0, seeswitch_store::Direction::Forward, usize::MAX)
            .unwrap()
            .iter()
            .map(|e| {
                codec::decode_stored(
                    &Schema::seeswitch(),
                    &e.event.event_type,
                    e.event.schema_version,
                    &e.event.payload,
                )
                .unwrap()
            })
            .collect();
        for every in [0, 1, 3, 5] {
            let p = Projection::new(store.clone(), every);
            // Latest first, so later asks start from its snapshots.
            assert_eq!(*p.graph("task-1", AsOf::Latest).unwrap(), *g);
            for v in 1..=latest {
                let want = TaskGraph::replay(task.clone(), &log[..v as usize]).unwrap();
                assert_eq!(
                    *p.graph("task-1", AsOf::Version(v)).unwrap(),
                    want,
                    "v{v} every {every}"
                );
            }
        }

        // Time travel: the graph as of each event's time holds that event.
        let p = tasks.projection();
        for e in store
            .read_stream("task-1", 0, seeswitch_store::Direction::Forward, usize::MAX)
            .unwrap()
        {
            assert!(
                p.graph("task-1", AsOf::Time(e.recorded_at_us))
                    .unwrap()
                    .version()
                    > e.version
            );
        }
        assert!(matches!(
            p.graph("task-1", AsOf::Time(0)),
            Err(ProjectionError::BeforeCreation { .. })
        ));
        assert!(matches!(
            p.graph("task-1", AsOf::Version(latest + 1)),
            Err(ProjectionError::VersionAhead { .. })
        ));
        assert!(matches!(
            p.graph("nope", AsOf::Latest),
            Err(ProjectionError::UnknownTask(_))
        ));

        // Diff between the first graph with a root and the latest: who added what.
        let d = p.diff("task-1", versions[1], latest).unwrap();
        assert_eq!(d.decision_states_added.len(), 1);
        assert_eq!(d.parts_added.len(), 3, "{d:?}");
        assert!(d
            .parts_added
            .iter()
            .all(|c| c.by.as_ref().unwrap().actor == "teacher:alice"));

        // Every task at once, on one thread or three: the graphs a plain ask gives, system
        // streams left out; a task whose log does not decode is reported, not skipped.
        let create = Command::CreateTask {
            name: "second".into(),
            context_window: 10,
        };
        let task2 = TaskId::new("task-2").unwrap();
        tasks.execute(&task2, create, &meta("t2", None)).unwrap();
        let event = |event_type: &str| NewEvent {
            id: format!("{event_type}-0"),
            event_type: event_type.into(),
            schema_version: 1,
            actor: "admin:root".into(),
            correlation_id: String::new(),
            payload: vec![0xff],
            blob_refs: vec![],
        };
        store
            .append("$system", ExpectedVersion::Any, vec![event("Whatever")])
            .unwrap();
        for threads in [1, 3] {
            let p = Projection::new(store.clone(), 3);
            let seen = std::sync::atomic::AtomicU64::new(0);
            let (n, events) = p
                .rebuild_all(threads, &|v| {
                    seen.fetch_add(v, std::sync::atomic::Ordering::Relaxed);
                })
                .unwrap();
            assert_eq!((n, events), (2, latest + 1));
            assert_eq!(seen.into_inner(), events);
            assert_eq!(*p.graph("task-1", AsOf::Latest).unwrap(), *g);
        }
        store
            .append(
                "task-3",
                ExpectedVersion::NoStream,
                vec![event("NoSuchEvent")],
            )
            .unwrap();
        assert!(matches!(
            Projection::new(store.clone(), 0).rebuild_all(2, &|_| {}),
            Err(ProjectionError::Codec { .. })
        ));
    }

    #[test]
    fn projection_on_memory_and_sled() {
        check_projection(Arc::new(MemoryStore::default()));
        let dir = tempfile::tempdir().unwrap();
        check_projection(Arc::new(
            SledStore::open(dir.path(), StoreOptions::default()).unwrap(),
        ));
    }

    #[test]
    fn a_reused_command_id_with_other_content_is_refused_and_stores_nothing() {
        let store: Arc<dyn EventStore> = Arc::new(MemoryStore::default());
        let tasks = Tasks::new(store.clone(), Arc::new(Projection::new(store.clone(), 4)));
        let task = TaskId::new("t").unwrap();
        let create = |name: &str| Command::CreateTask {
            name: name.into(),
            context_window: 10,
        };
        tasks
            .execute(&task, create("x"), &meta("c0", None))
            .unwrap();
        let demo = |len| Command::RecordDemonstration {
            recording: recording("d0", len),
            part: part("s0"),
            recovery: None,
        };
        tasks.execute(&task, demo(20), &meta("c1", None)).unwrap();
        let head = store.head();
        // Another recording under the same command id: the domain refuses it on the latest
        // graph (s0 exists), and it is not a retry of what c1 stored either.
        let reused = [
            (create("y"), meta("c0", None)),
            (demo(30), meta("c1", None)),
            (demo(30), meta("c1", Some(1))),
            (raise("a", "s0", 5), meta("c1", None)),
        ];
        for (cmd, m) in reused {
            let why = format!("{cmd:?} as {}", m.command_id);
            match tasks.execute(&task, cmd, &m) {
                Err(TaskError::CommandIdReused { command_id, .. }) => {
                    assert_eq!(command_id, m.command_id, "{why}")
                }
                other => panic!("{why}: expected a refused id, got {other:?}"),
            }
            assert_eq!(store.head(), head, "{why}: nothing stored");
        }
        // The same command again is still a retry: its first outcome, nothing written.
        let again = tasks
            .execute(&task, demo(20), &meta("c1", Some(1)))
            .unwrap();
        assert_eq!(again.graph.version(), 2);
        assert_eq!(store.head(), head);
    }

    #[test]
    fn writers_without_an_expected_version_never_lose_a_race() {
        // Many robots raising anomalies on one task at once: each command is decided on
        // whatever is latest, so a lost append race is decided again, never reported.
        let store: Arc<dyn EventStore> = Arc::new(MemoryStore::default());
        let tasks = Arc::new(Tasks::new(
            store.clone(),
            Arc::new(Projection::new(store.clone(), 4)),
        ));
        let task = TaskId::new("t").unwrap();
        let create = Command::CreateTask {
            name: "x".into(),
            context_window: 10,
        };
        tasks.execute(&task, create, &meta("c0", None)).unwrap();
        let demo = Command::RecordDemonstration {
            recording: recording("d0", 50),
            part: part("s0"),
            recovery: None,
        };
        tasks.execute(&task, demo, &meta("c1", None)).unwrap();
        let writers: Vec<_> = (0..8)
            .map(|w| {
                let (tasks, task) = (tasks.clone(), task.clone());
                std::thread::spawn(move || {
                    for i in 0..5 {
                        let id = format!("a{w}-{i}");
                        tasks
                            .execute(&task, raise(&id, "s0", 5), &meta(&id, None))
                            .unwrap();
                    }
                })
            })
            .collect();
        for w in writers {
            w.join().unwrap();
        }
        let g = tasks.projection().graph("t", AsOf::Latest).unwrap();
        assert_eq!(g.version(), 2 + 40);
    }

    #[test]
    fn stale_versions_and_retries() {
        let store: Arc<dyn EventStore> = Arc::new(MemoryStore::default());
        let tasks = Tasks::new(store.clone(), Arc::new(Projection::new(store.clone(), 4)));
        let task = TaskId::new("t").unwrap();
        let created = tasks
            .execute(
                &task,
                Command::CreateTask {
                    name: "x".into(),
                    context_window: 10,
                },
                &meta("c0", None),
            )
            .unwrap();
        assert_eq!(created.graph.version(), 1);
        assert!(matches!(
            tasks.execute(
                &task,
                Command::CreateTask {
                    name: "x".into(),
                    context_window: 10
                },
                &meta("c0b", None)
            ),
            Err(TaskError::AlreadyExists(_))
        ));
        let retried = tasks
            .execute(
                &task,
                Command::CreateTask {
                    name: "x".into(),
                    context_window: 10,
                },
                &meta("c0", None),
            )
            .unwrap();
        assert_eq!(
            retried.graph.version(),
            1,
            "a retried create returns the first outcome"
        );
        let demo = || Command::RecordDemonstration {
            recording: recording("d0", 20),
            part: part("s0"),
            recovery: None,
        };
        let first = tasks.execute(&task, demo(), &meta("c1", Some(1))).unwrap();
        let head = store.head();
        // The same command again (a retry after a lost reply): same outcome, nothing written.
        let again = tasks.execute(&task, demo(), &meta("c1", Some(1))).unwrap();
        assert_eq!(again.events, first.events);
        assert_eq!(store.head(), head);
        // Decided on version 1, but the task is at 2 now: stale.
        match tasks.execute(&task, raise("a", "s0", 5), &meta("c2", Some(1))) {
            Err(TaskError::Stale {
                expected: 1,
                actual: 2,
                ..
            }) => {}
            other => panic!("expected Stale, got {other:?}"),
        }
        // A command the domain refuses appends nothing.
        assert!(matches!(
            tasks.execute(&task, raise("a", "nope", 5), &meta("c3", None)),
            Err(TaskError::Refused(_))
        ));
        assert_eq!(store.head(), head);
    }
}
