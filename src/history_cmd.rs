//! `seeswitch history`: who taught what, and when — one line per task event (time, actor,
//! modality, kind, task, the graph version it made, what it did), as a table or JSON lines,
//! from a running server (`History.Audit`) or a stopped server's store; `--follow` tails live.

use std::path::Path;

use anyhow::Context;
use seeswitch_client::HistoryClient;
use seeswitch_domain::graph::TeachingMetrics;
use seeswitch_migrations::Schema;
use seeswitch_proto::v1 as pb;
use seeswitch_server::audit::{line_of, AuditFilter, AuditLine};
use time::format_description::well_known::Rfc3339;
use time::OffsetDateTime;

use crate::source::Source;

/// Events read from a stopped store per page.
const PAGE: usize = 512;

/// `seeswitch history`.
#[derive(Clone, Debug, clap::Args)]
pub struct HistoryArgs {
    /// Only this task's events.
    #[arg(long)]
    pub task: Option<String>,
    /// Only those this principal appended, e.g. teacher:alice.
    #[arg(long)]
    pub principal: Option<String>,
    /// Only these kinds (event types, comma-separated), e.g. DemonstrationRecorded.
    #[arg(long, value_delimiter = ',')]
    pub kind: Vec<String>,
    /// Only those recorded at or after this time (RFC 3339, e.g. 2026-12-22T08:00:00Z).
    #[arg(long, value_parser = parse_time)]
    pub since: Option<i64>,
    /// Only those recorded before this time (RFC 3339).
    #[arg(long, value_parser = parse_time)]
    pub until: Option<i64>,
    /// One JSON object per line (time, actor, modality, kind, task, version, what, position).
    #[arg(long)]
    pub json: bool,
    /// Keep printing new events as they are appended (a server only).
    #[arg(long, requires = "server", conflicts_with = "summary")]
    pub follow: bool,
    /// Instead of the lines, per task: demonstrations, recoveries and rollouts per principal
    /// and modality, decision states inserted, anomalies and their answers, retrainings.
    #[arg(long)]
    pub summary: bool,
    #[command(flatten)]
    pub source: Source,
}

/// Microseconds since the Unix epoch of an RFC 3339 time.
pub(crate) fn parse_time(text: &str) -> Result<i64, String> {
    let t = OffsetDateTime::parse(text, &Rfc3339).map_err(|e| {
        format!("{text:?} is not an RFC 3339 time (e.g. 2026-12-22T08:00:00Z): {e}")
    })?;
    i64::try_from(t.unix_timestamp_nanos() / 1000).map_err(|_| format!("{text:?} is out of range"))
}

/// RFC 3339 of µs since the Unix epoch in UTC, to the millisecond (a fixed width, so the
/// table's columns line up).
fn format_time(us: i64) -> String {
    let layout = time::format_description::parse_borrowed::<2>(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z",
    );
    OffsetDateTime::from_unix_timestamp_nanos(i128::from(us) * 1000)
        .ok()
        .zip(layout.ok())
        .and_then(|(t, layout)| t.format(&layout).ok())
        .unwrap_or_else(|| format!("{us} µs"))
}

/// Runs `seeswitch history`.
pub fn run(a: HistoryArgs) -> anyhow::Result<()> {
    let filter = AuditFilter {
        task: a.task.clone(),
        principal: a.principal.clone(),
        kinds: a.kind.clone(),
        since_us: a.since,
        until_us: a.until,
    };
    let unknown = filter.unknown_kinds();
    anyhow::ensure!(
        unknown.is_empty(),
        "unknown kinds {unknown:?}: a kind is an event type, one of {}",
        seeswitch_server::codec::EVENT_TYPES.join(", ")
    );
    let mut print = Printer::new(a.json, a.summary);
    match (&a.source.store, &a.source.server) {
        (Some(dir), _) => read_store(dir, &filter, &mut print)?,
        (None, Some(server)) => read_server(&a, server, &mut print)?,
        (None, None) => anyhow::bail!("give --store DIR (a stopped server's) or --server URL"),
    }
    print.finish();
    Ok(())
}

/// Prints lines as a table (a header first) or as JSON lines, or keeps them for the summary.
struct Printer {
    json: bool,
    header: bool,
    /// The lines kept for `--summary`; `None` prints each as it comes.
    kept: Option<Vec<AuditLine>>,
}

impl Printer {
    fn new(json: bool, summary: bool) -> Self {
        Printer {
            json,
            header: false,
            kept: summary.then(Vec::new),
        }
    }

    /// Prints the summary of the kept lines, if it keeps them.
    fn finish(&mut self) {
        let Some(kept) = self.kept.take() else { return };
        for (task, s) in crate::teaching_summary::summarise(&kept) {
            if self.json {
                println!("{}", s.json(&task));
            } else {
                s.print(&task);
            }
        }
    }

    fn line(&mut self, l: &AuditLine) {
        if let Some(kept) = &mut self.kept {
            kept.push(l.clone());
            return;
        }
        if self.json {
            let mut j = serde_json::json!({
                "time": format_time(l.time_us), "time_us": l.time_us, "actor": l.actor,
                "modality": l.modality, "kind": l.kind, "task": l.task, "version": l.version,
                "what": l.what, "position": l.position,
            });
            if let Some(m) = &l.metrics {
                j["duration_s"] = m.duration_s.into();
                j["path_length_m"] = m.path_length_m.into();
                j["sparc"] = m.sparc.into();
            }
            println!("{j}");
            return;
        }
        if !self.header {
            println!(
                "{:<24} {:<20} {:<11} {:<22} {:<14} {:>7}  what",
                "time", "actor", "modality", "kind", "task", "version"
            );
            self.header = true;
        }
        println!(
            "{:<24} {:<20} {:<11} {:<22} {:<14} {:>7}  {}",
            format_time(l.time_us),
            l.actor,
            if l.modality.is_empty() {
                "-"
            } else {
                &l.modality
            },
            l.kind,
            l.task,
            l.version,
            l.what
        );
        if let Some(m) = &l.metrics {
            let sparc = m.sparc.map_or("-".into(), |s| format!("{s:.1}"));
            println!(
                "{:>105}{:.1} s, {:.2} m, SPARC {sparc}",
                "", m.duration_s, m.path_length_m
            );
        }
    }
}

fn read_store(dir: &Path, filter: &AuditFilter, print: &mut Printer) -> anyhow::Result<()> {
    let store = crate::store_cmd::open_existing(dir)?;
    if let Some(task) = &filter.task {
        store
            .read_stream(task, 0, seeswitch_store::Direction::Forward, 1)
            .with_context(|| format!("no task '{task}' in {}", dir.display()))?;
    }
    let schema = Schema::seeswitch();
    let mut from = 0;
    loop {
        let page = store.read_all(from, PAGE)?;
        let Some(last) = page.last() else { break };
        from = last.position + 1;
        for e in &page {
            let line = line_of(&schema, &*store, filter, e)
                .with_context(|| format!("decoding the event at position {}", e.position))?;
            if let Some(l) = line {
                print.line(&l);
            }
        }
    }
    Ok(())
}

fn read_server(a: &HistoryArgs, server: &str, print: &mut Printer) -> anyhow::Result<()> {
    let endpoint = a.source.endpoint(server)?;
    let request = pb::AuditRequest {
        from_position: 0,
        task: a.task.clone().unwrap_or_default(),
        principal: a.principal.clone().unwrap_or_default(),
        kinds: a.kind.clone(),
        since_us: a.since.unwrap_or(0),
        until_us: a.until.unwrap_or(0),
        follow: a.follow,
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mut history = HistoryClient::connect(&endpoint).await?;
        let mut entries = history.audit(request).await?;
        while let Some(e) = entries.message().await? {
            print.line(&AuditLine {
                position: e.position,
                time_us: e.time_us,
                actor: e.actor,
                modality: e.modality,
                kind: e.kind,
                recording: String::new(),
                task: e.task,
                version: e.version,
                what: e.what,
                metrics: e
                    .duration_s
                    .zip(e.path_length_m)
                    .map(|(duration_s, path_length_m)| TeachingMetrics {
                        duration_s,
                        path_length_m,
                        sparc: e.sparc,
                    }),
            });
        }
        anyhow::Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_are_rfc3339_both_ways() {
        let us = parse_time("2026-12-22T08:00:00.250Z").unwrap();
        assert_eq!(us % 1_000_000, 250_000);
        assert_eq!(format_time(us), "2026-12-22T08:00:00.250Z");
        assert_eq!(format_time(us + 1_000_000), "2026-12-22T08:00:01.250Z");
        assert!(parse_time("yesterday").unwrap_err().contains("RFC 3339"));
    }
}
