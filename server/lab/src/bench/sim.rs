//! `seeswitch bench sim`: the MuJoCo task board's costs — milliseconds per rendered 224×224
//! eye-in-hand frame (and per overview frame), physics-and-control steps per second (without
//! and with the cable-wrap task's cable), and the wall time of a scripted peg-pick episode
//! with and without recording frames.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use seeswitch_sim::demonstrator::INSPECT;
use seeswitch_sim::scene::CABLE_LINKS;
use seeswitch_sim::{
    contact_sheet, BoardState, CableStart, Demonstrator, NoiseConfig, Pose, SceneConfig, Sim, Slot,
    VariationConfig,
};

/// Options of `bench sim`.
#[derive(clap::Args)]
pub struct SimBenchArgs {
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
    /// Eye-in-hand frames to render for the per-frame time.
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Physics steps (500 Hz, with the Cartesian controller) for the steps-per-second figure.
    #[arg(long, default_value_t = 5000)]
    pub steps: usize,
    /// Also write a contact sheet (a few eye-in-hand frames of the recorded episode, an
    /// overview frame, and an eye-in-hand and an overview frame of the cable scene) as PNG here.
    #[arg(long)]
    pub sheet: Option<PathBuf>,
}

fn bar(len: u64, what: &'static str) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template("{msg:>22} [{bar:30}] {pos}/{len}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    b.set_message(what);
    b
}

/// Runs the simulator benchmark.
pub fn run(args: SimBenchArgs) -> anyhow::Result<()> {
    let config = SceneConfig {
        seed: 1,
        variation: VariationConfig::all(),
        ..SceneConfig::default()
    };
    let t = Instant::now();
    let mut sim = Sim::new(&config).context("building the scene (has .ci/setup.sh run?)")?;
    let build_ms = t.elapsed().as_secs_f64() * 1e3;

    // Frames at the inspection pose, where the camera sees the whole board.
    let look = Pose::new(INSPECT, sim.home_pose().quat);
    sim.track(&look, 0.08, 5000, 0.002);
    let frames = args.frames.max(1);
    let b = bar(frames as u64, "eye frames");
    sim.render_eye()?; // first frame uploads meshes and textures: not a steady-state cost
    let t = Instant::now();
    for _ in 0..frames {
        std::hint::black_box(sim.render_eye()?);
        b.inc(1);
    }
    let eye_ms = t.elapsed().as_secs_f64() * 1e3 / frames as f64;
    b.finish_and_clear();
    sim.render_overview()?;
    let overview_frames = (frames / 4).max(1);
    let t = Instant::now();
    for _ in 0..overview_frames {
        std::hint::black_box(sim.render_overview()?);
    }
    let overview_ms = t.elapsed().as_secs_f64() * 1e3 / overview_frames as f64;

    let steps_per_s = steps_per_second(&mut sim, args.steps, "physics steps");

    // The same on the cable-wrap scene: the cable's links lie on the board, touching it.
    let cable_config = SceneConfig {
        cable: Some(CableStart::Across),
        ..config.clone()
    };
    let t = Instant::now();
    let mut cable_sim = Sim::new(&cable_config).context("building the cable scene")?;
    let cable_build_ms = t.elapsed().as_secs_f64() * 1e3;
    let cable_steps_per_s = steps_per_second(&mut cable_sim, args.steps, "steps with cable");

    // A peg-pick episode, without frames (physics + control only) and recorded at 20 Hz.
    let board = BoardState {
        door_open: false,
        peg: Some(Slot::A),
        probe: Some(Slot::B),
    };
    sim.reset(&board)?;
    let t = Instant::now();
    Demonstrator::new(1, NoiseConfig::default())
        .recording(false)
        .peg_pick(&mut sim, Slot::A)?;
    let episode_unrecorded_s = t.elapsed().as_secs_f64();
    let episode_sim_s = sim.time();
    let unrecorded_ok = sim.task_success(seeswitch_sim::Task::PegPick);
    sim.reset(&board)?;
    let spinner = ProgressBar::new_spinner();
    spinner.set_message("recorded peg-pick episode");
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let t = Instant::now();
    let samples = Demonstrator::new(1, NoiseConfig::default()).peg_pick(&mut sim, Slot::A)?;
    let episode_recorded_s = t.elapsed().as_secs_f64();
    let recorded_ok = sim.task_success(seeswitch_sim::Task::PegPick);
    spinner.finish_and_clear();

    if let Some(path) = &args.sheet {
        let n = samples.len();
        let mut tiles: Vec<_> = (0..6)
            .map(|k| samples[k * (n - 1) / 5].frame.clone())
            .collect();
        tiles.push(sim.render_overview()?);
        cable_sim.reset(&cable_config.board)?;
        cable_sim.track(&look, 0.08, 5000, 0.002);
        tiles.push(cable_sim.render_eye()?);
        tiles.push(cable_sim.render_overview()?);
        contact_sheet(&tiles, 3)
            .save(path)
            .with_context(|| format!("writing {}", path.display()))?;
    }

    let rows = [
        ("scene build (ms)", build_ms),
        ("eye frame 224x224 (ms)", eye_ms),
        ("overview frame 320x240 (ms)", overview_ms),
        ("physics+control steps/s", steps_per_s),
        ("cable scene build (ms)", cable_build_ms),
        ("  steps/s with the cable", cable_steps_per_s),
        ("peg-pick episode, simulated (s)", episode_sim_s),
        ("  wall, no frames (s)", episode_unrecorded_s),
        ("  wall, 20 Hz frames (s)", episode_recorded_s),
        ("  frames recorded", samples.len() as f64),
    ];
    for (name, v) in rows {
        println!("{name:<34} {v:>12.2}");
    }
    println!(
        "{:<34} {:>12}",
        "peg in bowl (no frames / frames)",
        format!("{unrecorded_ok} / {recorded_ok}")
    );
    if args.json {
        let j = serde_json::json!({
            "bench": "sim",
            "scene_build_ms": build_ms,
            "eye_frame_ms": eye_ms,
            "eye_frame_size": [224, 224],
            "overview_frame_ms": overview_ms,
            "physics_steps_per_s": steps_per_s,
            "physics_dt_s": seeswitch_sim::scene::PHYSICS_DT,
            "cable_scene_build_ms": cable_build_ms,
            "cable_physics_steps_per_s": cable_steps_per_s,
            "cable_links": CABLE_LINKS,
            "episode": "peg_pick_l_a",
            "episode_sim_s": episode_sim_s,
            "episode_wall_s_no_frames": episode_unrecorded_s,
            "episode_wall_s_frames": episode_recorded_s,
            "episode_frames": samples.len(),
            "episode_success": unrecorded_ok && recorded_ok,
        });
        println!("{j}");
    }
    Ok(())
}

/// Physics + control steps per second on `sim`, moving between two poses so that contacts
/// and IK do real work.
fn steps_per_second(sim: &mut Sim, steps: usize, what: &'static str) -> f64 {
    let home = sim.home_pose();
    let a = Pose::new([0.45, -0.15, 0.15], home.quat);
    let c = Pose::new([0.45, 0.15, 0.25], home.quat);
    let b = bar(steps as u64, what);
    let t = Instant::now();
    for i in 0..steps {
        sim.step(if (i / 500) % 2 == 0 { &a } else { &c }, 0.08);
        if i % 500 == 0 {
            b.set_position(i as u64);
        }
    }
    let per_s = steps as f64 / t.elapsed().as_secs_f64();
    b.finish_and_clear();
    per_s
}
