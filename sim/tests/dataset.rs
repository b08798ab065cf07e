//! The controlled-experiment dataset on real MuJoCo: demonstrations and replayed executions
//! that reach their goals, files as the manifest says. (Two of the 8 states, to keep the
//! test short; every state's scripts are covered by the demonstrator tests in sim.rs.)

use seeswitch_sim::dataset::controlled_states;
use seeswitch_sim::*;

#[test]
fn the_8_states_are_the_papers_factors() {
    let states = controlled_states();
    assert_eq!(states.len(), 8);
    let names: std::collections::HashSet<_> = states.iter().map(|s| s.name()).collect();
    assert_eq!(names.len(), 8);
    assert!(states
        .iter()
        .all(|s| s.peg.is_none_or(|p| p == Slot::A) && s.probe.is_none_or(|p| p == Slot::B)));
}

#[test]
fn dataset_recordings_reach_their_goals_and_match_the_manifest() {
    let out = tempfile::tempdir().unwrap();
    let states = vec![
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: None,
        },
        BoardState {
            door_open: true,
            peg: None,
            probe: None,
        },
    ];
    let config = ControlledDatasetConfig {
        states,
        executions: 1,
        ..ControlledDatasetConfig::default()
    };
    let mut calls = 0;
    let summary = generate_controlled_dataset(&config, out.path(), |done, total| {
        calls += 1;
        assert_eq!((done, total), (calls, 4));
    })
    .unwrap();
    assert_eq!(summary.states.len(), 2);
    assert_eq!(summary.states[0].task, Some(Task::PegPick));
    assert_eq!(summary.states[1].task, None);
    for s in &summary.states {
        for r in std::iter::once(&s.demonstration).chain(&s.executions) {
            assert_ne!(
                r.success,
                Some(false),
                "{}: {} did not reach its goal",
                s.name,
                r.dir
            );
            let csv = std::fs::read_to_string(out.path().join(&r.dir).join("poses.csv")).unwrap();
            assert_eq!(csv.lines().count(), r.samples + 1);
            let last = format!("frames/{:06}.png", r.samples - 1);
            let img = image::open(out.path().join(&r.dir).join(&last)).unwrap();
            assert_eq!((img.width(), img.height()), (224, 224));
            assert_eq!(r.decision_window[1] - r.decision_window[0], 20);
        }
    }
    let manifest: DatasetSummary =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest, summary);
}
