//! Commands and the decide function: what the user or robot asks for, turned into events.

use super::{
    AnomalyId, AnomalyStatus, DsId, GraphError, PartId, Recording, RecordingId, TaskEvent,
    TaskGraph,
};

/// Ids for a recovery's branch, chosen by the client so that a retry names the same objects.
/// `ds` and `tail` are used only when a new DS is inserted; when the anomaly lies inside the
/// window of the DS the active part starts at, the recovery joins that DS and they are unused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BranchIds {
    /// Id of the new DS.
    pub ds: DsId,
    /// Id of the second half of the split part (`s_oldB`).
    pub tail: PartId,
}

/// A recovery demonstration answering a confirmed anomaly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// The anomaly it answers.
    pub anomaly: AnomalyId,
    /// Ids for the branch.
    pub ids: BranchIds,
}

/// A recovery demonstration given together with the confirmation of its anomaly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecoveryDemonstration {
    /// The demonstration.
    pub recording: Recording,
    /// Id of the part it becomes (`s_new`).
    pub part: PartId,
    /// Ids for the branch.
    pub ids: BranchIds,
}

/// A request to change a task.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Start a task with DS context window `context_window` (the paper's `e`;
    /// [`DEFAULT_WINDOW`](super::DEFAULT_WINDOW) is the paper's value).
    CreateTask {
        /// Human-readable name.
        name: String,
        /// Context-window length, timesteps.
        context_window: u32,
    },
    /// A demonstration: the initial one (no `recovery`), or the recovery for an anomaly
    /// confirmed earlier (Branch).
    RecordDemonstration {
        /// The demonstration.
        recording: Recording,
        /// Id of the part it becomes.
        part: PartId,
        /// The anomaly it answers, for a recovery.
        recovery: Option<Recovery>,
    },
    /// Store an execution rollout of `part`.
    RecordRollout {
        /// The rollout.
        recording: Recording,
        /// The part executed.
        part: PartId,
    },
    /// The Switcher flagged an anomaly.
    RaiseAnomaly {
        /// Client-chosen id.
        anomaly: AnomalyId,
        /// The part being executed.
        part: PartId,
        /// Task time.
        t: u32,
        /// Anomaly score.
        score: f32,
        /// The rollout that observed it, if already recorded.
        rollout: Option<RecordingId>,
    },
    /// The user confirmed an anomaly; with `recovery`, the recovery demonstration is
    /// recorded in the same step (atomic Branch).
    ConfirmAnomaly {
        /// The anomaly.
        anomaly: AnomalyId,
        /// The recovery demonstration.
        recovery: Option<RecoveryDemonstration>,
    },
    /// The user approved continuing (Refine): the rollout, named here or on the anomaly,
    /// joins the active part's training set.
    DismissAnomaly {
        /// The anomaly.
        anomaly: AnomalyId,
        /// The rollout to aggregate, if the anomaly did not name one.
        rollout: Option<RecordingId>,
    },
    /// A DS's classifier was retrained in the background (after a Branch or a Refine).
    RecordRetraining(Box<super::Retraining>),
}

impl TaskGraph {
    /// Decides the events for `cmd`. The events are checked by applying them to a copy, so
    /// whatever this returns, [`apply`](TaskGraph::apply) accepts in order.
    pub fn handle(&self, cmd: Command) -> Result<Vec<TaskEvent>, GraphError> {
        let events = match cmd {
            Command::CreateTask { context_window, .. }
                if context_window > super::limits::MAX_CONTEXT_WINDOW =>
            {
                return Err(GraphError::WindowTooLong { context_window })
            }
            Command::CreateTask {
                name,
                context_window,
            } => vec![TaskEvent::TaskCreated {
                name,
                context_window,
            }],
            Command::RecordDemonstration {
                recording,
                part,
                recovery: None,
            } => {
                vec![TaskEvent::DemonstrationRecorded { recording, part }]
            }
            Command::RecordDemonstration {
                recording,
                part,
                recovery: Some(r),
            } => self.recover(recording, part, r)?,
            Command::RecordRollout { recording, part } => {
                vec![TaskEvent::RolloutRecorded { recording, part }]
            }
            Command::RecordRetraining(r) => vec![TaskEvent::SwitcherRetrained(r)],
            Command::RaiseAnomaly {
                anomaly,
                part,
                t,
                score,
                rollout,
            } => {
                vec![TaskEvent::AnomalyRaised {
                    anomaly,
                    part,
                    t,
                    score,
                    rollout,
                }]
            }
            Command::ConfirmAnomaly {
                anomaly,
                recovery: None,
            } => {
                vec![TaskEvent::AnomalyConfirmed { anomaly }]
            }
            Command::ConfirmAnomaly {
                anomaly,
                recovery: Some(r),
            } => {
                let mut events = vec![TaskEvent::AnomalyConfirmed {
                    anomaly: anomaly.clone(),
                }];
                events.extend(self.branch(&anomaly, r.recording, r.part, r.ids)?);
                events
            }
            Command::DismissAnomaly { anomaly, rollout } => self.dismiss(anomaly, rollout)?,
        };
        let mut scratch = self.clone();
        for event in &events {
            scratch.apply(event)?;
        }
        Ok(events)
    }

    /// A recovery demonstration for a confirmed anomaly: a Branch there. Checked first: a
    /// resolved anomaly's part and time may no longer fit the graph.
    fn recover(
        &self,
        recording: Recording,
        part: PartId,
        r: Recovery,
    ) -> Result<Vec<TaskEvent>, GraphError> {
        let status = &self
            .anomaly(&r.anomaly)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, &r.anomaly))?
            .status;
        if *status != AnomalyStatus::Confirmed {
            return Err(GraphError::AnomalyState {
                anomaly: r.anomaly.to_string(),
                status: status.describe(),
                needed: "a recovery needs a confirmed, unresolved anomaly",
            });
        }
        self.branch(&r.anomaly, recording, part, r.ids)
    }

    /// Branch: a recovery at anomaly `id` becomes a new part starting where the robot stood.
    /// It joins the DS the active part starts at when the anomaly lies in that DS's window;
    /// otherwise the active part is split there and a new DS inserted.
    fn branch(
        &self,
        id: &AnomalyId,
        recording: Recording,
        part: PartId,
        ids: BranchIds,
    ) -> Result<Vec<TaskEvent>, GraphError> {
        let a = self
            .anomaly(id)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, id))?;
        let offset = a.t;
        let mut events = Vec::new();
        let ds = match self.active_ds(&a.part, a.t) {
            Some(d) => d.id.clone(),
            None => {
                events.push(TaskEvent::DecisionStateInserted {
                    ds: ids.ds.clone(),
                    t: a.t,
                    split: a.part.clone(),
                    tail: ids.tail,
                });
                ids.ds
            }
        };
        events.push(TaskEvent::BranchAdded {
            ds,
            part,
            recording,
            anomaly: id.clone(),
            offset,
        });
        Ok(events)
    }

    /// Refine: dismiss, and aggregate the rollout unless the part already holds it.
    fn dismiss(
        &self,
        id: AnomalyId,
        rollout: Option<RecordingId>,
    ) -> Result<Vec<TaskEvent>, GraphError> {
        let a = self
            .anomaly(&id)
            .ok_or_else(|| GraphError::unknown(AnomalyId::KIND, &id))?;
        let mut events = vec![TaskEvent::AnomalyDismissed {
            anomaly: id.clone(),
        }];
        let Some(recording) = rollout.or_else(|| a.rollout.clone()) else {
            return Ok(events);
        };
        // Two anomalies of one rollout on one part aggregate it once.
        let held = self
            .part(&a.part)
            .is_some_and(|p| p.rollouts.contains(&recording));
        if !held {
            events.push(TaskEvent::RolloutAggregated {
                ds: self.active_ds(&a.part, a.t).map(|d| d.id.clone()),
                part: a.part.clone(),
                recording,
            });
        }
        Ok(events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::testkit::*;
    use crate::graph::{AnomalyStatus, SkillVariant, TaskId};

    fn variant(parts: &[&str]) -> SkillVariant {
        SkillVariant {
            parts: parts.iter().map(|p| part(p)).collect(),
        }
    }

    #[test]
    fn create_task_and_its_refusals() {
        let mut g = TaskGraph::new(TaskId::new("t1").unwrap());
        assert_eq!(
            g.handle(Command::RecordRollout {
                recording: recording("x", 3),
                part: part("s0")
            }),
            Err(GraphError::NotCreated { task: "t1".into() })
        );
        assert_eq!(
            g.handle(Command::CreateTask {
                name: " ".into(),
                context_window: 10
            }),
            Err(GraphError::BlankName)
        );
        assert_eq!(
            g.handle(Command::CreateTask {
                name: "a".into(),
                context_window: 0
            }),
            Err(GraphError::ZeroWindow)
        );
        assert_eq!(
            g.handle(Command::CreateTask {
                name: "a".into(),
                context_window: 100_000
            }),
            Err(GraphError::WindowTooLong {
                context_window: 100_000
            })
        );
        run(
            &mut g,
            Command::CreateTask {
                name: "peg pick".into(),
                context_window: 10,
            },
        )
        .unwrap();
        assert_eq!(
            (g.name.as_str(), g.context_window, g.version),
            ("peg pick", 10, 1)
        );
        assert_eq!(
            g.handle(Command::CreateTask {
                name: "again".into(),
                context_window: 10
            }),
            Err(GraphError::AlreadyCreated { task: "t1".into() })
        );
    }

    #[test]
    fn initial_demonstration_becomes_the_root() {
        let g = with_root(10, 100);
        let s0 = g.part(&part("s0")).unwrap();
        assert_eq!((s0.start, s0.end, s0.offset), (0, 100, 0));
        assert_eq!(g.root, Some(part("s0")));
        assert_eq!(g.variants(), vec![variant(&["s0"])]);
    }

    #[test]
    fn demonstration_refusals() {
        let mut g = with_root(10, 100);
        let again = Command::RecordDemonstration {
            recording: recording("d1", 5),
            part: part("s9"),
            recovery: None,
        };
        assert_eq!(
            g.handle(again),
            Err(GraphError::RootExists { root: "s0".into() })
        );
        let mut fresh = TaskGraph::new(TaskId::new("t2").unwrap());
        run(
            &mut fresh,
            Command::CreateTask {
                name: "n".into(),
                context_window: 10,
            },
        )
        .unwrap();
        let empty = Command::RecordDemonstration {
            recording: recording("d0", 0),
            part: part("s0"),
            recovery: None,
        };
        assert_eq!(
            fresh.handle(empty),
            Err(GraphError::EmptyRecording {
                recording: "d0".into()
            })
        );
        let dup = Command::RecordRollout {
            recording: recording("d0", 5),
            part: part("s0"),
        };
        assert_eq!(
            g.handle(dup),
            Err(GraphError::Duplicate {
                kind: "recording",
                id: "d0".into()
            })
        );
        run(&mut g, raise("a1", "s0", 50)).unwrap();
        let unconfirmed = Command::RecordDemonstration {
            recording: recording("r1", 5),
            part: part("n1"),
            recovery: Some(Recovery {
                anomaly: anomaly("a1"),
                ids: BranchIds {
                    ds: ds("d1"),
                    tail: part("s0b"),
                },
            }),
        };
        let err = g.handle(unconfirmed).unwrap_err();
        assert_eq!(
            err.to_string(),
            "anomaly a1 is raised; a recovery needs a confirmed, unresolved anomaly"
        );
    }

    #[test]
    fn rollouts_are_recorded_against_a_part() {
        let mut g = with_root(10, 100);
        run(
            &mut g,
            Command::RecordRollout {
                recording: recording("ro1", 80),
                part: part("s0"),
            },
        )
        .unwrap();
        assert_eq!(g.rollouts.get(&rec("ro1")), Some(&part("s0")));
        assert!(
            g.part(&part("s0")).unwrap().rollouts.is_empty(),
            "not training data until aggregated"
        );
        let unknown = Command::RecordRollout {
            recording: recording("ro2", 80),
            part: part("zz"),
        };
        assert_eq!(
            g.handle(unknown),
            Err(GraphError::Unknown {
                kind: "part",
                id: "zz".into()
            })
        );
    }

    #[test]
    fn anomaly_refusals() {
        let mut g = with_root(10, 612);
        let err = g.handle(raise("a1", "s0", 900)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "offset 900 is beyond part s0, which spans task time 0..612"
        );
        assert!(matches!(
            g.handle(raise("a1", "s0", 612)),
            Err(GraphError::OffsetBeyondPart { .. })
        ));
        assert_eq!(
            g.handle(raise("a1", "nope", 3)),
            Err(GraphError::Unknown {
                kind: "part",
                id: "nope".into()
            })
        );
        let nan = Command::RaiseAnomaly {
            anomaly: anomaly("a1"),
            part: part("s0"),
            t: 3,
            score: f32::NAN,
            rollout: None,
        };
        assert!(matches!(
            g.handle(nan),
            Err(GraphError::NonFiniteScore { .. })
        ));
        let ghost = Command::RaiseAnomaly {
            anomaly: anomaly("a1"),
            part: part("s0"),
            t: 3,
            score: 0.2,
            rollout: Some(rec("d0")),
        };
        assert_eq!(
            g.handle(ghost),
            Err(GraphError::NotARollout {
                recording: "d0".into()
            })
        );
        run(&mut g, raise("a1", "s0", 3)).unwrap();
        assert_eq!(
            g.handle(raise("a1", "s0", 4)),
            Err(GraphError::Duplicate {
                kind: "anomaly",
                id: "a1".into()
            })
        );
        assert_eq!(
            g.handle(Command::ConfirmAnomaly {
                anomaly: anomaly("zz"),
                recovery: None
            }),
            Err(GraphError::Unknown {
                kind: "anomaly",
                id: "zz".into()
            })
        );
        assert_eq!(
            g.handle(Command::DismissAnomaly {
                anomaly: anomaly("zz"),
                rollout: None
            }),
            Err(GraphError::Unknown {
                kind: "anomaly",
                id: "zz".into()
            })
        );
    }

    #[test]
    fn confirm_with_recovery_splits_and_branches_atomically() {
        let mut g = with_root(10, 100);
        let before = g.trace(&g.variants()[0]);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        let events = run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        let names: Vec<_> = events.iter().map(TaskEvent::type_name).collect();
        assert_eq!(
            names,
            ["AnomalyConfirmed", "DecisionStateInserted", "BranchAdded"]
        );
        let s0 = g.part(&part("s0")).unwrap();
        let s0b = g.part(&part("s0b")).unwrap();
        let n1 = g.part(&part("n1")).unwrap();
        assert_eq!((s0.start, s0.end, s0.offset), (0, 40, 0));
        assert_eq!(
            (s0b.recording.as_str(), s0b.start, s0b.end, s0b.offset),
            ("d0", 40, 100, 40)
        );
        assert_eq!((n1.start, n1.end, n1.offset), (0, 30, 40));
        let d1 = g.ds_at_end_of(&part("s0")).unwrap();
        assert_eq!((d1.t, d1.window), (40, 10));
        assert_eq!(g.successors(&ds("d1")).unwrap(), [part("s0b"), part("n1")]);
        assert_eq!(
            g.variants(),
            vec![variant(&["s0", "s0b"]), variant(&["s0", "n1"])]
        );
        assert_eq!(
            g.trace(&g.variants()[0]),
            before,
            "existing behaviour is untouched"
        );
        assert_eq!(
            g.anomaly(&anomaly("a1")).unwrap().status,
            AnomalyStatus::Branched { part: part("n1") }
        );
        assert_eq!(g.pending_anomalies().count(), 0);
        let names: Vec<_> = g
            .training_parts(&ds("d1"))
            .unwrap()
            .iter()
            .map(|p| p.id.clone())
            .collect();
        assert_eq!(names, [part("s0b"), part("n1")]);
    }

    #[test]
    fn confirm_then_demonstrate_gives_the_same_graph() {
        let mut atomic = with_root(10, 100);
        run(&mut atomic, raise("a1", "s0", 40)).unwrap();
        run(&mut atomic, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        let mut stepwise = with_root(10, 100);
        run(&mut stepwise, raise("a1", "s0", 40)).unwrap();
        let events = run(
            &mut stepwise,
            Command::ConfirmAnomaly {
                anomaly: anomaly("a1"),
                recovery: None,
            },
        )
        .unwrap();
        assert_eq!(
            events,
            [TaskEvent::AnomalyConfirmed {
                anomaly: anomaly("a1")
            }]
        );
        assert_eq!(stepwise.pending_anomalies().count(), 1);
        assert!(matches!(
            stepwise.handle(Command::ConfirmAnomaly {
                anomaly: anomaly("a1"),
                recovery: None
            }),
            Err(GraphError::AnomalyState { .. })
        ));
        let demo = Command::RecordDemonstration {
            recording: recording("rn1", 30),
            part: part("n1"),
            recovery: Some(Recovery {
                anomaly: anomaly("a1"),
                ids: BranchIds {
                    ds: ds("d1"),
                    tail: part("s0b"),
                },
            }),
        };
        run(&mut stepwise, demo).unwrap();
        assert_eq!(
            stepwise, atomic,
            "the same events, whether confirmed first or atomically"
        );
    }

    #[test]
    fn anomaly_inside_an_existing_window_joins_that_ds() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        assert_eq!(
            g.active_ds(&part("s0b"), 45).map(|d| d.id.clone()),
            Some(ds("d1"))
        );
        assert_eq!(g.active_ds(&part("s0b"), 51), None);
        assert_eq!(g.active_ds(&part("s0"), 39), None);
        run(&mut g, raise("a2", "s0b", 45)).unwrap();
        let events = run(&mut g, confirm("a2", "n2", 20, "unused", "unused")).unwrap();
        let names: Vec<_> = events.iter().map(TaskEvent::type_name).collect();
        assert_eq!(names, ["AnomalyConfirmed", "BranchAdded"]);
        assert_eq!(
            g.successors(&ds("d1")).unwrap(),
            [part("s0b"), part("n1"), part("n2")]
        );
        assert_eq!(
            g.part(&part("n2")).unwrap().offset,
            45,
            "recovery starts where the robot stood"
        );
        assert_eq!(g.decision_states.len(), 1);
        // At the very start of a successor, the DS at its start takes the branch.
        run(&mut g, raise("a3", "n1", 40)).unwrap();
        run(&mut g, confirm("a3", "n3", 5, "unused", "unused")).unwrap();
        assert_eq!(g.successors(&ds("d1")).unwrap().len(), 4);
    }

    #[test]
    fn a_resolved_anomaly_takes_no_further_recovery() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        let again = Command::RecordDemonstration {
            recording: recording("r2", 5),
            part: part("n2"),
            recovery: Some(Recovery {
                anomaly: anomaly("a1"),
                ids: BranchIds {
                    ds: ds("d2"),
                    tail: part("x"),
                },
            }),
        };
        assert_eq!(
            g.handle(again).unwrap_err().to_string(),
            "anomaly a1 is already resolved by a branch; a recovery needs a confirmed, unresolved anomaly"
        );
        assert!(matches!(
            g.handle(confirm("a1", "n2", 5, "d2", "x")),
            Err(GraphError::AnomalyState { .. })
        ));
    }

    #[test]
    fn a_recovery_must_end_on_the_task_timeline() {
        let mut g = with_root(10, u32::MAX);
        run(&mut g, raise("a1", "s0", u32::MAX - 3)).unwrap();
        assert_eq!(
            g.handle(confirm("a1", "n1", 50, "d1", "s0b")),
            Err(GraphError::TaskTimeOverflow {
                part: "n1".into(),
                offset: u32::MAX - 3,
                len: 50
            })
        );
        run(&mut g, confirm("a1", "n1", 3, "d1", "s0b")).unwrap();
    }

    #[test]
    fn a_split_at_the_start_of_the_root_is_refused() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 0)).unwrap();
        let err = g.handle(confirm("a1", "n1", 30, "d1", "s0b")).unwrap_err();
        assert_eq!(
            err,
            GraphError::SplitAtStart {
                t: 0,
                part: "s0".into()
            }
        );
        assert!(err.to_string().contains("would leave it empty"));
    }

    #[test]
    fn branch_ids_must_be_new() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, raise("a2", "s0", 70)).unwrap();
        assert_eq!(
            g.handle(confirm("a1", "n1", 30, "d1", "s0")),
            Err(GraphError::Duplicate {
                kind: "part",
                id: "s0".into()
            })
        );
        assert_eq!(
            g.handle(confirm("a1", "s0", 30, "d1", "s0b")),
            Err(GraphError::Duplicate {
                kind: "part",
                id: "s0".into()
            })
        );
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        assert_eq!(
            g.handle(confirm("a2", "n2", 30, "d1", "s0c")),
            Err(GraphError::Duplicate {
                kind: "decision state",
                id: "d1".into()
            })
        );
        assert_eq!(
            g.handle(confirm("a2", "n2", 30, "d2", "s0c"))
                .map(|e| e.len()),
            Ok(3),
            "a2 moved with the tail it was observed on"
        );
    }

    #[test]
    fn a_pending_anomaly_moves_to_the_tail_of_a_split() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, raise("a2", "s0", 70)).unwrap();
        run(&mut g, raise("a3", "s0", 20)).unwrap();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        assert_eq!(g.anomaly(&anomaly("a2")).unwrap().part, part("s0b"));
        assert_eq!(g.anomaly(&anomaly("a3")).unwrap().part, part("s0"));
        run(&mut g, confirm("a2", "n2", 10, "d2", "s0c")).unwrap();
        assert_eq!(g.ds_at_end_of(&part("s0b")).unwrap().id, ds("d2"));
        assert_eq!(g.variants().len(), 3);
    }

    #[test]
    fn dismiss_aggregates_the_rollout_into_the_active_part() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(&mut g, confirm("a1", "n1", 30, "d1", "s0b")).unwrap();
        run(
            &mut g,
            Command::RecordRollout {
                recording: recording("ro1", 60),
                part: part("s0b"),
            },
        )
        .unwrap();
        let a2 = Command::RaiseAnomaly {
            anomaly: anomaly("a2"),
            part: part("s0b"),
            t: 44,
            score: 0.3,
            rollout: Some(rec("ro1")),
        };
        run(&mut g, a2).unwrap();
        let events = run(
            &mut g,
            Command::DismissAnomaly {
                anomaly: anomaly("a2"),
                rollout: None,
            },
        )
        .unwrap();
        assert_eq!(
            events,
            [
                TaskEvent::AnomalyDismissed {
                    anomaly: anomaly("a2")
                },
                TaskEvent::RolloutAggregated {
                    ds: Some(ds("d1")),
                    part: part("s0b"),
                    recording: rec("ro1")
                },
            ]
        );
        assert_eq!(g.part(&part("s0b")).unwrap().rollouts, [rec("ro1")]);
        assert_eq!(g.variants().len(), 2, "Refine leaves the structure alone");
        // Outside any window: no DS named; a second anomaly of the same rollout adds nothing.
        run(&mut g, raise("a3", "s0b", 80)).unwrap();
        let events = run(
            &mut g,
            Command::DismissAnomaly {
                anomaly: anomaly("a3"),
                rollout: Some(rec("ro1")),
            },
        )
        .unwrap();
        assert_eq!(
            events,
            [TaskEvent::AnomalyDismissed {
                anomaly: anomaly("a3")
            }]
        );
        run(&mut g, raise("a4", "s0", 10)).unwrap();
        let events = run(
            &mut g,
            Command::DismissAnomaly {
                anomaly: anomaly("a4"),
                rollout: Some(rec("ro1")),
            },
        )
        .unwrap();
        assert_eq!(
            events[1],
            TaskEvent::RolloutAggregated {
                ds: None,
                part: part("s0"),
                recording: rec("ro1")
            }
        );
        // Without a rollout there is nothing to aggregate; dismissing twice is refused.
        run(&mut g, raise("a5", "s0", 11)).unwrap();
        assert_eq!(
            run(
                &mut g,
                Command::DismissAnomaly {
                    anomaly: anomaly("a5"),
                    rollout: None
                }
            )
            .unwrap()
            .len(),
            1
        );
        assert!(matches!(
            g.handle(Command::DismissAnomaly {
                anomaly: anomaly("a5"),
                rollout: None
            }),
            Err(GraphError::AnomalyState { .. })
        ));
        run(&mut g, raise("a6", "s0", 12)).unwrap();
        assert_eq!(
            g.handle(Command::DismissAnomaly {
                anomaly: anomaly("a6"),
                rollout: Some(rec("d0"))
            }),
            Err(GraphError::NotARollout {
                recording: "d0".into()
            })
        );
    }

    #[test]
    fn refused_events_leave_the_graph_untouched() {
        let mut g = with_root(10, 100);
        run(&mut g, raise("a1", "s0", 40)).unwrap();
        run(
            &mut g,
            Command::ConfirmAnomaly {
                anomaly: anomaly("a1"),
                recovery: None,
            },
        )
        .unwrap();
        let before = g.clone();
        let bad = [
            TaskEvent::DecisionStateInserted {
                ds: ds("d1"),
                t: 40,
                split: part("zz"),
                tail: part("t"),
            },
            TaskEvent::DecisionStateInserted {
                ds: ds("d1"),
                t: 100,
                split: part("s0"),
                tail: part("t"),
            },
            TaskEvent::BranchAdded {
                ds: ds("nope"),
                part: part("n"),
                recording: recording("r", 3),
                anomaly: anomaly("a1"),
                offset: 40,
            },
            TaskEvent::RolloutAggregated {
                ds: None,
                part: part("s0"),
                recording: rec("d0"),
            },
        ];
        for e in &bad {
            assert!(g.apply(e).is_err(), "{e:?}");
            assert_eq!(g, before);
        }
        g.apply(&TaskEvent::DecisionStateInserted {
            ds: ds("d1"),
            t: 40,
            split: part("s0"),
            tail: part("s0b"),
        })
        .unwrap();
        let outside = TaskEvent::BranchAdded {
            ds: ds("d1"),
            part: part("n"),
            recording: recording("r", 3),
            anomaly: anomaly("a1"),
            offset: 51,
        };
        assert_eq!(
            g.apply(&outside).unwrap_err().to_string(),
            "a branch at decision state d1 must start inside its window 40..=50, not at 51"
        );
        let not_successor = TaskEvent::RolloutAggregated {
            ds: Some(ds("d1")),
            part: part("s0"),
            recording: rec("d0"),
        };
        assert!(g.apply(&not_successor).is_err());
    }
}
