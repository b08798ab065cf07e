//! The simulator end to end on real MuJoCo with real offscreen rendering. These need
//! libmujoco and the FR3 model from `.ci/setup.sh`; without them the build or `Sim::new`
//! fails saying so.

use seeswitch_sim::scene::{BOARD_TOP, CABLE_RADIUS, EYE_SIZE, POST, POST_HEIGHT, POST_RADIUS};
use seeswitch_sim::*;

fn sim(board: BoardState) -> Sim {
    Sim::new(&SceneConfig {
        board,
        ..SceneConfig::default()
    })
    .expect("run .ci/setup.sh first")
}

#[test]
fn same_seed_renders_identical_frames_and_another_seed_does_not() {
    let config = |seed| SceneConfig {
        seed,
        variation: VariationConfig::all(),
        ..SceneConfig::default()
    };
    let run = |seed| {
        let mut s = Sim::new(&config(seed)).unwrap();
        let target = Pose::new([0.45, 0.05, 0.25], s.home_pose().quat);
        for _ in 0..20 {
            s.step_towards(&target, 0.04);
        }
        (
            s.render_eye().unwrap(),
            s.render_overview().unwrap(),
            s.state(),
        )
    };
    let (eye_a, over_a, state_a) = run(11);
    let (eye_b, over_b, state_b) = run(11);
    assert_eq!(eye_a.dimensions(), (EYE_SIZE as u32, EYE_SIZE as u32));
    assert!(
        eye_a.as_raw() == eye_b.as_raw(),
        "same seed, different eye-in-hand frames"
    );
    assert!(
        over_a.as_raw() == over_b.as_raw(),
        "same seed, different overview frames"
    );
    assert_eq!(state_a, state_b);
    let (eye_c, _, _) = run(12);
    assert!(
        eye_a.as_raw() != eye_c.as_raw(),
        "another seed should look different"
    );
}

fn demo(board: BoardState, task: Task, slot: Slot) -> Sim {
    let mut s = sim(board);
    let mut d = Demonstrator::new(3, NoiseConfig::default()).recording(false);
    match task {
        Task::PegPick => d.peg_pick(&mut s, slot),
        Task::ProbeMeasure => d.probe_measure(&mut s, slot),
        Task::CableWrap => d.cable_wrap(&mut s),
    }
    .unwrap();
    s
}

#[test]
fn peg_pick_from_l_a_ends_in_the_bowl() {
    let s = demo(
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: Some(Slot::B),
        },
        Task::PegPick,
        Slot::A,
    );
    assert!(
        s.task_success(Task::PegPick),
        "peg at {:?}",
        s.object_position(Object::Peg)
    );
}

#[test]
fn peg_pick_from_l_b_ends_in_the_bowl() {
    let s = demo(
        BoardState {
            door_open: true,
            peg: Some(Slot::B),
            probe: None,
        },
        Task::PegPick,
        Slot::B,
    );
    assert!(
        s.task_success(Task::PegPick),
        "peg at {:?}",
        s.object_position(Object::Peg)
    );
}

#[test]
fn probe_measure_with_the_door_closed_opens_it_touches_and_ends_in_the_bowl() {
    let s = demo(
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: Some(Slot::B),
        },
        Task::ProbeMeasure,
        Slot::B,
    );
    assert!(s.door_angle() > 1.0, "door at {}", s.door_angle());
    assert!(s.probe_touched());
    assert!(
        s.task_success(Task::ProbeMeasure),
        "probe at {:?}",
        s.object_position(Object::Probe)
    );
}

#[test]
fn probe_measure_with_the_door_open_succeeds() {
    let s = demo(
        BoardState {
            door_open: true,
            peg: None,
            probe: Some(Slot::B),
        },
        Task::ProbeMeasure,
        Slot::B,
    );
    assert!(
        s.task_success(Task::ProbeMeasure),
        "probe at {:?}",
        s.object_position(Object::Probe)
    );
}

#[test]
fn untouched_board_is_no_success() {
    let mut s = sim(BoardState::default());
    s.step_towards(&s.home_pose(), 0.08);
    assert!(!s.task_success(Task::PegPick) && !s.task_success(Task::ProbeMeasure));
}

#[test]
fn recovery_from_an_arbitrary_pose_after_the_peg_was_moved() {
    let mut s = sim(BoardState {
        door_open: false,
        peg: Some(Slot::A),
        probe: None,
    });
    let home = s.home_pose();
    // The robot stopped somewhere mid-task; the user moved the peg to l_B.
    assert!(s.track(&Pose::new([0.35, -0.2, 0.3], home.quat), 0.08, 4000, 0.003));
    s.move_peg(Some(Slot::B)).unwrap();
    assert_eq!(s.board().peg, Some(Slot::B));
    let samples = Demonstrator::new(9, NoiseConfig::default())
        .peg_pick(&mut s, Slot::B)
        .unwrap();
    assert!(s.task_success(Task::PegPick));
    // 20 Hz samples of the eye-in-hand camera, starting where the robot was.
    assert!(samples.len() > 100);
    assert!(samples
        .windows(2)
        .all(|w| ((w[1].t - w[0].t) - 0.05).abs() < 1e-9));
    assert!((samples[0].pose[0] - 0.35).abs() < 0.02 && (samples[0].pose[1] + 0.2).abs() < 0.02);
    assert_eq!(samples[0].frame.dimensions(), (224, 224));
    assert!(
        samples.iter().any(|x| x.gripper < 0.03),
        "the gripper closed on the peg"
    );
}

#[test]
fn the_eye_camera_sees_the_peg_at_l_a_and_nothing_when_it_is_absent() {
    let look = |board: BoardState, at: Slot, object: Object| {
        let mut s = sim(board);
        let [x, y] = at.xy();
        let pose = Pose::new([x, y, BOARD_TOP + 0.18], s.home_pose().quat);
        assert!(s.track(&pose, 0.08, 4000, 0.002));
        s.visible_pixels(object).unwrap()
    };
    let with = look(
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: None,
        },
        Slot::A,
        Object::Peg,
    );
    let without = look(
        BoardState {
            door_open: false,
            peg: None,
            probe: None,
        },
        Slot::A,
        Object::Peg,
    );
    assert!(with > 300, "peg covers only {with} pixels");
    assert_eq!(without, 0);
    let probe = look(
        BoardState {
            door_open: false,
            peg: None,
            probe: Some(Slot::B),
        },
        Slot::B,
        Object::Probe,
    );
    let no_probe = look(
        BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: None,
        },
        Slot::B,
        Object::Probe,
    );
    assert!(
        probe > 300 && no_probe == 0,
        "probe {probe}, absent {no_probe}"
    );
}

#[test]
fn an_open_door_uncovers_the_measurement_point_in_the_overview() {
    let mut closed = sim(BoardState {
        door_open: false,
        peg: None,
        probe: None,
    });
    let mut open = sim(BoardState {
        door_open: true,
        peg: None,
        probe: None,
    });
    let red = |img: &RgbImage| {
        img.pixels()
            .filter(|p| p[0] > 150 && p[1] < 60 && p[2] < 60)
            .count()
    };
    let (c, o) = (
        red(&closed.render_overview().unwrap()),
        red(&open.render_overview().unwrap()),
    );
    assert!(o > 20 && c < o / 4, "red pixels: closed {c}, open {o}");
}

#[test]
fn conflicting_board_is_refused() {
    let e = Sim::new(&SceneConfig {
        board: BoardState {
            door_open: false,
            peg: Some(Slot::B),
            probe: Some(Slot::B),
        },
        ..SceneConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("cannot both stand"), "{e}");
}

fn cable_sim(start: CableStart) -> Sim {
    Sim::new(&SceneConfig {
        board: BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: Some(Slot::B),
        },
        cable: Some(start),
        ..SceneConfig::default()
    })
    .expect("run .ci/setup.sh first")
}

#[test]
fn the_cable_starts_unwrapped_where_its_start_says_and_only_cable_scenes_have_one() {
    let mut ends = Vec::new();
    for start in [CableStart::Across, CableStart::Hooked] {
        let s = cable_sim(start);
        let turns = s.cable_turns().unwrap();
        assert!(
            turns.abs() < 0.5,
            "{start:?}: {turns} turns before any wrap"
        );
        assert!(!s.task_success(Task::CableWrap));
        let end = s.cable_end().unwrap();
        // Settled on the board, in front of the socket.
        assert!(
            end[0] > 0.36 && end[0] < 0.64 && end[2] > BOARD_TOP,
            "{start:?}: plug at {end:?}"
        );
        ends.push(end);
    }
    assert!(
        ((ends[0][0] - ends[1][0]).powi(2) + (ends[0][1] - ends[1][1]).powi(2)).sqrt() > 0.03,
        "the two starts put the plug in one place: {ends:?}"
    );
    let mut plain = sim(BoardState::default());
    assert!(plain.cable_end().is_none() && plain.cable_turns().is_none());
    assert!(!plain.task_success(Task::CableWrap));
    let e = Demonstrator::new(1, NoiseConfig::default())
        .recording(false)
        .cable_wrap(&mut plain)
        .unwrap_err();
    assert!(e.to_string().contains("SceneConfig::cable"), "{e}");
}

/// The task goal of cable wrap, from both starts, with the demonstrator's default noise.
#[test]
fn cable_wrap_winds_two_loops_round_the_post_from_either_start() {
    for start in [CableStart::Hooked, CableStart::Across] {
        let mut s = cable_sim(start);
        let r = Demonstrator::new(3, NoiseConfig::default())
            .recording(false)
            .cable_wrap(&mut s);
        let turns = s.cable_turns().unwrap();
        eprintln!(
            "{start:?}: {turns:+.2} turns after {:.1} s simulated",
            s.time()
        );
        assert!(
            r.is_ok() && s.task_success(Task::CableWrap),
            "{start:?}: {turns:.2} turns, {r:?}"
        );
        // The loops lie round the post, not through it: no link sinks into it by more than
        // contact softness.
        let inside = POST_RADIUS + CABLE_RADIUS - 0.002;
        for p in s.cable_points().unwrap() {
            let r = ((p[0] - POST[0]).powi(2) + (p[1] - POST[1]).powi(2)).sqrt();
            assert!(
                r > inside || p[2] > BOARD_TOP + POST_HEIGHT,
                "{start:?}: cable at {p:?}, {r:.4} m from the post's axis"
            );
        }
    }
}
