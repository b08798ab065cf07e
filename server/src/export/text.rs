//! The lines an export logs (`foxglove.Log`): what each step decided and what each record
//! event says, as a person reads them.

use seeswitch_domain::session::{SessionEvent, Step, StepVerdict};

/// The classifier's scores, best first: `" — s1 0.930, s0b 0.051"` (empty without a DS).
fn scores(s: &Step) -> String {
    let mut pairs: Vec<(&String, f32)> = s.labels.iter().zip(s.scores.iter().copied()).collect();
    pairs.sort_by(|a, b| b.1.total_cmp(&a.1));
    let said: Vec<String> = pairs.iter().map(|(l, x)| format!("{l} {x:.3}")).collect();
    if said.is_empty() {
        String::new()
    } else {
        format!(" — {}", said.join(", "))
    }
}

/// The anomaly score against its threshold (empty where no model judged the view).
fn familiarity(s: &Step) -> String {
    if s.anomaly_score.is_finite() && s.threshold.is_finite() {
        format!(
            "; anomaly score {:.3}, threshold {:.3}",
            s.anomaly_score, s.threshold
        )
    } else {
        String::new()
    }
}

/// What step `s` decided, and whether a person should look (an anomaly raised).
pub(super) fn step_line(s: &Step) -> (String, bool) {
    let at = format!("seq {} t={} {}", s.seq, s.t, s.part);
    let how = match (s.verdict, &s.anomaly) {
        (StepVerdict::Anomaly, Some(a)) => format!("anomaly {a} raised"),
        (StepVerdict::Anomaly, None) => "hold (waiting on a teacher, or paused)".to_string(),
        (StepVerdict::Switch, _) => format!("switch to {}", s.next_part),
        (StepVerdict::Continue, _) => "continue".to_string(),
    };
    let line = format!("{at}: {how}{}{}", scores(s), familiarity(s));
    (line, s.anomaly.is_some())
}

/// What a record event says.
pub(super) fn event_line(e: &SessionEvent) -> String {
    match e {
        SessionEvent::ExecutionStarted {
            task,
            robot,
            graph_version,
            epsilon,
            ..
        } => {
            format!("{robot} started task {task} at graph version {graph_version} (ε {epsilon} m)")
        }
        SessionEvent::ExecutionResumed {
            next_seq, t, part, ..
        } => {
            format!("resumed at seq {next_seq}, t={t} on {part}")
        }
        SessionEvent::ExecutionTakenOver { server, from } => {
            format!("taken over by server {server} after server {from} died")
        }
        SessionEvent::SwitchDecided {
            t, from, to, ds, ..
        } => {
            format!("switched {from} → {to} at t={t} (decision state {ds})")
        }
        SessionEvent::StepsRecorded { steps } => format!("{} steps recorded", steps.len()),
        SessionEvent::AnomalyAnswered {
            anomaly,
            kind,
            teacher,
            ..
        } => format!("{teacher} answered {anomaly}: {}", kind.name()),
        SessionEvent::UserCommanded { command, by, .. } => format!("{by}: {}", command.name()),
        SessionEvent::ExecutionFinished {
            outcome,
            steps,
            t,
            final_part,
            anomalies,
            ..
        } => format!(
            "finished {} after {steps} steps at t={t} on {final_part}, {anomalies} anomalies",
            outcome.name()
        ),
    }
}
