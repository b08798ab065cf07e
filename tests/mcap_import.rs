//! `seeswitch import mcap`: ROS 2 bags and a Foxglove recording written by Python's
//! `mcap-ros2-support` and `mcap-protobuf-support` (`tests/mcap/make_bag.py`, not this
//! project's code) import as demonstrations whose frames and poses are what was written —
//! into a stopped server's store, and through a served binary as the token's principal; bad
//! files are refused with a message and write nothing.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use common::process::{add_principal, bin, free_port, run_ok, serve};
use seeswitch_domain::graph::{Modality, Sample, TaskGraph};
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_server::recording_blobs::read_samples;
use seeswitch_store::{BlobStore, EventStore};
use seeswitch_store_log::{LogOptions, LogStore};

/// Writes `make_bag.py`'s `variant` into `dir`.
fn bag(dir: &Path, variant: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".deps/mcaptools/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run .ci/setup.sh (it installs the MCAP tools)",
        python.display()
    );
    let out = dir.join(format!("{variant}.mcap"));
    run_ok(
        Command::new(python)
            .arg(root.join("tests/mcap/make_bag.py"))
            .arg(&out)
            .arg(variant),
    );
    out
}

/// `seeswitch import mcap FILE --task TASK --modality kinesthetic` with `args`.
fn import(file: &Path, task: &str, args: &[&str]) -> std::process::Output {
    Command::new(bin())
        .args(["import", "mcap"])
        .arg(file)
        .args(["--task", task, "--modality", "kinesthetic"])
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The refusal's message.
fn refused(out: std::process::Output) -> String {
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stderr).unwrap()
}

/// The graph of `task` and its root part's samples, from the stopped store in `dir`.
fn demonstration(dir: &Path, task: &str) -> (Arc<TaskGraph>, Vec<Sample>, Arc<LogStore>) {
    let store = Arc::new(LogStore::open(dir, LogOptions::default()).unwrap());
    let events: Arc<dyn EventStore> = store.clone();
    let graph = Projection::new(events, 64)
        .graph(task, AsOf::Latest)
        .unwrap();
    let root = graph.part(graph.root().unwrap()).unwrap();
    let recording = &graph.recordings()[&root.recording];
    let samples = read_samples(&*store, &recording.trajectory).unwrap();
    (graph, samples, store)
}

/// Each sample is `make_bag.py`'s demonstration at its 20 Hz tick: the pose interpolated,
/// the newest frame at or before it, the fingers' summed width.
fn assert_as_written(samples: &[Sample], blobs: &dyn BlobStore) {
    // Every stream starts at T0 and ends at T0 + 2 s.
    assert_eq!(samples.len(), 41);
    for (k, s) in samples.iter().enumerate() {
        let at = k as f64 * 0.05;
        let want = [0.4 + 0.05 * at, -0.1, 0.3 + 0.02 * at];
        for (got, want) in s.pose.position.iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "sample {k}: {:?}", s.pose);
        }
        let yaw = 0.5 * at;
        let q = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
        for (got, want) in s.pose.orientation.iter().zip(q) {
            assert!((got - want).abs() < 1e-9, "sample {k}: {:?}", s.pose);
        }
        let width = if k < 20 { 0.08 } else { 0.02 };
        assert!(
            (s.gripper - width).abs() < 1e-12,
            "sample {k}: {}",
            s.gripper
        );
        // Frame i (at i/30 s) is red i*3 and green 255 - i: the newest at k/20 s is 3k/2.
        let png = blobs.get_blob(&s.frame).unwrap().unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        let i = (3 * k / 2) as u8;
        assert_eq!(img.dimensions(), (64, 48));
        assert_eq!(
            img.get_pixel(0, 40).0[..2],
            [i.wrapping_mul(3), 255 - i],
            "sample {k}"
        );
    }
}

#[test]
fn ros2_bags_and_a_foxglove_recording_import_as_the_demonstration_written() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let good = bag(dir.path(), "good");
    let store_arg = ["--store", store.to_str().unwrap()];

    // Two camera topics: the import asks which.
    let said = refused(import(&good, "bag", &store_arg));
    assert!(
        said.contains("several image topics") && said.contains("--image-topic"),
        "{said}"
    );
    let compressed = ["--image-topic", "/camera/color/image_raw/compressed"];
    let said = ok(import(
        &good,
        "bag",
        &[&store_arg[..], &compressed].concat(),
    ));
    assert!(said.contains("41 samples at 20 Hz"), "{said}");
    // The same file again is a retry: nothing new.
    ok(import(
        &good,
        "bag",
        &[&store_arg[..], &compressed].concat(),
    ));
    // The raw-pixel topic, into another task.
    let raw = ["--image-topic", "/camera/color/image_raw"];
    ok(import(&good, "bag-raw", &[&store_arg[..], &raw].concat()));
    // Bad files name what is wrong and write nothing.
    let bad = [
        ("out-of-order", "timestamps out of order"),
        ("no-gripper", "no gripper topic"),
    ];
    for (variant, why) in bad {
        let said = refused(import(
            &bag(dir.path(), variant),
            variant,
            &[&store_arg[..], &raw].concat(),
        ));
        assert!(
            said.contains(why) && said.contains("nothing was written"),
            "{said}"
        );
    }
    let said = refused(import(
        &good,
        "typo",
        &[&store_arg[..], &["--image-topic", "/camera/rgb"]].concat(),
    ));
    assert!(said.contains("no topic /camera/rgb") && said.contains("/camera/color/image_raw"));
    // A Foxglove recording (protobuf, raw pixels).
    ok(import(&bag(dir.path(), "foxglove"), "fox", &store_arg));

    let (graph, samples, blobs) = demonstration(&store, "bag");
    // Created, then demonstrated; the retry added nothing.
    assert_eq!(graph.version(), 2);
    let recording = graph.recordings().values().next().unwrap();
    assert_eq!(recording.id.as_str(), "good");
    assert_eq!(recording.modality, Modality::Kinesthetic);
    assert_as_written(&samples, &*blobs);
    for task in ["out-of-order", "no-gripper", "typo"] {
        assert_eq!(blobs.stream_version(task).unwrap(), None, "{task}");
    }
    drop(blobs);
    let (_, raw_samples, blobs) = demonstration(&store, "bag-raw");
    assert_as_written(&raw_samples, &*blobs);
    drop(blobs);
    let (_, fox_samples, blobs) = demonstration(&store, "fox");
    assert_as_written(&fox_samples, &*blobs);
}

#[test]
fn an_import_through_a_served_binary_is_the_teachers_and_not_a_robots() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot = add_principal(&store, "robot:fr3", &["robot"]);
    let port = free_port();
    let mut server = serve(&store, port, &[]);
    let url = format!("http://127.0.0.1:{port}");
    let good = bag(dir.path(), "good");
    let through = |token: &str| {
        import(
            &good,
            "bag",
            &[
                "--image-topic",
                "/camera/color/image_raw/compressed",
                "--server",
                &url,
                "--token",
                token,
            ],
        )
    };
    let said = refused(through(&robot));
    assert!(
        said.contains("PermissionDenied") || said.contains("permission"),
        "{said}"
    );
    let said = ok(through(&teacher));
    assert!(said.contains("version 2"), "{said}");
    let again = ok(through(&teacher));
    assert!(again.contains("version 2"), "{again}");
    let history = run_ok(
        Command::new(bin())
            .args([
                "history", "--task", "bag", "--json", "--server", &url, "--token",
            ])
            .arg(&teacher),
    );
    let demo: Vec<serde_json::Value> = history
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|l: &serde_json::Value| l["kind"] == "DemonstrationRecorded")
        .collect();
    assert_eq!(demo.len(), 1, "{history}");
    assert_eq!(demo[0]["actor"], "teacher:alice");
    assert_eq!(demo[0]["modality"], "kinesthetic");
    assert!(server.terminate().success());

    let (_, samples, blobs) = demonstration(&store, "bag");
    assert_as_written(&samples, &*blobs);
}
