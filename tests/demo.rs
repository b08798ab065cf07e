//! The main job end to end: `seeswitch demo` as a user runs it — server on an embedded store,
//! the MuJoCo arm, the real Switcher, gRPC on loopback — for both lessons, peg pick (`l_A`,
//! then `l_B`) and probe measure (door open, then closed). Asserts the branch taken in every
//! run, task success, and the session MCAPs it writes; then, on its store, each task as a
//! LeRobot dataset (read back by pyarrow) and `eval ds-windows`.

mod common;

use std::process::Command;

#[test]
fn the_demo_teaches_meets_an_anomaly_branches_and_then_picks_the_right_branch() {
    let out = tempfile::tempdir().unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(["demo", "--out"])
        .arg(out.path())
        .env("RUST_LOG", "warn")
        .status()
        .expect("seeswitch runs");
    let summary: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.path().join("summary.json")).expect("the demo writes summary.json"),
    )
    .unwrap();
    let failed: Vec<&serde_json::Value> = summary["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["ok"] != true)
        .collect();
    assert!(failed.is_empty(), "failed checks: {failed:?}");
    assert!(status.success(), "the demo exits non-zero: {summary}");

    let runs = summary["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 8, "four runs per lesson, two lessons");
    let run = |name: &str| {
        runs.iter()
            .find(|r| r["run"] == name)
            .unwrap_or_else(|| panic!("no run {name}"))
    };
    for (task, taught, novel) in [
        ("peg-pick", "lA", "lB"),
        ("probe-measure", "door-open", "door-closed"),
    ] {
        assert_eq!(run(&format!("{task}-1-{taught}"))["success"], true);
        assert!(!run(&format!("{task}-2-{novel}"))["anomaly"].is_null());
        let stays = run(&format!("{task}-3-{taught}"));
        assert_eq!(stays["success"], true);
        assert_eq!(stays["switches"].as_array().unwrap().len(), 0, "{stays}");
        assert_eq!(stays["final_part"], "s0b");
        let switches = run(&format!("{task}-4-{novel}"));
        assert_eq!(switches["success"], true);
        assert_eq!(switches["final_part"], "s1", "{switches}");
        assert_eq!(switches["switches"].as_array().unwrap().len(), 1);
    }

    // Every run says how many anomalies it raised and how long its robot waited for the
    // first directive; the summary gives the median wait.
    for r in runs {
        assert!(r["anomalies"].is_u64(), "{r}");
        assert!(
            r["first_directive_ms"].as_f64().is_some_and(|ms| ms > 0.0),
            "{r}"
        );
    }
    assert!(summary["session_start_ms_p50"]
        .as_f64()
        .is_some_and(|ms| ms > 0.0));

    // A retraining's classifier names its frames' tokens by digest: its own bytes and event
    // stay under 1 MiB, and a retraining adds token blobs for its new frames only.
    let growth = &summary["store_growth_per_retrain"];
    assert!(
        growth["retrainings"].as_u64().is_some_and(|n| n >= 2),
        "{growth}"
    );
    assert!(
        growth["classifier_and_event_bytes"]
            .as_u64()
            .is_some_and(|b| b < 1 << 20),
        "{growth}"
    );

    // Every session as MCAP, with its frames.
    for r in runs {
        let path = out.path().join(r["mcap"].as_str().unwrap());
        let bytes = std::fs::read(&path).unwrap();
        let images = mcap::MessageStream::new(&bytes)
            .unwrap()
            .filter(|m| m.as_ref().unwrap().channel.topic == "/eye_in_hand/image")
            .count();
        assert!(images > 0, "{} has no frames", path.display());
    }
    assert!(out.path().join("eye-in-hand.png").is_file());

    // The store the demo left verifies: every blob a retraining's event references (its
    // classifier, the token blobs it names) is there and matches its digest.
    let store = out.path().join("store");
    let verify = common::seeswitch(&["store", "verify", "--store", store.to_str().unwrap()]);
    assert!(verify.contains("OK: no faults"), "{verify}");

    // Each lesson's task as a LeRobot dataset, read back by pyarrow: an episode per
    // recording of the store (demonstration, recovery, every run's rollout), frame for frame.
    for task in ["peg-pick", "probe-measure"] {
        let dataset = out.path().join(format!("lerobot-{task}"));
        let summary = common::lerobot::export_and_check(&store, task, &dataset);
        common::lerobot::assert_matches_store(&summary, &store, task);
        let kinds: Vec<&str> = summary["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["kind"].as_str().unwrap())
            .collect();
        assert!(kinds.contains(&"recovery"), "{task}: {summary}");
        assert!(kinds.contains(&"rollout"), "{task}: {summary}");
    }

    // Every session the demo recorded replays offline bit for bit at its own version; the
    // changed scene's run that took the recovery, replayed as of the graph its anomaly was
    // met on (before the recovery was taught), meets the anomaly again.
    let replay = |args: &[&str]| -> Vec<serde_json::Value> {
        let mut all = vec!["replay", "--json", "--store", store.to_str().unwrap()];
        all.extend_from_slice(args);
        common::seeswitch(&all)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    for (task, novel) in [("peg-pick", "lB"), ("probe-measure", "door-closed")] {
        let lines = replay(&["--all-sessions", "--task", task]);
        let total = lines.last().unwrap();
        assert_eq!(total["sessions"], 4, "{total}");
        assert_eq!(total["changed_decisions"], 0, "{total}");
        assert_eq!(total["identical_steps"], total["steps"], "{total}");
        let session = |name: String| {
            lines
                .iter()
                .find(|l| l["session"] == name && l["steps"].is_u64())
                .unwrap_or_else(|| panic!("no replay of {name}: {lines:?}"))
                .clone()
        };
        let met = session(format!("{task}-2-{novel}"));
        let before = met["recorded_version"].to_string();
        let name = format!("{task}-4-{novel}");
        let then = replay(&["--session", &name, "--as-of", &before]);
        let then = then.last().unwrap();
        assert_eq!(then["course_changed"], true, "{then}");
        let course = then["replayed_course"].as_array().unwrap();
        assert!(
            course[0].as_str().unwrap().starts_with("anomaly on s0"),
            "{name} as of v{before}: {then}"
        );
    }

    // `eval teaching` on it: each lesson's first demonstration and recovery, with their
    // duration, path length and SPARC, per modality.
    let teaching = out.path().join("teaching");
    common::seeswitch(&[
        "eval",
        "teaching",
        "--store",
        store.to_str().unwrap(),
        "--out",
        teaching.to_str().unwrap(),
    ]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(teaching.join("teaching.json")).unwrap()).unwrap();
    let all: u64 = report["per_modality"]
        .as_object()
        .unwrap()
        .values()
        .map(|m| m["demonstrations"].as_u64().unwrap())
        .sum();
    assert_eq!(all, 4, "two demonstrations per lesson: {report}");
    for m in report["per_modality"].as_object().unwrap().values() {
        assert!(m["duration_s"]["mean"].as_f64().unwrap() > 1.0, "{m}");
        assert!(m["sparc"]["mean"].as_f64().unwrap() < 0.0, "{m}");
    }

    // `eval ds-windows` on the store the demo left: one DS window per lesson, its two
    // successors each with a labelled rollout (runs 3 and 4), trained on the demonstrations.
    let eval = out.path().join("eval");
    let stdout = common::seeswitch(&[
        "eval",
        "ds-windows",
        "--shots",
        "1",
        "--splits",
        "2",
        "--heads",
        "mean,attn",
        "--store",
        store.to_str().unwrap(),
        "--out",
        eval.to_str().unwrap(),
    ]);
    assert!(stdout.contains("mean-shuffled"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(eval.join("ds-windows.json")).unwrap()).unwrap();
    let datasets = report["datasets"].as_array().unwrap();
    assert_eq!(datasets.len(), 2, "one DS window per lesson: {report}");
    let fraction = |v: &serde_json::Value| (0.0..=1.0).contains(&v.as_f64().expect("a number"));
    for d in datasets {
        assert_eq!(d["classes"].as_array().unwrap().len(), 2, "{d}");
        // The taught scene's branch continues the root recording.
        assert_eq!(d["root"], "s0b", "{d}");
        let rollouts = d["rollouts"].as_array().unwrap();
        assert!(rollouts.iter().all(|n| n.as_u64() == Some(1)), "{d}");
        // 2 heads + the shuffled control, at one shot.
        let branch = d["branch"].as_array().unwrap();
        assert_eq!(branch.len(), 3, "{d}");
        for b in branch {
            assert!(
                [
                    "accuracy_whole",
                    "accuracy_aligned",
                    "balanced_whole",
                    "balanced_aligned"
                ]
                .iter()
                .all(|k| fraction(&b[*k])),
                "{b}"
            );
        }
        for x in d["anomaly"].as_array().unwrap() {
            assert!(fraction(&x["accuracy"]), "{x}");
        }
    }
    for eas in report["eas"].as_array().unwrap() {
        assert!(
            fraction(&eas["eas_whole"]) && fraction(&eas["eas_aligned"]),
            "{eas}"
        );
    }
    // A 320-px panel per shot count (one here) and one for anomaly detection.
    for png in ["ds-windows.png", "ds-windows-aligned.png"] {
        let plot = image::open(eval.join(png)).unwrap();
        assert_eq!((plot.width(), plot.height()), (640, 340), "{png}");
    }
}
