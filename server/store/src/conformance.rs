//! The one conformance suite every [`EventStore`] + [`BlobStore`] implementation must pass.
//! [`conformance_suite!`](crate::conformance_suite) instantiates it for a backend; the
//! bottom of this file runs it for this crate's backends, and a backend in its own crate runs
//! it from its tests with this module's feature `conformance`:
//!
//! ```ignore
//! seeswitch_store::conformance_suite!(nats_store, crate::tests::backend);
//! ```
//!
//! where `backend()` returns a fresh, empty [`Backend`] with [`small_limits`].

use std::collections::HashMap;
use std::sync::Arc;

pub use proptest;
use proptest::prelude::*;

use super::*;

/// A backend under test, with whatever keeps it alive (a temp dir, a stream to delete), which
/// is dropped after the store.
pub struct Backend<S> {
    /// The store, fresh and empty.
    pub store: Arc<S>,
    _guard: Option<Box<dyn std::any::Any>>,
}

impl<S> Backend<S> {
    /// `store`, kept alive with `guard`.
    pub fn new(store: Arc<S>, guard: impl std::any::Any) -> Self {
        Backend {
            store,
            _guard: Some(Box::new(guard)),
        }
    }
}

pub fn memory() -> Backend<MemoryStore> {
    Backend {
        store: Arc::new(MemoryStore::new(small_limits())),
        _guard: None,
    }
}

pub fn sled() -> Backend<SledStore> {
    sled_with(StoreOptions::default())
}

/// The sled store with every blob but the empty one a file beside its log.
pub fn sled_blob_files() -> Backend<SledStore> {
    sled_with(StoreOptions {
        large_blob_bytes: 0,
        ..StoreOptions::default()
    })
}

/// The sled store with a pack every 3 versions of a stream, so that most stream reads in the
/// suite go through packs, starting and ending inside them.
pub fn sled_packed() -> Backend<SledStore> {
    sled_with(StoreOptions {
        pack_events: 3,
        ..StoreOptions::default()
    })
}

/// The sled store with a journal that fills every few appends, so that most groups of appends
/// in the suite are made durable by a checkpoint (a flush of sled) rather than the journal,
/// and blobs and appends fall on both sides of one.
pub fn sled_small_journal() -> Backend<SledStore> {
    sled_with(StoreOptions {
        journal_bytes: 1500,
        ..StoreOptions::default()
    })
}

/// The sled store without a journal: every group of appends flushes sled.
pub fn sled_no_journal() -> Backend<SledStore> {
    sled_with(StoreOptions {
        journal_bytes: 0,
        ..StoreOptions::default()
    })
}

fn sled_with(options: StoreOptions) -> Backend<SledStore> {
    let dir = tempfile::tempdir().unwrap();
    let opts = StoreOptions {
        limits: small_limits(),
        cache_bytes: 16 << 20,
        ..options
    };
    Backend::new(Arc::new(SledStore::open(dir.path(), opts).unwrap()), dir)
}

/// The limits every backend runs the suite with: small, so that the bad-input cases are cheap.
pub fn small_limits() -> Limits {
    Limits {
        max_payload_bytes: 1024,
        max_events_per_append: 64,
        max_blob_bytes: 4096,
    }
}

pub fn ev(id: &str, payload: &[u8]) -> NewEvent {
    NewEvent {
        id: id.to_string(),
        event_type: "Test".into(),
        schema_version: 1,
        actor: "tester".into(),
        correlation_id: String::new(),
        payload: payload.to_vec(),
        blob_refs: vec![],
    }
}

fn ids(events: &[RecordedEvent]) -> Vec<&str> {
    events.iter().map(|e| e.event.id.as_str()).collect()
}

pub fn append_and_read<S: EventStore>(s: &S) {
    let r = s
        .append(
            "task-a",
            ExpectedVersion::NoStream,
            vec![ev("a0", b"x"), ev("a1", b"y")],
        )
        .unwrap();
    assert_eq!(
        r,
        AppendResult {
            first_position: 0,
            last_version: 1,
            count: 2
        }
    );
    let r = s
        .append("task-b", ExpectedVersion::Any, vec![ev("b0", b"z")])
        .unwrap();
    assert_eq!(r.first_position, 2);
    let r = s
        .append("task-a", ExpectedVersion::Exact(1), vec![ev("a2", b"w")])
        .unwrap();
    assert_eq!((r.first_position, r.last_version), (3, 2));
    assert_eq!(s.head(), 4);
    let all = s.read_all(0, 100).unwrap();
    assert_eq!(ids(&all), ["a0", "a1", "b0", "a2"]);
    assert!(all
        .windows(2)
        .all(|w| w[0].recorded_at_us <= w[1].recorded_at_us));
    assert_eq!(all[1].event.payload, b"y");
    assert_eq!(ids(&s.read_all(1, 2).unwrap()), ["a1", "b0"]);
    assert!(s.read_all(4, 10).unwrap().is_empty());
    let a = s.read_stream("task-a", 0, Direction::Forward, 10).unwrap();
    assert_eq!(ids(&a), ["a0", "a1", "a2"]);
    assert_eq!(a.iter().map(|e| e.version).collect::<Vec<_>>(), [0, 1, 2]);
    assert_eq!(
        ids(&s.read_stream("task-a", 1, Direction::Forward, 1).unwrap()),
        ["a1"]
    );
    assert_eq!(
        ids(&s.read_stream("task-a", 2, Direction::Backward, 10).unwrap()),
        ["a2", "a1", "a0"]
    );
    assert_eq!(
        ids(&s.read_stream("task-a", 99, Direction::Backward, 2).unwrap()),
        ["a2", "a1"]
    );
    assert!(s
        .read_stream("task-a", 3, Direction::Forward, 10)
        .unwrap()
        .is_empty());
    assert_eq!(s.stream_version("task-a").unwrap(), Some(2));
    assert_eq!(s.stream_version("nope").unwrap(), None);
    assert_eq!(
        s.streams().unwrap(),
        vec![("task-a".to_string(), 2), ("task-b".to_string(), 0)]
    );
}

pub fn optimistic_concurrency<S: EventStore>(s: &S) {
    s.append("t", ExpectedVersion::NoStream, vec![ev("e0", b"")])
        .unwrap();
    match s.append("t", ExpectedVersion::NoStream, vec![ev("e1", b"")]) {
        Err(StoreError::WrongExpectedVersion {
            actual: Some(0), ..
        }) => {}
        other => panic!("expected a version conflict, got {other:?}"),
    }
    match s.append("t", ExpectedVersion::Exact(5), vec![ev("e1", b"")]) {
        Err(StoreError::WrongExpectedVersion {
            actual: Some(0),
            expected: ExpectedVersion::Exact(5),
            ..
        }) => {}
        other => panic!("expected a version conflict, got {other:?}"),
    }
    match s.append("u", ExpectedVersion::Exact(0), vec![ev("e1", b"")]) {
        Err(StoreError::WrongExpectedVersion { actual: None, .. }) => {}
        other => panic!("expected a version conflict, got {other:?}"),
    }
    assert_eq!(s.head(), 1, "failed appends write nothing");
    s.append("t", ExpectedVersion::Exact(0), vec![ev("e1", b"")])
        .unwrap();
    assert_eq!(s.stream_version("t").unwrap(), Some(1));
}

pub fn idempotent_retries<S: EventStore>(s: &S) {
    let first = s
        .append(
            "t",
            ExpectedVersion::NoStream,
            vec![ev("i0", b"p"), ev("i1", b"q")],
        )
        .unwrap();
    s.append("t", ExpectedVersion::Exact(1), vec![ev("i2", b"r")])
        .unwrap();
    // The same append again, at the same expected version: same answer, nothing written.
    let again = s
        .append(
            "t",
            ExpectedVersion::NoStream,
            vec![ev("i0", b"p"), ev("i1", b"q")],
        )
        .unwrap();
    assert_eq!(again, first);
    let any = s
        .append(
            "t",
            ExpectedVersion::Any,
            vec![ev("i0", b"p"), ev("i1", b"q")],
        )
        .unwrap();
    assert_eq!(any, first);
    assert_eq!(s.head(), 3);
    let conflicts = [
        s.append(
            "t",
            ExpectedVersion::Any,
            vec![ev("i0", b"DIFFERENT"), ev("i1", b"q")],
        ),
        s.append("t", ExpectedVersion::Any, vec![ev("i0", b"p")])
            .and_then(|_| {
                s.append(
                    "t",
                    ExpectedVersion::Any,
                    vec![ev("new", b""), ev("i1", b"q")],
                )
            }),
        s.append("other", ExpectedVersion::Any, vec![ev("i2", b"r")]),
        s.append(
            "t",
            ExpectedVersion::Any,
            vec![ev("i1", b"q"), ev("i0", b"p")],
        ),
    ];
    for c in conflicts {
        assert!(
            matches!(c, Err(StoreError::IdempotencyConflict { .. })),
            "{c:?}"
        );
    }
    // A prefix of an earlier append is still that append's events: a retry of the prefix.
    assert_eq!(
        s.append("t", ExpectedVersion::Any, vec![ev("i0", b"p")])
            .unwrap()
            .first_position,
        0
    );
    assert_eq!(s.head(), 3, "conflicting retries write nothing");
    assert!(matches!(
        s.append("t", ExpectedVersion::Exact(7), vec![ev("i2", b"r")]),
        Err(StoreError::WrongExpectedVersion { .. })
    ));
}

pub fn bad_input<S: EventStore + BlobStore>(s: &S) {
    s.append("t", ExpectedVersion::Any, vec![ev("ok", b"")])
        .unwrap();
    let big = vec![0u8; 2048];
    let cases: Vec<(&str, Vec<NewEvent>)> = vec![
        ("t", vec![]),
        ("", vec![ev("x", b"")]),
        ("bad\0name", vec![ev("x", b"")]),
        ("t", vec![ev("", b"")]),
        ("t", vec![ev("dup", b""), ev("dup", b"")]),
        ("t", vec![ev("x", b""), ev("huge", &big)]),
        ("t", (0..65).map(|i| ev(&format!("m{i}"), b"")).collect()),
    ];
    for (stream, events) in cases {
        let r = s.append(stream, ExpectedVersion::Any, events);
        assert!(
            matches!(r, Err(StoreError::Invalid(_) | StoreError::TooLarge { .. })),
            "{r:?}"
        );
    }
    let mut with_blob = ev("refs", b"");
    with_blob.blob_refs = vec![seeswitch_digest::Digest::of(b"never stored")];
    assert!(matches!(
        s.append("t", ExpectedVersion::Any, vec![ev("y", b""), with_blob]),
        Err(StoreError::MissingBlob { .. })
    ));
    assert!(matches!(
        s.read_stream("missing", 0, Direction::Forward, 1),
        Err(StoreError::StreamNotFound(_))
    ));
    assert!(matches!(
        s.put_blob(&vec![1u8; 5000]),
        Err(StoreError::TooLarge { .. })
    ));
    assert_eq!(s.head(), 1, "nothing half-written");
    assert_eq!(s.read_all(0, 10).unwrap().len(), 1);
}

pub fn blobs<S: EventStore + BlobStore>(s: &S) {
    let d = s.put_blob(b"frame-bytes").unwrap();
    assert_eq!(d, seeswitch_digest::Digest::of(b"frame-bytes"));
    assert_eq!(s.put_blob(b"frame-bytes").unwrap(), d);
    assert!(s.has_blob(&d).unwrap());
    assert_eq!(s.get_blob(&d).unwrap().unwrap(), b"frame-bytes");
    let absent = seeswitch_digest::Digest::of(b"absent");
    assert!(!s.has_blob(&absent).unwrap());
    assert_eq!(s.get_blob(&absent).unwrap(), None);
    let mut e = ev("with-blob", b"");
    e.blob_refs = vec![d];
    s.append("t", ExpectedVersion::Any, vec![e]).unwrap();
    assert_eq!(s.read_all(0, 1).unwrap()[0].event.blob_refs, vec![d]);
}

pub fn subscriptions<S: EventStore>(s: Arc<S>) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    for i in 0..5 {
        s.append(
            &format!("s{}", i % 2),
            ExpectedVersion::Any,
            vec![ev(&format!("c{i}"), b"")],
        )
        .unwrap();
    }
    let store: Arc<dyn EventStore> = s.clone();
    let mut all = Subscription::new(store.clone(), SubscriptionFilter::All, 2);
    let mut one = Subscription::new(store.clone(), SubscriptionFilter::Stream("s1".into()), 0);
    let mut later = Subscription::new(store, SubscriptionFilter::Stream("not-yet".into()), 0);
    let writer = {
        let s = s.clone();
        std::thread::spawn(move || {
            for i in 5..300 {
                s.append(
                    &format!("s{}", i % 2),
                    ExpectedVersion::Any,
                    vec![ev(&format!("c{i}"), b"")],
                )
                .unwrap();
            }
            s.append("not-yet", ExpectedVersion::NoStream, vec![ev("late", b"")])
                .unwrap();
        })
    };
    rt.block_on(async {
        for want in 2..300u64 {
            let e = all.next().await.unwrap();
            assert_eq!(
                e.position, want,
                "no gap, no duplicate across catch-up and live"
            );
        }
        for want in 0..150u64 {
            let e = one.next().await.unwrap();
            assert_eq!((e.stream.as_str(), e.version), ("s1", want));
        }
        assert_eq!(later.next().await.unwrap().event.id, "late");
    });
    writer.join().unwrap();
    assert!(
        all.try_next().unwrap().is_some(),
        "the late event is after position 299"
    );
    assert!(all.try_next().unwrap().is_none());
}

pub fn concurrent_appenders<S: EventStore>(s: Arc<S>) {
    let threads: Vec<_> = (0..8)
        .map(|t| {
            let s = s.clone();
            std::thread::spawn(move || {
                for i in 0..40 {
                    // Half the threads share one contended stream, the rest write their own.
                    let stream = if t % 2 == 0 {
                        "shared".to_string()
                    } else {
                        format!("own-{t}")
                    };
                    let events = (0..1 + i % 3)
                        .map(|k| ev(&format!("t{t}-{i}-{k}"), b""))
                        .collect();
                    s.append(&stream, ExpectedVersion::Any, events).unwrap();
                }
            })
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
    check_log_invariants(&*s);
}

/// The invariants every log must keep, whatever happened to it.
pub fn check_log_invariants<S: EventStore + ?Sized>(s: &S) {
    let all = s.read_all(0, usize::MAX).unwrap();
    assert_eq!(all.len() as u64, s.head());
    let mut versions: HashMap<&str, u64> = HashMap::new();
    let mut seen_ids = std::collections::HashSet::new();
    for (i, e) in all.iter().enumerate() {
        assert_eq!(e.position, i as u64, "gap-free global order");
        let v = versions.entry(&e.stream).or_default();
        assert_eq!(e.version, *v, "contiguous stream versions");
        *v += 1;
        assert!(seen_ids.insert(&e.event.id), "no duplicated event");
    }
    for (stream, next) in versions {
        let read = s
            .read_stream(stream, 0, Direction::Forward, usize::MAX)
            .unwrap();
        assert_eq!(read.len() as u64, next);
        assert_eq!(s.stream_version(stream).unwrap(), Some(next - 1));
    }
}

#[allow(missing_docs)]
/// One step of a random history: append to stream `stream` with an expected version picked
/// from the model's truth or deliberately wrong, possibly retrying an earlier append.
#[derive(Debug, Clone)]
pub enum Op {
    Append { stream: u8, n: u8, expect: u8 },
    Retry { which: usize },
}

pub fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (0u8..4, 1u8..4, 0u8..4).prop_map(|(stream, n, expect)| Op::Append { stream, n, expect }),
        1 => any::<usize>().prop_map(|which| Op::Retry { which }),
    ]
}

/// Runs `ops` against the store and against a plain model; they must agree at every step.
pub fn model_check<S: EventStore>(s: &S, ops: &[Op]) {
    let mut model: Vec<(String, String)> = Vec::new(); // (stream, id) in log order
    let mut done: Vec<(String, ExpectedVersion, Vec<NewEvent>, AppendResult)> = Vec::new();
    for (k, op) in ops.iter().enumerate() {
        match op {
            Op::Append { stream, n, expect } => {
                // Names that extend one another, to try the index's stream boundaries.
                let stream = ["s", "s0", "s\u{1}", "t"][*stream as usize].to_string();
                let actual = model.iter().filter(|(st, _)| *st == stream).count() as u64;
                let truth = actual.checked_sub(1);
                let expected = match expect {
                    0 => ExpectedVersion::Any,
                    1 => truth.map_or(ExpectedVersion::NoStream, ExpectedVersion::Exact),
                    2 => ExpectedVersion::NoStream,
                    _ => ExpectedVersion::Exact(actual + 3),
                };
                let ok = match expected {
                    ExpectedVersion::Any => true,
                    ExpectedVersion::NoStream => truth.is_none(),
                    ExpectedVersion::Exact(v) => truth == Some(v),
                };
                let events: Vec<NewEvent> = (0..*n)
                    .map(|i| ev(&format!("op{k}-{i}"), &[k as u8]))
                    .collect();
                let r = s.append(&stream, expected, events.clone());
                if ok {
                    let r = r.unwrap();
                    assert_eq!(r.first_position, model.len() as u64);
                    model.extend(events.iter().map(|e| (stream.clone(), e.id.clone())));
                    done.push((stream, expected, events, r));
                } else {
                    assert!(
                        matches!(r, Err(StoreError::WrongExpectedVersion { .. })),
                        "{r:?}"
                    );
                }
            }
            Op::Retry { which } if !done.is_empty() => {
                let (stream, expected, events, first) = &done[which % done.len()];
                assert_eq!(s.append(stream, *expected, events.clone()).unwrap(), *first);
            }
            Op::Retry { .. } => {}
        }
        assert_eq!(s.head(), model.len() as u64);
    }
    let log: Vec<(String, String)> = s
        .read_all(0, usize::MAX)
        .unwrap()
        .into_iter()
        .map(|e| (e.stream, e.event.id))
        .collect();
    assert_eq!(log, model);
    let mut count: std::collections::BTreeMap<String, u64> = Default::default();
    for (stream, _) in &model {
        *count.entry(stream.clone()).or_default() += 1;
    }
    let last: Vec<(String, u64)> = count.into_iter().map(|(s, n)| (s, n - 1)).collect();
    assert_eq!(s.streams().unwrap(), last);
    check_log_invariants(s);
}

/// Random concurrent appenders and a subscriber: afterwards the log has every acknowledged
/// event exactly once, in an order consistent with each appender's own order, and the
/// subscriber saw exactly the log.
pub fn concurrent_model<S: EventStore>(s: Arc<S>, scripts: &[Vec<(u8, u8)>]) {
    let store: Arc<dyn EventStore> = s.clone();
    let mut sub = Subscription::new(store, SubscriptionFilter::All, 0);
    let handles: Vec<_> = scripts
        .iter()
        .cloned()
        .enumerate()
        .map(|(w, script)| {
            let s = s.clone();
            std::thread::spawn(move || {
                let mut acked = Vec::new();
                for (j, (stream, n)) in script.into_iter().enumerate() {
                    let events: Vec<NewEvent> = (0..n.max(1))
                        .map(|i| ev(&format!("w{w}-{j}-{i}"), b""))
                        .collect();
                    let r = s
                        .append(&format!("s{stream}"), ExpectedVersion::Any, events.clone())
                        .unwrap();
                    acked.push((r, events));
                }
                acked
            })
        })
        .collect();
    let acked: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    let log = s.read_all(0, usize::MAX).unwrap();
    let by_id: HashMap<&str, &RecordedEvent> =
        log.iter().map(|e| (e.event.id.as_str(), e)).collect();
    let total: usize = acked.iter().flatten().map(|(_, evs)| evs.len()).sum();
    assert_eq!(log.len(), total, "no lost and no extra event");
    for per_writer in &acked {
        let mut last = None;
        for (r, evs) in per_writer {
            for (i, e) in evs.iter().enumerate() {
                let stored = by_id[e.id.as_str()];
                assert_eq!(
                    stored.position,
                    r.first_position + i as u64,
                    "an append is contiguous"
                );
                assert!(last < Some(stored.position), "each writer's order is kept");
                last = Some(stored.position);
            }
        }
    }
    check_log_invariants(&*s);
    let mut seen = Vec::new();
    while let Some(e) = sub.try_next().unwrap() {
        seen.push(e);
    }
    assert_eq!(seen, log, "the subscription sees exactly the log");
}

/// Reads of streams whose events lie in runs of every length in the log (alone, interleaved
/// one by one, in long appends), forwards and backwards from every version, and the same
/// through `visit_stream`, which must lend exactly what `read_stream` returns.
pub fn interleaved_runs<S: EventStore>(s: &S) {
    let mut want: HashMap<&str, Vec<String>> = HashMap::new();
    let mut n = 0u32;
    // Chunk sizes per round: long runs, single events, odd lengths, so that version ranges
    // are and are not consecutive in the log, above and below the index-read threshold.
    for (round, sizes) in [[40, 1], [1, 1], [3, 17], [1, 50], [25, 2]]
        .iter()
        .enumerate()
    {
        for _ in 0..if round == 1 { 30 } else { 2 } {
            for (stream, size) in ["a", "b"].into_iter().zip(sizes) {
                let events: Vec<NewEvent> = (0..*size)
                    .map(|_| {
                        n += 1;
                        ev(&format!("{stream}-{n}"), &n.to_le_bytes())
                    })
                    .collect();
                want.entry(stream)
                    .or_default()
                    .extend(events.iter().map(|e| e.id.clone()));
                s.append(stream, ExpectedVersion::Any, events).unwrap();
            }
        }
    }
    for (stream, all) in &want {
        let len = all.len() as u64;
        for from in (0..len + 2).step_by(7).chain([len - 1]) {
            for max in [1usize, 5, 33, usize::MAX] {
                let fwd = s
                    .read_stream(stream, from, Direction::Forward, max)
                    .unwrap();
                let lo = (from as usize).min(all.len());
                let expect: Vec<&str> = all[lo..].iter().take(max).map(String::as_str).collect();
                assert_eq!(ids(&fwd), expect, "{stream} forward from {from} max {max}");
                let back = s
                    .read_stream(stream, from, Direction::Backward, max)
                    .unwrap();
                let hi = (from as usize + 1).min(all.len());
                let expect: Vec<&str> = all[..hi]
                    .iter()
                    .rev()
                    .take(max)
                    .map(String::as_str)
                    .collect();
                assert_eq!(
                    ids(&back),
                    expect,
                    "{stream} backward from {from} max {max}"
                );
                let to = from.saturating_add(max as u64);
                let mut lent = Vec::new();
                s.visit_stream(stream, from, to, &mut |e| {
                    lent.push(RecordedEvent {
                        position: e.position,
                        stream: e.stream.to_string(),
                        version: e.version,
                        recorded_at_us: e.recorded_at_us,
                        event: NewEvent {
                            id: e.id.to_string(),
                            event_type: e.event_type.to_string(),
                            schema_version: e.schema_version,
                            actor: e.actor.to_string(),
                            correlation_id: e.correlation_id.to_string(),
                            payload: e.payload.to_vec(),
                            blob_refs: e.blob_refs.to_vec(),
                        },
                    });
                    std::ops::ControlFlow::Continue(())
                })
                .unwrap();
                assert_eq!(lent, fwd, "{stream} visit from {from} to {to}");
            }
        }
        // A visitor that stops is not called again.
        let mut calls = 0;
        s.visit_stream(stream, 0, len, &mut |_| {
            calls += 1;
            if calls == 3 {
                std::ops::ControlFlow::Break(())
            } else {
                std::ops::ControlFlow::Continue(())
            }
        })
        .unwrap();
        assert_eq!(calls, 3);
    }
    assert!(matches!(
        s.visit_stream("nope", 0, 1, &mut |_| std::ops::ControlFlow::Continue(())),
        Err(StoreError::StreamNotFound(_))
    ));
}

/// Instantiates the conformance suite as test module `$name` for the backend `$make()`
/// returns (a path to a function giving a fresh [`Backend`]).
#[macro_export]
macro_rules! conformance_suite {
    ($name:ident, $make:path) => {
        mod $name {
            #[allow(unused_imports)]
            use super::*;
            #[test]
            fn append_and_read() {
                $crate::conformance::append_and_read(&*$make().store)
            }
            #[test]
            fn optimistic_concurrency() {
                $crate::conformance::optimistic_concurrency(&*$make().store)
            }
            #[test]
            fn idempotent_retries() {
                $crate::conformance::idempotent_retries(&*$make().store)
            }
            #[test]
            fn bad_input() {
                $crate::conformance::bad_input(&*$make().store)
            }
            #[test]
            fn blobs() {
                $crate::conformance::blobs(&*$make().store)
            }
            #[test]
            fn subscriptions() {
                $crate::conformance::subscriptions($make().store)
            }
            #[test]
            fn interleaved_runs() {
                $crate::conformance::interleaved_runs(&*$make().store)
            }
            #[test]
            fn concurrent_appenders() {
                $crate::conformance::concurrent_appenders($make().store)
            }
            $crate::conformance::proptest::proptest! {
                #![proptest_config($crate::conformance::proptest::prelude::ProptestConfig { cases: 48, ..$crate::conformance::proptest::prelude::ProptestConfig::default() })]
                #[test]
                fn matches_the_model(ops in $crate::conformance::proptest::collection::vec($crate::conformance::op(), 1..40)) {
                    $crate::conformance::model_check(&*$make().store, &ops)
                }
                #[test]
                fn concurrent_writers_keep_invariants(
                    scripts in $crate::conformance::proptest::collection::vec(
                        $crate::conformance::proptest::collection::vec((0u8..3, 1u8..4), 1..15), 1..5)
                ) {
                    $crate::conformance::concurrent_model($make().store, &scripts)
                }
            }
        }
    };
}

#[cfg(test)]
mod this_crate {
    use super::*;

    conformance_suite!(memory_store, memory);
    conformance_suite!(sled_store, sled);
    conformance_suite!(sled_store_blob_files, sled_blob_files);
    conformance_suite!(sled_store_packed, sled_packed);
    conformance_suite!(sled_store_small_journal, sled_small_journal);
    conformance_suite!(sled_store_no_journal, sled_no_journal);

    /// Every version range of `stream`, read both ways, is its events of the log in order.
    fn assert_stream_reads_match_the_log(s: &SledStore, stream: &str) {
        let log: Vec<RecordedEvent> = s
            .read_all(0, usize::MAX)
            .unwrap()
            .into_iter()
            .filter(|e| e.stream == stream)
            .collect();
        for lo in 0..log.len() {
            for hi in lo..log.len() {
                let n = hi - lo + 1;
                let read = s
                    .read_stream(stream, lo as u64, Direction::Forward, n)
                    .unwrap();
                assert_eq!(read, log[lo..=hi], "read_stream {lo}..={hi}");
                let mut visited = Vec::new();
                s.visit_stream(stream, lo as u64, hi as u64 + 1, &mut |e| {
                    visited.push(e.position);
                    std::ops::ControlFlow::Continue(())
                })
                .unwrap();
                let want: Vec<u64> = log[lo..=hi].iter().map(|e| e.position).collect();
                assert_eq!(visited, want, "visit_stream {lo}..={hi}");
            }
        }
    }

    /// That `verify` finds exactly one fault in `s`, and that it names `what`.
    fn assert_one_fault(s: &SledStore, what: &str) {
        let report = verify(s, s, &|_| Ok(()));
        assert_eq!(report.faults.len(), 1, "{:?}", report.faults);
        assert!(report.faults[0].contains(what), "{:?}", report.faults);
    }

    #[test]
    fn sled_reads_a_stream_written_partly_before_packs() {
        let dir = tempfile::tempdir().unwrap();
        let with_packs = |pack_events| StoreOptions {
            pack_events,
            ..StoreOptions::default()
        };
        let mut n = 0;
        let mut append = |s: &SledStore, stream: &str, k: usize| {
            let events = (0..k)
                .map(|_| {
                    n += 1;
                    ev(&format!("e{n}"), b"x")
                })
                .collect();
            s.append(stream, ExpectedVersion::Any, events).unwrap();
        };
        {
            let s = SledStore::open(dir.path(), with_packs(0)).unwrap();
            for k in [1, 3, 2, 5] {
                append(&s, "t", k);
                append(&s, "u", 1);
            }
        }
        let s = SledStore::open(dir.path(), with_packs(4)).unwrap();
        for k in [2, 1, 6, 3] {
            append(&s, "t", k);
            append(&s, "u", 2);
        }
        // "t": versions 0..7 have no pack (due while packs were off), 8..19 are in packs (the
        // first completed from records written before), 20..22 are the unpacked tail; "u": 0..3
        // without, 4..11 in packs.
        assert_stream_reads_match_the_log(&s, "t");
        assert_stream_reads_match_the_log(&s, "u");
        assert!(verify(&s, &s, &|_| Ok(())).ok());
    }

    /// A sled store in a new temporary directory (returned with it) with a pack every 4
    /// versions and the default limits.
    fn sled_packed_by_four() -> (tempfile::TempDir, SledStore) {
        let dir = tempfile::tempdir().unwrap();
        let options = StoreOptions {
            pack_events: 4,
            ..StoreOptions::default()
        };
        let store = SledStore::open(dir.path(), options).unwrap();
        (dir, store)
    }

    #[test]
    fn sled_writes_no_pack_over_the_size_limit_and_reads_its_versions_all_the_same() {
        let (_dir, s) = sled_packed_by_four();
        let small = (0..4).map(|i| ev(&format!("s{i}"), b"x")).collect();
        s.append("t", ExpectedVersion::NoStream, small).unwrap();
        // Four 40 KiB payloads: 160 KiB of records, over the largest pack.
        let big = (0..4)
            .map(|i| ev(&format!("b{i}"), &vec![7u8; 40 << 10]))
            .collect();
        s.append("t", ExpectedVersion::Exact(3), big).unwrap();
        assert!(s.pack_for_test("t", 0).is_some());
        assert!(s.pack_for_test("t", 4).is_none());
        assert_stream_reads_match_the_log(&s, "t");
        assert!(verify(&s, &s, &|_| Ok(())).ok());
    }

    #[test]
    fn sled_verify_finds_a_pack_that_differs_from_the_log() {
        let (_dir, s) = sled_packed_by_four();
        let events = (0..8).map(|i| ev(&format!("e{i}"), b"x")).collect();
        s.append("t", ExpectedVersion::NoStream, events).unwrap();
        assert!(verify(&s, &s, &|_| Ok(())).ok());
        // A flipped byte in the pack's last record: its checksum fails.
        s.overwrite_pack_for_test("t", 4, |mut pack| {
            let last = pack.len() - 1;
            pack[last] ^= 0xff;
            pack
        });
        assert!(matches!(
            s.read_stream("t", 5, Direction::Forward, 10),
            Err(StoreError::Corrupt { .. })
        ));
        assert_one_fault(&s, "stream 't'");
        // The pack of versions 0..3 holding 4..7: records of the stream, at the wrong versions.
        let second = s.pack_for_test("t", 4).unwrap();
        s.overwrite_pack_for_test("t", 0, |_| second);
        assert!(matches!(
            s.read_stream("t", 0, Direction::Forward, 1),
            Err(StoreError::Corrupt { .. })
        ));
        // A pack cut short, inside a header and inside a record.
        for cut in [5, 20] {
            s.overwrite_pack_for_test("t", 0, |_| s.pack_for_test("t", 4).unwrap()[..cut].to_vec());
            assert!(matches!(
                s.read_stream("t", 0, Direction::Forward, 8),
                Err(StoreError::Corrupt { .. })
            ));
        }
        // The log itself is intact.
        assert_eq!(s.read_all(0, 10).unwrap().len(), 8);
    }

    #[test]
    fn sled_detects_corrupt_records_and_survives_reopen() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
            s.append(
                "t",
                ExpectedVersion::Any,
                vec![ev("a", b"1"), ev("b", b"2"), ev("c", b"3")],
            )
            .unwrap();
            let mut bytes = sled::encode_record(&s.read_all(1, 1).unwrap()[0]);
            let last = bytes.len() - 1;
            bytes[last] ^= 0xff;
            s.overwrite_record_for_test(1, &bytes);
            assert!(matches!(s.read_all(0, 10), Err(StoreError::Corrupt { .. })));
            assert_one_fault(&s, "position 1");
            s.overwrite_record_for_test(1, b"\x01");
            assert!(matches!(s.read_all(1, 1), Err(StoreError::Corrupt { .. })));
        }
        let s = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
        assert_eq!(s.head(), 3, "reopen finds the head");
        assert_eq!(s.read_all(2, 1).unwrap()[0].event.id, "c");
        s.append("t", ExpectedVersion::Exact(2), vec![ev("d", b"4")])
            .unwrap();
    }

    #[test]
    fn sled_open_waits_for_a_lock_being_released_and_names_one_still_held() {
        let dir = tempfile::tempdir().unwrap();
        let first = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
        match SledStore::open(dir.path(), StoreOptions::default()) {
            Err(StoreError::Backend(why)) => {
                assert!(why.contains("open in another process"), "{why}")
            }
            other => panic!("a second open of a held store: {:?}", other.map(|_| ())),
        }
        let closer = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(200));
            drop(first);
        });
        SledStore::open(dir.path(), StoreOptions::default())
            .expect("opens once the lock is released");
        closer.join().unwrap();
    }

    #[test]
    fn sled_state_survives_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let first = {
            let s = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
            let d = s.put_blob(b"blob").unwrap();
            let mut e = ev("x", b"1");
            e.blob_refs = vec![d];
            s.append("t", ExpectedVersion::NoStream, vec![e.clone()])
                .unwrap()
        };
        let s = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
        let mut e = ev("x", b"1");
        e.blob_refs = vec![seeswitch_digest::Digest::of(b"blob")];
        assert_eq!(
            s.append("t", ExpectedVersion::NoStream, vec![e]).unwrap(),
            first,
            "ids survive reopen"
        );
        assert!(verify(&s, &s, &|_| Ok(())).ok());
    }
}
