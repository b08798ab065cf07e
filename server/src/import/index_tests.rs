//! Tests against the authors' recording index (`shared/fixtures/authors-recording-index.csv`).
//!
//! Counting rules: groups are `<user>_<modality>_<task>` of the study tasks (the `*_test`
//! groups are left out); rows with `use=0` count, because `use` labels data quality for the
//! authors' classification experiments, and the paper's 86 DS-window datasets are counted
//! before it excludes 7 of them. With `use=1` rows only there would be 29 groups and 35 windows.
use std::collections::BTreeMap;

use crate::import::index::{parse_index, IndexRow};
use crate::import::name::{Modality, RecordingName};
use crate::import::npz::{decode_npz, encode_npz, Compression, GrayFrame, Recording};
use crate::import::study::{group_recordings, TaskGroup};

const INDEX: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/fixtures/authors-recording-index.csv"
);

fn rows() -> Vec<IndexRow> {
    let text = std::fs::read_to_string(INDEX)
        .unwrap_or_else(|e| panic!("reading {INDEX}: {e} (shared/ must lie beside the repo)"));
    parse_index(&text).unwrap()
}

fn names(rows: &[IndexRow]) -> Vec<RecordingName> {
    rows.iter()
        .map(|r| RecordingName::parse(&r.filename).unwrap())
        .collect()
}

fn windows_total<T>(groups: &[TaskGroup<T>]) -> usize {
    groups.iter().map(|g| g.ds_windows(10).len()).sum()
}

#[test]
fn index_gives_72_study_groups_and_86_ds_windows() {
    let rows = rows();
    assert_eq!(rows.len(), 1627);
    let names = names(&rows);
    let groups = group_recordings(names.iter().cloned().map(|n| (n, ()))).unwrap();
    let study: Vec<&TaskGroup<()>> = groups.iter().filter(|g| g.is_study()).collect();
    assert_eq!(groups.len() - study.len(), 12, "the *_test groups");

    // 8 users × 3 modalities × 3 tasks, each exactly once.
    let mut users: BTreeMap<&str, usize> = BTreeMap::new();
    for g in &study {
        *users.entry(g.user.as_str()).or_default() += 1;
    }
    assert_eq!(study.len(), 72);
    assert_eq!(users.len(), 8);
    assert!(users.values().all(|&n| n == 9), "{users:?}");
    for m in [Modality::Kin, Modality::Joy, Modality::Gst] {
        assert_eq!(study.iter().filter(|g| g.modality == m).count(), 24);
    }

    // The paper's 7 skill variants per user and modality: peg 2 + probe 3 + wrap 2 = 168 demos.
    let demos: usize = study.iter().map(|g| g.parts.len()).sum();
    assert_eq!(demos, 168);
    assert!(study
        .iter()
        .all(|g| g.parts[1..].iter().all(|p| p.parent == Some(0))));
    let rollouts: usize = study
        .iter()
        .flat_map(|g| &g.parts)
        .map(|p| p.trials.len())
        .sum();
    let study_rows = names.iter().filter(|n| n.is_study_task()).count();
    assert_eq!(
        rollouts,
        study_rows - 168,
        "every other study row is a rollout"
    );
    assert_eq!(rollouts, 1292);

    let study_windows: usize = study.iter().map(|g| g.ds_windows(10).len()).sum();
    assert_eq!(study_windows, 86);

    // Variants, all measured: clustering per parent part is the same (every parent is part 0);
    // the older `_branch_at_` spelling does not occur, so with or without it is the same.
    let per_parent: usize = study
        .iter()
        .map(|g| {
            let mut by_parent: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
            for p in &g.parts[1..] {
                by_parent
                    .entry(p.parent.unwrap_or(0))
                    .or_default()
                    .push(p.offset);
            }
            by_parent
                .values()
                .map(|o| seeswitch_domain::graph::windows::cluster_offsets(o, 10).len())
                .sum::<usize>()
        })
        .sum();
    assert_eq!(per_parent, 86);
    assert!(names
        .iter()
        .all(|n| n.branch.is_none_or(|b| b.parent.is_some())));

    // With `use=1` rows only: 29 groups, 35 windows.
    let used = group_recordings(
        rows.iter()
            .zip(&names)
            .filter(|(r, n)| r.used && n.is_study_task())
            .map(|(_, n)| (n.clone(), ())),
    )
    .unwrap();
    assert_eq!((used.len(), windows_total(&used)), (29, 35));
}

fn tiny_recording(seed: usize) -> Recording {
    let n = 5;
    Recording {
        traj: (0..n).map(|i| [seed as f64, i as f64, 0.25]).collect(),
        ori: (0..n).map(|_| [1.0, 0.0, 0.0, 0.0]).collect(),
        grip: (0..n).map(|i| f64::from(i % 2 == 0)).collect(),
        frames: (0..n)
            .map(|i| GrayFrame {
                width: 8,
                height: 6,
                pixels: (0..48).map(|p| ((seed + i + p) % 256) as u8).collect(),
            })
            .collect(),
    }
}

/// A group's shape: per part, its file name, parent, offset and trial numbers.
type Shape = Vec<(String, Option<usize>, u32, Vec<u32>)>;

fn shape<T>(g: &TaskGroup<T>) -> Shape {
    g.parts
        .iter()
        .map(|p| {
            (
                p.name.to_string(),
                p.parent,
                p.offset,
                p.trials.iter().map(|t| t.n).collect(),
            )
        })
        .collect()
}

#[test]
fn every_indexed_recording_round_trips_through_npz_files() {
    let rows = rows();
    let dir = tempfile::tempdir().unwrap();
    for (i, r) in rows.iter().enumerate() {
        let c = if i % 2 == 0 {
            Compression::Stored
        } else {
            Compression::Deflated
        };
        std::fs::write(
            dir.path().join(&r.filename),
            encode_npz(&tiny_recording(i), c).unwrap(),
        )
        .unwrap();
    }
    let seeds: BTreeMap<&str, usize> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| (r.filename.as_str(), i))
        .collect();

    let mut decoded = Vec::new();
    for entry in std::fs::read_dir(dir.path()).unwrap() {
        let entry = entry.unwrap();
        let file_name = entry.file_name().into_string().unwrap();
        let rec = decode_npz(&std::fs::read(entry.path()).unwrap()).unwrap();
        assert_eq!(
            rec,
            tiny_recording(seeds[file_name.as_str()]),
            "{file_name}"
        );
        decoded.push((RecordingName::parse(&file_name).unwrap(), rec));
    }
    assert_eq!(decoded.len(), 1627);
    let from_files = group_recordings(decoded).unwrap();
    let from_index = group_recordings(names(&rows).into_iter().map(|n| (n, ()))).unwrap();
    let a: Vec<(String, Shape)> = from_files.iter().map(|g| (g.key(), shape(g))).collect();
    let b: Vec<(String, Shape)> = from_index.iter().map(|g| (g.key(), shape(g))).collect();
    assert_eq!(a, b);
    // Each part carries its own decoded recording.
    let g = from_files
        .iter()
        .find(|g| g.key() == "jan_kin_probe")
        .unwrap();
    let seed = seeds["jan_kin_probe_branch_from_0_at_32_trial_2.npz"];
    assert_eq!(g.parts[2].trials[2].item.traj[0][0], seed as f64);
}
