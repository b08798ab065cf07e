//! `seeswitch export lerobot` as a user runs it, and the dataset read back by pyarrow
//! (`tests/lerobot/check_dataset.py`, in the venv `.ci/setup.sh` makes, `.deps/mcaptools`),
//! compared with what the store holds.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_store::EventStore;
use seeswitch_store_log::{LogOptions, LogStore};

/// Exports `task` of the stopped `store` to `out` with the binary, and what the checker
/// read from it (its JSON summary).
pub fn export_and_check(store: &Path, task: &str, out: &Path) -> serde_json::Value {
    let said = super::process::run_ok(
        Command::new(super::process::bin())
            .args(["export", "lerobot", "--store"])
            .arg(store)
            .args(["--task", task, "--out"])
            .arg(out),
    );
    assert!(said.contains("episodes"), "{said}");
    check(out)
}

/// What `tests/lerobot/check_dataset.py` reads from the dataset at `dataset`.
pub fn check(dataset: &Path) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".deps/mcaptools/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run .ci/setup.sh (it installs pyarrow)",
        python.display()
    );
    let out = Command::new(python)
        .arg(root.join("tests/lerobot/check_dataset.py"))
        .arg(dataset)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "pyarrow refused the dataset:\n{stderr}"
    );
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap()
}

/// Every recording of `task` in `store` (the graph folded from its log) and its length.
pub fn recordings(store: &Path, task: &str) -> BTreeMap<String, u64> {
    let events: Arc<dyn EventStore> =
        Arc::new(LogStore::open(store, LogOptions::default()).unwrap());
    let graph = Projection::new(events, 0)
        .graph(task, AsOf::Latest)
        .unwrap();
    graph
        .recordings()
        .iter()
        .map(|(id, r)| (id.as_str().to_string(), u64::from(r.len)))
        .collect()
}

/// The dataset's episodes are the store's recordings, one each, frame for frame, and its
/// frame count is theirs.
pub fn assert_matches_store(summary: &serde_json::Value, store: &Path, task: &str) {
    let held = recordings(store, task);
    let episodes = summary["episodes"].as_array().unwrap();
    let exported: BTreeMap<String, u64> = episodes
        .iter()
        .map(|e| {
            let id = e["recording"].as_str().unwrap().to_string();
            (id, e["length"].as_u64().unwrap())
        })
        .collect();
    assert_eq!(
        exported.len(),
        episodes.len(),
        "a recording twice: {summary}"
    );
    assert_eq!(exported, held, "{summary}");
    assert_eq!(summary["total_frames"], held.values().sum::<u64>());
    assert_eq!(episodes[0]["kind"], "demonstration", "{summary}");
    assert_eq!(summary["fps"], 20);
}
