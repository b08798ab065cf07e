//! Frames from the blob store, for the pages that show them: only blobs that are images
//! (a trajectory blob or anything else is not served), to people signed in.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use seeswitch_digest::Digest;
use seeswitch_switcher::frame::{check_header, FrameFormat};

use crate::page;
use crate::signin::Person;
use crate::Console;

/// `GET /frames/{digest}`.
pub async fn frame(
    State(console): State<Arc<Console>>,
    _person: Person,
    Path(digest): Path<String>,
) -> Response {
    let Ok(digest) = digest.parse::<Digest>() else {
        return page::refusal(
            StatusCode::BAD_REQUEST,
            "not a frame's digest (64 hex digits)",
        );
    };
    let blobs = console.state.blobs.clone();
    let read = tokio::task::spawn_blocking(move || blobs.get_blob(&digest)).await;
    let bytes = match read {
        Ok(Ok(Some(bytes))) => bytes,
        Ok(Ok(None)) => return page::refusal(StatusCode::NOT_FOUND, "no such frame in the store"),
        _ => {
            return page::refusal(
                StatusCode::SERVICE_UNAVAILABLE,
                "the store could not be read",
            )
        }
    };
    let kind = match check_header(&bytes) {
        Ok(info) if info.format == FrameFormat::Png => "image/png",
        Ok(_) => "image/jpeg",
        Err(_) => return page::refusal(StatusCode::NOT_FOUND, "that blob is not a frame"),
    };
    // A blob never changes (it is named by its content): the browser may keep it.
    (
        [
            (header::CONTENT_TYPE, kind),
            (
                header::CACHE_CONTROL,
                "private, max-age=31536000, immutable",
            ),
        ],
        bytes,
    )
        .into_response()
}
