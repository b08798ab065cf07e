//! Two stores on one JetStream log, as two `seeswitch serve` processes would be: each decides
//! appends against the log, not against its own replica, and both replicas end the same.

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use seeswitch_store::conformance::{check_log_invariants, ev, small_limits};
use seeswitch_store::{EventStore, ExpectedVersion, NewEvent, StoreError};
use seeswitch_store_nats::{NatsStore, PRESENCE_TTL};

fn two_servers() -> (Arc<NatsStore>, Arc<NatsStore>, common::Cleanup) {
    let stream = common::fresh_stream();
    let a = Arc::new(common::open(&stream, small_limits()));
    let b = Arc::new(common::open(&stream, small_limits()));
    (a, b, common::cleanup(&stream))
}

/// Waits until `store`'s replica has `head` events.
fn wait_head(store: &NatsStore, head: u64) {
    let start = Instant::now();
    while store.head() < head {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "replica stuck at {}",
            store.head()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn an_expected_version_is_decided_against_the_log_not_the_replica() {
    let (a, b, _cleanup) = two_servers();
    a.append("t", ExpectedVersion::NoStream, vec![ev("a0", b"")])
        .unwrap();
    // B's replica may not have a0 yet; B must still refuse a second first event.
    match b.append("t", ExpectedVersion::NoStream, vec![ev("b0", b"")]) {
        Err(StoreError::WrongExpectedVersion {
            actual: Some(0), ..
        }) => {}
        other => panic!("expected a version conflict, got {other:?}"),
    }
    let r = b
        .append(
            "t",
            ExpectedVersion::Exact(0),
            vec![ev("b1", b""), ev("b2", b"")],
        )
        .unwrap();
    assert_eq!((r.first_position, r.last_version), (1, 2));
    assert!(matches!(
        a.append("t", ExpectedVersion::Exact(0), vec![ev("a1", b"")]),
        Err(StoreError::WrongExpectedVersion {
            actual: Some(2),
            ..
        })
    ));
}

#[test]
fn a_retry_through_another_server_is_the_same_append() {
    let (a, b, _cleanup) = two_servers();
    let events = vec![ev("r0", b"p"), ev("r1", b"q"), ev("r2", b"r")];
    let first = a
        .append("t", ExpectedVersion::NoStream, events.clone())
        .unwrap();
    assert_eq!(
        b.append("t", ExpectedVersion::NoStream, events).unwrap(),
        first
    );
    assert!(matches!(
        b.append("u", ExpectedVersion::Any, vec![ev("r1", b"q")]),
        Err(StoreError::IdempotencyConflict { .. })
    ));
    wait_head(&b, 3);
    assert_eq!(a.head(), 3);
}

#[test]
fn writers_on_two_servers_interleave_whole_appends_and_both_replicas_agree() {
    let (a, b, _cleanup) = two_servers();
    let writers: Vec<_> = (0..6)
        .map(|w| {
            let store = if w % 2 == 0 { a.clone() } else { b.clone() };
            std::thread::spawn(move || {
                let mut acked = Vec::new();
                for i in 0..15 {
                    // Most writers contend for one stream, as robots of one task do.
                    let stream = if w < 4 {
                        "shared".to_string()
                    } else {
                        format!("own-{w}")
                    };
                    let events: Vec<NewEvent> = (0..1 + (i + w) % 3)
                        .map(|k| ev(&format!("w{w}-{i}-{k}"), b""))
                        .collect();
                    let r = store
                        .append(&stream, ExpectedVersion::Any, events.clone())
                        .unwrap();
                    acked.push((r, events));
                }
                acked
            })
        })
        .collect();
    let acked: Vec<_> = writers
        .into_iter()
        .flat_map(|w| w.join().unwrap())
        .collect();
    let total: u64 = acked.iter().map(|(r, _)| r.count).sum();
    wait_head(&a, total);
    wait_head(&b, total);
    let log = a.read_all(0, usize::MAX).unwrap();
    assert_eq!(
        log,
        b.read_all(0, usize::MAX).unwrap(),
        "one log, two replicas"
    );
    for (r, events) in &acked {
        for (i, e) in events.iter().enumerate() {
            let at = &log[(r.first_position + i as u64) as usize];
            assert_eq!(
                at.event.id, e.id,
                "an acknowledged append is whole and contiguous"
            );
        }
    }
    check_log_invariants(&*a);
    check_log_invariants(&*b);
}

#[test]
fn servers_see_each_other_present_and_one_id_is_one_live_server() {
    let (a, b, _cleanup) = two_servers();
    let at_a = a.join("server-a", "127.0.0.1:1", Duration::ZERO).unwrap();
    let refused = b
        .join("server-a", "127.0.0.1:2", Duration::from_millis(600))
        .err()
        .expect("the id is present");
    assert!(refused.to_string().contains("127.0.0.1:1"), "{refused}");
    let at_b = b.join("server-b", "127.0.0.1:2", Duration::ZERO).unwrap();
    let both = |p: &seeswitch_store_nats::Presence| {
        let mut servers = p.servers();
        let start = Instant::now();
        while servers.borrow_and_update().len() < 2 {
            assert!(
                start.elapsed() < 3 * PRESENCE_TTL,
                "{:?}",
                *servers.borrow()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let seen = servers.borrow().clone();
        seen
    };
    let seen = both(&at_a);
    assert_eq!(
        seen.get("server-b").map(String::as_str),
        Some("127.0.0.1:2")
    );
    assert_eq!(both(&at_b), seen, "every server reads the same servers");
    assert!(!*at_a.lost().borrow());
    drop(at_a);
    let start = Instant::now();
    let again = loop {
        match b.join("server-a", "127.0.0.1:3", Duration::ZERO) {
            Ok(presence) => break presence,
            Err(e) => assert!(start.elapsed() < Duration::from_secs(3), "{e}"),
        }
    };
    assert_eq!(again.id(), "server-a");
    assert!(!*again.lost().borrow());
}

#[test]
fn of_two_servers_claiming_the_same_work_one_wins_and_a_claim_holds_for_a_retry() {
    let (a, b, _cleanup) = two_servers();
    let (on_a, on_b) = (a.claims().unwrap(), b.claims().unwrap());
    let won = [
        on_a.claim("retrain-peg-d1-v7"),
        on_b.claim("retrain-peg-d1-v7"),
    ];
    assert_eq!(won.iter().filter(|w| **w).count(), 1, "{won:?}");
    assert!(!on_a.claim("retrain-peg-d1-v7") && !on_b.claim("retrain-peg-d1-v7"));
    assert!(on_b.claim("retrain-peg-d1-v8"), "other work is free");
    on_b.release("retrain-peg-d1-v8");
    let start = Instant::now();
    while !on_a.claim("retrain-peg-d1-v8") {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "a released claim is free"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_blob_larger_than_a_message_is_stored_in_chunks_and_read_whole_through_another_server() {
    use seeswitch_store::BlobStore;
    let stream = common::fresh_stream();
    let a = common::open(&stream, seeswitch_store::Limits::default());
    let b = common::open(&stream, seeswitch_store::Limits::default());
    let _cleanup = common::cleanup(&stream);
    // The cluster's messages are 8 MB: this blob is three chunks.
    let bytes: Vec<u8> = (0..20_000_000u32).map(|i| (i % 251) as u8).collect();
    let digest = a.put_blob(&bytes).unwrap();
    assert!(b.has_blob(&digest).unwrap());
    assert_eq!(b.get_blob(&digest).unwrap().as_deref(), Some(&bytes[..]));
    assert_eq!(b.put_blob(&bytes).unwrap(), digest, "stored once");
    let small = b.put_blob(b"frame").unwrap();
    assert_eq!(a.get_blob(&small).unwrap().as_deref(), Some(&b"frame"[..]));
    assert_eq!(
        a.get_blob(&seeswitch_digest::Digest::of(b"absent"))
            .unwrap(),
        None
    );
}
