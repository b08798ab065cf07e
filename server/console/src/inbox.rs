//! The anomaly inbox: every anomaly a robot's session waits on, newest first, with the frame
//! that raised it, its score against the threshold, and for each part the robot could go on
//! with, that part's taught frame nearest to the view; a teacher answers Approve (Refine),
//! Branch (the robot's teacher then teaches the recovery) or Dismiss, through the same
//! mechanism as `Teaching.AnswerAnomaly`. The page reloads itself when the list changes.

use std::convert::Infallible;
use std::sync::Arc;

use axum::extract::{Form, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Redirect, Response};
use seeswitch_domain::session::StepVerdict;
use seeswitch_migrations::Schema;
use seeswitch_proto::v1::{AnswerAnomalyRequest, AnswerKind};
use seeswitch_server::execution::{read_session, WaitingAnomaly};
use serde::Deserialize;
use tokio_stream::wrappers::{IntervalStream, WatchStream};
use tokio_stream::{Stream, StreamExt};

use crate::page::{self, escape, query_value};
use crate::signin::Person;
use crate::Console;

/// The gRPC method whose roles may read the inbox.
const WATCH: &str = "/seeswitch.v1.Teaching/WatchAnomalies";
/// The gRPC method whose roles may answer.
const ANSWER: &str = "/seeswitch.v1.Teaching/AnswerAnomaly";
/// How often an open event stream checks that its person is still signed in.
const REVALIDATE: std::time::Duration = std::time::Duration::from_secs(10);
/// Readers of the history (auditors, admins) may look at the inbox too.
const AUDIT: &str = "/seeswitch.v1.History/Audit";

/// `GET /inbox`.
pub async fn page(State(console): State<Arc<Console>>, person: Person) -> Response {
    if !person.may(WATCH) {
        if let Err(refused) = person.require(AUDIT, "see the anomalies robots wait on") {
            return refused;
        }
    }
    let Some(engine) = console.state.engine.clone() else {
        let body = "<h1>Anomalies</h1><p class=\"note\">This server runs without execution \
                    (no model): no session waits on anything.</p>";
        return page::layout("Anomalies", Some(&person), body).into_response();
    };
    let mut waiting = engine.answers().waiting(None);
    waiting.sort_by_key(|w| std::cmp::Reverse(w.raised_at_us));
    let store = console.state.store.clone();
    let csrf = escape(&person.csrf);
    let cards = tokio::task::spawn_blocking(move || {
        let schema = Schema::seeswitch();
        waiting
            .iter()
            .map(|w| card(w, raising_frame(&*store, &schema, w), &csrf))
            .collect::<Vec<_>>()
    })
    .await
    .unwrap_or_default();
    let note = if person.may(ANSWER) {
        ""
    } else {
        "<p class=\"note\">Answering needs the teacher role.</p>"
    };
    let list = if cards.is_empty() {
        "<p id=\"empty\">No robot waits on an answer.</p>".to_string()
    } else {
        cards.concat()
    };
    let body = format!(
        "<h1>Anomalies robots wait on</h1>{note}<div id=\"inbox\" data-live=\"/inbox/events\">\
         {list}</div>"
    );
    page::layout("Anomalies", Some(&person), &body).into_response()
}

/// The digest of the frame that raised `w`: its own, or for an anomaly the robot flagged,
/// the last frame its session's record holds.
fn raising_frame(
    store: &dyn seeswitch_store::EventStore,
    schema: &Schema,
    w: &WaitingAnomaly,
) -> Option<String> {
    if let Some(frame) = w.frame {
        return Some(frame.to_string());
    }
    let record = read_session(store, schema, &w.session).ok()??;
    let last = record
        .steps()
        .filter(|s| s.verdict == StepVerdict::Anomaly && s.t == w.t)
        .last()
        .or_else(|| record.steps().last())?;
    Some(last.frame.to_string())
}

/// Each part the robot could go on with, by its taught frame nearest to the view that raised
/// `w` and the view's match with it.
fn nearest(w: &WaitingAnomaly) -> String {
    if w.nearest.is_empty() {
        return String::new();
    }
    let figures: String = w
        .nearest
        .iter()
        .map(|n| {
            let image = n.frame.map_or_else(
                || "<p class=\"note\">no taught frame near this time</p>".to_string(),
                |d| format!("<img src=\"/frames/{d}\" alt=\"the nearest frame of {}\">", escape(n.part.as_str())),
            );
            let score = if n.score.is_nan() {
                String::new()
            } else {
                let below = if n.score < n.threshold { " below" } else { "" };
                format!(
                    ": <span class=\"score{below}\">{:.3}</span> / {:.3}",
                    n.score, n.threshold
                )
            };
            format!(
                "<figure class=\"nearest-frame\" data-part=\"{part}\">{image}<figcaption>{part}{score}</figcaption></figure>",
                part = escape(n.part.as_str()),
            )
        })
        .collect();
    format!(
        "<p class=\"note\">Nearest taught frame of each part it could go on with (match / \
         threshold):</p><div class=\"nearest\">{figures}</div>"
    )
}

/// One anomaly's card, its answer form carrying the viewer's (escaped) CSRF token.
fn card(w: &WaitingAnomaly, frame: Option<String>, csrf: &str) -> String {
    let image = frame
        .map(|d| format!("<img src=\"/frames/{d}\" alt=\"the frame that raised it\">"))
        .unwrap_or_else(|| "<p class=\"note\">(frame not recorded yet)</p>".into());
    let score = if w.score.is_nan() {
        "flagged by the robot".to_string()
    } else {
        // A view's score is its similarity to what was taught: below the threshold is novel.
        let below = if w.score < w.threshold { " below" } else { "" };
        format!(
            "<span class=\"score{below}\">{:.3}</span>, threshold {:.3} (below it: not what \
             was taught)",
            w.score, w.threshold
        )
    };
    let button = |kind: &str, label: &str, title: &str| {
        format!(
            "<button type=\"submit\" name=\"kind\" value=\"{kind}\" title=\"{title}\" \
             class=\"{kind}\">{label}</button>"
        )
    };
    format!(
        "<div class=\"anomaly\" id=\"anomaly-{id}\">{image}<div>\
         <h2>{id}</h2><table>\
         <tr><th>robot</th><td>{robot}</td></tr>\
         <tr><th>task</th><td><a href=\"/tasks/{task_q}\">{task}</a></td></tr>\
         <tr><th>part, time</th><td>{part}, t = {t}</td></tr>\
         <tr><th>raised</th><td>{raised}</td></tr>\
         <tr><th>score</th><td>{score}</td></tr>\
         <tr><th>session</th><td>{session}{away}</td></tr></table>{nearest}\
         <form method=\"post\" action=\"/inbox/answer\" class=\"answers\">\
         <input type=\"hidden\" name=\"csrf\" value=\"{csrf}\">\
         <input type=\"hidden\" name=\"task\" value=\"{task}\">\
         <input type=\"hidden\" name=\"anomaly\" value=\"{id}\">{approve}{branch}{dismiss}\
         </form></div></div>",
        id = escape(w.anomaly.as_str()),
        robot = escape(&w.robot),
        task = escape(w.task.as_str()),
        task_q = query_value(w.task.as_str()),
        part = escape(w.part.as_str()),
        t = w.t,
        raised = page::time(w.raised_at_us),
        session = escape(&w.session),
        away = if w.robot_away {
            " <span class=\"away\">(robot disconnected: the answer is told to it when it \
             resumes)</span>"
        } else {
            ""
        },
        nearest = nearest(w),
        approve = button("approve", "Approve", "Refine: this is the task; learn it"),
        branch = button("branch", "Branch", "teach a recovery from here"),
        dismiss = button("dismiss", "Dismiss", "a false alarm: go on"),
    )
}

/// `GET /inbox/events`: an event `changed` whenever the anomalies waiting change.
pub async fn events(
    State(console): State<Arc<Console>>,
    person: Person,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, Response> {
    if !person.may(WATCH) {
        person.require(AUDIT, "see the anomalies robots wait on")?;
    }
    let engine = console.state.engine.clone().ok_or_else(|| {
        page::refusal(
            StatusCode::SERVICE_UNAVAILABLE,
            "this server runs without execution",
        )
    })?;
    enum Tick {
        Changed(u64),
        Check,
        Closing,
    }
    // The first value is the state the page was drawn from: skip it. The stream ends when
    // the server shuts down (it never holds the shutdown open), and when the person's
    // session ends or their token or principal is revoked (checked at every change and at
    // least every REVALIDATE).
    let changes = WatchStream::new(engine.answers().changes())
        .skip(1)
        .map(Tick::Changed);
    let checks = IntervalStream::new(tokio::time::interval(REVALIDATE)).map(|_| Tick::Check);
    let closing = WatchStream::new(console.state.closing())
        .filter(|c| *c)
        .map(|_| Tick::Closing);
    let events = changes
        .merge(checks)
        .merge(closing)
        .take_while(move |t| !matches!(t, Tick::Closing) && person.still_signed_in(&console))
        .filter_map(|t| match t {
            Tick::Changed(n) => Some(Ok(Event::default().event("changed").data(n.to_string()))),
            _ => None,
        });
    Ok(Sse::new(events).keep_alive(KeepAlive::default()))
}

/// The answer form.
#[derive(Deserialize)]
pub struct AnswerForm {
    #[serde(default)]
    csrf: String,
    task: String,
    anomaly: String,
    kind: String,
}

/// `POST /inbox/answer`: a teacher's answer, delivered to the waiting session.
pub async fn answer(
    State(console): State<Arc<Console>>,
    person: Person,
    Form(f): Form<AnswerForm>,
) -> Response {
    if let Err(refused) = person.check_csrf(&f.csrf) {
        return refused;
    }
    if let Err(refused) = person.require(ANSWER, "answer anomalies") {
        return refused;
    }
    let kind = match f.kind.as_str() {
        "approve" => AnswerKind::Approve,
        "branch" => AnswerKind::Branch,
        "dismiss" => AnswerKind::Dismiss,
        _ => {
            return page::refusal(
                StatusCode::BAD_REQUEST,
                "answer with Approve, Branch or Dismiss",
            )
        }
    };
    let req = AnswerAnomalyRequest {
        task: f.task,
        anomaly: f.anomaly.clone(),
        kind: kind as i32,
    };
    match seeswitch_server::api::answers::answer(&console.state, person.name(), req).await {
        Ok(_) => {
            tracing::info!(teacher = person.name(), anomaly = %f.anomaly, answer = f.kind, "answered in the console");
            Redirect::to(&format!("/inbox?answered={}", query_value(&f.anomaly))).into_response()
        }
        Err(status) => page::refusal(
            match status.code() {
                tonic::Code::FailedPrecondition => StatusCode::CONFLICT,
                tonic::Code::InvalidArgument => StatusCode::BAD_REQUEST,
                _ => StatusCode::SERVICE_UNAVAILABLE,
            },
            status.message(),
        ),
    }
}
