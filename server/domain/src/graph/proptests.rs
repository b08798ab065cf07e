//! Property tests over random teaching histories: demonstrations, rollouts, anomalies at
//! random task times on random parts, confirmed (Branch) or dismissed (Refine).

use std::collections::{BTreeMap, BTreeSet};

use proptest::prelude::*;

use super::testkit::{anomaly, arbitrary_event, ds, part, recording, run};
use super::{
    BranchIds, Command, Recovery, RecoveryDemonstration, TaskEvent, TaskGraph, TaskId, TracePoint,
};

/// One step of a random history; picks index existing objects modulo their count.
#[derive(Debug, Clone)]
enum Op {
    Rollout {
        part: usize,
        len: u32,
    },
    Raise {
        part: usize,
        t: u32,
        with_rollout: bool,
    },
    Confirm {
        anomaly: usize,
        recovery_len: Option<u32>,
    },
    Recover {
        anomaly: usize,
        len: u32,
    },
    Dismiss {
        anomaly: usize,
        rollout: Option<usize>,
    },
    SecondRoot {
        len: u32,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        1 => (any::<usize>(), 1..40u32).prop_map(|(part, len)| Op::Rollout { part, len }),
        4 => (any::<usize>(), any::<u32>(), any::<bool>())
            .prop_map(|(part, t, with_rollout)| Op::Raise { part, t, with_rollout }),
        3 => (any::<usize>(), proptest::option::weighted(0.8, 1..40u32))
            .prop_map(|(anomaly, recovery_len)| Op::Confirm { anomaly, recovery_len }),
        1 => (any::<usize>(), 1..40u32).prop_map(|(anomaly, len)| Op::Recover { anomaly, len }),
        2 => (any::<usize>(), proptest::option::weighted(0.8, any::<usize>()))
            .prop_map(|(anomaly, rollout)| Op::Dismiss { anomaly, rollout }),
        1 => (1..10u32).prop_map(|len| Op::SecondRoot { len }),
    ]
}

fn pick<T: Clone>(items: &[T], i: usize) -> Option<T> {
    (!items.is_empty()).then(|| items[i % items.len()].clone())
}

/// Turns an op into a command against the current graph; fresh ids come from `n`.
fn command(g: &TaskGraph, op: &Op, n: usize) -> Option<Command> {
    let parts: Vec<_> = g.parts.keys().cloned().collect();
    let anomalies: Vec<_> = g.anomalies.keys().cloned().collect();
    let rollouts: Vec<_> = g.rollouts.keys().cloned().collect();
    let ids = BranchIds {
        ds: ds(&format!("d{n}")),
        tail: part(&format!("p{n}b")),
    };
    Some(match op.clone() {
        Op::Rollout { part: p, len } => Command::RecordRollout {
            recording: recording(&format!("ro{n}"), len),
            part: pick(&parts, p)?,
        },
        Op::Raise {
            part: p,
            t,
            with_rollout,
        } => {
            let p = g.part(&pick(&parts, p)?)?;
            Command::RaiseAnomaly {
                anomaly: anomaly(&format!("a{n}")),
                part: p.id.clone(),
                // Now and then one past the end, which must be refused.
                t: p.offset + t % (p.len() + 1),
                score: 0.5,
                rollout: if with_rollout {
                    pick(&rollouts, t as usize)
                } else {
                    None
                },
            }
        }
        Op::Confirm {
            anomaly: a,
            recovery_len,
        } => Command::ConfirmAnomaly {
            anomaly: pick(&anomalies, a)?,
            recovery: recovery_len.map(|len| RecoveryDemonstration {
                recording: recording(&format!("r{n}"), len),
                part: part(&format!("p{n}")),
                ids,
            }),
        },
        Op::Recover { anomaly: a, len } => Command::RecordDemonstration {
            recording: recording(&format!("r{n}"), len),
            part: part(&format!("p{n}")),
            recovery: Some(Recovery {
                anomaly: pick(&anomalies, a)?,
                ids,
            }),
        },
        Op::Dismiss {
            anomaly: a,
            rollout,
        } => Command::DismissAnomaly {
            anomaly: pick(&anomalies, a)?,
            rollout: rollout.and_then(|r| pick(&rollouts, r)),
        },
        Op::SecondRoot { len } => Command::RecordDemonstration {
            recording: recording(&format!("r{n}"), len),
            part: part(&format!("p{n}")),
            recovery: None,
        },
    })
}

/// The structural invariants of a task graph between commands.
fn check_invariants(g: &TaskGraph) -> Result<(), TestCaseError> {
    let root = g
        .root
        .clone()
        .expect("histories start with a demonstration");
    for d in g.decision_states.values() {
        let incoming = g.part(&d.incoming).expect("incoming part exists");
        prop_assert_eq!(incoming.task_span().end, d.t, "incoming part ends at t_d");
        let leading_here = g
            .decision_states
            .values()
            .filter(|o| o.incoming == d.incoming)
            .count();
        prop_assert_eq!(leading_here, 1, "a part leads to at most one DS");
        prop_assert!(
            d.successors.len() >= 2,
            "DS {} has {:?}",
            d.id,
            d.successors
        );
        for s in &d.successors {
            let s = g.part(s).expect("successor exists");
            prop_assert!(d.context_window().contains(&s.offset));
        }
    }
    let pending: std::collections::BTreeSet<_> = g
        .anomalies
        .values()
        .filter(|a| a.status.is_pending())
        .map(|a| a.id.clone())
        .collect();
    prop_assert_eq!(
        &pending,
        &g.pending,
        "the pending index is the pending anomalies"
    );
    for p in g.parts.values() {
        let starts = g
            .decision_states
            .values()
            .filter(|d| d.successors.contains(&p.id))
            .count();
        prop_assert_eq!(
            starts,
            usize::from(p.id != root),
            "part {} reachable once",
            p.id
        );
        prop_assert!(p.start < p.end);
        prop_assert!(p.end <= g.recordings[&p.recording].len);
    }
    for v in g.variants() {
        prop_assert_eq!(&v.parts[0], &root);
        for w in v.parts.windows(2) {
            let d = g
                .ds_at_end_of(&w[0])
                .expect("consecutive parts meet at a DS");
            prop_assert!(d.successors.contains(&w[1]));
            prop_assert!(
                g.parts[&w[0]].offset < g.parts[&w[1]].offset,
                "offsets increase"
            );
        }
        prop_assert!(
            g.ds_at_end_of(v.parts.last().unwrap()).is_none(),
            "variant reaches an end"
        );
    }
    // No frame lost or duplicated: the parts of each demonstration tile it exactly.
    let mut covered: BTreeMap<_, Vec<u32>> = BTreeMap::new();
    for p in g.parts.values() {
        covered
            .entry(p.recording.clone())
            .or_default()
            .extend(p.start..p.end);
    }
    for (r, mut samples) in covered {
        samples.sort_unstable();
        let all: Vec<u32> = (0..g.recordings[&r].len).collect();
        prop_assert_eq!(samples, all, "recording {} tiled exactly", r);
    }
    Ok(())
}

fn traces(g: &TaskGraph) -> BTreeSet<Vec<TracePoint>> {
    g.variants().iter().map(|v| g.trace(v)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn random_teaching_histories_keep_the_graph_sound(
        e in 1..6u32,
        root_len in 2..80u32,
        ops in proptest::collection::vec(op(), 1..40),
    ) {
        let task = TaskId::new("t").unwrap();
        let mut g = TaskGraph::new(task.clone());
        let mut log = run(&mut g, Command::CreateTask { name: "random".into(), context_window: e }).unwrap();
        let root = Command::RecordDemonstration { recording: recording("d0", root_len), part: part("p0"), recovery: None };
        log.extend(run(&mut g, root).unwrap());
        let mut seen = traces(&g);
        let mut branches = 0;
        for (n, op) in ops.iter().enumerate() {
            let Some(cmd) = command(&g, op, n) else { continue };
            let before = g.clone();
            match run(&mut g, cmd) {
                Ok(events) => {
                    branches += events.iter().filter(|e| matches!(e, TaskEvent::BranchAdded { .. })).count();
                    log.extend(events);
                }
                Err(_) => prop_assert_eq!(&g, &before, "a refused command changes nothing"),
            }
            check_invariants(&g)?;
            let now = traces(&g);
            prop_assert!(seen.is_subset(&now), "an earlier variant's behaviour changed");
            seen = now;
        }
        prop_assert_eq!(g.variants().len(), branches + 1);
        prop_assert_eq!(g.version, log.len() as u64);

        // Replay from scratch, and from the snapshot after every prefix.
        prop_assert_eq!(&TaskGraph::replay(task.clone(), &log).unwrap(), &g);
        let mut snapshot = TaskGraph::new(task);
        for k in 0..=log.len() {
            let mut resumed = snapshot.clone();
            for e in &log[k..] {
                resumed.apply(e).unwrap();
            }
            prop_assert_eq!(&resumed, &g, "resumed after {} events", k);
            if k < log.len() {
                snapshot.apply(&log[k]).unwrap();
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_events_are_applied_or_refused_without_panic_or_change(
        fresh in any::<bool>(),
        events in proptest::collection::vec(arbitrary_event(), 1..30),
    ) {
        let mut g = TaskGraph::new(TaskId::new("t").unwrap());
        if !fresh {
            g = super::testkit::with_root(10, 100);
            run(&mut g, super::testkit::raise("a1", "s0", 40)).unwrap();
            run(&mut g, super::testkit::confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
            run(&mut g, Command::RecordRollout { recording: recording("ro", 20), part: part("s0b") }).unwrap();
            run(&mut g, super::testkit::raise("a2", "s0b", 70)).unwrap();
        }
        for e in &events {
            let before = g.clone();
            match g.apply(e) {
                Ok(()) => prop_assert_eq!(g.version(), before.version() + 1),
                Err(_) => prop_assert_eq!(&g, &before),
            }
            let _ = g.variants();
        }
    }
}
