//! `seeswitch demo`: the main job, end to end. A server on an embedded store with the real
//! Switcher, the simulated FR3 on the MuJoCo task board, and a scripted user:
//!
//! 1. teach *peg pick* with the peg at `l_A`, and execute it (it succeeds);
//! 2. move the peg to `l_B`: the Switcher flags an anomaly, the user branches and demonstrates
//!    the recovery from where the robot stands; the DS is inserted and the Switcher retrains;
//! 3. execute with the peg at `l_A` and at `l_B`: each run picks its branch without help.
//!
//! Everything goes over gRPC on loopback, exactly as a robot and a teacher elsewhere would.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use seeswitch_client::{
    Answer, Endpoint, ExecutionReport, Executor, HistoryClient, Robot, Sensed, TeachClient, User,
};
use seeswitch_proto::v1::{
    AnomalyRequest, Directive, ExecuteOpen, RecordingHeader, Sample, TeachingModality,
};
use seeswitch_server::api::{serve, AppState};
use seeswitch_server::principals::Role;
use seeswitch_server::store::{SledStore, StoreOptions};
use seeswitch_server::switcher::{Embedder, SwitcherConfig};
use seeswitch_sim::{
    BoardState, Demonstrator, NoiseConfig, SceneConfig, Sim, SimError, SimSample, Slot, Task,
};

/// Options of `demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Store directory (default: `<out>/store`, emptied first).
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Where the session's artefacts go.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Seed of the scene's appearance and of the demonstrator's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

const TASK: &str = "peg-pick";

/// Encodes a simulator frame as PNG (what the robot streams).
fn png(img: &seeswitch_sim::RgbImage) -> anyhow::Result<Vec<u8>> {
    Ok(seeswitch_server::frame::encode_png(
        img.width(),
        img.height(),
        3,
        img.as_raw(),
    )?)
}

/// The simulator as a robot the executor drives.
struct SimRobot<'a> {
    sim: &'a mut Sim,
    frames: Vec<seeswitch_sim::RgbImage>,
}

impl Robot for SimRobot<'_> {
    type Error = SimError;
    fn sense(&mut self) -> Result<Sensed, SimError> {
        let img = self.sim.render_eye()?;
        let frame = seeswitch_server::frame::encode_png(img.width(), img.height(), 3, img.as_raw())
            .map_err(|e| SimError::Render(e.to_string()))?;
        if self.frames.len() < 400 {
            self.frames.push(img);
        }
        let s = self.sim.state();
        Ok(Sensed {
            frame,
            position: s.pose.pos,
            orientation: s.pose.quat,
            gripper: s.gripper,
        })
    }
    fn command(
        &mut self,
        position: [f64; 3],
        orientation: [f64; 4],
        gripper: f64,
    ) -> Result<(), SimError> {
        self.sim.step_towards(
            &seeswitch_sim::Pose {
                pos: position,
                quat: orientation,
            },
            gripper,
        );
        Ok(())
    }
}

/// The scripted user: knows where the peg was demonstrated, so it approves an anomaly on a
/// known scene (Refine) and branches on a new one.
struct ScriptedUser {
    known: bool,
}

impl User for ScriptedUser {
    fn on_anomaly(&mut self, d: &Directive) -> Answer {
        let a = if self.known {
            Answer::Approve
        } else {
            Answer::Branch
        };
        tracing::info!(anomaly = d.anomaly, t = d.t, part = d.active_part, answer = ?a, "the user answers the anomaly");
        a
    }
}

fn samples(recorded: &[SimSample]) -> anyhow::Result<Vec<Sample>> {
    recorded
        .iter()
        .enumerate()
        .map(|(i, s)| {
            Ok(Sample {
                t: i as u32,
                position: s.pose[..3].to_vec(),
                orientation: s.pose[3..].to_vec(),
                // The gripper as the robot reports it (the FR3's opening, m).
                gripper: s.gripper,
                frame: png(&s.frame)?,
            })
        })
        .collect()
}

fn board(peg: Slot) -> BoardState {
    BoardState {
        door_open: false,
        peg: Some(peg),
        probe: None,
    }
}

/// One run: the robot from home on `board`, executed until done (or the user branches).
struct Run {
    name: String,
    report: ExecutionReport,
    success: bool,
}

pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let store_dir = a.store.clone().unwrap_or_else(|| a.out.join("store"));
    if a.store.is_none() && store_dir.exists() {
        std::fs::remove_dir_all(&store_dir)
            .with_context(|| format!("cannot empty {}", store_dir.display()))?;
    }
    let embedder = Embedder::from_env(2)
        .context("the demo needs the Switcher's model: run .ci/setup.sh first")?;
    let mut sim = Sim::new(&SceneConfig {
        seed: a.seed,
        board: board(Slot::A),
        ..SceneConfig::default()
    })
    .context("the demo needs MuJoCo and the FR3 model: run .ci/setup.sh first")?;
    let store = Arc::new(SledStore::open(&store_dir, StoreOptions::default())?);
    let state = AppState::new(store.clone()).with_switcher(
        Arc::new(embedder),
        &store_dir.with_extension("embeddings"),
        SwitcherConfig::default(),
    )?;
    // One principal per part the demo plays; the server records each as its events' actor.
    let token = |name: &str, role: Role| {
        state
            .principals
            .ensure(name, &[role], "local:demo")
            .map(|t| t.token)
    };
    let tokens = DemoTokens {
        teacher: token("teacher:demo-user", Role::Teacher)?,
        robot: token("robot:fr3-sim", Role::Robot)?,
        auditor: token("auditor:demo", Role::Auditor)?,
    };
    let rt = tokio::runtime::Runtime::new()?;
    let summary = rt.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = format!("http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(state, listener, async {
            let _ = stopped.await;
        }));
        tracing::info!(%addr, store = %store_dir.display(), "server up");
        let result = scenario(&addr, &tokens, &mut sim, a.seed).await;
        let _ = stop.send(());
        server.await??;
        result
    })?;
    let (runs, recovery_ok, retrain_ms, sheet) = summary;
    sheet.save(a.out.join("eye-in-hand.png"))?;
    let overview = sim.render_overview()?;
    overview.save(a.out.join("overview.png"))?;

    println!("\nSee & Switch demo — task '{TASK}' (seed {})", a.seed);
    println!(
        "{:<22} {:>6} {:>9} {:>10} {:>12} {:>12}  switches / anomaly",
        "run", "steps", "success", "final part", "decide p50", "decide p99"
    );
    let mut json_runs = Vec::new();
    let mut ok = true;
    for r in &runs {
        let (p50, p99) = percentiles(&r.report.decision_us);
        let answer = match r.report.answer {
            Some(Answer::Approve) => "approved (Refine)",
            _ => "branched",
        };
        let anomaly = r.report.anomaly.as_ref().map(|(id, t, part, s, th)| {
            format!("anomaly {id} at t={t} on {part}: score {s:.3} < threshold {th:.3}, {answer}")
        });
        let switches: Vec<String> = r
            .report
            .switches
            .iter()
            .map(|(t, f, to)| format!("t={t}: {f} → {to}"))
            .collect();
        println!(
            "{:<22} {:>6} {:>9} {:>10} {:>10}µs {:>10}µs  {} {}",
            r.name,
            r.report.steps,
            r.success,
            r.report.final_part,
            p50,
            p99,
            switches.join(", "),
            anomaly.clone().unwrap_or_default()
        );
        json_runs.push(serde_json::json!({
            "run": r.name, "steps": r.report.steps, "success": r.success, "done": r.report.done,
            "final_part": r.report.final_part, "switches": switches, "anomaly": anomaly,
            "decision_us_p50": p50, "decision_us_p99": p99, "rollout": r.report.rollout,
            "graph_version": r.report.graph_version,
        }));
    }
    println!(
        "recovery demonstration succeeded: {recovery_ok}; Switcher retrained in {retrain_ms} ms"
    );
    // What the demo must show: success on l_A, an anomaly on l_B, then the right branch each time.
    // The branch must be the Switcher's own choice; a false alarm the user approves (Refine)
    // is reported in the table, it does not choose the branch.
    let own = |r: &Run| r.report.answer != Some(Answer::Branch);
    let first_ok = runs[0].success && own(&runs[0]);
    let flagged = runs[1].report.anomaly.is_some();
    let stays = runs[2].success && runs[2].report.switches.is_empty() && own(&runs[2]);
    let switches = runs[3].success && runs[3].report.switches.len() == 1 && own(&runs[3]);
    for (what, good) in [
        (
            "first execution succeeds on the demonstrated scene",
            first_ok,
        ),
        ("moving the peg to l_B raises an anomaly", flagged),
        ("the recovery demonstration succeeds", recovery_ok),
        (
            "peg at l_A: stays on the original branch and succeeds",
            stays,
        ),
        (
            "peg at l_B: switches to the recovery branch and succeeds",
            switches,
        ),
    ] {
        println!("  [{}] {what}", if good { "ok" } else { "FAILED" });
        ok &= good;
    }
    let json = serde_json::json!({
        "task": TASK, "seed": a.seed, "runs": json_runs, "recovery_success": recovery_ok,
        "retrain_ms": retrain_ms, "ok": ok, "elapsed_s": started.elapsed().as_secs_f64(),
        "store": store_dir, "artefacts": ["summary.json", "eye-in-hand.png", "overview.png"],
    });
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    println!(
        "artefacts in {} ({:.0} s)",
        a.out.display(),
        started.elapsed().as_secs_f64()
    );
    if !ok {
        bail!("the demo did not show what it should (see the [FAILED] lines above)");
    }
    Ok(())
}

type Scenario = (Vec<Run>, bool, u64, seeswitch_sim::RgbImage);

/// Bearer tokens of the demo's principals.
struct DemoTokens {
    teacher: String,
    robot: String,
    auditor: String,
}

async fn scenario(
    addr: &str,
    tokens: &DemoTokens,
    sim: &mut Sim,
    seed: u64,
) -> anyhow::Result<Scenario> {
    let mut teacher = TeachClient::connect(&Endpoint::new(addr, &tokens.teacher)).await?;
    let mut exec = Executor::connect(&Endpoint::new(addr, &tokens.robot)).await?;
    let mut history = HistoryClient::connect(&Endpoint::new(addr, &tokens.auditor)).await?;
    let mut demonstrator = Demonstrator::new(seed, NoiseConfig::default()).recording(true);
    let mut runs = Vec::new();

    step("1/5 teaching peg pick with the peg at l_A");
    teacher
        .create_task(TASK, "peg pick", 10, "demo-create")
        .await?;
    sim.reset(&board(Slot::A))?;
    let demo = demonstrator.peg_pick(sim, Slot::A)?;
    anyhow::ensure!(
        sim.task_success(Task::PegPick),
        "the scripted demonstration did not pick the peg"
    );
    let header = RecordingHeader {
        task: TASK.into(),
        command_id: "demo-teach".into(),
        recording: "demo-lA".into(),
        modality: TeachingModality::Scripted as i32,
        part: "s0".into(),
        ..Default::default()
    };
    teacher
        .record_demonstration(header, samples(&demo)?)
        .await?;
    tracing::info!(samples = demo.len(), "demonstration recorded");

    let mut sheet_frames = vec![demo[demo.len() / 3].frame.clone()];
    step("2/5 executing with the peg at l_A");
    let (r, frames) = execute(&mut exec, sim, Slot::A, "run-1-lA", true, demo.len()).await?;
    sheet_frames.extend(frames.into_iter().step_by(60).take(2));
    runs.push(r);

    step("3/5 moving the peg to l_B and executing again");
    let (r, frames) = execute(&mut exec, sim, Slot::B, "run-2-lB", false, demo.len()).await?;
    sheet_frames.extend(frames.last().cloned());
    let Some((anomaly, t, _, _, _)) = r.report.anomaly.clone() else {
        runs.push(r);
        bail!("moving the peg to l_B raised no anomaly: the Switcher did not notice the change");
    };
    runs.push(r);

    step("4/5 the user confirms the anomaly and demonstrates the recovery from where the robot stands");
    teacher
        .confirm_anomaly(AnomalyRequest {
            task: TASK.into(),
            command_id: "demo-confirm".into(),
            anomaly: anomaly.clone(),
            expected_version: 0,
        })
        .await?;
    let recovery = demonstrator.peg_pick(sim, Slot::B)?;
    let recovery_ok = sim.task_success(Task::PegPick);
    let header = RecordingHeader {
        task: TASK.into(),
        command_id: "demo-recovery".into(),
        recording: "recovery-lB".into(),
        modality: TeachingModality::Scripted as i32,
        part: "s1".into(),
        anomaly,
        new_ds: "ds1".into(),
        tail: "s0b".into(),
        ..Default::default()
    };
    let waiting = Instant::now();
    let g = teacher
        .record_demonstration(header, samples(&recovery)?)
        .await?;
    tracing::info!(t, successors = ?g.decision_states.first().map(|d| d.successors.clone()), "DS inserted");
    let mut sub = history.subscribe(TASK, 0).await?;
    tokio::time::timeout(Duration::from_secs(600), async {
        while let Some(e) = sub.message().await? {
            if e.event_type == "SwitcherRetrained" {
                return anyhow::Ok(());
            }
        }
        bail!("the history stream ended before the Switcher retrained")
    })
    .await
    .context("the Switcher did not retrain within 10 minutes")??;
    let retrain_ms = waiting.elapsed().as_millis() as u64;

    step("5/5 executing autonomously with the peg at l_A, then at l_B");
    let (r, _) = execute(
        &mut exec,
        sim,
        Slot::A,
        "run-3-lA",
        true,
        demo.len() + recovery.len(),
    )
    .await?;
    runs.push(r);
    let (r, frames) = execute(
        &mut exec,
        sim,
        Slot::B,
        "run-4-lB",
        true,
        demo.len() + recovery.len(),
    )
    .await?;
    sheet_frames.extend(frames.into_iter().step_by(80).take(2));
    runs.push(r);
    Ok((
        runs,
        recovery_ok,
        retrain_ms,
        seeswitch_sim::contact_sheet(&sheet_frames, 3),
    ))
}

fn step(what: &str) {
    tracing::info!("{what}");
    eprintln!("==> {what}");
}

/// Executes from home with the peg at `slot`; `known`: whether the user has seen this scene.
async fn execute(
    exec: &mut Executor,
    sim: &mut Sim,
    slot: Slot,
    session: &str,
    known: bool,
    length: usize,
) -> anyhow::Result<(Run, Vec<seeswitch_sim::RgbImage>)> {
    sim.reset(&board(slot))?;
    let open = ExecuteOpen {
        task: TASK.into(),
        robot: "fr3-sim".into(),
        session: session.into(),
        ..Default::default()
    };
    let mut robot = SimRobot {
        sim,
        frames: Vec::new(),
    };
    // Tracking lags the reference a little; allow several control periods per timestep.
    let report = exec
        .run(open, &mut robot, &mut ScriptedUser { known }, length * 6)
        .await?;
    let frames = std::mem::take(&mut robot.frames);
    let success = report.done && sim.task_success(Task::PegPick);
    tracing::info!(
        session,
        steps = report.steps,
        success,
        final_part = report.final_part,
        "execution finished"
    );
    Ok((
        Run {
            name: session.into(),
            report,
            success,
        },
        frames,
    ))
}

fn percentiles(us: &[u64]) -> (u64, u64) {
    if us.is_empty() {
        return (0, 0);
    }
    let mut v = us.to_vec();
    v.sort_unstable();
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}
