//! MCAP as other tools read it: a session executed through the served binary, exported by
//! `seeswitch export mcap` from the stopped store (the session, then the whole task), then
//! read by the official Python `mcap`
//! reader, Foxglove's protobuf schemas and Rerun (`tests/mcap/check_export.py`, in the venv
//! `.ci/setup.sh` installs them into, `.deps/mcaptools`).

mod common;

use std::path::Path;
use std::process::Command;

use common::branched::branched_session;
use common::process::{bin, run_ok};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_exported_session_and_task_read_as_images_poses_transforms_and_logs_on_one_clock() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tools = root.join(".deps/mcaptools/bin");
    assert!(
        tools.join("python").is_file(),
        "{} is missing: run .ci/setup.sh (it installs the MCAP readers)",
        tools.display()
    );
    let mut b = branched_session().await;
    let raised = b.run.anomaly.clone().unwrap();
    // Through the running server (History.Export) as a teacher; a robot may not.
    let served = b.dir.path().join("run-1-served.mcap");
    let from_server = ["--server", &b.url(), "--token", &b.teacher];
    fetched(
        &[&["--session", "run-1"], &from_server[..]].concat(),
        &served,
    );
    let refused = Command::new(bin())
        .args([
            "export",
            "mcap",
            "--session",
            "run-1",
            "--server",
            &b.url(),
            "--token",
            &b.robot,
        ])
        .arg("--out")
        .arg(b.dir.path().join("refused.mcap"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("may not call"));
    assert!(b.server.terminate().success());
    let (dir, store) = (&b.dir, &b.store);

    // The session alone, then the whole task: its events, the demonstration's 40 samples
    // on the teaching topics, and the session.
    let offline = dir.path().join("run-1.mcap");
    let session = check(store, &["--session", "run-1"], &offline);
    // The server wrote the same file.
    assert_eq!(
        std::fs::read(&served).unwrap(),
        std::fs::read(&offline).unwrap()
    );
    let topics = &session["per_topic"];
    let steps = topics["/seeswitch/steps"].as_u64().unwrap();
    assert!(steps > raised.1 as u64, "{session}");
    for topic in [
        "/eye_in_hand/image",
        "/robot/pose",
        "/tf",
        "/robot/gripper",
        "/seeswitch/decisions",
    ] {
        assert_eq!(topics[topic], steps, "{topic}: {session}");
    }
    assert_eq!(topics["/seeswitch/anomalies"], 1, "{session}");
    // The camera's intrinsics, once, as the robot opened the session with them.
    assert_eq!(topics["/eye_in_hand/calibration"], 1, "{session}");
    assert_eq!(
        session["schemas"]["/eye_in_hand/calibration"],
        "foxglove.CameraCalibration"
    );
    assert!(topics.get("/teaching/image").is_none(), "{session}");
    assert_eq!(
        session["schemas"]["/eye_in_hand/image"],
        "foxglove.CompressedImage"
    );
    // Rerun shows the image topic as an image (the checker has refused raw blobs already).
    let image = session["rerun"]["/eye_in_hand/image"].as_array().unwrap();
    assert!(image.contains(&"EncodedImage:blob".into()), "{session}");
    // ... and the calibration as the camera's pinhole.
    let pinhole = session["rerun"]["/eye_in_hand/calibration"]
        .as_array()
        .unwrap();
    assert!(
        pinhole.contains(&"Pinhole:image_from_camera".into()),
        "{session}"
    );

    let task = check(store, &["--task", "peg"], &dir.path().join("peg.mcap"));
    let topics = &task["per_topic"];
    assert_eq!(topics["/teaching/image"], 40, "{task}");
    assert_eq!(topics["/teaching/pose"], 40, "{task}");
    assert_eq!(topics["/eye_in_hand/image"], steps, "{task}");
    // Created, demonstrated, the anomaly raised, the rollout recorded.
    assert!(topics["/seeswitch/task"].as_u64().unwrap() >= 4, "{task}");
}

/// `export mcap` with `args` (what, and where from) to `out`, which the binary must write.
fn fetched(args: &[&str], out: &Path) {
    let said = run_ok(
        Command::new(bin())
            .args(["export", "mcap"])
            .args(args)
            .arg("--out")
            .arg(out),
    );
    assert!(said.contains("files"), "{said}");
}

/// Exports `what` (`--session S` or `--task T`) of the stopped `store` to `mcap` with the
/// binary, and what the MCAP readers found in it (`tests/mcap/check_export.py`).
fn check(store: &Path, what: &[&str], mcap: &Path) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tools = root.join(".deps/mcaptools/bin");
    let said = run_ok(
        Command::new(bin())
            .args(["export", "mcap", "--store"])
            .arg(store)
            .args(what)
            .arg("--out")
            .arg(mcap),
    );
    assert!(said.contains("frames"), "{said}");
    let out = Command::new(tools.join("python"))
        .arg(root.join("tests/mcap/check_export.py"))
        .arg(mcap)
        .arg(tools.join("rerun"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the MCAP readers refused it:\n{stderr}"
    );
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap()
}
