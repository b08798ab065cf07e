//! `seeswitch history --summary`: per task, who taught how much through which modality —
//! demonstrations, recoveries and rollouts per principal and modality — the decision states
//! inserted, the anomalies and their answers, and the Switcher's retrainings.

use std::collections::BTreeMap;

use seeswitch_server::audit::AuditLine;

/// One task's teaching, tallied from its history lines.
#[derive(Debug, Default, PartialEq)]
pub struct TaskSummary {
    /// Per (principal, modality): demonstrations, recoveries, rollouts.
    pub by_teacher: BTreeMap<(String, String), [u64; 3]>,
    /// Decision states inserted.
    pub decision_states: u64,
    /// Anomalies raised, confirmed (a recovery followed), dismissed (Refine).
    pub anomalies: [u64; 3],
    /// Switcher retrainings, and what the last one said (head, examples, accuracy).
    pub retrainings: u64,
    /// The last retraining's line.
    pub last_retraining: Option<String>,
}

impl TaskSummary {
    fn add(&mut self, l: &AuditLine) {
        let mut count = |i: usize| {
            self.by_teacher
                .entry((l.actor.clone(), l.modality.clone()))
                .or_default()[i] += 1;
        };
        match l.kind.as_str() {
            "DemonstrationRecorded" => count(0),
            "BranchAdded" => count(1),
            "RolloutRecorded" => count(2),
            "DecisionStateInserted" => self.decision_states += 1,
            "AnomalyRaised" => self.anomalies[0] += 1,
            "AnomalyConfirmed" => self.anomalies[1] += 1,
            "AnomalyDismissed" => self.anomalies[2] += 1,
            "SwitcherRetrained" => {
                self.retrainings += 1;
                self.last_retraining = Some(l.what.clone());
            }
            _ => {}
        }
    }

    /// As `--summary --json` prints it (with `task`).
    pub fn json(&self, task: &str) -> serde_json::Value {
        let teachers: Vec<_> = self
            .by_teacher
            .iter()
            .map(|((actor, modality), [demos, recoveries, rollouts])| {
                serde_json::json!({
                    "actor": actor, "modality": modality, "demonstrations": demos,
                    "recoveries": recoveries, "rollouts": rollouts,
                })
            })
            .collect();
        serde_json::json!({
            "task": task, "by_teacher": teachers, "decision_states": self.decision_states,
            "anomalies_raised": self.anomalies[0], "anomalies_confirmed": self.anomalies[1],
            "anomalies_dismissed": self.anomalies[2], "retrainings": self.retrainings,
            "last_retraining": self.last_retraining,
        })
    }

    /// As `--summary` prints it.
    pub fn print(&self, task: &str) {
        println!("task {task}");
        for ((actor, modality), [demos, recoveries, rollouts]) in &self.by_teacher {
            let modality = if modality.is_empty() { "-" } else { modality };
            println!(
                "  {actor:<24} {modality:<11} {demos} demonstration(s), {recoveries} recovery(ies), {rollouts} rollout(s)"
            );
        }
        let [raised, confirmed, dismissed] = self.anomalies;
        println!(
            "  decision states inserted {}; anomalies raised {raised}, confirmed {confirmed}, dismissed {dismissed}",
            self.decision_states
        );
        match &self.last_retraining {
            Some(last) => println!("  retrainings {}; last: {last}", self.retrainings),
            None => println!("  retrainings 0"),
        }
    }
}

/// Each task's summary, by task, from its lines.
pub fn summarise<'a>(
    lines: impl IntoIterator<Item = &'a AuditLine>,
) -> BTreeMap<String, TaskSummary> {
    let mut out: BTreeMap<String, TaskSummary> = BTreeMap::new();
    for l in lines {
        out.entry(l.task.clone()).or_default().add(l);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(kind: &str, actor: &str, modality: &str) -> AuditLine {
        AuditLine {
            position: 0,
            time_us: 0,
            actor: actor.into(),
            modality: modality.into(),
            kind: kind.into(),
            recording: String::new(),
            task: "peg".into(),
            version: 1,
            what: format!("{kind} by {actor}"),
            metrics: None,
        }
    }

    #[test]
    fn a_summary_counts_teaching_per_principal_and_modality() {
        let lines = [
            line("TaskCreated", "teacher:alice", ""),
            line("DemonstrationRecorded", "teacher:alice", "kinesthetic"),
            line("RolloutRecorded", "robot:fr3/arm-1", "scripted"),
            line("AnomalyRaised", "robot:fr3/arm-1", ""),
            line("AnomalyConfirmed", "teacher:bob", ""),
            line("DecisionStateInserted", "teacher:bob", ""),
            line("BranchAdded", "teacher:bob", "joystick"),
            line("SwitcherRetrained", "switcher", ""),
            line("RolloutRecorded", "robot:fr3/arm-1", "scripted"),
        ];
        let s = &summarise(&lines)["peg"];
        let of = |a: &str, m: &str| s.by_teacher[&(a.to_string(), m.to_string())];
        assert_eq!(of("teacher:alice", "kinesthetic"), [1, 0, 0]);
        assert_eq!(of("teacher:bob", "joystick"), [0, 1, 0]);
        assert_eq!(of("robot:fr3/arm-1", "scripted"), [0, 0, 2]);
        assert_eq!(
            (s.decision_states, s.anomalies, s.retrainings),
            (1, [1, 1, 0], 1)
        );
        assert_eq!(
            s.json("peg")["last_retraining"],
            "SwitcherRetrained by switcher"
        );
    }
}
