//! What every page shares: the layout, HTML escaping, times, refusals, the stylesheet and
//! the one script, and the security headers of every response.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Redirect, Response};
use seeswitch_server::principals::{Principal, Role};

use crate::signin::Person;

/// `text` safe inside HTML text and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// `text` as one URL query value.
pub fn query_value(text: &str) -> String {
    let mut out = String::new();
    for b in text.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                out.push(b as char)
            }
            b => out.push_str(&format!("%{b:02X}")),
        }
    }
    out
}

/// µs since the Unix epoch as an RFC 3339 time (UTC).
pub fn time(us: i64) -> String {
    time::OffsetDateTime::from_unix_timestamp_nanos(i128::from(us) * 1000)
        .ok()
        .and_then(|t| {
            t.format(&time::format_description::well_known::Rfc3339)
                .ok()
        })
        .unwrap_or_else(|| format!("{us} µs"))
}

/// A whole page: `title`, the navigation for `person` (none on the sign-in page), `body`.
pub fn layout(title: &str, person: Option<&Person>, body: &str) -> Html<String> {
    let nav = match person {
        None => String::new(),
        Some(p) => format!(
            "<nav><a href=\"/inbox\">Anomalies</a> <a href=\"/tasks\">Tasks</a> \
             <a href=\"/sessions\">Sessions</a> <a href=\"/history\">History</a><span class=\"who\">{}</span>\
             <form method=\"post\" action=\"/signout\" class=\"inline\">\
             <input type=\"hidden\" name=\"csrf\" value=\"{}\">\
             <button type=\"submit\">Sign out</button></form></nav>",
            escape(p.name()),
            escape(&p.csrf)
        ),
    };
    Html(format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>{} · See &amp; Switch</title>\
         <link rel=\"stylesheet\" href=\"/console.css\">\
         <script src=\"/console.js\" defer></script></head>\
         <body>{nav}<main>{body}</main></body></html>",
        escape(title)
    ))
}

/// A refusal page with `status` and a message a person can act on.
pub fn refusal(status: StatusCode, message: &str) -> Response {
    let body = format!(
        "<h1>Refused</h1><p class=\"error\" id=\"refusal\">{}</p>\
         <p><a href=\"/\">Back</a></p>",
        escape(message)
    );
    (status, layout("Refused", None, &body)).into_response()
}

/// Where a principal starts: teachers at the anomalies, everyone else at the history.
pub fn home_of(p: &Principal) -> &'static str {
    if p.roles.contains(&Role::Teacher) {
        "/inbox"
    } else {
        "/history"
    }
}

/// `GET /`.
pub async fn home(person: Person) -> Redirect {
    Redirect::to(home_of(&person.principal))
}

/// `GET /console.css`.
pub async fn css() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
        include_str!("assets/console.css"),
    )
}

/// `GET /console.js`: live updates and the graph's version slider (no inline scripts: the
/// content security policy allows only this file).
pub async fn script() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        include_str!("assets/console.js"),
    )
}

/// Every response: no framing, no sniffing, no referrer, scripts and styles from here only.
pub async fn security_headers(mut response: Response) -> Response {
    let h = response.headers_mut();
    let set = [
        (
            header::CONTENT_SECURITY_POLICY,
            "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; \
             frame-ancestors 'none'; form-action 'self'; base-uri 'none'",
        ),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::X_FRAME_OPTIONS, "DENY"),
        (header::REFERRER_POLICY, "no-referrer"),
        (header::CACHE_CONTROL, "no-store"),
    ];
    for (name, value) in set {
        if !h.contains_key(&name) {
            h.insert(name, HeaderValue::from_static(value));
        }
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_for_html_and_urls() {
        assert_eq!(
            escape("<a href=\"x\">'&'</a>"),
            "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;"
        );
        assert_eq!(query_value("teacher:a b/é"), "teacher%3Aa%20b%2F%C3%A9");
        assert_eq!(time(0), "1970-01-01T00:00:00Z");
    }
}
