//! Durability under kill -9: a child appends in a loop and prints each acknowledged append;
//! we SIGKILL it at random moments, reopen the store, and every acknowledged event must be
//! there, intact, with its blob, and `store verify` must pass; on the log store (the default)
//! and on the sled store. The child appends to one task stream, run after run, so the sled
//! store's replay packs are written (and cut) under SIGKILL too.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use seeswitch_digest::Digest;
use seeswitch_store::{verify, EventStore as _, SledStore, Store, StoreOptions};
use seeswitch_store_log::{LogOptions, LogStore};

const CYCLES: usize = 20;

struct Ack {
    position: u64,
    id: String,
    blob: Digest,
}

/// Runs one child until killed after `after`, returning the acks it printed in full.
fn run_and_kill(store: &str, after: Duration) -> Vec<Ack> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(["store", "append-loop", "--store"])
        .arg(store)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn seeswitch");
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut acks = Vec::new();
        let mut r = BufReader::new(stdout);
        let mut line = String::new();
        while r.read_line(&mut line).unwrap_or(0) > 0 {
            // A line cut by the kill has no newline: it was never fully acknowledged to us.
            if let Some(l) = line.strip_suffix('\n') {
                let f: Vec<&str> = l.split(' ').collect();
                assert_eq!(f[0], "ACK", "unexpected child output {l:?}");
                acks.push(Ack {
                    position: f[1].parse().unwrap(),
                    id: f[2].to_string(),
                    blob: f[3].parse().unwrap(),
                });
            }
            line.clear();
        }
        acks
    });
    std::thread::sleep(after);
    child.kill().expect("SIGKILL the child");
    child.wait().unwrap();
    reader.join().unwrap()
}

/// Every append of three rollouts (ids `ID.0`..`ID.2`) is in the log whole or not at all,
/// acknowledged or not.
fn assert_appends_whole(store: &dyn Store, cycle: usize) {
    let mut parts: std::collections::HashMap<String, Vec<u64>> = Default::default();
    let mut from = 0;
    while from < store.head() {
        let page = store.read_all(from, 1000).unwrap();
        from += page.len() as u64;
        for e in page {
            if let Some((append, _)) = e.event.id.rsplit_once('.') {
                parts
                    .entry(append.to_string())
                    .or_default()
                    .push(e.position);
            }
        }
    }
    for (append, positions) in &parts {
        assert_eq!(
            positions.len(),
            3,
            "cycle {cycle}: append {append} is in the log in part, at {positions:?}"
        );
        assert_eq!(positions[2] - positions[0], 2, "cycle {cycle}: {append}");
    }
}

/// Kills a child appending to the store at `location` (`log:DIR` or `sled:DIR`) `CYCLES`
/// times; after each kill, `reopen` opens it, and every acknowledged event must be there,
/// intact, with its blob, every append whole, every stream read equal to the log. Returns
/// the acknowledgements.
fn kill_cycles(location: &str, reopen: &dyn Fn() -> Box<dyn Store>) -> Vec<Ack> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x5eed);
    let mut all_acks: Vec<Ack> = Vec::new();
    for cycle in 0..CYCLES {
        let acks = run_and_kill(location, Duration::from_millis(rng.gen_range(60..400)));
        all_acks.extend(acks);
        let store = reopen();
        assert!(store.head() >= all_acks.len() as u64);
        for ack in &all_acks {
            let e = store.read_all(ack.position, 1).unwrap();
            assert_eq!(
                e.len(),
                1,
                "cycle {cycle}: acknowledged position {} is missing",
                ack.position
            );
            assert_eq!(
                e[0].event.id, ack.id,
                "cycle {cycle}: wrong event at {}",
                ack.position
            );
            assert_eq!(e[0].event.blob_refs, vec![ack.blob]);
            let blob = store
                .get_blob(&ack.blob)
                .unwrap()
                .expect("blob of an acknowledged event");
            assert_eq!(Digest::of(&blob), ack.blob);
        }
        assert_appends_whole(&*store, cycle);
        let report = verify(&*store, &*store, &|_| Ok(()));
        assert!(report.ok(), "cycle {cycle}: {:?}", report.faults);
    }
    assert!(
        all_acks.len() > CYCLES,
        "the child acknowledged only {} appends",
        all_acks.len()
    );
    let verify = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(["store", "verify", "--store", location])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&verify.stdout);
    assert!(verify.status.success(), "store verify failed:\n{out}");
    assert!(out.contains("OK: no faults"), "{out}");
    all_acks
}

#[test]
fn acknowledged_appends_survive_sigkill_on_the_log_store() {
    let dir = tempfile::tempdir().unwrap();
    let location = format!("log:{}", dir.path().display());
    let cleared = std::cell::Cell::new(0);
    let acks = kill_cycles(&location, &|| {
        let store = LogStore::open(dir.path(), LogOptions::default()).expect("reopen after kill");
        cleared.set(cleared.get() + store.cleared_on_open());
        Box::new(store)
    });
    eprintln!(
        "{} acknowledged appends over {CYCLES} kills; {} bytes of unfinished appends cleared",
        acks.len(),
        cleared.get()
    );
}

#[test]
fn acknowledged_appends_survive_sigkill_on_the_sled_store() {
    let dir = tempfile::tempdir().unwrap();
    let location = format!("sled:{}", dir.path().display());
    let from_journal = std::cell::Cell::new(0);
    let acks = kill_cycles(&location, &|| {
        let store =
            SledStore::open(dir.path(), StoreOptions::default()).expect("reopen after kill");
        from_journal.set(from_journal.get() + store.journal_applied());
        Box::new(store)
    });
    // sled is flushed at checkpoints and every half second; a kill before either leaves the
    // acknowledged appends in the journal alone.
    assert!(
        from_journal.get() > 0,
        "no kill left an acknowledged append that sled had not flushed"
    );
    let store = SledStore::open(dir.path(), StoreOptions::default()).unwrap();
    let longest = store.streams().unwrap().iter().map(|(_, v)| v + 1).max();
    assert!(
        longest >= Some(StoreOptions::default().pack_events),
        "the stream holds {longest:?} events: no pack was written"
    );
    eprintln!(
        "{} acknowledged appends over {CYCLES} kills; the stream holds {longest:?} events",
        acks.len()
    );
}
