//! The log outlives the loss of the machine leading it: kill -9 the JetStream leader of the
//! stream while a writer appends; every acknowledged append is in the log once, whole, and
//! appends go on on the two nodes left.

use std::time::{Duration, Instant};

use seeswitch_store::conformance::{check_log_invariants, ev};
use seeswitch_store::{EventStore, ExpectedVersion, NewEvent};
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// Appends until it is acknowledged: a retry of an append whose ack was lost is the same
/// append (the store's idempotent ids), so retrying cannot duplicate it.
fn append_until_acknowledged(store: &NatsStore, stream: &str, events: Vec<NewEvent>) -> u64 {
    let start = Instant::now();
    loop {
        match store.append(stream, ExpectedVersion::Any, events.clone()) {
            Ok(r) => return r.first_position,
            Err(e) => {
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "no ack in 60 s: {e}"
                );
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

#[test]
fn acknowledged_appends_survive_killing_the_stream_leader() {
    let dir = tempfile::tempdir().unwrap();
    let mut cluster = LocalCluster::start(dir.path(), 3).unwrap();
    let options = NatsOptions {
        stream: "FAULTS".into(),
        ..NatsOptions::new(&cluster.url())
    };
    let store = NatsStore::open(options.clone()).unwrap();
    let mut acked = Vec::new();
    for i in 0..120u32 {
        if i == 40 {
            let leader = cluster.stream_leader("FAULTS").expect("a leader");
            cluster.kill(leader);
        }
        let events: Vec<NewEvent> = (0..1 + i % 3)
            .map(|k| ev(&format!("f{i}-{k}"), &i.to_le_bytes()))
            .collect();
        let first = append_until_acknowledged(&store, &format!("s{}", i % 4), events.clone());
        acked.push((first, events));
    }
    let log = store.read_all(0, usize::MAX).unwrap();
    for (first, events) in &acked {
        for (k, e) in events.iter().enumerate() {
            assert_eq!(log[*first as usize + k].event.id, e.id);
        }
    }
    let total: usize = acked.iter().map(|(_, e)| e.len()).sum();
    assert_eq!(
        log.len(),
        total,
        "every acknowledged event once, nothing else"
    );
    check_log_invariants(&store);
    // A server that starts now, on the two nodes left, reads the same log.
    let again = NatsStore::open(options).unwrap();
    assert_eq!(again.read_all(0, usize::MAX).unwrap(), log);
}
