//! `seeswitch import npz` and `seeswitch ds-windows`, end to end: tiny recordings named after
//! every row of the authors' index, imported by the real binary into a real sled store.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::Arc;

use seeswitch_domain::graph::task_ds_window_datasets;
use seeswitch_server::import::index::parse_index;
use seeswitch_server::import::name::RecordingName;
use seeswitch_server::import::npz::{encode_npz, Compression, GrayFrame, NpzWriter, Recording};
use seeswitch_server::import::study::group_recordings;
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_store::EventStore;
use seeswitch_store_log::{LogOptions, LogStore};

/// `shared/` lies beside the repository (also in CI, where the repo is cloned elsewhere).
const INDEX: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/fixtures/authors-recording-index.csv"
);

fn seeswitch(args: &[&str], dirs: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(args)
        .args(dirs)
        .env("RUST_LOG", "warn")
        .output()
        .expect("running seeswitch")
}

fn import(dir: &Path, store: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(["import", "npz"])
        .arg(dir)
        .arg("--store")
        .arg(store)
        .env("RUST_LOG", "warn")
        .output()
        .expect("running seeswitch import")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `n` samples; frames repeat every 4 samples (blobs dedupe), positions differ per `seed`,
/// and every third recording's quaternions are slightly off unit norm, as the authors' are.
fn tiny(seed: usize, n: usize) -> Recording {
    let scale = if seed.is_multiple_of(3) { 1.004 } else { 1.0 };
    Recording {
        traj: (0..n)
            .map(|i| [seed as f64 * 1e-3, i as f64 * 1e-3, 0.25])
            .collect(),
        ori: (0..n)
            .map(|i| {
                let a = i as f64 * 0.01;
                [a.cos() * scale, a.sin() * scale, 0.0, 0.0]
            })
            .collect(),
        grip: (0..n).map(|i| f64::from(i % 7 == 0)).collect(),
        frames: (0..n)
            .map(|i| GrayFrame {
                width: 8,
                height: 6,
                pixels: (0..48).map(|p| ((i % 4) * 50 + p) as u8).collect(),
            })
            .collect(),
    }
}

/// Writes a recording for every row of the index into `dir`; each initial demonstration is
/// long enough to hold every branch offset of its group. Returns the file names.
fn write_index_folder(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(INDEX)
        .unwrap_or_else(|e| panic!("reading {INDEX}: {e} (shared/ must lie beside the repo)"));
    let rows = parse_index(&text).unwrap();
    let names: Vec<RecordingName> = rows
        .iter()
        .map(|r| RecordingName::parse(&r.filename).unwrap())
        .collect();
    let groups = group_recordings(names.iter().cloned().map(|n| (n, ()))).unwrap();
    let root_len: BTreeMap<String, usize> = groups
        .iter()
        .map(|g| {
            let last = g.branch_offsets().into_iter().max().unwrap_or(0);
            (g.key(), last as usize + 12)
        })
        .collect();
    for (i, name) in names.iter().enumerate() {
        let n = match (name.branch, name.trial) {
            (None, None) => root_len[&name.group()],
            _ => 3 + i % 5,
        };
        let bytes = encode_npz(&tiny(i, n), Compression::Stored).unwrap();
        std::fs::write(dir.join(name.to_string()), bytes).unwrap();
    }
    rows.into_iter().map(|r| r.filename).collect()
}

#[test]
fn importing_the_study_index_gives_72_graphs_and_86_ds_window_datasets() {
    let files = tempfile::tempdir().unwrap();
    let store = tempfile::tempdir().unwrap();
    let names = write_index_folder(files.path());
    assert_eq!(names.len(), 1627);

    let first = import(files.path(), store.path());
    assert!(first.status.success(), "{}", text(&first.stderr));
    let out = text(&first.stdout);
    assert!(out.contains("groups     84 (84 written"), "{out}");

    // Through the binary: one JSON document of every task's datasets.
    let listed = seeswitch(&["ds-windows", "--json", "--store"], &[store.path()]);
    assert!(listed.status.success(), "{}", text(&listed.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&listed.stdout).unwrap();
    assert_eq!(doc["tasks"], 84);
    let study: Vec<&serde_json::Value> = doc["windows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|w| !w["task"].as_str().unwrap().ends_with("_test"))
        .collect();
    assert_eq!(study.len(), 86);
    assert!(study
        .iter()
        .all(|w| w["training_frames"].as_u64() > Some(0) && w["test_rollouts"].as_u64() > Some(0)));

    let verified = seeswitch(&["store", "verify", "--store"], &[store.path()]);
    assert!(verified.status.success(), "{}", text(&verified.stdout));
    assert!(
        text(&verified.stdout).contains("(each rebuilt by replay"),
        "verify folds every imported task: {}",
        text(&verified.stdout)
    );

    // A second import of the same folder writes nothing, and says so.
    let head = |p: &Path| LogStore::open(p, LogOptions::default()).unwrap().head();
    let before = head(store.path());
    let again = import(files.path(), store.path());
    assert!(again.status.success(), "{}", text(&again.stderr));
    assert!(text(&again.stdout).contains("already imported"));
    assert!(text(&again.stdout).contains("events     0 written"));
    assert_eq!(head(store.path()), before);

    // Through the library: 72 study graphs (8 users × 3 modalities × 3 tasks), 86 datasets.
    let events: Arc<dyn EventStore> =
        Arc::new(LogStore::open(store.path(), LogOptions::default()).unwrap());
    let projection = Projection::new(events.clone(), 0);
    let mut study_graphs = 0;
    let mut datasets = 0;
    let mut rollouts = 0;
    for (task, _) in events.streams().unwrap() {
        if task.ends_with("_test") {
            continue;
        }
        let g = projection.graph(&task, AsOf::Latest).unwrap();
        study_graphs += 1;
        datasets += task_ds_window_datasets(&g).len();
        rollouts += g.rollouts().len();
    }
    assert_eq!(study_graphs, 72);
    assert_eq!(datasets, 86);
    assert_eq!(rollouts, 1292);
}

#[test]
fn bad_files_are_named_and_nothing_of_their_group_is_stored() {
    let good = |dir: &Path| {
        for (i, name) in ["ann_kin_wrap.npz", "ann_kin_wrap_trial_0.npz"]
            .iter()
            .enumerate()
        {
            std::fs::write(
                dir.join(name),
                encode_npz(&tiny(i, 5), Compression::Deflated).unwrap(),
            )
            .unwrap();
        }
    };

    // A name outside the grammar.
    let files = tempfile::tempdir().unwrap();
    let store = tempfile::tempdir().unwrap();
    good(files.path());
    std::fs::write(
        files.path().join("ann_foo_wrap.npz"),
        encode_npz(&tiny(7, 5), Compression::Stored).unwrap(),
    )
    .unwrap();
    let out = import(files.path(), store.path());
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("ann_foo_wrap.npz") && err.contains("unknown modality 'foo'"),
        "{err}"
    );
    let s = LogStore::open(store.path(), LogOptions::default()).unwrap();
    assert_eq!(s.head(), 0, "nothing stored");
    drop(s);

    // A mis-shaped array in a second group.
    let files = tempfile::tempdir().unwrap();
    let store = tempfile::tempdir().unwrap();
    good(files.path());
    std::fs::write(
        files.path().join("bob_joy_probe.npz"),
        encode_npz(&tiny(3, 20), Compression::Stored).unwrap(),
    )
    .unwrap();
    let mut w = NpzWriter::new(Compression::Stored);
    w.add_f64("traj", &[2, 4], &[0.0; 8]).unwrap();
    w.add_f64("ori", &[4, 4], &[0.5; 16]).unwrap();
    w.add_f64("grip", &[1, 4], &[0.0; 4]).unwrap();
    w.add_u8("img", &[4, 6, 8], &[0; 192]).unwrap();
    let bad = files.path().join("bob_joy_probe_branch_from_0_at_9.npz");
    std::fs::write(&bad, w.finish().unwrap()).unwrap();
    let out = import(files.path(), store.path());
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("bob_joy_probe_branch_from_0_at_9.npz")
            && err.contains("'traj' has shape [2, 4]"),
        "{err}"
    );
    let s = LogStore::open(store.path(), LogOptions::default()).unwrap();
    assert_eq!(s.stream_version("bob_joy_probe").unwrap(), None);
    assert_eq!(
        s.head(),
        0,
        "every file is checked before anything is written"
    );
}
