//! LeRobot datasets as robot-learning users read them: a task taught and executed through
//! the served binary — a demonstration, a recovery taught at an anomaly (a Branch) and the
//! rollouts — exported by `seeswitch export lerobot` from the stopped store, then read back
//! with pyarrow (`tests/lerobot/check_dataset.py`): the frame count, shapes and episode
//! boundaries the store holds.

mod common;

use std::path::Path;
use std::process::Command;

use common::branched::branched_session;
use common::kinematic::teach_recovery;
use common::lerobot::{assert_matches_store, check, export_and_check};
use common::process::{bin, run_ok};
use seeswitch_client::TeachClient;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_exported_task_reads_back_with_the_stores_episodes_frames_and_shapes() {
    let mut b = branched_session().await;
    let (anomaly, t, ..) = b.run.anomaly.clone().unwrap();
    // The recovery, demonstrated from where the robot stood.
    let mut teach = TeachClient::connect(&b.at(&b.teacher)).await.unwrap();
    teach_recovery(&mut teach, anomaly, t).await;
    // Through the running server (History.Export), as the teacher.
    let served = b.dir.path().join("peg-served");
    let said = run_ok(
        Command::new(bin())
            .args([
                "export",
                "lerobot",
                "--task",
                "peg",
                "--server",
                &b.url(),
                "--token",
            ])
            .arg(&b.teacher)
            .arg("--out")
            .arg(&served),
    );
    assert!(said.contains("files"), "{said}");
    assert!(b.server.terminate().success());
    let (dir, store) = (&b.dir, b.store.clone());
    let from_server = check(&served);
    assert_matches_store(&from_server, &store, "peg");

    let out = dir.path().join("peg-lerobot");
    let summary = export_and_check(&store, "peg", &out);
    assert_matches_store(&summary, &store, "peg");
    let episodes = summary["episodes"].as_array().unwrap();
    let kinds: Vec<&str> = episodes
        .iter()
        .map(|e| e["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["demonstration", "rollout", "recovery"], "{summary}");
    assert_eq!(
        episodes[0]["length"], 40,
        "the demonstration's 40 samples: {summary}"
    );
    assert_eq!(episodes[0]["actor"], "teacher:alice", "{summary}");
    assert_eq!(episodes[1]["actor"], "robot:fr3/arm-1", "{summary}");
    assert_eq!(
        episodes[2]["length"], 30,
        "the recovery's 30 samples: {summary}"
    );
    assert_eq!(episodes[2]["part"], "s1", "{summary}");
    assert_eq!(summary["image_shape"].as_array().unwrap().len(), 3);
    assert_eq!(summary["tasks"].as_array().unwrap().len(), 1, "{summary}");
    assert_eq!(from_server["episodes"], summary["episodes"]);

    // Again into the same directory: the earlier export of the task is replaced.
    let again = export_and_check(&store, "peg", &out);
    assert_eq!(again["episodes"], summary["episodes"]);

    // Refused: a directory holding something else, a task the store lacks.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let refused = export(&store, "peg", &other);
    assert!(refused.contains("not empty"), "{refused}");
    assert_eq!(
        std::fs::read_to_string(other.join("notes.txt")).unwrap(),
        "mine"
    );
    let refused = export(&store, "no-such-task", &dir.path().join("none"));
    assert!(refused.contains("no task 'no-such-task'"), "{refused}");
    assert!(!dir.path().join("none").exists());
    // The dataset is still whole after the refusals.
    check(&out);
}

/// `export lerobot` that must fail: what it said on stderr.
fn export(store: &Path, task: &str, out: &Path) -> String {
    let said = Command::new(bin())
        .args(["export", "lerobot", "--store"])
        .arg(store)
        .args(["--task", task, "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(!said.status.success(), "{said:?}");
    String::from_utf8_lossy(&said.stderr).into_owned()
}
