//! Persistence: when a run of unfamiliar views raises an anomaly.
//!
//! A real change of the scene stays in view over consecutive frames, while a view caught
//! mid-motion, at a flicker of the arm or right after a switch does not. So an anomaly is
//! raised on the [`PERSISTENCE`]-th unfamiliar view in a row that may raise one; a familiar
//! view resets the count, and a view that may not raise (the robot off its reference, or a
//! part a teacher approved this session) neither counts nor resets. The cost: a real anomaly
//! is raised `PERSISTENCE - 1` steps later than the first view that showed it, well inside
//! any DS window (the recovery is taught from where the robot then stands).

/// Unfamiliar views in a row that raise an anomaly.
pub const PERSISTENCE: u32 = 3;

/// The count of unfamiliar views in a row of one session.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Persistence {
    run: u32,
}

impl Persistence {
    /// Counts one judged view (`unfamiliar`, and whether it `may_raise`); true when it raises
    /// an anomaly (the count then starts again).
    pub fn judged(&mut self, unfamiliar: bool, may_raise: bool) -> bool {
        if !unfamiliar {
            self.run = 0;
            return false;
        }
        if !may_raise {
            return false;
        }
        self.run += 1;
        if self.run < PERSISTENCE {
            return false;
        }
        self.run = 0;
        true
    }

    /// Starts the count again (a switch to another part: another judge).
    pub fn reset(&mut self) {
        self.run = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_run_of_unfamiliar_views_raises_once_it_is_long_enough() {
        let mut p = Persistence::default();
        let raised: Vec<bool> = (0..6).map(|_| p.judged(true, true)).collect();
        assert_eq!(raised, [false, false, true, false, false, true]);
    }

    #[test]
    fn a_familiar_view_resets_and_a_view_that_may_not_raise_holds_the_count() {
        let mut p = Persistence::default();
        assert!(!p.judged(true, true));
        assert!(!p.judged(true, false));
        assert!(!p.judged(true, true));
        assert!(p.judged(true, true));
        assert!(!p.judged(true, true));
        assert!(!p.judged(false, true));
        assert!(!p.judged(true, true));
        assert!(!p.judged(true, true));
    }

    proptest! {
        /// An anomaly is raised exactly where the last PERSISTENCE views that may raise were
        /// all unfamiliar, with no familiar view among them or since the last raise.
        #[test]
        fn raises_only_after_persistence_unfamiliar_views(views in proptest::collection::vec((any::<bool>(), any::<bool>()), 0..200)) {
            let mut p = Persistence::default();
            let mut since = 0u32;
            for (unfamiliar, may) in views {
                let raised = p.judged(unfamiliar, may);
                if !unfamiliar { since = 0; } else if may { since += 1; }
                prop_assert_eq!(raised, since == PERSISTENCE);
                if raised { since = 0; }
            }
        }
    }
}
