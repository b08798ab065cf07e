//! `seeswitch replay`: a recorded session decided again — its frames, poses, commands and
//! answers through Algorithm 1 and the Switcher of a graph version — on a running server
//! (`History.ReplaySession`) or offline on a stopped server's store; the steps whose decision
//! changes, and a summary per session (with `--all-sessions`, of every session of a task).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use seeswitch_client::HistoryClient;
use seeswitch_proto::v1 as pb;
use seeswitch_server::api::AppState;
use seeswitch_server::codec::session::{replay_summary_to_pb, replayed_step_to_pb};
use seeswitch_server::execution::list_sessions;
use seeswitch_server::projection::AsOf;
use seeswitch_store::EventStore;
use seeswitch_switcher::SwitcherConfig;

use crate::source::Source;
use crate::switcher_files::{default_threads, Named, SwitcherFiles};

/// `seeswitch replay`.
#[derive(Clone, Debug, clap::Args)]
pub struct ReplayArgs {
    /// The session to replay.
    #[arg(
        long,
        required_unless_present = "all_sessions",
        conflicts_with = "all_sessions"
    )]
    pub session: Option<String>,
    /// Every session of `--task`, one after the other.
    #[arg(long, requires = "task")]
    pub all_sessions: bool,
    /// The task whose sessions `--all-sessions` replays.
    #[arg(long)]
    pub task: Option<String>,
    /// Decide with the graph as of this version (a number) or time (RFC 3339); default: the
    /// version each session executed.
    #[arg(long, value_parser = parse_as_of)]
    pub as_of: Option<AsOfArg>,
    /// JSON lines: each changed step, each session's summary; the last line is one object
    /// with `steps`, `changed_decisions` and `max_score_diff` at top level.
    #[arg(long)]
    pub json: bool,
    /// Print every step, not only those whose decision changed.
    #[arg(long)]
    pub steps: bool,
    /// Offline: the embedding cache (default: beside the store, as `serve` keeps it).
    #[arg(long, conflicts_with = "server")]
    pub embedding_cache: Option<PathBuf>,
    #[command(flatten)]
    pub source: Source,
}

/// A graph version or a time to decide with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AsOfArg {
    /// The task's event count.
    Version(u64),
    /// µs since the Unix epoch.
    Time(i64),
}

fn parse_as_of(text: &str) -> Result<AsOfArg, String> {
    if let Ok(v) = text.parse::<u64>() {
        return Ok(AsOfArg::Version(v));
    }
    crate::history_cmd::parse_time(text)
        .map(AsOfArg::Time)
        .map_err(|e| format!("give a graph version (a number) or a time: {e}"))
}

/// Runs `seeswitch replay`.
pub fn run(a: ReplayArgs) -> anyhow::Result<()> {
    let mut print = Printer::new(a.json, a.steps);
    match (&a.source.store, &a.source.server) {
        (Some(dir), _) => replay_offline(&a, dir, &mut print)?,
        (None, Some(server)) => replay_remote(&a, server, &mut print)?,
        (None, None) => unreachable!("clap requires --store or --server"),
    }
    print.finish(a.all_sessions);
    Ok(())
}

/// The state over a stopped server's store, with the Switcher `serve` would load (and its
/// embedding cache, beside the store unless `cache` names another).
fn offline_state(dir: &Path, cache: Option<&Path>) -> anyhow::Result<AppState> {
    let store = crate::store_cmd::open_existing(dir)?;
    let files = SwitcherFiles::resolve(Named::default(), Named::default());
    let embedder = files.load(default_threads())?;
    let cache = cache.map_or_else(|| dir.with_extension("embeddings"), Path::to_path_buf);
    AppState::over(store)
        .with_switcher(Arc::new(embedder), &cache, SwitcherConfig::default())
        .with_context(|| format!("opening the embedding cache in {}", cache.display()))
}

fn replay_offline(a: &ReplayArgs, dir: &Path, print: &mut Printer) -> anyhow::Result<()> {
    let state = offline_state(dir, a.embedding_cache.as_deref())?;
    let engine = state
        .engine
        .expect("a state with the Switcher has an engine");
    let as_of = a.as_of.map(|x| match x {
        AsOfArg::Version(v) => AsOf::Version(v),
        AsOfArg::Time(t) => AsOf::Time(t),
    });
    for session in sessions_offline(a, &*state.store)? {
        let record = engine.recorded_session(&session)?;
        let summary = engine.replay(&record, as_of, |step| {
            print.step(&session, &replayed_step_to_pb(step));
            true
        })?;
        print.summary(&replay_summary_to_pb(summary));
    }
    Ok(())
}

/// The sessions to replay offline, oldest first.
fn sessions_offline(a: &ReplayArgs, store: &dyn EventStore) -> anyhow::Result<Vec<String>> {
    if let Some(s) = &a.session {
        return Ok(vec![s.clone()]);
    }
    let mut found = list_sessions(store, a.task.as_deref(), "", usize::MAX)?;
    found.sort_by(|x, y| (x.started_us, &x.session).cmp(&(y.started_us, &y.session)));
    Ok(found.into_iter().map(|i| i.session).collect())
}

fn replay_remote(a: &ReplayArgs, server: &str, print: &mut Printer) -> anyhow::Result<()> {
    let endpoint = a.source.endpoint(server)?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mut history = HistoryClient::connect(&endpoint).await?;
        let sessions = match &a.session {
            Some(s) => vec![s.clone()],
            None => sessions_remote(&mut history, a.task.as_deref().unwrap_or("")).await?,
        };
        for session in sessions {
            let request = pb::ReplayRequest {
                session: session.clone(),
                as_of_version: a.as_of.and_then(|x| match x {
                    AsOfArg::Version(v) => Some(v),
                    AsOfArg::Time(_) => None,
                }),
                as_of_time_us: a.as_of.and_then(|x| match x {
                    AsOfArg::Time(t) => Some(t),
                    AsOfArg::Version(_) => None,
                }),
            };
            let mut entries = history.replay_session(request).await?;
            while let Some(e) = entries.message().await? {
                match e.entry {
                    Some(pb::replay_entry::Entry::Step(step)) => print.step(&session, &step),
                    Some(pb::replay_entry::Entry::Summary(s)) => print.summary(&s),
                    None => {}
                }
            }
        }
        anyhow::Ok(())
    })
}

/// Every session of `task` on the server, oldest first.
async fn sessions_remote(history: &mut HistoryClient, task: &str) -> anyhow::Result<Vec<String>> {
    let mut found = Vec::new();
    let mut after = String::new();
    loop {
        let page = history.list_sessions(task, &after).await?;
        found.extend(page.sessions);
        match found.last() {
            Some(last) if page.more => after = last.session.clone(),
            _ => break,
        }
    }
    found.sort_by(|x, y| (x.started_us, &x.session).cmp(&(y.started_us, &y.session)));
    Ok(found.into_iter().map(|i| i.session).collect())
}

/// A step's decision, as people read it.
fn decision(s: &pb::SessionStep) -> String {
    let kind = pb::DecisionKind::try_from(s.verdict).unwrap_or(pb::DecisionKind::Unspecified);
    let scores = || {
        let best = s
            .labels
            .iter()
            .zip(&s.scores)
            .max_by(|x, y| x.1.total_cmp(y.1));
        best.map_or(String::new(), |(l, x)| format!(" ({l} {x:.3})"))
    };
    match kind {
        pb::DecisionKind::Switch => format!("switch→{}{}", s.next_part, scores()),
        pb::DecisionKind::Anomaly if !s.anomaly.is_empty() => format!(
            "anomaly (score {:.3}, threshold {:.3})",
            s.anomaly_score, s.threshold
        ),
        pb::DecisionKind::Anomaly => "hold".to_string(),
        _ => format!("continue{}", scores()),
    }
}

/// Prints steps and summaries, as a table or JSON lines, and totals them.
struct Printer {
    json: bool,
    every_step: bool,
    total: Total,
}

#[derive(Default)]
struct Total {
    sessions: u64,
    steps: u64,
    changed_decisions: u64,
    identical_steps: u64,
    max_score_diff: f32,
    course_changed: Vec<String>,
}

impl Printer {
    fn new(json: bool, every_step: bool) -> Self {
        Printer {
            json,
            every_step,
            total: Total::default(),
        }
    }

    fn step(&mut self, session: &str, s: &pb::ReplayedStep) {
        if !(s.changed || self.every_step) {
            return;
        }
        let Some(rec) = &s.recorded else { return };
        // Where the replay stands elsewhere than the record, say where.
        let replayed = s.replayed.as_ref().map(|r| {
            if r.part == rec.part {
                decision(r)
            } else {
                format!("{} on {} at t={}", decision(r), r.part, r.t)
            }
        });
        if self.json {
            let line = serde_json::json!({
                "session": session, "seq": rec.seq, "t": rec.t, "part": rec.part,
                "recorded": decision(rec), "replayed": replayed, "changed": s.changed,
                "identical": s.identical, "score_diff": s.score_diff,
            });
            println!("{line}");
            return;
        }
        let mark = if s.changed { "*" } else { " " };
        let replayed = replayed.unwrap_or_else(|| "(ended before)".into());
        println!(
            "{mark} {session} seq {:>5}  t={:<5} {:<8} recorded {:<40} replayed {} (Δscore {:.3})",
            rec.seq,
            rec.t,
            rec.part,
            decision(rec),
            replayed,
            s.score_diff
        );
    }

    fn summary(&mut self, s: &pb::ReplaySummary) {
        let t = &mut self.total;
        t.sessions += 1;
        t.steps += s.steps;
        t.changed_decisions += s.changed_decisions;
        t.identical_steps += s.identical_steps;
        t.max_score_diff = t.max_score_diff.max(s.max_score_diff);
        if s.course_changed {
            t.course_changed.push(s.session.clone());
        }
        if self.json {
            let line = serde_json::json!({
                "session": s.session, "task": s.task, "recorded_version": s.recorded_version,
                "as_of_version": s.as_of_version, "steps": s.steps,
                "changed_decisions": s.changed_decisions, "identical_steps": s.identical_steps,
                "max_score_diff": s.max_score_diff, "course_changed": s.course_changed,
                "recorded_course": s.recorded_course, "replayed_course": s.replayed_course,
            });
            println!("{line}");
            return;
        }
        println!(
            "session {} (task {}, executed at v{}, decided as of v{}): {} steps, {} changed, {} bit for bit, max score difference {:.4}",
            s.session, s.task, s.recorded_version, s.as_of_version, s.steps,
            s.changed_decisions, s.identical_steps, s.max_score_diff
        );
        println!("  recorded: {}", course(&s.recorded_course));
        if s.course_changed {
            println!("  replayed: {}", course(&s.replayed_course));
        } else {
            println!("  replayed: the same course");
        }
    }

    /// The totals over every session replayed (with `--all-sessions`).
    fn finish(&self, all_sessions: bool) {
        if !all_sessions {
            return;
        }
        let t = &self.total;
        if self.json {
            let line = serde_json::json!({
                "sessions": t.sessions, "steps": t.steps,
                "changed_decisions": t.changed_decisions, "identical_steps": t.identical_steps,
                "max_score_diff": t.max_score_diff, "sessions_course_changed": t.course_changed,
            });
            println!("{line}");
            return;
        }
        println!(
            "{} sessions, {} steps: {} decisions changed, {} steps bit for bit; {} would now branch differently{}",
            t.sessions,
            t.steps,
            t.changed_decisions,
            t.identical_steps,
            t.course_changed.len(),
            if t.course_changed.is_empty() {
                String::new()
            } else {
                format!(": {}", t.course_changed.join(", "))
            }
        );
    }
}

fn course(events: &[String]) -> String {
    if events.is_empty() {
        "no switch, no anomaly".into()
    } else {
        events.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_decision_reads_as_its_verdict_target_and_best_score() {
        let step = |verdict: pb::DecisionKind, anomaly: &str| pb::SessionStep {
            verdict: verdict as i32,
            next_part: "s1".into(),
            labels: vec!["s0b".into(), "s1".into()],
            scores: vec![0.1, 0.9],
            anomaly: anomaly.into(),
            anomaly_score: 0.4,
            threshold: 0.6,
            ..Default::default()
        };
        assert_eq!(
            decision(&step(pb::DecisionKind::Switch, "")),
            "switch→s1 (s1 0.900)"
        );
        assert_eq!(
            decision(&step(pb::DecisionKind::Anomaly, "run-a1")),
            "anomaly (score 0.400, threshold 0.600)"
        );
        assert_eq!(decision(&step(pb::DecisionKind::Anomaly, "")), "hold");
        assert_eq!(
            decision(&step(pb::DecisionKind::Continue, "")),
            "continue (s1 0.900)"
        );
    }

    #[test]
    fn as_of_is_a_version_or_a_time() {
        assert_eq!(parse_as_of("7"), Ok(AsOfArg::Version(7)));
        assert_eq!(
            parse_as_of("1970-01-01T00:00:01Z"),
            Ok(AsOfArg::Time(1_000_000))
        );
        let err = parse_as_of("last tuesday").unwrap_err();
        assert!(err.contains("a graph version"), "{err}");
    }
}
