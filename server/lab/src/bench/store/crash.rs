//! Kill -9 cycles against the log store: a child `seeswitch store append-loop --store log:DIR`
//! appends in a loop and prints `ACK <position> <event id> <blob digest hex>` after each
//! acknowledged append; it is SIGKILLed after a random 50–400 ms, the store is reopened, and
//! every event ever acknowledged must be at its position, with its id, its blob readable.

use std::collections::BTreeSet;
use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::Context as _;
use rand::Rng as _;
use seeswitch_digest::Digest;
use seeswitch_store::{BlobStore as _, EventStore as _};
use seeswitch_store_log::{LogOptions, LogStore};

use super::{fresh_dir, progress, CrashReport};

/// One acknowledged append as the child reported it.
struct Ack {
    position: u64,
    id: String,
    blob: Digest,
}

/// Parses the child's stdout. Only complete lines count: a line cut short by the kill was
/// never fully printed, so it was not an acknowledgement the child made.
fn parse_acks(out: &[u8]) -> anyhow::Result<Vec<Ack>> {
    let text = String::from_utf8_lossy(out);
    let complete = match text.rfind('\n') {
        Some(i) => &text[..i],
        None => "",
    };
    let mut acks = Vec::new();
    for line in complete.lines() {
        let Some(rest) = line.strip_prefix("ACK ") else {
            continue;
        };
        let parse = || -> Option<Ack> {
            let (position, rest) = rest.split_once(' ')?;
            let (id, blob) = rest.rsplit_once(' ')?;
            Some(Ack {
                position: position.parse().ok()?,
                id: id.to_string(),
                blob: blob.parse().ok()?,
            })
        };
        acks.push(parse().with_context(|| format!("malformed ACK line from the child: {line:?}"))?);
    }
    Ok(acks)
}

/// Whether `ack` survived in `store`: at its position, with its id and its blob readable.
fn present(store: &LogStore, ack: &Ack) -> bool {
    let Ok(events) = store.read_all(ack.position, 1) else {
        return false;
    };
    let Some(e) = events.first() else {
        return false;
    };
    e.position == ack.position
        && e.event.id == ack.id
        && e.event.blob_refs.contains(&ack.blob)
        && matches!(store.get_blob(&ack.blob), Ok(Some(_)))
}

/// Runs `cycles` kill -9 cycles on a fresh store under `dir`.
pub(super) fn run(dir: &Path, cycles: u32) -> anyhow::Result<CrashReport> {
    fresh_dir(dir)?;
    let exe = std::env::current_exe().context("cannot find the seeswitch binary itself")?;
    let store_dir = dir.join("store");
    let mut acks: Vec<Ack> = Vec::new();
    // Positions found missing at any reopen: an event lost once counts once.
    let mut lost = BTreeSet::new();
    let bar = progress(cycles as u64, "log: kill -9 cycles".into());
    for cycle in 0..cycles {
        let stderr_path = dir.join(format!("child-{cycle}.stderr"));
        let stderr = std::fs::File::create(&stderr_path)?;
        let mut child = Command::new(&exe)
            .args(["store", "append-loop", "--store"])
            .arg(format!("log:{}", store_dir.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        let mut stdout = child.stdout.take().context("child stdout")?;
        // Drained on a thread so that a full pipe never blocks the child's acknowledgements.
        let reader = std::thread::spawn(move || {
            let mut buf = Vec::new();
            let _ = stdout.read_to_end(&mut buf);
            buf
        });
        std::thread::sleep(Duration::from_millis(
            rand::thread_rng().gen_range(50..=400),
        ));
        if let Some(status) = child.try_wait()? {
            let _ = reader.join();
            let err = std::fs::read_to_string(&stderr_path).unwrap_or_default();
            anyhow::bail!(
                "`seeswitch store append-loop` exited on its own ({status}) before the kill \
                 (is the subcommand there?): {}",
                err.trim()
            );
        }
        child.kill().context("cannot kill the child")?;
        child.wait()?;
        let out = reader
            .join()
            .map_err(|_| anyhow::anyhow!("the stdout reader panicked"))?;
        let new = parse_acks(&out)?;
        tracing::debug!(cycle, acked = new.len(), "killed the appender");
        acks.extend(new);

        let store = LogStore::open(&store_dir, LogOptions::default())
            .with_context(|| format!("cannot reopen the store after kill {cycle}"))?;
        for a in &acks {
            if !present(&store, a) && lost.insert(a.position) {
                tracing::error!(cycle, position = a.position, id = %a.id, "acknowledged event lost");
            }
        }
        // The next child needs the store's lock.
        drop(store);
        bar.inc(1);
    }
    bar.finish_and_clear();
    tracing::info!(
        cycles,
        acked = acks.len(),
        lost = lost.len(),
        "kill -9 cycles"
    );
    Ok(CrashReport {
        cycles,
        acked: acks.len() as u64,
        lost: lost.len() as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_cut_by_the_kill_is_not_an_ack() {
        let d = Digest::of(b"frame");
        let out = format!("ACK 0 probe-a {d}\nnoise\nACK 1 probe-b {d}\nACK 2 pro");
        let acks = parse_acks(out.as_bytes()).unwrap();
        assert_eq!(acks.len(), 2);
        assert_eq!((acks[1].position, acks[1].id.as_str()), (1, "probe-b"));
        assert_eq!(acks[1].blob, d);
    }

    #[test]
    fn a_malformed_complete_line_is_an_error() {
        assert!(parse_acks(b"ACK x y z\n").is_err());
    }
}
