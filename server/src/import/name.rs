//! Recording file names of the authors' user study, and what they say about the task graph.
//!
//! Grammar (`fixtures/README.md`):
//!
//! ```text
//! <user>_<modality>_<task>[_branch_from_<parent>_at_<offset>][_trial_<n>].npz
//! <user>_<modality>_<task>[_branch_at_<offset>][_trial_<n>].npz          (older spelling)
//! ```
//!
//! # Semantics, as inferred from `authors-recording-index.csv` and the authors' loader
//!
//! * `<modality>` is `kin` (kinesthetic), `joy` (joystick) or `gst` (hand gestures). The
//!   modality is the first `_`-separated token (after the first) that is one of those three;
//!   everything before it is the user, so user names may themselves contain `_` (the authors'
//!   notebooks use names such as `user_0_…`). In the index, users are single tokens: `abhi`,
//!   `jan`, `karla`, `michal`, `miroslav`, `nikol`, `ondra`, `petr` (the 8 study participants)
//!   and `additional` (only in a `test` group).
//! * `<task>` is everything between the modality and the first `branch` or `trial` token, so
//!   task names may contain `_`. The index holds `peg_pick`, `probe`, `wrap` (the paper's
//!   Peg pick, Probe measure and Cable wrap) and `test` (warm-up recordings, not part of the
//!   study: see [`STUDY_TASKS`]). `branch` and `trial` are reserved and cannot be task tokens.
//! * No branch suffix: the initial demonstration of the task, skill part 0, starting at
//!   timestep 0.
//! * `_branch_from_<parent>_at_<offset>`: a recovery demonstration that starts at timestep
//!   `<offset>` of the task's common clock (a decision state), branching from the skill part
//!   `<parent>`. The authors' loader resolves `<parent>` by matching it against the *start
//!   offsets* of the task's skill parts (the initial demonstration starts at 0). All 863 rows
//!   of the index that name a branch (demonstrations and their rollouts) have `<parent>` = 0,
//!   i.e. branch from the initial demonstration, and no branch of a branch occurs, so this
//!   reading and "part index in creation order" coincide on the data. `study` implements the
//!   offset reading.
//! * `_branch_at_<offset>` (older spelling; none in the index): the authors' older loader knew
//!   only this form, from the time when every branch started from the initial
//!   demonstration. It parses to `parent: None`, which `study` resolves to the initial
//!   demonstration (skill part 0).
//! * `_trial_<n>`: execution rollout `n` (0-based, contiguous in the index) of the skill part
//!   named by the rest of the name (the initial demonstration or a branch).
//! * Branches of one task at nearby offsets are common in `probe` (e.g. `266` and `269`): two
//!   recovery variants from almost the same decision state, which DS-window clustering
//!   merges into one DS window.
//! * The index's `use` column (`0` for 1148 of 1627 rows, with a `criterion` such as
//!   `distractor` or `camera_not_working`) is a data-quality label of the authors'
//!   classification experiments, not part of the name and not of the graph structure.
use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// The tasks of the paper's user study; any other task (the index has `test`) is not counted.
pub const STUDY_TASKS: [&str; 3] = ["peg_pick", "probe", "wrap"];

const GRAMMAR: &str = "<user>_<modality>_<task>[_branch_from_<parent>_at_<offset>][_trial_<n>].npz";

/// How a demonstration was taught.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Modality {
    /// `kin`: kinesthetic teaching (the user moves the robot by hand).
    Kin,
    /// `joy`: joystick teleoperation.
    Joy,
    /// `gst`: hand-gesture teleoperation.
    Gst,
}

impl Modality {
    /// The token used in file names: `kin`, `joy` or `gst`.
    pub fn as_str(self) -> &'static str {
        match self {
            Modality::Kin => "kin",
            Modality::Joy => "joy",
            Modality::Gst => "gst",
        }
    }

    fn from_token(token: &str) -> Option<Self> {
        match token {
            "kin" => Some(Modality::Kin),
            "joy" => Some(Modality::Joy),
            "gst" => Some(Modality::Gst),
            _ => None,
        }
    }
}

impl fmt::Display for Modality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The branch part of a name: `_branch_from_<parent>_at_<offset>` or `_branch_at_<offset>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Branch {
    /// `<parent>` as written (the start offset of the parent skill part, 0 for the initial
    /// demonstration); `None` for the older `_branch_at_` spelling, meaning the initial
    /// demonstration.
    pub parent: Option<u32>,
    /// `<offset>`: the timestep at which the branch starts.
    pub offset: u32,
}

/// A parsed recording file name.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RecordingName {
    /// The participant, e.g. `jan`.
    pub user: String,
    /// How the task was taught.
    pub modality: Modality,
    /// The task, e.g. `peg_pick`.
    pub task: String,
    /// `Some` for a recovery demonstration (or a rollout of one).
    pub branch: Option<Branch>,
    /// `Some(n)` for execution rollout `n` of the skill part the rest of the name denotes.
    pub trial: Option<u32>,
}

impl RecordingName {
    /// Parses a file name such as `jan_kin_probe_branch_from_0_at_15_trial_3.npz` (no folder).
    pub fn parse(file_name: &str) -> Result<Self, NameError> {
        parse_name(file_name).map_err(|problem| NameError {
            name: file_name.to_string(),
            problem,
        })
    }

    /// The task group this recording belongs to: `<user>_<modality>_<task>`.
    pub fn group(&self) -> String {
        format!("{}_{}_{}", self.user, self.modality, self.task)
    }

    /// Whether the recording belongs to one of the paper's study tasks ([`STUDY_TASKS`]).
    pub fn is_study_task(&self) -> bool {
        STUDY_TASKS.contains(&self.task.as_str())
    }
}

impl FromStr for RecordingName {
    type Err = NameError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

/// Writes the file name back, with `.npz`, in the spelling it was parsed from.
impl fmt::Display for RecordingName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.group())?;
        match self.branch {
            Some(Branch {
                parent: Some(p),
                offset,
            }) => write!(f, "_branch_from_{p}_at_{offset}")?,
            Some(Branch {
                parent: None,
                offset,
            }) => write!(f, "_branch_at_{offset}")?,
            None => {}
        }
        if let Some(n) = self.trial {
            write!(f, "_trial_{n}")?;
        }
        f.write_str(".npz")
    }
}

/// A file name that is not a recording name of the authors' format.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("file name '{name}' does not match {GRAMMAR}: {problem}")]
pub struct NameError {
    /// The file name as given.
    pub name: String,
    /// What is wrong with it.
    pub problem: NameProblem,
}

/// What is wrong with a recording file name.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NameProblem {
    /// The name does not end in `.npz`.
    #[error("it does not end in '.npz'")]
    NotNpz,
    /// A character outside ASCII letters, digits, `-` and `_`.
    #[error("character {0:?} is not allowed (use ASCII letters, digits, '-' and '_')")]
    BadChar(char),
    /// Two `_` in a row, or a leading or trailing `_`.
    #[error("it has an empty part between underscores")]
    EmptyPart,
    /// No `kin`, `joy` or `gst` token after the user.
    #[error("unknown modality '{0}' (expected kin, joy or gst after the user)")]
    UnknownModality(String),
    /// Nothing between the modality and the branch or trial suffix.
    #[error("no task after the modality")]
    MissingTask,
    /// A number was expected (a `u32` written in decimal digits).
    #[error("expected {what} after '{after}', found '{found}'")]
    BadNumber {
        /// What the number means: `<parent>`, `<offset>` or `<n>`.
        what: &'static str,
        /// The text before it.
        after: &'static str,
        /// What was there instead (empty when the name ended).
        found: String,
    },
    /// `_branch_` not followed by `from_<parent>_at_<offset>` or `at_<offset>`.
    #[error(
        "'_branch_' must be followed by 'from_<parent>_at_<offset>' or 'at_<offset>', found '{0}'"
    )]
    BadBranch(String),
    /// Text after the last recognised suffix.
    #[error("unexpected '{0}' after the {1}")]
    Trailing(String, &'static str),
}

fn parse_name(file_name: &str) -> Result<RecordingName, NameProblem> {
    let stem = file_name.strip_suffix(".npz").ok_or(NameProblem::NotNpz)?;
    if let Some(c) = stem
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
    {
        return Err(NameProblem::BadChar(c));
    }
    let tokens: Vec<&str> = stem.split('_').collect();
    if tokens.iter().any(|t| t.is_empty()) {
        return Err(NameProblem::EmptyPart);
    }
    let Some((m_at, modality)) =
        (1..tokens.len()).find_map(|i| Some((i, Modality::from_token(tokens[i])?)))
    else {
        let found = tokens.get(1).copied().unwrap_or_default();
        return Err(NameProblem::UnknownModality(found.to_string()));
    };
    let user = tokens[..m_at].join("_");
    let rest = &tokens[m_at + 1..];
    let task_len = rest
        .iter()
        .position(|t| *t == "branch" || *t == "trial")
        .unwrap_or(rest.len());
    if task_len == 0 {
        return Err(NameProblem::MissingTask);
    }
    let task = rest[..task_len].join("_");
    let mut cursor = Cursor {
        tokens: &rest[task_len..],
    };

    let branch = if cursor.eat("branch") {
        if cursor.eat("from") {
            let parent = cursor.number("<parent>", "_branch_from_")?;
            if !cursor.eat("at") {
                return Err(NameProblem::BadBranch(cursor.rest()));
            }
            let offset = cursor.number("<offset>", "_at_")?;
            Some(Branch {
                parent: Some(parent),
                offset,
            })
        } else if cursor.eat("at") {
            let offset = cursor.number("<offset>", "_branch_at_")?;
            Some(Branch {
                parent: None,
                offset,
            })
        } else {
            return Err(NameProblem::BadBranch(cursor.rest()));
        }
    } else {
        None
    };
    let trial = if cursor.eat("trial") {
        Some(cursor.number("<n>", "_trial_")?)
    } else {
        None
    };
    if !cursor.tokens.is_empty() {
        let after = match (branch.is_some(), trial.is_some()) {
            (_, true) => "trial number",
            (true, false) => "branch offset",
            (false, false) => "task",
        };
        return Err(NameProblem::Trailing(cursor.rest(), after));
    }
    Ok(RecordingName {
        user,
        modality,
        task,
        branch,
        trial,
    })
}

struct Cursor<'a> {
    tokens: &'a [&'a str],
}

impl Cursor<'_> {
    fn eat(&mut self, keyword: &str) -> bool {
        match self.tokens.split_first() {
            Some((first, rest)) if *first == keyword => {
                self.tokens = rest;
                true
            }
            _ => false,
        }
    }

    fn number(&mut self, what: &'static str, after: &'static str) -> Result<u32, NameProblem> {
        let bad = |found: &str| NameProblem::BadNumber {
            what,
            after,
            found: found.to_string(),
        };
        let (first, rest) = self.tokens.split_first().ok_or_else(|| bad(""))?;
        if !first.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad(first));
        }
        let n = first.parse::<u32>().map_err(|_| bad(first))?;
        self.tokens = rest;
        Ok(n)
    }

    fn rest(&self) -> String {
        self.tokens.join("_")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn name(s: &str) -> RecordingName {
        RecordingName::parse(s).unwrap()
    }

    #[test]
    fn parses_every_form() {
        let root = name("abhi_gst_peg_pick.npz");
        assert_eq!(root.user, "abhi");
        assert_eq!(root.modality, Modality::Gst);
        assert_eq!(root.task, "peg_pick");
        assert_eq!(root.branch, None);
        assert_eq!(root.trial, None);
        assert!(root.is_study_task());
        assert_eq!(root.group(), "abhi_gst_peg_pick");

        let t = name("abhi_gst_peg_pick_trial_7.npz");
        assert_eq!((t.branch, t.trial), (None, Some(7)));

        let b = name("jan_kin_probe_branch_from_0_at_15_trial_3.npz");
        assert_eq!(b.task, "probe");
        assert_eq!(
            b.branch,
            Some(Branch {
                parent: Some(0),
                offset: 15
            })
        );
        assert_eq!(b.trial, Some(3));

        let old = name("petr_joy_wrap_branch_at_30.npz");
        assert_eq!(
            old.branch,
            Some(Branch {
                parent: None,
                offset: 30
            })
        );
        assert!(!name("nikol_kin_test.npz").is_study_task());
    }

    #[test]
    fn users_and_tasks_may_contain_underscores() {
        let n = name("user_0_kin_cable_wrap_branch_from_12_at_40.npz");
        assert_eq!(n.user, "user_0");
        assert_eq!(n.task, "cable_wrap");
        assert_eq!(n.group(), "user_0_kin_cable_wrap");
    }

    #[test]
    fn displays_back_to_the_file_name() {
        for s in [
            "abhi_gst_peg_pick.npz",
            "jan_kin_probe_branch_from_0_at_15_trial_3.npz",
            "petr_joy_wrap_branch_at_30_trial_0.npz",
        ] {
            assert_eq!(name(s).to_string(), s);
        }
    }

    fn problem(s: &str) -> NameProblem {
        RecordingName::parse(s).unwrap_err().problem
    }

    #[test]
    fn bad_names_are_typed_errors_with_actionable_messages() {
        let err = RecordingName::parse("jan_foo_probe.npz").unwrap_err();
        assert_eq!(
            err.to_string(),
            "file name 'jan_foo_probe.npz' does not match \
             <user>_<modality>_<task>[_branch_from_<parent>_at_<offset>][_trial_<n>].npz: \
             unknown modality 'foo' (expected kin, joy or gst after the user)"
        );
        assert_eq!(problem("jan_kin_probe.npy"), NameProblem::NotNpz);
        assert_eq!(problem("jan kin.npz"), NameProblem::BadChar(' '));
        assert_eq!(problem("jan__kin_probe.npz"), NameProblem::EmptyPart);
        assert_eq!(
            problem("kin_probe.npz"),
            NameProblem::UnknownModality("probe".into())
        );
        assert_eq!(problem("jan_kin.npz"), NameProblem::MissingTask);
        assert_eq!(problem("jan_kin_trial_1.npz"), NameProblem::MissingTask);
        assert!(matches!(
            problem("jan_kin_probe_trial_x.npz"),
            NameProblem::BadNumber { what: "<n>", .. }
        ));
        assert!(matches!(
            problem("jan_kin_probe_trial.npz"),
            NameProblem::BadNumber { found, .. } if found.is_empty()
        ));
        assert!(matches!(
            problem("jan_kin_probe_branch_from_0_at_99999999999.npz"),
            NameProblem::BadNumber {
                what: "<offset>",
                ..
            }
        ));
        assert!(matches!(
            problem("jan_kin_probe_branch_from_0_15.npz"),
            NameProblem::BadBranch(_)
        ));
        assert!(matches!(
            problem("jan_kin_probe_branch_15.npz"),
            NameProblem::BadBranch(_)
        ));
        assert!(matches!(
            problem("jan_kin_probe_trial_1_branch_at_4.npz"),
            NameProblem::Trailing(_, "trial number")
        ));
        assert!(matches!(
            problem("jan_kin_probe_branch_at_4_extra.npz"),
            NameProblem::Trailing(_, "branch offset")
        ));
    }

    fn token() -> impl Strategy<Value = String> {
        "[a-z][a-z0-9]{0,6}".prop_filter("not reserved", |t| {
            !matches!(t.as_str(), "kin" | "joy" | "gst" | "branch" | "trial")
        })
    }

    proptest! {
        #[test]
        fn display_and_parse_round_trip(
            user in proptest::collection::vec(token(), 1..3),
            modality in prop_oneof![Just(Modality::Kin), Just(Modality::Joy), Just(Modality::Gst)],
            task in proptest::collection::vec(token(), 1..3),
            branch in proptest::option::of((proptest::option::of(any::<u32>()), any::<u32>())),
            trial in proptest::option::of(any::<u32>()),
        ) {
            let n = RecordingName {
                user: user.join("_"),
                modality,
                task: task.join("_"),
                branch: branch.map(|(parent, offset)| Branch { parent, offset }),
                trial,
            };
            prop_assert_eq!(RecordingName::parse(&n.to_string()), Ok(n));
        }

        #[test]
        fn arbitrary_text_never_panics(s in "[a-z0-9_]{0,40}(\\.npz)?") {
            let _ = RecordingName::parse(&s);
        }
    }
}
