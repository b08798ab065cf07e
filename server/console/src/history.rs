//! The teaching history: one line per task event — when, who, which modality, what, the
//! graph version it made — newest first, filtered by task, principal, kind and time, each
//! linking to the graph as of the version it made. The lines are the same as
//! `History.Audit`'s (`seeswitch_server::audit::line_of`).

use std::sync::Arc;

use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use seeswitch_migrations::Schema;
use seeswitch_server::audit::{line_of, AuditFilter, AuditLine};
use seeswitch_server::codec::EVENT_TYPES;
use seeswitch_store::{BlobStore, EventStore};
use serde::Deserialize;

use crate::page::{self, escape, query_value};
use crate::signin::Person;
use crate::Console;

/// The gRPC method whose roles may read the history.
const AUDIT: &str = "/seeswitch.v1.History/Audit";
/// Lines on one page.
pub const PAGE_LINES: usize = 200;
/// Events read from the store at a time, going back.
const WINDOW: u64 = 1024;
/// Most events one page scans for lines its filter keeps (a rare kind in a long log shows
/// the lines found and an "older" link, not a page that takes minutes).
pub const SCAN_BUDGET: u64 = 200_000;

/// The filters, as the form sends them (empty: not filtered).
#[derive(Deserialize, Default)]
pub struct Filters {
    #[serde(default)]
    task: String,
    #[serde(default)]
    principal: String,
    #[serde(default)]
    kind: String,
    #[serde(default)]
    since: String,
    #[serde(default)]
    until: String,
    /// Only events before this log position (the "older" link).
    before: Option<u64>,
}

/// A time from the form: `YYYY-MM-DDTHH:MM` (a date-time input, UTC) or RFC 3339; µs.
pub(crate) fn parse_time(field: &str, text: &str) -> Result<Option<i64>, String> {
    let text = text.trim();
    if text.is_empty() {
        return Ok(None);
    }
    let rfc = time::OffsetDateTime::parse(text, &time::format_description::well_known::Rfc3339);
    let local = || {
        let f = time::macros::format_description!("[year]-[month]-[day]T[hour]:[minute]");
        time::PrimitiveDateTime::parse(text, &f).map(|t| t.assume_utc())
    };
    let t = rfc.or_else(|_| local()).map_err(|_| {
        format!("{field}: {text:?} is not a time: give YYYY-MM-DDTHH:MM (UTC) or RFC 3339")
    })?;
    Ok(Some((t.unix_timestamp_nanos() / 1000) as i64))
}

impl Filters {
    fn audit_filter(&self) -> Result<AuditFilter, String> {
        let some = |s: &str| (!s.trim().is_empty()).then(|| s.trim().to_string());
        let kinds: Vec<String> = some(&self.kind).into_iter().collect();
        if let Some(k) = kinds.iter().find(|k| !EVENT_TYPES.contains(&k.as_str())) {
            return Err(format!(
                "kind: {k:?} is not an event kind ({})",
                EVENT_TYPES.join(", ")
            ));
        }
        Ok(AuditFilter {
            task: some(&self.task),
            principal: some(&self.principal),
            kinds,
            since_us: parse_time("since", &self.since)?,
            until_us: parse_time("until", &self.until)?,
        })
    }
}

/// `GET /history`.
pub async fn page(
    State(console): State<Arc<Console>>,
    person: Person,
    Query(filters): Query<Filters>,
) -> Response {
    if let Err(refused) = person.require(AUDIT, "read the teaching history") {
        return refused;
    }
    let filter = match filters.audit_filter() {
        Ok(f) => f,
        Err(why) => return page::refusal(StatusCode::BAD_REQUEST, &why),
    };
    let (store, blobs) = (console.state.store.clone(), console.state.blobs.clone());
    let before = filters.before.unwrap_or(u64::MAX);
    let read = tokio::task::spawn_blocking(move || {
        lines_before(&*store, &*blobs, &filter, before, PAGE_LINES)
    })
    .await;
    let (lines, older) = match read {
        Ok(Ok(found)) => found,
        Ok(Err(why)) => return page::refusal(StatusCode::SERVICE_UNAVAILABLE, &why),
        Err(_) => return page::refusal(StatusCode::SERVICE_UNAVAILABLE, "the read failed"),
    };
    let body = format!(
        "<h1>Teaching history</h1>{}{}{}",
        form(&filters),
        table(&lines),
        older_link(&filters, older)
    );
    page::layout("History", Some(&person), &body).into_response()
}

/// Up to `want` lines `filter` keeps, newest first, from the events before `before`; and the
/// position to read older ones from, if any remain.
fn lines_before(
    store: &dyn EventStore,
    blobs: &dyn BlobStore,
    filter: &AuditFilter,
    before: u64,
    want: usize,
) -> Result<(Vec<AuditLine>, Option<u64>), String> {
    let schema = Schema::seeswitch();
    let mut end = before.min(store.head());
    let (mut out, mut scanned) = (Vec::new(), 0u64);
    while end > 0 && out.len() < want && scanned < SCAN_BUDGET {
        let start = end.saturating_sub(WINDOW);
        let events = store
            .read_all(start, (end - start) as usize)
            .map_err(|e| format!("reading the log: {e}"))?;
        let mut lines = Vec::new();
        for e in events.iter().filter(|e| e.position < end) {
            if let Some(line) = line_of(&schema, blobs, filter, e).map_err(|e| e.to_string())? {
                lines.push(line);
            }
        }
        out.extend(lines.into_iter().rev());
        scanned += end - start;
        end = start;
    }
    if out.len() > want {
        out.truncate(want);
        let oldest = out.last().map_or(end, |l| l.position);
        return Ok((out, Some(oldest)));
    }
    Ok((out, (end > 0).then_some(end)))
}

/// The filter form, with the values in force.
fn form(f: &Filters) -> String {
    let kinds: String = std::iter::once("")
        .chain(EVENT_TYPES)
        .map(|k| {
            let selected = if k == f.kind { " selected" } else { "" };
            let label = if k.is_empty() { "any kind" } else { k };
            format!("<option value=\"{k}\"{selected}>{label}</option>")
        })
        .collect();
    format!(
        "<form method=\"get\" action=\"/history\" class=\"filters\">\
         <input name=\"task\" placeholder=\"task\" value=\"{}\">\
         <input name=\"principal\" placeholder=\"principal\" value=\"{}\">\
         <select name=\"kind\">{kinds}</select>\
         <label>since <input type=\"datetime-local\" name=\"since\" value=\"{}\"></label>\
         <label>until <input type=\"datetime-local\" name=\"until\" value=\"{}\"></label>\
         <button type=\"submit\">Filter</button></form>",
        escape(&f.task),
        escape(&f.principal),
        escape(&f.since),
        escape(&f.until)
    )
}

fn table(lines: &[AuditLine]) -> String {
    if lines.is_empty() {
        return "<p id=\"no-lines\">No event matches.</p>".into();
    }
    let rows: String = lines.iter().map(row).collect();
    format!(
        "<table id=\"history\"><tr><th>time</th><th>actor</th><th>modality</th><th>kind</th>\
         <th>task</th><th>version</th><th>what</th></tr>{rows}</table>"
    )
}

fn row(l: &AuditLine) -> String {
    let metrics = l
        .metrics
        .as_ref()
        .map(|m| {
            format!(
                " <span class=\"note\">({:.1} s, {:.2} m{})</span>",
                m.duration_s,
                m.path_length_m,
                m.sparc
                    .map(|s| format!(", SPARC {s:.2}"))
                    .unwrap_or_default()
            )
        })
        .unwrap_or_default();
    let frames = if l.recording.is_empty() {
        String::new()
    } else {
        format!(
            " <a class=\"frames\" href=\"/tasks/{}/recordings/{}\">frames</a>",
            query_value(&l.task),
            query_value(&l.recording)
        )
    };
    format!(
        "<tr class=\"line\" data-kind=\"{kind}\"><td>{time}</td><td class=\"actor\">{actor}</td>\
         <td>{modality}</td><td>{kind}</td><td>{task}</td>\
         <td><a href=\"/tasks/{task_q}?version={version}\">{version}</a></td>\
         <td>{what}{metrics}{frames}</td></tr>",
        time = page::time(l.time_us),
        actor = escape(&l.actor),
        modality = escape(&l.modality),
        kind = escape(&l.kind),
        task = escape(&l.task),
        task_q = query_value(&l.task),
        version = l.version,
        what = escape(&l.what),
    )
}

fn older_link(f: &Filters, older: Option<u64>) -> String {
    let Some(before) = older else {
        return String::new();
    };
    format!(
        "<p><a id=\"older\" href=\"/history?task={}&principal={}&kind={}&since={}&until={}&before={before}\">Older</a></p>",
        query_value(&f.task),
        query_value(&f.principal),
        query_value(&f.kind),
        query_value(&f.since),
        query_value(&f.until)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn form_times_are_utc_minutes_or_rfc3339_and_bad_ones_say_so() {
        assert_eq!(parse_time("since", "").unwrap(), None);
        assert_eq!(
            parse_time("since", "1970-01-01T00:01").unwrap(),
            Some(60_000_000)
        );
        assert_eq!(
            parse_time("since", "1970-01-01T00:00:01Z").unwrap(),
            Some(1_000_000)
        );
        assert!(parse_time("since", "yesterday")
            .unwrap_err()
            .contains("YYYY-MM-DD"));
        let f = Filters {
            kind: "Nope".into(),
            ..Default::default()
        };
        assert!(f.audit_filter().unwrap_err().contains("not an event kind"));
    }
}
