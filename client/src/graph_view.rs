//! A task graph as people look at it: Graphviz DOT (parts as boxes, decision states as
//! diamonds with their windows, edges from a DS's incoming part through it to its
//! successors) and JSON, optionally with what changed since an older version coloured in.
//! Pure over the wire's [`pb::Graph`], so a graph read from a server and one read from a
//! store render alike (the `graph` command, the console); [`svg`] has Graphviz lay it out.

use std::collections::BTreeMap;
use std::fmt::Write;

use seeswitch_proto::v1 as pb;

/// What changed between an older version of the graph and the one rendered.
pub struct Changes<'a> {
    /// The graph at the older version.
    pub older: &'a pb::Graph,
    /// The changes, one per event, with who made them (`Tasks.DiffGraph`).
    pub changes: &'a pb::GraphDiff,
}

/// How a node or edge of the rendered graph stands against the older version.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mark {
    Same,
    Added,
    Changed,
    Removed,
}

impl Mark {
    /// The DOT attributes that show it (nothing for an unchanged element).
    fn attributes(self) -> &'static str {
        match self {
            Mark::Same => "",
            Mark::Added => ", color=\"#1a7f37\", fontcolor=\"#1a7f37\", penwidth=2",
            Mark::Changed => ", color=\"#bc4c00\", fontcolor=\"#bc4c00\", penwidth=2",
            Mark::Removed => ", color=\"#cf222e\", fontcolor=\"#cf222e\", style=dashed",
        }
    }

    fn name(self) -> &'static str {
        match self {
            Mark::Same => "same",
            Mark::Added => "added",
            Mark::Changed => "changed",
            Mark::Removed => "removed",
        }
    }

    /// The mark of an element that is `now` in the rendered graph and `before` in the older.
    fn of<T: PartialEq>(before: Option<&T>, now: Option<&T>) -> Mark {
        match (before, now) {
            (None, Some(_)) => Mark::Added,
            (Some(_), None) => Mark::Removed,
            (Some(b), Some(n)) if b != n => Mark::Changed,
            _ => Mark::Same,
        }
    }
}

/// A DOT string literal of `text` (quotes and backslashes escaped, line breaks as `\n`).
fn quoted(text: &str) -> String {
    let mut q = String::with_capacity(text.len() + 2);
    q.push('"');
    for c in text.chars() {
        match c {
            '"' => q.push_str("\\\""),
            '\\' => q.push_str("\\\\"),
            '\n' => q.push_str("\\n"),
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

/// Each of `now` (the rendered graph's parts or decision states, by id) with its mark against
/// `older`'s (`Same` for all when there is no older version), then those only `older` has,
/// marked removed.
fn marked<'a, T: PartialEq>(
    now: &'a [T],
    older: Option<&'a [T]>,
    id: fn(&T) -> &str,
) -> Vec<(&'a T, Mark)> {
    let by_id =
        |items: &'a [T]| -> BTreeMap<&'a str, &'a T> { items.iter().map(|x| (id(x), x)).collect() };
    let now = by_id(now);
    let Some(older) = older.map(by_id) else {
        return now.into_values().map(|x| (x, Mark::Same)).collect();
    };
    let mut out: Vec<_> = now
        .iter()
        .map(|(k, x)| (*x, Mark::of(older.get(k), Some(x))))
        .collect();
    out.extend(
        older
            .iter()
            .filter(|(k, _)| !now.contains_key(*k))
            .map(|(_, x)| (*x, Mark::Removed)),
    );
    out
}

/// `marked` over the parts.
fn marked_parts<'a>(
    g: &'a pb::Graph,
    older: Option<&'a pb::Graph>,
) -> Vec<(&'a pb::SkillPart, Mark)> {
    marked(&g.parts, older.map(|o| o.parts.as_slice()), |p| &p.id)
}

/// `marked` over the decision states.
fn marked_decision_states<'a>(
    g: &'a pb::Graph,
    older: Option<&'a pb::Graph>,
) -> Vec<(&'a pb::DecisionState, Mark)> {
    marked(
        &g.decision_states,
        older.map(|o| o.decision_states.as_slice()),
        |d| &d.id,
    )
}

/// The edges of a graph as (from node, to node): incoming part → DS → each successor, and
/// every part no DS follows → the end.
fn edges(g: &pb::Graph) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for d in &g.decision_states {
        out.push((part_node(&d.incoming), ds_node(&d.id)));
        for s in &d.successors {
            out.push((ds_node(&d.id), part_node(s)));
        }
    }
    for p in &g.parts {
        if !g.decision_states.iter().any(|d| d.incoming == p.id) {
            out.push((part_node(&p.id), END.to_string()));
        }
    }
    out
}

const END: &str = "end";

fn part_node(id: &str) -> String {
    format!("part:{id}")
}

fn ds_node(id: &str) -> String {
    format!("ds:{id}")
}

fn part_label(p: &pb::SkillPart) -> String {
    let mut label = format!(
        "{}\n{} [{}, {}) at t+{}",
        p.id, p.recording, p.start, p.end, p.offset
    );
    match p.rollouts.len() {
        0 => {}
        1 => label.push_str("\n1 rollout"),
        n => label.push_str(&format!("\n{n} rollouts")),
    }
    label
}

fn ds_label(d: &pb::DecisionState) -> String {
    let classifier = match d.classifier.get(..8) {
        Some(short) => format!("classifier {short}"),
        None => "no classifier yet".into(),
    };
    format!(
        "{}\nt = {}, W = {}..{}\n{classifier}",
        d.id,
        d.t,
        d.t,
        d.t.saturating_add(d.window)
    )
}

/// The graph as Graphviz DOT; with `changes`, what differs from the older version coloured
/// (green added, orange changed, red dashed removed) and each change as a comment.
pub fn dot(g: &pb::Graph, changes: Option<&Changes<'_>>) -> String {
    let older = changes.map(|c| c.older);
    let mut w = String::new();
    let title = match older {
        Some(o) => format!(
            "{} ({}) v{}: changes since v{} (green added, orange changed, red removed)",
            g.name, g.task, g.version, o.version
        ),
        None => format!("{} ({}) v{}", g.name, g.task, g.version),
    };
    let _ = writeln!(w, "digraph {} {{", quoted(&g.task));
    let _ = writeln!(
        w,
        "  graph [rankdir=LR, labelloc=t, fontname=\"Helvetica\", label={}];",
        quoted(&title)
    );
    let _ = writeln!(w, "  node [fontname=\"Helvetica\", fontsize=11];");
    let _ = writeln!(w, "  edge [fontname=\"Helvetica\"];");
    if let Some(c) = changes {
        for ch in &c.changes.changes {
            let by = ch.by.clone().unwrap_or_default();
            let line = format!(
                "v{} {} by {} ({}): {}",
                by.version, ch.kind, by.actor, by.modality, ch.what
            );
            let _ = writeln!(w, "  // {}", line.replace('\n', " "));
        }
    }
    write_nodes(&mut w, g, older);
    write_edges(&mut w, g, older);
    let _ = writeln!(w, "}}");
    w
}

/// The part, DS and end nodes of `g`, and those only `older` has, marked.
fn write_nodes(w: &mut String, g: &pb::Graph, older: Option<&pb::Graph>) {
    for (p, m) in marked_parts(g, older) {
        // A removed part is drawn dashed, not rounded; the root is drawn double.
        let (shape, root) = match m {
            Mark::Removed => ("shape=box", ""),
            _ if p.id == g.root => ("shape=box, style=rounded", ", peripheries=2"),
            _ => ("shape=box, style=rounded", ""),
        };
        let _ = writeln!(
            w,
            "  {} [{shape}, label={}{root}{}];",
            quoted(&part_node(&p.id)),
            quoted(&part_label(p)),
            m.attributes()
        );
    }
    for (d, m) in marked_decision_states(g, older) {
        let _ = writeln!(
            w,
            "  {} [shape=diamond, label={}{}];",
            quoted(&ds_node(&d.id)),
            quoted(&ds_label(d)),
            m.attributes()
        );
    }
    let _ = writeln!(
        w,
        "  {} [shape=doublecircle, label=\"done\", fontsize=9];",
        quoted(END)
    );
    for a in &g.pending_anomalies {
        let node = format!("anomaly:{}", a.id);
        let _ = writeln!(
            w,
            "  {} [shape=octagon, color=\"#cf222e\", label={}];",
            quoted(&node),
            quoted(&format!("{} pending\nat t = {}", a.id, a.t))
        );
        let _ = writeln!(
            w,
            "  {} -> {} [style=dotted, arrowhead=none];",
            quoted(&part_node(&a.part)),
            quoted(&node)
        );
    }
}

/// The edges of `g`, and those only `older` has, marked.
fn write_edges(w: &mut String, g: &pb::Graph, older: Option<&pb::Graph>) {
    let now = edges(g);
    let before = older.map(edges);
    for (from, to) in &now {
        let m = match &before {
            Some(b) if !b.contains(&(from.clone(), to.clone())) => Mark::Added,
            _ => Mark::Same,
        };
        let _ = writeln!(
            w,
            "  {} -> {}{};",
            quoted(from),
            quoted(to),
            edge_attributes(m)
        );
    }
    for (from, to) in before.iter().flatten().filter(|e| !now.contains(e)) {
        let _ = writeln!(
            w,
            "  {} -> {}{};",
            quoted(from),
            quoted(to),
            edge_attributes(Mark::Removed)
        );
    }
}

/// ` [attributes]` of an edge marked `m`; nothing for an unchanged one.
fn edge_attributes(m: Mark) -> String {
    match m.attributes().trim_start_matches(", ") {
        "" => String::new(),
        a => format!(" [{a}]"),
    }
}

/// The graph as JSON: its parts, decision states (with their windows), edges and pending
/// anomalies; with `changes`, each element's mark against the older version and the changes
/// with who made them.
pub fn json(g: &pb::Graph, changes: Option<&Changes<'_>>) -> serde_json::Value {
    let older = changes.map(|c| c.older);
    let change = |m: Mark| changes.map(|_| m.name());
    let part_list: Vec<_> = marked_parts(g, older)
        .into_iter()
        .map(|(p, m)| {
            serde_json::json!({
                "id": p.id, "recording": p.recording, "start": p.start, "end": p.end,
                "offset": p.offset, "rollouts": p.rollouts, "change": change(m),
            })
        })
        .collect();
    let ds_list: Vec<_> = marked_decision_states(g, older)
        .into_iter()
        .map(|(d, m)| {
            serde_json::json!({
                "id": d.id, "t": d.t, "window": [d.t, d.t.saturating_add(d.window)],
                "incoming": d.incoming, "successors": d.successors, "classifier": d.classifier,
                "change": change(m),
            })
        })
        .collect();
    let edges: Vec<_> = edges(g)
        .into_iter()
        .map(|(from, to)| serde_json::json!({"from": from, "to": to}))
        .collect();
    let anomalies: Vec<_> = g
        .pending_anomalies
        .iter()
        .map(|a| serde_json::json!({"id": a.id, "part": a.part, "t": a.t, "score": a.score}))
        .collect();
    let mut out = serde_json::json!({
        "task": g.task, "name": g.name, "version": g.version,
        "context_window": g.context_window, "root": g.root,
        "parts": part_list, "decision_states": ds_list, "edges": edges,
        "pending_anomalies": anomalies,
    });
    if let Some(c) = changes {
        out["since_version"] = c.older.version.into();
        out["changes"] = c
            .changes
            .changes
            .iter()
            .map(|ch| {
                let by = ch.by.clone().unwrap_or_default();
                serde_json::json!({
                    "version": by.version, "kind": ch.kind, "what": ch.what,
                    "actor": by.actor, "modality": by.modality, "time_us": by.recorded_at_us,
                })
            })
            .collect();
    }
    out
}

/// Why Graphviz could not draw a graph.
#[derive(Debug, thiserror::Error)]
pub enum SvgError {
    /// `dot` could not be run.
    #[error("running Graphviz's `dot` for SVG: {0} (install it: `.ci/setup.sh` does, or `apt install graphviz`)")]
    Run(std::io::Error),
    /// `dot` refused the graph.
    #[error("Graphviz's dot refused the graph: {0}")]
    Refused(String),
}

/// `dot` (a graph in the DOT language) laid out and drawn as SVG by Graphviz's `dot`.
pub fn svg(dot: &str) -> Result<Vec<u8>, SvgError> {
    use std::io::Write as _;
    use std::process::{Command, Stdio};
    let mut child = Command::new("dot")
        .arg("-Tsvg")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(SvgError::Run)?;
    let mut stdin = child.stdin.take().expect("stdin is piped");
    let written = stdin.write_all(dot.as_bytes());
    drop(stdin);
    let out = child.wait_with_output().map_err(SvgError::Run)?;
    written.map_err(SvgError::Run)?;
    if !out.status.success() {
        return Err(SvgError::Refused(
            String::from_utf8_lossy(&out.stderr).into_owned(),
        ));
    }
    Ok(out.stdout)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(id: &str, start: u32, end: u32, rollouts: usize) -> pb::SkillPart {
        pb::SkillPart {
            id: id.into(),
            recording: "d0".into(),
            start,
            end,
            offset: start,
            rollouts: (0..rollouts).map(|i| format!("r{i}")).collect(),
        }
    }

    /// One demonstration `s0`: the graph before any anomaly.
    fn before() -> pb::Graph {
        pb::Graph {
            task: "peg".into(),
            name: "peg \"pick\"".into(),
            context_window: 15,
            version: 2,
            root: "s0".into(),
            parts: vec![part("s0", 0, 40, 0)],
            ..Default::default()
        }
    }

    /// After a recovery taught at t = 15: `s0` cut there, DS `d1` to the tail `s0b` or the
    /// recovery `s1`.
    fn after() -> pb::Graph {
        pb::Graph {
            version: 5,
            parts: vec![
                part("s0", 0, 15, 0),
                part("s0b", 15, 40, 1),
                part("s1", 0, 25, 0),
            ],
            decision_states: vec![pb::DecisionState {
                id: "d1".into(),
                t: 15,
                window: 15,
                incoming: "s0".into(),
                successors: vec!["s0b".into(), "s1".into()],
                classifier: "0123456789abcdef".into(),
            }],
            ..before()
        }
    }

    #[test]
    fn a_graph_renders_parts_decision_states_and_their_edges_as_dot() {
        let d = dot(&after(), None);
        assert!(d.starts_with("digraph \"peg\" {"), "{d}");
        assert!(
            d.contains("peg \\\"pick\\\" (peg) v5"),
            "the name is escaped: {d}"
        );
        assert!(d.contains("\"ds:d1\" [shape=diamond, label=\"d1\\nt = 15, W = 15..30\\nclassifier 01234567\"]"), "{d}");
        for edge in [
            "\"part:s0\" -> \"ds:d1\"",
            "\"ds:d1\" -> \"part:s0b\"",
            "\"ds:d1\" -> \"part:s1\"",
            "\"part:s1\" -> \"end\"",
            "\"part:s0b\" -> \"end\"",
        ] {
            assert!(d.contains(edge), "{edge} in {d}");
        }
        assert!(!d.contains("\"part:s0\" -> \"end\""), "s0 leads to d1: {d}");
        assert!(d.contains("peripheries=2"), "the root is marked");
        assert!(!d.contains("color=\"#"), "no colours without a diff");
        assert!(
            !d.contains("[ ") && !d.contains("[]"),
            "no empty attribute lists: {d}"
        );
    }

    #[test]
    fn a_diff_colours_what_was_added_changed_and_removed() {
        let (old, new) = (before(), after());
        let diff = pb::GraphDiff {
            changes: vec![pb::Change {
                kind: "BranchAdded".into(),
                what: "d1 at t=15".into(),
                by: Some(pb::ChangeBy {
                    version: 4,
                    actor: "alice".into(),
                    modality: "kinesthetic".into(),
                    recorded_at_us: 7,
                }),
            }],
        };
        let c = Changes {
            older: &old,
            changes: &diff,
        };
        let d = dot(&new, Some(&c));
        let line = |node: &str| {
            d.lines()
                .find(|l| l.contains(&format!("{node} [")))
                .unwrap_or_default()
                .to_string()
        };
        assert!(
            line("\"part:s0\"").contains("#bc4c00"),
            "s0 was cut: changed: {d}"
        );
        assert!(line("\"part:s1\"").contains("#1a7f37"), "{d}");
        assert!(line("\"ds:d1\"").contains("#1a7f37"), "{d}");
        assert!(
            d.contains("\"part:s0\" -> \"end\" [color=\"#cf222e\""),
            "the old edge is removed: {d}"
        );
        assert!(
            d.contains("// v4 BranchAdded by alice (kinesthetic): d1 at t=15"),
            "{d}"
        );
        let j = json(&new, Some(&c));
        assert_eq!(j["since_version"], 2);
        assert_eq!(
            j["decision_states"][0]["window"],
            serde_json::json!([15, 30])
        );
        assert_eq!(j["decision_states"][0]["change"], "added");
        assert_eq!(j["parts"][0]["change"], "changed");
        assert_eq!(j["changes"][0]["actor"], "alice");
        // Backwards (the newer version against the older) the same elements are removed.
        let back = Changes {
            older: &new,
            changes: &pb::GraphDiff::default(),
        };
        let j = json(&old, Some(&back));
        let removed: Vec<&str> = j["parts"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["change"] == "removed")
            .map(|p| p["id"].as_str().unwrap())
            .collect();
        assert_eq!(removed, vec!["s0b", "s1"]);
        assert!(json(&new, None)["parts"][0]["change"].is_null());
    }

    /// Undoes [`quoted`]: the text between the quotes with its escapes read back.
    fn unquoted(literal: &str) -> Option<String> {
        let inner = literal.strip_prefix('"')?.strip_suffix('"')?;
        let mut out = String::new();
        let mut chars = inner.chars();
        while let Some(c) = chars.next() {
            match c {
                '\\' => match chars.next()? {
                    'n' => out.push('\n'),
                    other => out.push(other),
                },
                '"' => return None,
                c => out.push(c),
            }
        }
        Some(out)
    }

    proptest::proptest! {
        /// Any id or name, quotes, backslashes and line breaks included, becomes one DOT
        /// string literal that reads back as itself; so a graph's DOT has an even number of
        /// unescaped quotes on every line, whatever its ids.
        #[test]
        fn every_text_is_one_dot_literal_that_reads_back(text in "(\\PC|\\n)*", id in "[a-z\"\\\\ ]{1,8}") {
            proptest::prop_assert_eq!(unquoted(&quoted(&text)), Some(text.clone()));
            let mut g = after();
            g.name = text;
            g.parts[1].id = id.clone();
            g.decision_states[0].successors[0] = id;
            for line in dot(&g, None).lines() {
                let bare = line.replace("\\\\", "").replace("\\\"", "");
                proptest::prop_assert!(bare.matches('"').count() % 2 == 0, "{}", line);
            }
        }
    }
}
