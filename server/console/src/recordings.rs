//! A recording's page: a demonstration, recovery or rollout of a task, its frames over time
//! and its teaching metrics — where each history line that carries a recording links to.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use seeswitch_domain::graph::{RecordingId, Sample, TeachingMetrics};
use seeswitch_server::projection::AsOf;
use seeswitch_server::recording_blobs::read_samples;

use crate::page::{self, escape, query_value};
use crate::signin::Person;
use crate::Console;

/// The gRPC method whose roles may read recordings (the history's readers).
const AUDIT: &str = "/seeswitch.v1.History/Audit";
/// Frames shown over time, evenly spaced.
pub const FILMSTRIP: usize = 48;

/// `GET /tasks/{task}/recordings/{recording}`.
pub async fn recording(
    State(console): State<Arc<Console>>,
    person: Person,
    Path((task, id)): Path<(String, String)>,
) -> Response {
    if let Err(refused) = person.require(AUDIT, "read recordings") {
        return refused;
    }
    let c = console.clone();
    let read = tokio::task::spawn_blocking(move || read(&c, &task, &id)).await;
    match read {
        Ok(Ok((title, body))) => page::layout(&title, Some(&person), &body).into_response(),
        Ok(Err(refused)) => refused,
        Err(_) => page::refusal(
            StatusCode::SERVICE_UNAVAILABLE,
            "reading the recording failed",
        ),
    }
}

fn read(console: &Console, task: &str, id: &str) -> Result<(String, String), Response> {
    let not_found = |what: String| page::refusal(StatusCode::NOT_FOUND, &what);
    let graph = console
        .state
        .tasks
        .projection()
        .graph(task, AsOf::Latest)
        .map_err(|e| not_found(e.to_string()))?;
    let rid = RecordingId::new(id.to_string())
        .map_err(|e| page::refusal(StatusCode::BAD_REQUEST, &e.to_string()))?;
    let recording = graph
        .recordings()
        .get(&rid)
        .ok_or_else(|| not_found(format!("task {task} has no recording {id}")))?;
    let samples = read_samples(&*console.state.blobs, &recording.trajectory)
        .map_err(|e| page::refusal(StatusCode::SERVICE_UNAVAILABLE, &e.to_string()))?;
    let m = TeachingMetrics::of(&samples);
    let body =
        format!(
        "<h1>Recording {rid}</h1><p>{modality}, {n} samples of <a href=\"/tasks/{tq}\">{t}</a>: \
         {dur:.1} s, path {path:.2} m{sparc}.</p><h2>Frames over time</h2>\
         <div class=\"filmstrip\" id=\"frames\">{strip}</div>",
        rid = escape(id),
        modality = recording.modality.name(),
        n = samples.len(),
        tq = query_value(task),
        t = escape(task),
        dur = m.duration_s,
        path = m.path_length_m,
        sparc = m.sparc.map(|s| format!(", SPARC {s:.2}")).unwrap_or_default(),
        strip = filmstrip(&samples),
    );
    Ok((format!("Recording {id}"), body))
}

/// Up to [`FILMSTRIP`] frames, evenly spaced, each with its timestep and gripper.
fn filmstrip(samples: &[Sample]) -> String {
    let every = samples.len().div_ceil(FILMSTRIP).max(1);
    samples
        .iter()
        .step_by(every)
        .map(|s| {
            format!(
                "<figure class=\"step\"><img src=\"/frames/{}\" alt=\"\"><figcaption>t={} \
                 gripper {:.2}</figcaption></figure>",
                s.frame, s.t, s.gripper
            )
        })
        .collect()
}
