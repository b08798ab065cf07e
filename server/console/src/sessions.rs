//! Execution sessions: the sessions running now (robot, task, part and time, the last frame
//! and decision, refreshed live) and every recorded one; a session's page shows its frames
//! over time and the part and decision at each step, switches and anomalies marked, with a
//! download of the session as MCAP (the same file `seeswitch export mcap` writes).

use std::sync::Arc;

use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use seeswitch_domain::session::{SessionRecord, Step, StepVerdict};
use seeswitch_migrations::Schema;
use seeswitch_proto::v1::{export_request::What, ExportFormat, ExportRequest};
use seeswitch_server::api::export::export;
use seeswitch_server::execution::{list_sessions, read_session, SessionInfo, WaitingAnomaly};
use seeswitch_store::EventStore;
use serde::Deserialize;
use tokio_stream::StreamExt;

use crate::page::{self, escape, query_value};
use crate::signin::Person;
use crate::Console;

/// The gRPC method whose roles may read sessions.
const SESSIONS: &str = "/seeswitch.v1.History/ListSessions";
/// Sessions listed on one page.
pub const PAGE_SESSIONS: usize = 200;
/// Steps a session page lists (the frames over time cover the whole session).
pub const MAX_STEP_ROWS: usize = 2000;
/// Frames shown over time, evenly spaced, besides every switch and anomaly.
pub const FILMSTRIP: usize = 36;

/// The list's filters.
#[derive(Deserialize, Default)]
pub struct ListQuery {
    #[serde(default)]
    task: String,
    #[serde(default)]
    after: String,
}

/// `GET /sessions`.
pub async fn list(
    State(console): State<Arc<Console>>,
    person: Person,
    Query(q): Query<ListQuery>,
) -> Response {
    if let Err(refused) = person.require(SESSIONS, "read execution sessions") {
        return refused;
    }
    let store = console.state.store.clone();
    let (task, after) = (q.task.clone(), q.after.clone());
    let waiting = console
        .state
        .engine
        .as_ref()
        .map(|e| e.answers().waiting(None))
        .unwrap_or_default();
    let read = tokio::task::spawn_blocking(move || {
        let task = (!task.is_empty()).then_some(task.as_str());
        let sessions = list_sessions(&*store, task, &after, PAGE_SESSIONS)?;
        let live = live(&*store, &sessions);
        Ok::<_, seeswitch_server::execution::ExecError>((sessions, live))
    })
    .await;
    let (sessions, live) = match read {
        Ok(Ok(found)) => found,
        _ => {
            return page::refusal(
                StatusCode::SERVICE_UNAVAILABLE,
                "the sessions could not be read",
            )
        }
    };
    let refresh = if live.is_empty() {
        ""
    } else {
        " data-refresh=\"3\""
    };
    let next = sessions
        .last()
        .filter(|_| sessions.len() == PAGE_SESSIONS)
        .map(|s| {
            format!(
                "<p><a href=\"/sessions?task={}&after={}\">More</a></p>",
                query_value(&q.task),
                query_value(&s.session)
            )
        })
        .unwrap_or_default();
    let body = format!(
        "<h1>Sessions</h1><div{refresh}><h2>Running now</h2>{}</div><h2>All</h2>{}{next}",
        live_table(&live, &waiting),
        session_table(&sessions)
    );
    page::layout("Sessions", Some(&person), &body).into_response()
}

/// A running session and its last step.
struct Live {
    info: SessionInfo,
    last: Option<Step>,
}

/// The running sessions among `sessions`, with their last recorded steps.
fn live(store: &dyn EventStore, sessions: &[SessionInfo]) -> Vec<Live> {
    let schema = Schema::seeswitch();
    sessions
        .iter()
        .filter(|s| s.outcome.is_none())
        .take(50)
        .map(|info| Live {
            info: info.clone(),
            last: read_session(store, &schema, &info.session)
                .ok()
                .flatten()
                .and_then(|r| r.steps().last().cloned()),
        })
        .collect()
}

/// The running sessions; one that waits on a teacher says so (its record's last chunk may
/// not hold the step that raised the anomaly yet).
fn live_table(live: &[Live], waiting: &[WaitingAnomaly]) -> String {
    if live.is_empty() {
        return "<p id=\"no-live\">No session runs.</p>".into();
    }
    let rows: String = live
        .iter()
        .map(|l| {
            let (frame, mut at, mut decision) = match &l.last {
                Some(s) => (
                    format!("<img class=\"thumb\" src=\"/frames/{}\" alt=\"\">", s.frame),
                    format!("{}, t = {}", escape(s.part.as_str()), s.t),
                    decision(s),
                ),
                None => (String::new(), "starting".into(), String::new()),
            };
            if let Some(w) = waiting.iter().find(|w| w.session == l.info.session) {
                at = format!("{}, t = {}", escape(w.part.as_str()), w.t);
                decision = format!(
                    "anomaly <a href=\"/inbox\">{}</a>: waiting on a teacher",
                    escape(w.anomaly.as_str())
                );
            }
            format!(
                "<tr class=\"live\"><td><a href=\"/sessions/{q}\">{id}</a></td><td>{robot}</td>\
                 <td>{task}</td><td>{at}</td><td>{frame}</td><td>{decision}</td></tr>",
                q = query_value(&l.info.session),
                id = escape(&l.info.session),
                robot = escape(&l.info.robot),
                task = escape(l.info.task.as_str()),
            )
        })
        .collect();
    format!(
        "<table id=\"live\"><tr><th>session</th><th>robot</th><th>task</th><th>part, time</th>\
         <th>last frame</th><th>last decision</th></tr>{rows}</table>"
    )
}

fn session_table(sessions: &[SessionInfo]) -> String {
    if sessions.is_empty() {
        return "<p>No session recorded.</p>".into();
    }
    let rows: String = sessions
        .iter()
        .map(|s| {
            format!(
                "<tr class=\"session\"><td><a href=\"/sessions/{q}\">{id}</a></td><td>{robot}</td>\
                 <td><a href=\"/tasks/{tq}?version={v}\">{task}</a> v{v}</td><td>{started}</td>\
                 <td>{outcome}</td></tr>",
                q = query_value(&s.session),
                id = escape(&s.session),
                robot = escape(&s.robot),
                tq = query_value(s.task.as_str()),
                task = escape(s.task.as_str()),
                v = s.graph_version,
                started = page::time(s.started_us),
                outcome = s.outcome.map_or("running", |o| o.name()),
            )
        })
        .collect();
    format!(
        "<table id=\"sessions\"><tr><th>session</th><th>robot</th><th>task</th><th>started</th>\
         <th>outcome</th></tr>{rows}</table>"
    )
}

/// What a step decided, as a person reads it.
fn decision(s: &Step) -> String {
    let scores: Vec<String> = s
        .labels
        .iter()
        .zip(&s.scores)
        .map(|(l, v)| format!("{}: {v:.3}", escape(l)))
        .collect();
    let scores = if scores.is_empty() {
        String::new()
    } else {
        format!(" <span class=\"note\">({})</span>", scores.join(", "))
    };
    let what = match (s.verdict, &s.anomaly) {
        (StepVerdict::Switch, _) => format!("switch to {}", escape(s.next_part.as_str())),
        (StepVerdict::Anomaly, Some(a)) => format!("anomaly {}", escape(a.as_str())),
        (StepVerdict::Anomaly, None) => "hold".into(),
        (StepVerdict::Continue, _) => "continue".into(),
    };
    format!("{what}{scores}")
}

/// `GET /sessions/{id}`.
pub async fn session(
    State(console): State<Arc<Console>>,
    person: Person,
    Path(id): Path<String>,
) -> Response {
    if let Err(refused) = person.require(SESSIONS, "read execution sessions") {
        return refused;
    }
    let store = console.state.store.clone();
    let sid = id.clone();
    let read =
        tokio::task::spawn_blocking(move || read_session(&*store, &Schema::seeswitch(), &sid))
            .await;
    let record = match read {
        Ok(Ok(Some(r))) => r,
        Ok(Ok(None)) => {
            return page::refusal(
                StatusCode::NOT_FOUND,
                &format!("no session {id:?} is recorded"),
            )
        }
        _ => {
            return page::refusal(
                StatusCode::SERVICE_UNAVAILABLE,
                "the session could not be read",
            )
        }
    };
    let body = session_body(&id, &record);
    page::layout(&format!("Session {id}"), Some(&person), &body).into_response()
}

fn session_body(id: &str, record: &SessionRecord) -> String {
    let steps: Vec<&Step> = record.steps().collect();
    let (task, robot, version) = record
        .started()
        .map(|(t, r, v, _)| (t.to_string(), r.to_string(), v))
        .unwrap_or_default();
    let rows: String = steps
        .iter()
        .take(MAX_STEP_ROWS)
        .map(|s| step_row(s))
        .collect();
    let cut = if steps.len() > MAX_STEP_ROWS {
        format!(
            "<p class=\"note\">The first {MAX_STEP_ROWS} of {} steps; the MCAP has them all.</p>",
            steps.len()
        )
    } else {
        String::new()
    };
    format!(
        "<h1>Session {sid}</h1><p>{robot} on <a href=\"/tasks/{tq}?version={version}\">{task}\
         </a> v{version}, {n} steps. <a id=\"mcap\" href=\"/sessions/{q}/mcap\" download>\
         Download as MCAP</a> (Foxglove, Rerun)</p><h2>Frames over time</h2>\
         <div class=\"filmstrip\">{strip}</div><h2>Steps</h2>{cut}\
         <table id=\"steps\"><tr><th>seq</th><th>part, t</th><th>decision</th><th>DS</th>\
         <th>anomaly score</th><th>ms</th></tr>{rows}</table>",
        sid = escape(id),
        q = query_value(id),
        robot = escape(&robot),
        tq = query_value(&task),
        task = escape(&task),
        n = steps.len(),
        strip = filmstrip(&steps),
    )
}

/// Up to [`FILMSTRIP`] frames evenly spaced, and every step that switched or held.
fn filmstrip(steps: &[&Step]) -> String {
    let every = steps.len().div_ceil(FILMSTRIP).max(1);
    steps
        .iter()
        .enumerate()
        .filter(|(i, s)| i % every == 0 || s.verdict != StepVerdict::Continue)
        .map(|(_, s)| {
            let mark = marked(s);
            format!(
                "<figure class=\"step{mark}\"><img src=\"/frames/{}\" alt=\"\"><figcaption>\
                 #{} {} t={}</figcaption></figure>",
                s.frame,
                s.seq,
                escape(s.part.as_str()),
                s.t
            )
        })
        .collect()
}

/// The class that marks a switch or an anomaly.
fn marked(s: &Step) -> &'static str {
    match s.verdict {
        StepVerdict::Switch => " switch",
        StepVerdict::Anomaly => " anomaly",
        StepVerdict::Continue => "",
    }
}

fn step_row(s: &Step) -> String {
    let anomaly = if s.anomaly_score.is_nan() {
        "—".to_string()
    } else {
        format!("{:.3} / {:.3}", s.anomaly_score, s.threshold)
    };
    format!(
        "<tr class=\"step{mark}\"><td>{seq}</td><td>{part}, {t}</td><td>{decision}</td>\
         <td>{ds}</td><td>{anomaly}</td><td>{ms:.0}</td></tr>",
        mark = marked(s),
        seq = s.seq,
        part = escape(s.part.as_str()),
        t = s.t,
        decision = decision(s),
        ds =
            s.ds.as_ref()
                .map(|d| escape(d.as_str()))
                .unwrap_or_default(),
        ms = s.latency_us as f64 / 1000.0,
    )
}

/// `GET /sessions/{id}/mcap`: the session as MCAP, made and streamed by the same export as
/// `History.Export` (a temporary file on the server, sent in bounded chunks).
pub async fn mcap(
    State(console): State<Arc<Console>>,
    person: Person,
    Path(id): Path<String>,
) -> Response {
    if let Err(refused) = person.require(SESSIONS, "read execution sessions") {
        return refused;
    }
    let request = ExportRequest {
        what: Some(What::Session(id.clone())),
        format: ExportFormat::Mcap as i32,
    };
    let (store, blobs) = (console.state.store.clone(), console.state.blobs.clone());
    let chunks = match export(store, blobs, request).await {
        Ok(chunks) => chunks,
        Err(status) => {
            let code = match status.code() {
                tonic::Code::NotFound => StatusCode::NOT_FOUND,
                tonic::Code::InvalidArgument => StatusCode::BAD_REQUEST,
                _ => StatusCode::SERVICE_UNAVAILABLE,
            };
            return page::refusal(code, status.message());
        }
    };
    let name: String = id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    let body = Body::from_stream(chunks.map(|c| c.map(|c| c.data)));
    (
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}.mcap\""),
            ),
        ],
        body,
    )
        .into_response()
}
