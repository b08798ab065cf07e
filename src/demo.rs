//! `seeswitch demo`: the main job, end to end. A server on an embedded store with the real
//! Switcher, the simulated FR3 on the MuJoCo task board, and a scripted user. For each of two
//! lessons — *peg pick* (peg at `l_A`, then at `l_B`) and *probe measure* (door open, then
//! closed):
//!
//! 1. teach the task on the first scene, and execute it (it succeeds);
//! 2. change the scene: the Switcher flags an anomaly, the user branches and demonstrates the
//!    recovery from where the robot stands; the DS is inserted and the Switcher retrains;
//! 3. execute on both scenes: each run picks its branch without help.
//!
//! Both lessons run by default; `--lessons` picks some of them, in the order given.
//!
//! The server is the deployable one: `seeswitch serve` started as a child process on a
//! loopback port, reached only over gRPC by a robot principal and a teacher principal of
//! their own (and an auditor that waits for retraining). The robot holds on an anomaly until
//! the scripted teacher answers it through Teaching. Every session is then exported as MCAP
//! (`<out>/sessions/<session>.mcap`) from the store the server wrote.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::store_location::OpenStore;
use anyhow::{bail, Context};
use seeswitch_client::{Answer, Endpoint, ExecutionReport, Executor, Supervisor, TeachClient};
use seeswitch_proto::v1::{AnomalyRequest, ExecuteOpen, RecordingHeader, TeachingModality};
use seeswitch_server::principals::{Principals, Role};
use seeswitch_sim::{
    BoardState, Demonstrator, NoiseConfig, SceneConfig, Sim, SimError, SimSample, Slot, Task,
    VariationConfig,
};

use seeswitch_sim::robot::{peg_board, probe_board, samples, SimRobot};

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
    /// The lessons to run, in order: `peg-pick`, `probe-measure`.
    #[arg(long, value_delimiter = ',', default_value = "peg-pick,probe-measure")]
    pub lessons: Vec<String>,
    /// After each lesson, execute each of its two scenes this many more times, autonomously,
    /// each on a freshly seeded scene varied as `--repeat-*` say (rollouts for
    /// `eval ds-windows`). Not part of the checks.
    #[arg(long, default_value_t = 0)]
    pub repeat: usize,
    /// Vary the lighting of the repeated executions' scenes.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub repeat_lighting: bool,
    /// Camera-mount jitter of the repeated executions' scenes, metres (rotation 10× this,
    /// radians).
    #[arg(long, default_value_t = 0.002)]
    pub repeat_jitter: f64,
    /// Distractor objects on the repeated executions' scenes.
    #[arg(long, default_value_t = 0)]
    pub repeat_distractors: usize,
    /// Run the lessons against a server someone else started (e.g. `https://lab:50051`)
    /// instead of starting `seeswitch serve` here; then no MCAPs are written (they are read
    /// from the store: `seeswitch export mcap` where it is).
    #[arg(long, requires_all = ["robot_token", "teacher_token"])]
    pub server: Option<String>,
    /// The robot principal's token on `--server`.
    #[arg(long, env = "SEESWITCH_ROBOT_TOKEN")]
    pub robot_token: Option<String>,
    /// The teacher principal's token on `--server`.
    #[arg(long, env = "SEESWITCH_TEACHER_TOKEN")]
    pub teacher_token: Option<String>,
    /// The CA certificate (PEM) of an https `--server`.
    #[arg(long)]
    pub ca: Option<PathBuf>,
}

impl DemoArgs {
    /// The appearance variation of the repeated executions. Without one, a repeat would
    /// replay the same frames bit for bit (simulator and policy are deterministic), and
    /// held-out rollouts would tell an evaluation nothing new.
    fn repeat_variation(&self) -> VariationConfig {
        VariationConfig {
            distractors: self.repeat_distractors,
            lighting: self.repeat_lighting,
            camera_jitter: self.repeat_jitter,
            colours: false,
        }
    }
}

/// What the scripted teacher answers in each session: it knows which scenes it has taught,
/// so it approves an anomaly on a known scene (Refine) and branches on a new one — unless the
/// robot has switched to the branch the scene does not call for: a teacher does not approve
/// what the robot does there (it would teach that branch this scene), and stops it (Branch,
/// nothing taught).
type Plan = Arc<std::sync::Mutex<std::collections::HashMap<String, Expect>>>;

/// The scripted teacher's answer in one session, and the part that is the wrong branch for
/// its scene (once both branches exist).
#[derive(Clone, Copy, Debug)]
struct Expect {
    answer: Answer,
    wrong_part: Option<&'static str>,
}

impl Expect {
    /// The answer to an anomaly raised on `part`.
    fn answer(&self, part: &str) -> Answer {
        if self.wrong_part == Some(part) {
            Answer::Branch
        } else {
            self.answer
        }
    }
}

/// The scripted teacher, a client of its own with the teacher's token: it answers every
/// anomaly of `task` through Teaching as `plan` says for its session.
async fn scripted_teacher(
    teacher: &Endpoint,
    task: &str,
    plan: &Plan,
) -> anyhow::Result<Supervisor> {
    let plan = plan.clone();
    let decide = move |w: &seeswitch_proto::v1::WaitingAnomaly| {
        let plan = plan.lock().unwrap_or_else(|p| p.into_inner());
        plan.get(&w.session)
            .map_or(Answer::Approve, |e| e.answer(&w.part))
    };
    Supervisor::start(teacher, task, decide)
        .await
        .context("the scripted teacher could not watch for anomalies")
}

/// One lesson of the demo: a task taught on one scene, then met on another.
pub(crate) struct Lesson {
    /// Task id.
    pub(crate) task: &'static str,
    /// What the simulator checks for success.
    goal: Task,
    /// The scene taught first.
    taught: (&'static str, BoardState),
    /// The scene that calls for a recovery.
    novel: (&'static str, BoardState),
    /// How the user demonstrates the task (and its recovery).
    demonstrate: Demonstrate,
}

/// A scripted demonstration of a lesson's task from wherever the robot stands.
type Demonstrate = fn(&mut Demonstrator, &mut Sim) -> Result<Vec<SimSample>, SimError>;

pub(crate) fn lessons() -> [Lesson; 2] {
    let (peg, door) = (peg_board, probe_board);
    [
        Lesson {
            task: "peg-pick",
            goal: Task::PegPick,
            taught: ("lA", peg(Slot::A)),
            novel: ("lB", peg(Slot::B)),
            // From wherever the peg stands now.
            demonstrate: |d, sim| {
                let slot = sim.board().peg.unwrap_or(Slot::A);
                d.peg_pick(sim, slot)
            },
        },
        Lesson {
            task: "probe-measure",
            goal: Task::ProbeMeasure,
            taught: ("door-open", door(true)),
            novel: ("door-closed", door(false)),
            // Opens the door first when it is closed.
            demonstrate: |d, sim| d.probe_measure(sim, Slot::A),
        },
    ]
}

/// One run: the robot from home on a scene, executed until done (or the user branches).
pub(crate) struct Run {
    pub(crate) name: String,
    pub(crate) report: ExecutionReport,
    pub(crate) success: bool,
    /// Which of the lesson's runs it was.
    pub(crate) kind: RunKind,
}

/// The place of a run in its lesson.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RunKind {
    /// On a scene the teacher has taught; `autonomous` once the recovery is taught too (the
    /// Switcher alone picks the branch), `taught_scene` false on the changed scene.
    Known {
        taught_scene: bool,
        autonomous: bool,
    },
    /// On the changed scene before its recovery is taught: it must raise an anomaly.
    Changed,
}

/// What one lesson showed.
pub(crate) struct Outcome {
    pub(crate) lesson: &'static str,
    pub(crate) runs: Vec<Run>,
    /// The changed scenes met before the recovery was taught ([`Repeats::probes`]).
    pub(crate) probes: Vec<Run>,
    pub(crate) recovery_ok: bool,
    pub(crate) retrain_ms: u64,
    pub(crate) frames: Vec<seeswitch_sim::RgbImage>,
}

impl Outcome {
    /// The lesson's checks: success on the taught scene, an anomaly on the novel one, a
    /// successful recovery, then the right branch on each scene, chosen by the Switcher
    /// itself (a false alarm the user approves is reported, it does not choose the branch).
    fn checks(&self) -> Vec<(String, bool)> {
        let r = &self.runs;
        let own = |r: &Run| r.report.answer != Some(Answer::Branch);
        vec![
            (
                format!(
                    "{}: first execution succeeds on the taught scene",
                    self.lesson
                ),
                r[0].success && own(&r[0]),
            ),
            (
                format!("{}: the changed scene raises an anomaly", self.lesson),
                r[1].report.anomaly.is_some(),
            ),
            (
                format!("{}: the recovery demonstration succeeds", self.lesson),
                self.recovery_ok,
            ),
            (
                format!(
                    "{}: taught scene: stays on its branch and succeeds",
                    self.lesson
                ),
                r[2].success && r[2].report.switches.is_empty() && own(&r[2]),
            ),
            (
                format!(
                    "{}: changed scene: switches to the recovery and succeeds",
                    self.lesson
                ),
                r[3].success && r[3].report.switches.len() == 1 && own(&r[3]),
            ),
        ]
    }
}

/// Runs the demo: every lesson picked against a server, then the sessions' MCAPs, the
/// pictures, the table of runs, the checks and `summary.json`; fails when a check does.
pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    std::fs::create_dir_all(a.out.join("sessions"))
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let Executed {
        outcomes,
        store: store_dir,
        mut sim,
    } = execute_lessons(&a, 0)?;
    let exported = match &store_dir {
        Some(dir) => export_sessions(dir, &a.out, &outcomes)?,
        None => Vec::new(),
    };
    let frames: Vec<_> = outcomes.iter().flat_map(|o| o.frames.clone()).collect();
    seeswitch_sim::contact_sheet(&frames, 4).save(a.out.join("eye-in-hand.png"))?;
    sim.render_overview()?.save(a.out.join("overview.png"))?;

    println!("\nSee & Switch demo (seed {})", a.seed);
    let runs = print_runs(&outcomes);
    let (checks, ok) = print_checks(&outcomes);
    let summary = Summary {
        runs,
        checks,
        ok,
        store: store_dir,
        exported,
    };
    write_summary(&a, &outcomes, summary, started)?;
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

/// Prints the table of every lesson's runs, each lesson's recovery and retraining time
/// under them; the runs as `summary.json` records them.
fn print_runs(outcomes: &[Outcome]) -> Vec<serde_json::Value> {
    println!(
        "{:<28} {:>6} {:>8} {:>12} {:>11} {:>11}  switches / anomaly",
        "run", "steps", "success", "final part", "decide p50", "decide p99"
    );
    let mut json_runs = Vec::new();
    for o in outcomes {
        for r in &o.runs {
            json_runs.push(print_run(o.lesson, r));
        }
        println!(
            "{}: recovery demonstration succeeded: {}; Switcher retrained in {} ms",
            o.lesson, o.recovery_ok, o.retrain_ms
        );
    }
    json_runs
}

/// Prints one run of `lesson` as a row of the table; the run as `summary.json` records it.
fn print_run(lesson: &str, r: &Run) -> serde_json::Value {
    let (p50, p99) = percentiles(&r.report.decision_us);
    let answer = match r.report.answer {
        Some(Answer::Approve) => format!("approved (Refine) by {}", r.report.answered_by),
        Some(Answer::Dismiss) => format!("dismissed by {}", r.report.answered_by),
        Some(Answer::Branch) => format!("branched by {}", r.report.answered_by),
        None => "unanswered".into(),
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
        "{:<28} {:>6} {:>8} {:>12} {:>9}ms {:>9}ms  {} {}",
        r.name,
        r.report.steps,
        r.success,
        r.report.final_part,
        p50 / 1000,
        p99 / 1000,
        switches.join(", "),
        anomaly.clone().unwrap_or_default()
    );
    serde_json::json!({
        "task": lesson, "run": r.name, "steps": r.report.steps, "success": r.success,
        "done": r.report.done, "final_part": r.report.final_part, "switches": switches,
        "anomaly": anomaly, "decision_us_p50": p50, "decision_us_p99": p99,
        "rollout": r.report.rollout, "graph_version": r.report.graph_version,
        "anomalies": r.report.anomalies,
        "first_directive_ms": r.report.first_directive_us.map(|us| us as f64 / 1000.0),
        "mcap": format!("sessions/{}.mcap", r.name),
    })
}

/// Prints every lesson's checks; the checks as `summary.json` records them, and whether all
/// of them hold.
fn print_checks(outcomes: &[Outcome]) -> (Vec<serde_json::Value>, bool) {
    let mut json_checks = Vec::new();
    let mut ok = true;
    for (what, good) in outcomes.iter().flat_map(Outcome::checks) {
        println!("  [{}] {what}", if good { "ok" } else { "FAILED" });
        json_checks.push(serde_json::json!({"check": what, "ok": good}));
        ok &= good;
    }
    (json_checks, ok)
}

/// The lessons as they ran, the store of a server started for them, and the first lesson's
/// simulator.
pub(crate) struct Executed {
    pub(crate) outcomes: Vec<Outcome>,
    pub(crate) store: Option<PathBuf>,
    pub(crate) sim: Sim,
}

/// Runs the lessons `a` picks against its server (started here unless `--server`), with
/// `probes` varied changed scenes met before each recovery is taught; stops the server.
pub(crate) fn execute_lessons(a: &DemoArgs, probes: usize) -> anyhow::Result<Executed> {
    let all = lessons();
    let lessons = pick_lessons(&all, &a.lessons)?;
    let mut sim = Sim::new(&SceneConfig {
        seed: a.seed,
        board: lessons[0].taught.1,
        ..SceneConfig::default()
    })
    .context("the demo needs MuJoCo and the FR3 model: run .ci/setup.sh first")?;
    let target = Target::start(a)?;
    let rt = tokio::runtime::Runtime::new()?;
    let repeats = Repeats {
        n: a.repeat,
        variation: a.repeat_variation(),
        probes,
    };
    let outcomes = rt.block_on(run_lessons(
        a,
        &target.endpoints,
        &mut sim,
        &lessons,
        &repeats,
    ));
    let store = target.stop()?;
    Ok(Executed {
        outcomes: outcomes?,
        store,
        sim,
    })
}

/// What `summary.json` records besides the options and the lessons' retraining times.
struct Summary {
    runs: Vec<serde_json::Value>,
    checks: Vec<serde_json::Value>,
    /// Whether every check holds.
    ok: bool,
    /// The store of a server started here.
    store: Option<PathBuf>,
    /// The sessions' MCAP files, relative to the output folder.
    exported: Vec<String>,
}

/// Writes `<out>/summary.json`.
fn write_summary(
    a: &DemoArgs,
    outcomes: &[Outcome],
    s: Summary,
    started: Instant,
) -> anyhow::Result<()> {
    let mut artefacts = vec![
        "summary.json".to_string(),
        "eye-in-hand.png".into(),
        "overview.png".into(),
    ];
    artefacts.extend(s.exported);
    let growth = match &s.store {
        Some(dir) => crate::store_growth::retrain_growth(dir)?,
        None => None,
    };
    let json = serde_json::json!({
        "seed": a.seed, "runs": s.runs, "checks": s.checks,
        "store_growth_per_retrain": growth.map(|g| g.json()),
        "retrain_ms": outcomes.iter().map(|o| (o.lesson, o.retrain_ms)).collect::<std::collections::BTreeMap<_, _>>(),
        "ok": s.ok, "elapsed_s": started.elapsed().as_secs_f64(),
        "session_start_ms_p50": session_start_ms_p50(outcomes),
        "store": s.store, "server": a.server, "artefacts": artefacts,
    });
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    Ok(())
}

/// The lessons named, in order.
fn pick_lessons<'a>(all: &'a [Lesson], names: &[String]) -> anyhow::Result<Vec<&'a Lesson>> {
    let mut picked = Vec::new();
    for name in names {
        let lesson = all
            .iter()
            .find(|l| l.task == name)
            .with_context(|| format!("no lesson {name:?}: pick from peg-pick, probe-measure"))?;
        picked.push(lesson);
    }
    anyhow::ensure!(!picked.is_empty(), "name at least one lesson");
    Ok(picked)
}

/// Where the demo's clients connect: the teacher and the robot, each as its own principal.
struct Endpoints {
    teacher: Endpoint,
    robot: Endpoint,
}

/// The server the lessons run against: `seeswitch serve` started here on a store of the
/// demo's, or one someone else runs.
struct Target {
    endpoints: Endpoints,
    local: Option<(crate::child_server::ChildServer, PathBuf)>,
}

impl Target {
    fn start(a: &DemoArgs) -> anyhow::Result<Self> {
        if let Some(url) = &a.server {
            let with_ca = |e: Endpoint| -> anyhow::Result<Endpoint> {
                let Some(ca) = &a.ca else { return Ok(e) };
                let ca_pem =
                    std::fs::read(ca).with_context(|| format!("reading {}", ca.display()))?;
                Ok(e.with_tls(seeswitch_client::ClientTls {
                    ca_pem,
                    domain: None,
                    identity: None,
                }))
            };
            let token = |t: &Option<String>| t.clone().unwrap_or_default();
            let endpoints = Endpoints {
                teacher: with_ca(Endpoint::new(url.clone(), token(&a.teacher_token)))?,
                robot: with_ca(Endpoint::new(url.clone(), token(&a.robot_token)))?,
            };
            tracing::info!(
                server = url,
                "running the lessons against a server started elsewhere"
            );
            return Ok(Target {
                endpoints,
                local: None,
            });
        }
        let store_dir = a.store.clone().unwrap_or_else(|| a.out.join("store"));
        if a.store.is_none() && store_dir.exists() {
            std::fs::remove_dir_all(&store_dir)
                .with_context(|| format!("cannot empty {}", store_dir.display()))?;
        }
        let tokens = demo_principals(&store_dir)?;
        let server = crate::child_server::ChildServer::start(&store_dir)?;
        let addr = server.addr().to_string();
        tracing::info!(%addr, store = %store_dir.display(), "server up");
        Ok(Target {
            endpoints: Endpoints {
                teacher: Endpoint::new(addr.clone(), tokens.teacher),
                robot: Endpoint::new(addr, tokens.robot),
            },
            local: Some((server, store_dir)),
        })
    }

    /// Stops a server started here; returns its store.
    fn stop(self) -> anyhow::Result<Option<PathBuf>> {
        let Some((server, store_dir)) = self.local else {
            return Ok(None);
        };
        server.stop()?;
        Ok(Some(store_dir))
    }
}

/// Every lesson in turn, stopping at the first that fails.
async fn run_lessons(
    a: &DemoArgs,
    endpoints: &Endpoints,
    sim: &mut Sim,
    lessons: &[&Lesson],
    repeats: &Repeats,
) -> anyhow::Result<Vec<Outcome>> {
    let mut outcomes = Vec::new();
    for (i, lesson) in lessons.iter().enumerate() {
        let at = (i + 1, lessons.len());
        outcomes.push(teach_and_execute(endpoints, sim, a.seed, lesson, at, repeats).await?);
    }
    Ok(outcomes)
}

/// Every session as MCAP, straight from the store the server wrote.
fn export_sessions(
    store_dir: &std::path::Path,
    out: &std::path::Path,
    outcomes: &[Outcome],
) -> anyhow::Result<Vec<String>> {
    let store = crate::store_cmd::open_existing(store_dir)?;
    let mut exported = Vec::new();
    for r in outcomes.iter().flat_map(|o| &o.runs) {
        let path = out.join("sessions").join(format!("{}.mcap", r.name));
        let file = std::io::BufWriter::new(
            std::fs::File::create(&path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        );
        let n = seeswitch_server::export::session_to_mcap(&*store, &*store, &r.name, file)
            .with_context(|| format!("exporting session {} as MCAP", r.name))?;
        tracing::info!(session = r.name, frames = n.frames, path = %path.display(), "session exported");
        exported.push(format!("sessions/{}.mcap", r.name));
    }
    Ok(exported)
}

/// Bearer tokens of the demo's principals.
struct DemoTokens {
    teacher: String,
    robot: String,
}

/// One principal per part the demo plays, added to the store before its server starts; the
/// server records each as its events' actor.
fn demo_principals(store_dir: &std::path::Path) -> anyhow::Result<DemoTokens> {
    let store = OpenStore::open_dir(store_dir)
        .with_context(|| format!("opening the store in {}", store_dir.display()))?;
    let principals = Principals::new(store);
    let token = |name: &str, role: Role| {
        principals
            .ensure(name, &[role], "local:demo")
            .map(|t| t.token)
    };
    Ok(DemoTokens {
        teacher: token("teacher:demo-user", Role::Teacher)?,
        robot: token("robot:fr3-sim", Role::Robot)?,
    })
}

/// The repeated executions after a lesson: how many per scene, on scenes varied how; and how
/// many varied changed scenes to meet before the recovery is taught (each must raise an
/// anomaly; the teacher branches and teaches nothing).
pub(crate) struct Repeats {
    pub(crate) n: usize,
    pub(crate) variation: VariationConfig,
    pub(crate) probes: usize,
}

/// Teaches `lesson`, meets its novel scene, teaches the recovery, and executes both scenes
/// (then `repeats.n` more times each, on varied scenes).
async fn teach_and_execute(
    endpoints: &Endpoints,
    sim: &mut Sim,
    seed: u64,
    lesson: &Lesson,
    at: (usize, usize),
    repeats: &Repeats,
) -> anyhow::Result<Outcome> {
    let teacher_at = endpoints.teacher.clone();
    let teacher = TeachClient::connect(&teacher_at).await?;
    let plan = Plan::default();
    let supervisor = scripted_teacher(&teacher_at, lesson.task, &plan).await?;
    let mut exec = Executor::connect(&endpoints.robot).await?;
    let mut l = LessonRun {
        lesson,
        at,
        teacher,
        exec: Exec {
            exec: &mut exec,
            plan: &plan,
        },
        sim,
        demonstrator: Demonstrator::new(seed, NoiseConfig::default()).recording(true),
        runs: Vec::new(),
        probes: Vec::new(),
        frames: Vec::new(),
    };
    let demo_len = l.teach().await?;
    l.execute_taught(demo_len).await?;
    l.probe_changed(seed, repeats, demo_len).await?;
    let (anomaly, t) = l.meet_novel(demo_len).await?;
    let recovery = l.teach_recovery(anomaly, t).await?;
    let length = demo_len + recovery.len;
    l.execute_both(length).await?;
    l.repeat(seed, repeats, length).await?;
    for a in supervisor.stop().await? {
        tracing::info!(session = a.anomaly.session, anomaly = a.anomaly.anomaly, answer = ?a.answer, "answered");
    }
    Ok(Outcome {
        lesson: lesson.task,
        runs: l.runs,
        probes: l.probes,
        recovery_ok: recovery.ok,
        retrain_ms: recovery.retrain_ms,
        frames: l.frames,
    })
}

/// One lesson under way: the teacher's and the robot's clients, the simulator and the
/// user's demonstrator, and what the runs so far showed.
struct LessonRun<'a> {
    lesson: &'a Lesson,
    /// This lesson's place among the lessons: (n, of how many).
    at: (usize, usize),
    teacher: TeachClient,
    exec: Exec<'a>,
    sim: &'a mut Sim,
    demonstrator: Demonstrator,
    runs: Vec<Run>,
    probes: Vec<Run>,
    /// Eye-in-hand frames for the contact sheet.
    frames: Vec<seeswitch_sim::RgbImage>,
}

/// How the recovery's teaching went.
struct Recovery {
    /// Whether the recovery demonstration reached the goal.
    ok: bool,
    /// Its samples.
    len: usize,
    /// From recording it until the Switcher had retrained.
    retrain_ms: u64,
}

impl LessonRun<'_> {
    /// Announces step `i` of 5.
    fn step(&self, i: usize, what: String) {
        let ((n, count), task) = (self.at, self.lesson.task);
        tracing::info!("{what}");
        eprintln!("==> [{n}/{count} {task}] {i}/5 {what}");
    }

    /// The session name of run `name` of this lesson's task.
    fn session(&self, name: &str) -> String {
        format!("{}-{name}", self.lesson.task)
    }

    /// Executes the lesson on `scene` in session `name` (`known`: a scene the teacher has
    /// taught), on the lesson's simulator; keeps the run and returns its frames.
    async fn execute_on(
        &mut self,
        scene: &(&'static str, BoardState),
        name: &str,
        kind: RunKind,
        length: usize,
    ) -> anyhow::Result<Vec<seeswitch_sim::RgbImage>> {
        let session = self.session(name);
        let (r, f) = execute(
            &mut self.exec,
            self.sim,
            (self.lesson, scene),
            &session,
            kind,
            length,
        )
        .await?;
        self.runs.push(r);
        Ok(f)
    }

    /// Step 1: creates the task and records its demonstration on the taught scene; the
    /// demonstration's length.
    async fn teach(&mut self) -> anyhow::Result<usize> {
        let (task, taught) = (self.lesson.task, &self.lesson.taught);
        self.step(1, format!("teaching {task} on scene {}", taught.0));
        self.teacher
            .create_task(task, task, 10, &format!("{task}-create"))
            .await?;
        self.sim.reset(&taught.1)?;
        let demo = (self.lesson.demonstrate)(&mut self.demonstrator, self.sim)?;
        anyhow::ensure!(
            self.sim.task_success(self.lesson.goal),
            "the scripted demonstration of {task} did not reach its goal"
        );
        let header = RecordingHeader {
            task: task.into(),
            command_id: format!("{task}-teach"),
            recording: format!("{task}-demo"),
            modality: TeachingModality::Scripted as i32,
            part: "s0".into(),
            ..Default::default()
        };
        self.teacher
            .record_demonstration(header, samples(&demo)?)
            .await?;
        tracing::info!(samples = demo.len(), "demonstration recorded");
        self.frames.push(demo[demo.len() / 3].frame.clone());
        Ok(demo.len())
    }

    /// Step 2: executes on the taught scene.
    async fn execute_taught(&mut self, length: usize) -> anyhow::Result<()> {
        let taught = self.lesson.taught;
        self.step(2, format!("executing on scene {}", taught.0));
        let f = self
            .execute_on(&taught, &format!("1-{}", taught.0), KNOWN_TAUGHT, length)
            .await?;
        self.frames.extend(f.into_iter().step_by(60).take(1));
        Ok(())
    }

    /// Step 3: executes on the novel scene, which must raise an anomaly: its id and task
    /// time.
    async fn meet_novel(&mut self, length: usize) -> anyhow::Result<(String, u32)> {
        let novel = self.lesson.novel;
        self.step(
            3,
            format!("changing the scene to {} and executing again", novel.0),
        );
        let f = self
            .execute_on(&novel, &format!("2-{}", novel.0), RunKind::Changed, length)
            .await?;
        self.frames.extend(f.last().cloned());
        let last = self.runs.last().expect("the run was kept");
        let Some((anomaly, t, _, _, _)) = last.report.anomaly.clone() else {
            bail!(
                "{}: the scene {} raised no anomaly: the Switcher did not notice the change",
                self.lesson.task,
                novel.0
            );
        };
        Ok((anomaly, t))
    }

    /// Step 4: the user confirms `anomaly` (at task time `t`) and demonstrates the recovery
    /// from where the robot stands; the DS is inserted, and the Switcher retrains.
    async fn teach_recovery(&mut self, anomaly: String, t: u32) -> anyhow::Result<Recovery> {
        let (task, novel) = (self.lesson.task, self.lesson.novel);
        self.step(
            4,
            "the user confirms the anomaly and demonstrates the recovery from where the robot stands"
                .into(),
        );
        self.teacher
            .confirm_anomaly(AnomalyRequest {
                task: task.into(),
                command_id: format!("{task}-confirm"),
                anomaly: anomaly.clone(),
                expected_version: 0,
            })
            .await?;
        let recovery = (self.lesson.demonstrate)(&mut self.demonstrator, self.sim)?;
        let ok = self.sim.task_success(self.lesson.goal);
        let header = RecordingHeader {
            task: task.into(),
            command_id: format!("{task}-recovery"),
            recording: format!("{task}-recovery-{}", novel.0),
            modality: TeachingModality::Scripted as i32,
            part: "s1".into(),
            anomaly,
            new_ds: "ds1".into(),
            tail: "s0b".into(),
            ..Default::default()
        };
        let waiting = Instant::now();
        let g = self
            .teacher
            .record_demonstration(header, samples(&recovery)?)
            .await?;
        tracing::info!(t, successors = ?g.decision_states.first().map(|d| d.successors.clone()), "DS inserted");
        self.await_classifier().await?;
        Ok(Recovery {
            ok,
            len: recovery.len(),
            retrain_ms: waiting.elapsed().as_millis() as u64,
        })
    }

    /// The Switcher retrains in the background; waits (10 minutes at most) until the graph
    /// names the new DS's classifier (what a teacher sees too).
    async fn await_classifier(&mut self) -> anyhow::Result<()> {
        let task = self.lesson.task;
        let teacher = &mut self.teacher;
        tokio::time::timeout(Duration::from_secs(600), async {
            loop {
                let g = teacher
                    .graph(task, seeswitch_client::GraphAt::Latest)
                    .await?;
                if g.decision_states
                    .iter()
                    .any(|d| d.id == "ds1" && !d.classifier.is_empty())
                {
                    return anyhow::Ok(());
                }
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        })
        .await
        .context("the Switcher did not retrain within 10 minutes")?
    }

    /// Step 5: executes autonomously on the taught scene, then on the novel one.
    async fn execute_both(&mut self, length: usize) -> anyhow::Result<()> {
        let (taught, novel) = (self.lesson.taught, self.lesson.novel);
        self.step(
            5,
            format!(
                "executing autonomously on scene {}, then on {}",
                taught.0, novel.0
            ),
        );
        self.execute_on(
            &taught,
            &format!("3-{}", taught.0),
            autonomous(true),
            length,
        )
        .await?;
        let f = self
            .execute_on(&novel, &format!("4-{}", novel.0), autonomous(false), length)
            .await?;
        self.frames.extend(f.into_iter().step_by(80).take(1));
        Ok(())
    }

    /// Executes each scene `repeats.n` more times, autonomously, each on a fresh scene whose
    /// seed draws the variation (and only that).
    async fn repeat(&mut self, seed: u64, repeats: &Repeats, length: usize) -> anyhow::Result<()> {
        let ((n, count), task) = (self.at, self.lesson.task);
        for i in 1..=repeats.n {
            for (k, scene) in [self.lesson.taught, self.lesson.novel]
                .into_iter()
                .enumerate()
            {
                eprintln!(
                    "==> [{n}/{count} {task}] repeat {i}/{}: scene {}",
                    repeats.n, scene.0
                );
                let seed = seed.wrapping_mul(10_000).wrapping_add((2 * i + k) as u64);
                let mut varied = varied_sim(seed, &scene, &repeats.variation)?;
                let session = self.session(&format!("r{i}-{}", scene.0));
                let (r, _) = execute(
                    &mut self.exec,
                    &mut varied,
                    (self.lesson, &scene),
                    &session,
                    autonomous(k == 0),
                    length,
                )
                .await?;
                self.runs.push(r);
            }
        }
        Ok(())
    }

    /// Meets the changed scene `repeats.probes` times on freshly varied scenes before its
    /// recovery is taught: each must raise an anomaly; the teacher branches and teaches
    /// nothing, so the graph stays as it was.
    async fn probe_changed(
        &mut self,
        seed: u64,
        repeats: &Repeats,
        length: usize,
    ) -> anyhow::Result<()> {
        let ((n, count), task, novel) = (self.at, self.lesson.task, self.lesson.novel);
        for i in 1..=repeats.probes {
            eprintln!(
                "==> [{n}/{count} {task}] changed scene {i}/{}: {}",
                repeats.probes, novel.0
            );
            let seed = seed.wrapping_mul(10_000).wrapping_add(5_000 + i as u64);
            let mut varied = varied_sim(seed, &novel, &repeats.variation)?;
            let session = self.session(&format!("p{i}-{}", novel.0));
            let (r, _) = execute(
                &mut self.exec,
                &mut varied,
                (self.lesson, &novel),
                &session,
                RunKind::Changed,
                length,
            )
            .await?;
            self.probes.push(r);
        }
        Ok(())
    }
}

/// The robot's executor, and what the scripted teacher will answer in each of its sessions.
struct Exec<'a> {
    exec: &'a mut Executor,
    plan: &'a Plan,
}

/// The first run, on the taught scene, before any recovery.
const KNOWN_TAUGHT: RunKind = RunKind::Known {
    taught_scene: true,
    autonomous: false,
};

/// A run once both scenes are taught, on the taught scene or the changed one.
fn autonomous(taught_scene: bool) -> RunKind {
    RunKind::Known {
        taught_scene,
        autonomous: true,
    }
}

/// A simulator on `scene` whose `seed` draws the `variation` (and only that).
fn varied_sim(
    seed: u64,
    scene: &(&'static str, BoardState),
    variation: &VariationConfig,
) -> anyhow::Result<Sim> {
    Ok(Sim::new(&SceneConfig {
        seed,
        board: scene.1,
        variation: variation.clone(),
        ..SceneConfig::default()
    })?)
}

/// Executes `lesson` from home on `scene`; the scripted teacher approves an anomaly on a
/// scene it has taught and branches on the changed one.
async fn execute(
    exec: &mut Exec<'_>,
    sim: &mut Sim,
    (lesson, scene): (&Lesson, &(&'static str, BoardState)),
    session: &str,
    kind: RunKind,
    length: usize,
) -> anyhow::Result<(Run, Vec<seeswitch_sim::RgbImage>)> {
    let known = kind != RunKind::Changed;
    sim.reset(&scene.1)?;
    let open = ExecuteOpen {
        task: lesson.task.into(),
        robot: "fr3-sim".into(),
        session: session.into(),
        camera: Some(crate::robot_cmd::sim_camera()),
        ..Default::default()
    };
    let mut robot = SimRobot::new(sim, 400);
    // Tracking lags the reference a little; allow several control periods per timestep.
    let answer = if known {
        Answer::Approve
    } else {
        Answer::Branch
    };
    // Once both branches are taught, a robot on the recovery on the taught scene has
    // switched wrongly. (On the changed scene the robot stands on the taught branch until it
    // switches inside the DS window, so its part alone does not say it went wrong.)
    let wrong_part = match kind {
        RunKind::Known {
            taught_scene: true,
            autonomous: true,
        } => Some("s1"),
        _ => None,
    };
    exec.plan
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(session.to_string(), Expect { answer, wrong_part });
    let report = exec.exec.run(open, &mut robot, length * 6).await?;
    let frames = std::mem::take(&mut robot.frames);
    let success = report.done && sim.task_success(lesson.goal);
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
            kind,
        },
        frames,
    ))
}

/// The median time from asking for a session to its first directive, over every run, ms.
pub(crate) fn session_start_ms_p50(outcomes: &[Outcome]) -> f64 {
    let starts: Vec<u64> = outcomes
        .iter()
        .flat_map(|o| o.runs.iter().chain(&o.probes))
        .filter_map(|r| r.report.first_directive_us)
        .collect();
    percentiles(&starts).0 as f64 / 1000.0
}

pub(crate) fn percentiles(us: &[u64]) -> (u64, u64) {
    if us.is_empty() {
        return (0, 0);
    }
    let mut v = us.to_vec();
    v.sort_unstable();
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}
