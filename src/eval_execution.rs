//! `seeswitch eval execution`: decision quality in execution, through `seeswitch serve`.
//!
//! The demo's lessons run against a server started as a child process (or `--server`); then
//! each lesson meets its changed scene `--repeats` more times on freshly varied scenes before
//! the recovery is taught (each must raise an anomaly), and after it executes each scene
//! `--repeats` more times, autonomously, on freshly varied scenes. The variation
//! (`--lighting`, `--jitter`, `--distractors`) is drawn from `--seed`, never tuned to.
//!
//! Writes `DIR/execution.json` (figures overall and per scene) and `DIR/execution.png`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::demo::{self, DemoArgs, Outcome, Run, RunKind};
use crate::store_growth::{retrain_growth, Growth};
use seeswitch_client::Answer;

/// Options of `eval execution`.
#[derive(clap::Args)]
pub struct ExecutionArgs {
    /// Seed of the scenes' variation and of the demonstrator's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Varied executions per scene (and varied changed scenes met before each recovery).
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// Vary the lighting of the varied scenes.
    #[arg(long)]
    pub lighting: bool,
    /// Camera-mount jitter of the varied scenes, metres (rotation 10× this, radians).
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Distractor objects on the varied scenes.
    #[arg(long, default_value_t = 0)]
    pub distractors: usize,
    /// The lessons to run, in order: `peg-pick`, `probe-measure`.
    #[arg(long, value_delimiter = ',', default_value = "peg-pick,probe-measure")]
    pub lessons: Vec<String>,
    /// Where `execution.json`, `execution.png` and the store go.
    #[arg(long, default_value = "eval-out/execution")]
    pub out: PathBuf,
}

/// Runs the evaluation and writes its report.
pub fn run(a: ExecutionArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let demo_args = DemoArgs {
        store: None,
        out: a.out.clone(),
        seed: a.seed,
        lessons: a.lessons.clone(),
        repeat: a.repeats,
        repeat_lighting: a.lighting,
        repeat_jitter: a.jitter,
        repeat_distractors: a.distractors,
        server: None,
        robot_token: None,
        teacher_token: None,
        ca: None,
    };
    let executed = demo::execute_lessons(&demo_args, a.repeats)?;
    let growth = match &executed.store {
        Some(dir) => retrain_growth(dir)?,
        None => None,
    };
    let report = report(&a, &executed.outcomes, growth);
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(a.out.join("execution.json"), &json)?;
    plot(&a.out.join("execution.png"), &report)?;
    print_summary(&report);
    println!("report in {}", a.out.join("execution.json").display());
    Ok(())
}

/// The figures of a set of runs (one scene, or all).
#[derive(Default)]
struct Tally {
    /// Autonomous runs, and those that took the right branch and succeeded.
    autonomous: usize,
    right: usize,
    /// Runs on a scene the teacher had taught, the anomalies they raised on the right branch
    /// (false alarms), and the runs stopped on the wrong branch by an anomaly (caught).
    known: usize,
    false_alarms: usize,
    wrong_branch_caught: usize,
    /// Changed scenes met before their recovery, and those that raised an anomaly.
    changed: usize,
    detected: usize,
    decision_us: Vec<u64>,
    start_us: Vec<u64>,
}

impl Tally {
    fn add(&mut self, r: &Run) {
        self.decision_us.extend(&r.report.decision_us);
        self.start_us.extend(r.report.first_directive_us);
        match r.kind {
            RunKind::Changed => {
                self.changed += 1;
                self.detected += usize::from(r.report.anomalies > 0);
            }
            RunKind::Known {
                taught_scene,
                autonomous,
            } => {
                self.known += 1;
                // The teacher stops a robot on the wrong branch (Branch, nothing taught):
                // that anomaly was right to be raised.
                let caught = usize::from(r.report.answer == Some(Answer::Branch));
                self.wrong_branch_caught += caught;
                self.false_alarms += r.report.anomalies.saturating_sub(caught);
                if autonomous {
                    self.autonomous += 1;
                    self.right += usize::from(right_branch(r, taught_scene));
                }
            }
        }
    }

    fn json(&self) -> serde_json::Value {
        let rate = |n: usize, of: usize| (of > 0).then(|| n as f64 / of as f64);
        let ms = |us: &[u64]| demo::percentiles(us).0 as f64 / 1000.0;
        serde_json::json!({
            "right_branch_rate": rate(self.right, self.autonomous),
            "false_alarms_per_run": rate(self.false_alarms, self.known),
            "changed_scene_detection_rate": rate(self.detected, self.changed),
            "decision_ms_p50": ms(&self.decision_us),
            "session_start_ms_p50": ms(&self.start_us),
            "autonomous_runs": self.autonomous,
            "runs_on_taught_scenes": self.known,
            "false_alarms": self.false_alarms,
            "wrong_branch_caught": self.wrong_branch_caught,
            "changed_scenes": self.changed,
        })
    }
}

/// The Switcher alone took the branch the scene calls for, and the task succeeded: on the
/// scene taught first, no switch; on the changed one, one switch, to the recovery.
fn right_branch(r: &Run, taught_scene: bool) -> bool {
    let own = r.report.answer != Some(Answer::Branch);
    let switches = &r.report.switches;
    let branch = if taught_scene {
        switches.is_empty()
    } else {
        switches.len() == 1 && switches[0].2 == "s1"
    };
    r.success && own && branch
}

/// `execution.json`: the options, the figures over every run, and per scene.
fn report(a: &ExecutionArgs, outcomes: &[Outcome], growth: Option<Growth>) -> serde_json::Value {
    let mut all = Tally::default();
    let mut scenes: BTreeMap<String, Tally> = BTreeMap::new();
    for o in outcomes {
        for r in o.runs.iter().chain(&o.probes) {
            all.add(r);
            scenes
                .entry(scene_of(o.lesson, &r.name))
                .or_default()
                .add(r);
        }
    }
    let mut json = all.json();
    let top = json.as_object_mut().expect("an object");
    top.insert(
        "store_growth_per_retrain_bytes".into(),
        serde_json::json!(growth.map(|g| g.per_retrain_bytes())),
    );
    top.insert(
        "store_growth_per_retrain".into(),
        growth.map_or(serde_json::Value::Null, |g| g.json()),
    );
    top.insert(
        "options".into(),
        serde_json::json!({
            "seed": a.seed, "repeats": a.repeats, "lighting": a.lighting,
            "jitter_m": a.jitter, "distractors": a.distractors, "lessons": a.lessons,
        }),
    );
    top.insert(
        "scenes".into(),
        scenes.iter().map(|(k, t)| (k.clone(), t.json())).collect(),
    );
    json
}

/// `<lesson>/<scene>` of a run named `<lesson>-<n>-<scene>`.
fn scene_of(lesson: &str, run: &str) -> String {
    let rest = run
        .strip_prefix(lesson)
        .unwrap_or(run)
        .trim_start_matches('-');
    let scene = rest.split_once('-').map_or(rest, |(_, scene)| scene);
    format!("{lesson}/{scene}")
}

fn print_summary(report: &serde_json::Value) {
    println!("\nseeswitch eval execution");
    for key in [
        "right_branch_rate",
        "false_alarms_per_run",
        "changed_scene_detection_rate",
        "decision_ms_p50",
        "session_start_ms_p50",
        "store_growth_per_retrain_bytes",
        "store_growth_per_retrain",
    ] {
        println!("{key:<32} {}", report[key]);
    }
    if let Some(scenes) = report["scenes"].as_object() {
        for (scene, t) in scenes {
            println!(
                "  {scene:<28} right {}  false alarms/run {}  detected {}",
                t["right_branch_rate"],
                t["false_alarms_per_run"],
                t["changed_scene_detection_rate"]
            );
        }
    }
}

/// Per scene: right-branch and detection rates (%), false alarms per run.
fn plot(path: &Path, report: &serde_json::Value) -> anyhow::Result<()> {
    let scenes = report["scenes"].as_object().cloned().unwrap_or_default();
    let panel = |key: &str, scale: f64| -> Vec<(String, f64)> {
        scenes
            .iter()
            .filter_map(|(s, t)| t[key].as_f64().map(|v| (s.clone(), v * scale)))
            .collect()
    };
    seeswitch_lab::eval::plot::bars(
        path,
        "eval execution: per scene",
        &[
            ("right branch, %".into(), panel("right_branch_rate", 100.0)),
            (
                "false alarms per run".into(),
                panel("false_alarms_per_run", 1.0),
            ),
            (
                "changed scene detected, %".into(),
                panel("changed_scene_detection_rate", 100.0),
            ),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_client::ExecutionReport;

    fn run(name: &str, kind: RunKind, anomalies: usize, switches: &[&str]) -> Run {
        let mut report = ExecutionReport::default();
        report.anomalies = anomalies;
        report.decision_us = vec![100_000, 120_000, 140_000];
        report.first_directive_us = Some(400_000);
        report.switches = switches
            .iter()
            .map(|to| (5, "s0b".to_string(), to.to_string()))
            .collect();
        Run {
            name: name.into(),
            report,
            success: true,
            kind,
        }
    }

    /// `r` as stopped by the teacher on the wrong branch.
    fn stopped(mut r: Run) -> Run {
        r.report.answer = Some(Answer::Branch);
        r.success = false;
        r
    }

    #[test]
    fn the_report_counts_branches_false_alarms_and_detections_per_scene() {
        let known = |taught_scene, autonomous| RunKind::Known {
            taught_scene,
            autonomous,
        };
        let outcome = Outcome {
            lesson: "peg-pick",
            runs: vec![
                run("peg-pick-1-lA", known(true, false), 1, &[]),
                run("peg-pick-2-lB", RunKind::Changed, 1, &[]),
                run("peg-pick-3-lA", known(true, true), 0, &[]),
                run("peg-pick-4-lB", known(false, true), 0, &["s1"]),
                run("peg-pick-r1-lA", known(true, true), 0, &["s1"]),
                run("peg-pick-r1-lB", known(false, true), 1, &["s1"]),
                stopped(run("peg-pick-r2-lA", known(true, true), 1, &["s1"])),
            ],
            probes: vec![run("peg-pick-p1-lB", RunKind::Changed, 0, &[])],
            recovery_ok: true,
            retrain_ms: 0,
            frames: Vec::new(),
        };
        let args = ExecutionArgs {
            seed: 3,
            repeats: 1,
            lighting: true,
            jitter: 0.002,
            distractors: 2,
            lessons: vec!["peg-pick".into()],
            out: PathBuf::from("unused"),
        };
        let growth = Growth {
            retrainings: 3,
            classifier_bytes: 1000,
            new_token_bytes: 234,
        };
        let r = report(&args, &[outcome], Some(growth));
        // r1-lA and r2-lA switched on the taught scene: 3 of 5 autonomous runs right.
        assert_eq!(r["right_branch_rate"], 0.6);
        // Two false alarms over the six runs on taught scenes; r2-lA's anomaly, which
        // stopped it on the wrong branch, was right.
        assert_eq!(r["false_alarms"], 2);
        assert_eq!(r["false_alarms_per_run"], 2.0 / 6.0);
        assert_eq!(r["wrong_branch_caught"], 1);
        // One of the two changed scenes raised one.
        assert_eq!(r["changed_scene_detection_rate"], 0.5);
        assert_eq!(r["decision_ms_p50"], 120.0);
        assert_eq!(r["session_start_ms_p50"], 400.0);
        assert_eq!(r["store_growth_per_retrain_bytes"], 1234);
        assert_eq!(r["store_growth_per_retrain"]["new_token_blob_bytes"], 234);
        let la = &r["scenes"]["peg-pick/lA"];
        assert_eq!(la["right_branch_rate"], 1.0 / 3.0);
        assert_eq!(la["changed_scene_detection_rate"], serde_json::Value::Null);
        assert_eq!(r["scenes"]["peg-pick/lB"]["changed_scenes"], 2);
    }

    #[test]
    fn scene_names_come_from_run_names() {
        assert_eq!(scene_of("peg-pick", "peg-pick-r3-lB"), "peg-pick/lB");
        assert_eq!(
            scene_of("probe-measure", "probe-measure-1-door-open"),
            "probe-measure/door-open"
        );
    }
}
