//! LeRobot datasets as robot-learning users read them: a task taught and executed through
//! the served binary — a demonstration, a recovery taught at an anomaly (a Branch) and the
//! rollouts — exported by `seeswitch export lerobot` from the stopped store, then read back
//! with pyarrow (`tests/lerobot/check_dataset.py`): the frame count, shapes and episode
//! boundaries the store holds.

mod common;

use std::path::Path;
use std::process::Command;

use common::kinematic::{open, robot, teach_peg, teach_recovery};
use common::lerobot::{assert_matches_store, check, export_and_check};
use common::process::{add_principal, bin, free_port, serve};
use seeswitch_client::{Answer, Endpoint, Executor, Supervisor, TeachClient};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_exported_task_reads_back_with_the_stores_episodes_frames_and_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let port = free_port();
    let mut server = serve(&store, port, &[]);
    let at = |token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    teach_peg(&at(&teacher)).await;
    // A scene it was not taught: an anomaly, which the teacher answers with a Branch.
    let supervisor = Supervisor::start(&at(&teacher), "peg", |_: &_| Answer::Branch)
        .await
        .unwrap();
    let mut exec = Executor::connect(&at(&robot_token)).await.unwrap();
    let run = exec.run(open("run-1"), &mut robot(1), 200).await.unwrap();
    supervisor.stop().await.unwrap();
    let (anomaly, t, ..) = run.anomaly.expect("the new scene is an anomaly");
    // The recovery, demonstrated from where the robot stood.
    let mut teach = TeachClient::connect(&at(&teacher)).await.unwrap();
    teach_recovery(&mut teach, anomaly, t).await;
    assert!(server.terminate().success());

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
