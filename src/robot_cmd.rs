//! `seeswitch robot sim`: the robot side on its own — the MuJoCo FR3 on the task board,
//! driven by the executor against any server (`seeswitch serve` here or elsewhere), as the
//! robot principal whose token it holds. On an anomaly it holds until a teacher answers
//! through Teaching (or the console). Prints the session's report; `--json` as one object.

use std::path::PathBuf;

use anyhow::Context;
use seeswitch_client::{ClientTls, Endpoint, Executor};
use seeswitch_proto::v1::ExecuteOpen;
use seeswitch_sim::{BoardState, SceneConfig, Sim, Slot};

use seeswitch_sim::robot::{peg_board, probe_board, SimRobot};

/// Robots that run against a server.
#[derive(clap::Subcommand)]
pub enum RobotCommand {
    /// The simulated FR3 (MuJoCo) executes a task through a server.
    Sim(SimArgs),
}

/// Options of `robot sim`.
#[derive(clap::Args)]
pub struct SimArgs {
    /// The server, e.g. `http://127.0.0.1:50051` or `https://lab:50051`.
    #[arg(long, env = "SEESWITCH_SERVER")]
    server: String,
    /// The robot principal's bearer token.
    #[arg(long, env = "SEESWITCH_TOKEN")]
    token: String,
    /// The CA certificate (PEM) the server's certificate chains to (for https).
    #[arg(long)]
    ca: Option<PathBuf>,
    /// The task to execute.
    #[arg(long)]
    task: String,
    /// Session id [default: a fresh one].
    #[arg(long)]
    session: Option<String>,
    /// The board: `peg-a`, `peg-b` (peg at l_A / l_B), `door-open`, `door-closed` (probe).
    #[arg(long, default_value = "peg-a")]
    scene: String,
    /// Seed of the scene's appearance.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Most observations to send.
    #[arg(long, default_value_t = 2000)]
    max_steps: usize,
    /// Observations per second at most (0: as fast as the server answers).
    #[arg(long, default_value_t = 0.0)]
    hz: f64,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

fn board(scene: &str) -> anyhow::Result<BoardState> {
    Ok(match scene {
        "peg-a" => peg_board(Slot::A),
        "peg-b" => peg_board(Slot::B),
        "door-open" => probe_board(true),
        "door-closed" => probe_board(false),
        other => anyhow::bail!("no scene {other:?}: pick peg-a, peg-b, door-open or door-closed"),
    })
}

/// Runs `robot …`.
pub fn run(c: RobotCommand) -> anyhow::Result<()> {
    let RobotCommand::Sim(a) = c;
    let mut endpoint = Endpoint::new(a.server.clone(), a.token.clone());
    if let Some(ca) = &a.ca {
        let ca_pem = std::fs::read(ca).with_context(|| format!("reading {}", ca.display()))?;
        endpoint = endpoint.with_tls(ClientTls {
            ca_pem,
            domain: None,
            identity: None,
        });
    }
    let mut sim = Sim::new(&SceneConfig {
        seed: a.seed,
        board: board(&a.scene)?,
        ..SceneConfig::default()
    })
    .context("the simulated robot needs MuJoCo and the FR3 model: run .ci/setup.sh")?;
    let session = a
        .session
        .clone()
        .unwrap_or_else(|| format!("sim-{}", &uuid_like()));
    let open = ExecuteOpen {
        task: a.task.clone(),
        robot: "fr3-sim".into(),
        session: session.clone(),
        camera: Some(sim_camera()),
        ..Default::default()
    };
    let rt = tokio::runtime::Runtime::new()?;
    let report = rt.block_on(async {
        let mut exec = Executor::connect(&endpoint).await?.rate(a.hz);
        let mut robot = SimRobot::new(&mut sim, 0);
        eprintln!(
            "robot sim: executing {} as session {session} on {}",
            a.task, a.scene
        );
        anyhow::Ok(exec.run(open, &mut robot, a.max_steps).await?)
    })?;
    if a.json {
        let json = serde_json::json!({
            "session": session, "task": a.task, "scene": a.scene, "steps": report.steps,
            "done": report.done, "final_part": report.final_part, "rollout": report.rollout,
            "switches": report.switches.iter().map(|(t, f, to)| serde_json::json!({"t": t, "from": f, "to": to})).collect::<Vec<_>>(),
            "anomaly": report.anomaly.as_ref().map(|a| a.0.clone()),
            "answer": report.answer.map(|a| format!("{a:?}").to_lowercase()),
            "answered_by": report.answered_by, "graph_version": report.graph_version,
        });
        println!("{json}");
    } else {
        println!(
            "session {session}: {} steps, done {}, final part {}, switches {:?}, anomaly {:?} answered {:?} by {}, rollout {}",
            report.steps,
            report.done,
            report.final_part,
            report.switches,
            report.anomaly.as_ref().map(|a| &a.0),
            report.answer,
            report.answered_by,
            report.rollout
        );
    }
    Ok(())
}

/// A session id that is new each run: the time in µs and the process id.
fn uuid_like() -> String {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    format!("{us:x}-{}", std::process::id())
}

/// The simulated arm's eye-in-hand camera (MuJoCo's pinhole: square pixels, centred).
pub fn sim_camera() -> seeswitch_proto::v1::CameraIntrinsics {
    use seeswitch_sim::scene::{EYE_FOVY_DEG, EYE_SIZE};
    let c = seeswitch_domain::session::CameraIntrinsics::from_fovy(
        EYE_SIZE as u32,
        EYE_SIZE as u32,
        EYE_FOVY_DEG,
    );
    seeswitch_server::codec::session::camera_to_pb(c)
}
