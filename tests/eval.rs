//! `seeswitch eval growing-classes` end to end at a small size: the real simulator, the real
//! DINOv2 backbone, the real heads. With one demonstration per class, the paper's `mean` (as
//! the authors run it, on test executions that are repeats, not copies) must decide far above
//! chance; the same head trained on shuffled labels must stay near chance. The
//! baselines run too (AEGP for a few epochs only: a debug build trains it slowly), to show
//! their rows are there. (`eval ds-windows` runs on the demo's store, in `tests/demo.rs`.)

mod common;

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
    let stdout = common::seeswitch(&[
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
        "mean,keypoint,aegp",
        "--aegp-epochs",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("mean-shuffled"), "{stdout}");

    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("growing-classes.json")).unwrap()).unwrap();
    assert_eq!(report["order"].as_array().unwrap().len(), 4);
    // Every test execution is a repeat: its camera re-seated by up to 0.4 mm / 0.004 rad.
    assert_eq!(
        report["test_variation"]["camera_jitter"], 0.0004,
        "{report}"
    );
    // Chance is 1/2 and 1/4; this run gave 0.92 and 0.79 (a paper head, gray, on repeats
    // re-seated by up to a pixel: growing-classes.md has it at 64–70 % over 8 classes).
    assert!(accuracy(&report, "mean", 2) >= 0.75, "{report}");
    assert!(accuracy(&report, "mean", 4) >= 0.6, "{report}");
    assert!(accuracy(&report, "mean-shuffled", 4) <= 0.6, "{report}");
    for baseline in ["keypoint", "aegp"] {
        let acc = accuracy(&report, baseline, 4);
        assert!((0.0..=1.0).contains(&acc), "{baseline}: {acc}");
        assert!(stdout.contains(baseline), "{stdout}");
    }
    assert_eq!(report["aegp_epochs"], 20);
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
