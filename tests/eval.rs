//! `seeswitch eval growing-classes` and `eval ds-windows` end to end at a small size: the
//! real simulator, the real DINOv2 backbone, the real heads. With one demonstration per class,
//! `mean` must decide far above chance; the same head trained on shuffled labels must stay
//! near chance.

use std::process::Command;

use serde_json::Value;

fn accuracy(report: &Value, head: &str, classes: u64) -> f64 {
    report["results"]
        .as_array()
        .expect("results")
        .iter()
        .find(|r| r["head"] == head && r["classes"] == classes)
        .unwrap_or_else(|| panic!("no result for {head} at {classes} classes"))["frame_accuracy"]
        .as_f64()
        .expect("a number")
}

#[test]
fn growing_classes_small_run_is_far_above_chance_and_its_shuffled_control_is_not() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let run = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args([
            "eval",
            "growing-classes",
            "--seed",
            "3",
            "--executions",
            "2",
            "--frames",
            "3",
            "--min-classes",
            "2",
            "--max-classes",
            "4",
            "--heads",
            "mean,keypoint",
            "--out",
        ])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .expect("running seeswitch eval");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("mean-shuffled"), "{stdout}");

    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("growing-classes.json")).unwrap()).unwrap();
    assert_eq!(report["order"].as_array().unwrap().len(), 4);
    // Chance is 1/2 and 1/4.
    assert!(accuracy(&report, "mean", 2) >= 0.9, "{report}");
    assert!(accuracy(&report, "mean", 4) >= 0.9, "{report}");
    assert!(accuracy(&report, "mean-shuffled", 4) <= 0.6, "{report}");
    let kp = accuracy(&report, "keypoint", 4);
    assert!((0.0..=1.0).contains(&kp));
    // 4 classes × 2 executions × 3 frames were decided per head at k = 4.
    let frames: u64 = report["results"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["head"] == "mean" && r["classes"] == 4)
        .flat_map(|r| r["per_class"].as_array().unwrap().clone())
        .map(|c| c["frames"].as_u64().unwrap())
        .sum();
    assert_eq!(frames, 24);

    let plot = image::open(out.join("growing-classes.png")).unwrap();
    assert_eq!((plot.width(), plot.height()), (760, 480));
    assert!(image::open(out.join("states.png")).is_ok());
}

/// `seeswitch eval ds-windows` end to end on a small store the real execution path made:
/// the demo (server, simulator, gRPC) with one repeat of each scene, so each class of the
/// peg-pick DS has labelled rollouts. Every number must be a fraction, the JSON and both
/// histograms written, and the shuffled control reported.
#[test]
fn ds_windows_eval_on_a_small_demo_store_writes_its_numbers_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let demo = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args(["demo", "--repeat", "1", "--store"])
        .arg(&store)
        .arg("--out")
        .arg(dir.path().join("demo"))
        .env("RUST_LOG", "warn")
        .output()
        .expect("running seeswitch demo");
    assert!(
        demo.status.success(),
        "{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    let out = dir.path().join("eval");
    let run = Command::new(env!("CARGO_BIN_EXE_seeswitch"))
        .args([
            "eval",
            "ds-windows",
            "--shots",
            "1,2",
            "--splits",
            "2",
            "--heads",
            "mean,attn",
            "--store",
        ])
        .arg(&store)
        .arg("--out")
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .expect("running seeswitch eval ds-windows");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("mean-shuffled"), "{stdout}");

    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("ds-windows.json")).unwrap()).unwrap();
    let datasets = report["datasets"].as_array().unwrap();
    assert_eq!(datasets.len(), 1, "peg pick has one DS window: {report}");
    let d = &datasets[0];
    assert_eq!(d["classes"].as_array().unwrap().len(), 2, "{d}");
    // The taught scene's branch continues the root recording.
    assert_eq!(d["root"], "s0b", "{d}");
    // Runs 3 and 4, then one repeat of each scene; runs 1 and 2 met no DS. A repeat is
    // labelled with what it executed, which a wrong decision on a varied scene may change.
    let per_class: Vec<u64> = d["rollouts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap())
        .collect();
    assert_eq!(per_class.iter().sum::<u64>(), 4, "{d}");
    assert!(per_class.iter().all(|&n| n >= 1), "{d}");
    let fraction = |v: &Value| (0.0..=1.0).contains(&v.as_f64().expect("a number"));
    for b in d["branch"].as_array().unwrap() {
        assert!(
            fraction(&b["accuracy_whole"]) && fraction(&b["accuracy_aligned"]),
            "{b}"
        );
    }
    // 2 heads + the shuffled control at 1 shot, 2 heads at 2 shots.
    assert_eq!(d["branch"].as_array().unwrap().len(), 5, "{d}");
    for x in d["anomaly"].as_array().unwrap() {
        assert!(fraction(&x["accuracy"]), "{x}");
        assert!(x["in_frames"].as_u64().unwrap() > 0 && x["ood_frames"].as_u64().unwrap() > 0);
    }
    let eas = &report["eas"][0];
    assert_eq!(eas["task"], "peg-pick");
    // Six sessions stored a rollout; the one the user branched did not finish Done.
    assert_eq!(eas["rollouts"], 6, "{eas}");
    assert!(
        fraction(&eas["eas_whole"]) && fraction(&eas["eas_aligned"]),
        "{eas}"
    );
    assert!(
        eas["eas_aligned"].as_f64() <= eas["task_success"].as_f64(),
        "{eas}"
    );
    for png in ["ds-windows.png", "ds-windows-aligned.png"] {
        let plot = image::open(out.join(png)).unwrap();
        assert_eq!((plot.width(), plot.height()), (960, 340));
    }
}
