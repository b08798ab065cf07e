//! Tasks and their graphs: the list of tasks, and one task's graph as of a version (a slider
//! over its versions) or a time (a date picker), drawn as SVG by Graphviz, with what changed
//! since an older version coloured in and listed with who changed it.

use std::sync::Arc;

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use seeswitch_client::graph_view::{self, Changes};
use seeswitch_server::api::{diff_to_pb, graph_to_pb, projection_status};
use seeswitch_server::principals::is_system_stream;
use seeswitch_server::projection::AsOf;
use serde::Deserialize;

use crate::history::parse_time;
use crate::page::{self, escape, query_value};
use crate::signin::Person;
use crate::Console;

/// The gRPC method whose roles may read graphs.
const GET_GRAPH: &str = "/seeswitch.v1.Tasks/GetGraph";

/// `GET /tasks`: every task with its latest version.
pub async fn tasks(State(console): State<Arc<Console>>, person: Person) -> Response {
    if let Err(refused) = person.require(GET_GRAPH, "read task graphs") {
        return refused;
    }
    let store = console.state.store.clone();
    let streams = match tokio::task::spawn_blocking(move || store.streams()).await {
        Ok(Ok(s)) => s,
        _ => {
            return page::refusal(
                StatusCode::SERVICE_UNAVAILABLE,
                "the store could not be read",
            )
        }
    };
    let rows: String = streams
        .iter()
        .filter(|(s, _)| !is_system_stream(s))
        .map(|(task, last)| {
            format!(
                "<tr><td><a href=\"/tasks/{}\">{}</a></td><td>{}</td></tr>",
                query_value(task),
                escape(task),
                last + 1
            )
        })
        .collect();
    let body = format!(
        "<h1>Tasks</h1><table id=\"tasks\"><tr><th>task</th><th>version</th></tr>{rows}</table>"
    );
    page::layout("Tasks", Some(&person), &body).into_response()
}

/// Which state of the graph to show.
#[derive(Deserialize, Default)]
pub struct Shown {
    /// A version (events applied).
    version: Option<u64>,
    /// A time (`YYYY-MM-DDTHH:MM` UTC, or RFC 3339).
    #[serde(default)]
    at: String,
    /// An older version to show the changes since.
    diff: Option<u64>,
}

/// `GET /tasks/{task}`.
pub async fn task(
    State(console): State<Arc<Console>>,
    person: Person,
    Path(task): Path<String>,
    Query(shown): Query<Shown>,
) -> Response {
    if let Err(refused) = person.require(GET_GRAPH, "read task graphs") {
        return refused;
    }
    let as_of = match (shown.version, parse_time("at", &shown.at)) {
        (_, Err(why)) => return page::refusal(StatusCode::BAD_REQUEST, &why),
        (Some(v), Ok(None)) => AsOf::Version(v),
        (_, Ok(Some(us))) => AsOf::Time(us),
        (None, Ok(None)) => AsOf::Latest,
    };
    let c = console.clone();
    let drawn = tokio::task::spawn_blocking(move || draw(&c, &task, as_of, shown.diff)).await;
    match drawn {
        Ok(Ok(drawn)) => page::layout(&drawn.title, Some(&person), &drawn.body).into_response(),
        Ok(Err(refused)) => refused,
        Err(_) => page::refusal(StatusCode::SERVICE_UNAVAILABLE, "drawing the graph failed"),
    }
}

struct Drawn {
    title: String,
    body: String,
}

/// The page of `task` as of `as_of`, with the changes since version `diff`.
fn draw(console: &Console, task: &str, as_of: AsOf, diff: Option<u64>) -> Result<Drawn, Response> {
    let projection = console.state.tasks.projection();
    let status = |e| {
        let s = projection_status(e);
        let code = match s.code() {
            tonic::Code::NotFound => StatusCode::NOT_FOUND,
            tonic::Code::InvalidArgument | tonic::Code::OutOfRange => StatusCode::BAD_REQUEST,
            _ => StatusCode::SERVICE_UNAVAILABLE,
        };
        page::refusal(code, s.message())
    };
    let latest = projection.latest_version(task).map_err(status)?;
    let graph = graph_to_pb(&*projection.graph(task, as_of).map_err(status)?);
    let older = match diff {
        Some(from) if from < graph.version => {
            let older = graph_to_pb(
                &*projection
                    .graph(task, AsOf::Version(from))
                    .map_err(status)?,
            );
            let changes = projection.diff(task, from, graph.version).map_err(status)?;
            Some((older, diff_to_pb(&changes)))
        }
        _ => None,
    };
    let changes = older
        .as_ref()
        .map(|(older, changes)| Changes { older, changes });
    let svg = graph_view::svg(&graph_view::dot(&graph, changes.as_ref()))
        .map_err(|e| page::refusal(StatusCode::SERVICE_UNAVAILABLE, &e.to_string()))?;
    let svg = String::from_utf8_lossy(&svg);
    // Graphviz's SVG starts with an XML declaration and a doctype: inline, only the <svg>.
    let svg = svg.find("<svg").map_or(&svg[..], |i| &svg[i..]);
    let listed = older
        .as_ref()
        .map(|(_, d)| change_list(d))
        .unwrap_or_default();
    let body = format!(
        "<h1>{name} <span class=\"note\">({task}, version <span id=\"shown-version\">{v}</span> \
         of {latest})</span></h1>{controls}<div class=\"graph\" id=\"graph\" \
         data-version=\"{v}\">{svg}</div>{listed}",
        name = escape(&graph.name),
        task = escape(task),
        v = graph.version,
        controls = controls(task, graph.version, latest),
    );
    Ok(Drawn {
        title: format!("{task} v{}", graph.version),
        body,
    })
}

/// The version slider, the date picker and the diff form.
fn controls(task: &str, version: u64, latest: u64) -> String {
    let t = escape(task);
    format!(
        "<div class=\"slider\"><label>version <input type=\"range\" id=\"version\" min=\"1\" \
         max=\"{latest}\" value=\"{version}\"></label> <span id=\"version-shown\">{version}\
         </span></div>\
         <form method=\"get\" action=\"/tasks/{t}\" class=\"filters\"><label>as of \
         <input type=\"datetime-local\" name=\"at\"></label><button type=\"submit\">Show\
         </button></form>\
         <form method=\"get\" action=\"/tasks/{t}\" class=\"filters\">\
         <input type=\"hidden\" name=\"version\" value=\"{version}\"><label>changes since \
         version <input type=\"number\" name=\"diff\" min=\"1\" max=\"{version}\" id=\"diff\">\
         </label><button type=\"submit\">Compare</button></form>"
    )
}

/// What changed, one line per event with who changed it.
fn change_list(d: &seeswitch_proto::v1::GraphDiff) -> String {
    let items: String = d
        .changes
        .iter()
        .map(|c| {
            let by =
                c.by.as_ref()
                    .map(|b| {
                        format!(
                            " — {} ({}), version {}, {}",
                            escape(&b.actor),
                            escape(&b.modality),
                            b.version,
                            page::time(b.recorded_at_us)
                        )
                    })
                    .unwrap_or_default();
            format!("<li>{}: {}{by}</li>", escape(&c.kind), escape(&c.what))
        })
        .collect();
    format!("<h2>Changes</h2><ul id=\"changes\">{items}</ul>")
}
