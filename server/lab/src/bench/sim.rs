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
    contact_sheet, BoardState, CableStart, Demonstrator, NoiseConfig, Pose, SceneConfig, Sim,
    SimSample, Slot, VariationConfig,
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
    let (eye_ms, overview_ms) = frame_times(&mut sim, &look, args.frames)?;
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

    let episode = Episode::time(&mut sim)?;
    if let Some(path) = &args.sheet {
        let cable = CableScene {
            sim: &mut cable_sim,
            board: &cable_config.board,
        };
        write_sheet(path, &episode.samples, &mut sim, cable, &look)?;
    }
    let figures = Figures {
        build_ms,
        eye_ms,
        overview_ms,
        steps_per_s,
        cable_build_ms,
        cable_steps_per_s,
        episode,
    };
    figures.print();
    if args.json {
        println!("{}", figures.json());
    }
    Ok(())
}

/// Milliseconds per eye-in-hand frame (`frames` of them, at least one) and per overview
/// frame (a quarter as many) at the pose `look`, after a first frame of each that uploads
/// meshes and textures (not a steady-state cost).
fn frame_times(sim: &mut Sim, look: &Pose, frames: usize) -> anyhow::Result<(f64, f64)> {
    sim.track(look, 0.08, 5000, 0.002);
    let frames = frames.max(1);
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
    Ok((eye_ms, overview_ms))
}

/// A peg-pick episode, without frames (physics + control only) and recorded at 20 Hz.
struct Episode {
    /// Simulated seconds of the unrecorded episode.
    sim_s: f64,
    /// Wall seconds without frames.
    unrecorded_s: f64,
    /// Wall seconds recording frames.
    recorded_s: f64,
    /// Whether the peg ended in the bowl, without and with frames.
    unrecorded_ok: bool,
    recorded_ok: bool,
    /// The recorded episode's samples.
    samples: Vec<SimSample>,
}

impl Episode {
    /// Runs the scripted peg pick from `l_A` twice on `sim`, without and with frames.
    fn time(sim: &mut Sim) -> anyhow::Result<Self> {
        let board = BoardState {
            door_open: false,
            peg: Some(Slot::A),
            probe: Some(Slot::B),
        };
        sim.reset(&board)?;
        let t = Instant::now();
        Demonstrator::new(1, NoiseConfig::default())
            .recording(false)
            .peg_pick(sim, Slot::A)?;
        let unrecorded_s = t.elapsed().as_secs_f64();
        let sim_s = sim.time();
        let unrecorded_ok = sim.task_success(seeswitch_sim::Task::PegPick);
        sim.reset(&board)?;
        let spinner = ProgressBar::new_spinner();
        spinner.set_message("recorded peg-pick episode");
        spinner.enable_steady_tick(std::time::Duration::from_millis(200));
        let t = Instant::now();
        let samples = Demonstrator::new(1, NoiseConfig::default()).peg_pick(sim, Slot::A)?;
        let recorded_s = t.elapsed().as_secs_f64();
        let recorded_ok = sim.task_success(seeswitch_sim::Task::PegPick);
        spinner.finish_and_clear();
        Ok(Self {
            sim_s,
            unrecorded_s,
            recorded_s,
            unrecorded_ok,
            recorded_ok,
            samples,
        })
    }
}

/// The cable-wrap scene's simulator and the board it was built on.
struct CableScene<'a> {
    sim: &'a mut Sim,
    board: &'a BoardState,
}

/// The contact sheet at `path`: six eye-in-hand frames of the recorded episode, an overview
/// frame, and an eye-in-hand and an overview frame of the cable scene (reset to its board
/// and moved to `look`).
fn write_sheet(
    path: &std::path::Path,
    samples: &[SimSample],
    sim: &mut Sim,
    cable: CableScene<'_>,
    look: &Pose,
) -> anyhow::Result<()> {
    let n = samples.len();
    let mut tiles: Vec<_> = (0..6)
        .map(|k| samples[k * (n - 1) / 5].frame.clone())
        .collect();
    tiles.push(sim.render_overview()?);
    cable.sim.reset(cable.board)?;
    cable.sim.track(look, 0.08, 5000, 0.002);
    tiles.push(cable.sim.render_eye()?);
    tiles.push(cable.sim.render_overview()?);
    contact_sheet(&tiles, 3)
        .save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Every figure of the benchmark.
struct Figures {
    build_ms: f64,
    eye_ms: f64,
    overview_ms: f64,
    steps_per_s: f64,
    cable_build_ms: f64,
    cable_steps_per_s: f64,
    episode: Episode,
}

impl Figures {
    /// Prints the figures as a table.
    fn print(&self) {
        let e = &self.episode;
        let rows = [
            ("scene build (ms)", self.build_ms),
            ("eye frame 224x224 (ms)", self.eye_ms),
            ("overview frame 320x240 (ms)", self.overview_ms),
            ("physics+control steps/s", self.steps_per_s),
            ("cable scene build (ms)", self.cable_build_ms),
            ("  steps/s with the cable", self.cable_steps_per_s),
            ("peg-pick episode, simulated (s)", e.sim_s),
            ("  wall, no frames (s)", e.unrecorded_s),
            ("  wall, 20 Hz frames (s)", e.recorded_s),
            ("  frames recorded", e.samples.len() as f64),
        ];
        for (name, v) in rows {
            println!("{name:<34} {v:>12.2}");
        }
        println!(
            "{:<34} {:>12}",
            "peg in bowl (no frames / frames)",
            format!("{} / {}", e.unrecorded_ok, e.recorded_ok)
        );
    }

    /// The figures as one JSON object.
    fn json(&self) -> serde_json::Value {
        let e = &self.episode;
        serde_json::json!({
            "bench": "sim",
            "scene_build_ms": self.build_ms,
            "eye_frame_ms": self.eye_ms,
            "eye_frame_size": [224, 224],
            "overview_frame_ms": self.overview_ms,
            "physics_steps_per_s": self.steps_per_s,
            "physics_dt_s": seeswitch_sim::scene::PHYSICS_DT,
            "cable_scene_build_ms": self.cable_build_ms,
            "cable_physics_steps_per_s": self.cable_steps_per_s,
            "cable_links": CABLE_LINKS,
            "episode": "peg_pick_l_a",
            "episode_sim_s": e.sim_s,
            "episode_wall_s_no_frames": e.unrecorded_s,
            "episode_wall_s_frames": e.recorded_s,
            "episode_frames": e.samples.len(),
            "episode_success": e.unrecorded_ok && e.recorded_ok,
        })
    }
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
