//! One append as JetStream messages: a compare-and-append on the stream's subject, as one
//! message or one atomic batch, and what JetStream answered.

use async_nats::header::{
    HeaderMap, NATS_BATCH_COMMIT, NATS_BATCH_ID, NATS_BATCH_SEQUENCE,
    NATS_EXPECTED_LAST_SUBJECT_SEQUENCE, NATS_MESSAGE_ID,
};
use seeswitch_store::{wire, NewEvent, StoreError};
use serde::Deserialize;

/// JetStream's error codes for a stale `Nats-Expected-Last-Subject-Sequence`: with the
/// sequence it found, and without (what a clustered stream answers when a concurrent
/// message is still being proposed).
const WRONG_LAST_SEQUENCE: [u64; 2] = [10071, 10164];
/// JetStream's error code for an atomic batch with a message id in the duplicate window.
const BATCH_DUPLICATE: u64 = 10201;

/// What JetStream did with an append.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Published {
    /// Stored; the last message's sequence.
    Stored { last_sequence: u64 },
    /// Refused: the subject's last message is not the one expected (a concurrent append).
    Stale,
    /// Not stored: an event id is in JetStream's duplicate window (a racing retry).
    Duplicate,
    /// No answer in time (a leader lost, an election under way): stored or not; the log
    /// will tell.
    Unanswered,
}

/// How long an append's last message waits for JetStream's answer before the append asks
/// the log whether it was stored: a stream whose leader died answers nothing until it has
/// a new one, and the request sent to the dead one is lost.
pub(crate) const ANSWER_WITHIN: std::time::Duration = std::time::Duration::from_secs(2);

/// How long an append waits before it tries again where no stream leader answered.
const NO_LEADER_PAUSE: std::time::Duration = std::time::Duration::from_millis(200);

/// The subject of a task stream's events: the name hex-encoded, since a stream name may hold
/// any character but NUL and a subject token may not.
pub(crate) fn subject(prefix: &str, stream: &str) -> String {
    let mut s = String::with_capacity(prefix.len() + 4 + 2 * stream.len());
    s.push_str(prefix);
    s.push_str(".ev.");
    for b in stream.as_bytes() {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// The message bodies of an append of `events` to `stream` at `now_us` (the appending
/// server's clock; every replica raises it to the previous event's time).
pub(crate) fn bodies(stream: &str, events: &[NewEvent], now_us: i64) -> Vec<bytes::Bytes> {
    events
        .iter()
        .map(|e| wire::encode_event(stream, e, now_us).into())
        .collect()
}

/// Publishes `events` (encoded as `bodies`) on `subject`, expecting the subject's last
/// message to be JetStream sequence `expect` (0: none).
pub(crate) async fn publish(
    client: &async_nats::Client,
    subject: String,
    events: &[NewEvent],
    bodies: &[bytes::Bytes],
    expect: u64,
) -> Result<Published, StoreError> {
    let batch = (events.len() > 1).then(batch_id);
    let last = events.len() - 1;
    for (i, event) in events.iter().enumerate() {
        let mut headers = HeaderMap::new();
        headers.insert(NATS_MESSAGE_ID, message_id(&event.id));
        if i == 0 {
            headers.insert(NATS_EXPECTED_LAST_SUBJECT_SEQUENCE, expect.to_string());
        }
        if let Some(batch) = &batch {
            headers.insert(NATS_BATCH_ID, batch.as_str());
            headers.insert(NATS_BATCH_SEQUENCE, (i + 1).to_string());
            if i == last {
                headers.insert(NATS_BATCH_COMMIT, "1");
            }
        }
        let body = bodies[i].clone();
        if i < last {
            client
                .publish_with_headers(subject.clone(), headers, body)
                .await
                .map_err(|e| backend("publish", e))?;
        } else {
            return request(client, subject.clone(), headers, body, ANSWER_WITHIN).await;
        }
    }
    unreachable!("an append has at least one event (checked by the append rules)")
}

/// The `Nats-Msg-Id` of event `id`: a digest, since an event id may hold characters a header
/// value cannot.
pub(crate) fn message_id(id: &str) -> String {
    blake3::hash(id.as_bytes()).to_hex().to_string()
}

/// Publishes one message and reads JetStream's answer, or `Unanswered` after `within`.
pub(crate) async fn request(
    client: &async_nats::Client,
    subject: String,
    headers: HeaderMap,
    body: bytes::Bytes,
    within: std::time::Duration,
) -> Result<Published, StoreError> {
    let request = async_nats::Request::new()
        .headers(headers)
        .payload(body)
        .timeout(Some(within));
    match client.send_request(subject, request).await {
        Ok(reply) => answer(&reply.payload),
        Err(e) if e.kind() == async_nats::client::RequestErrorKind::TimedOut => {
            Ok(Published::Unanswered)
        }
        // No stream leader to take it (an election under way): nothing was stored, and the
        // append tries again once the log is caught up — after a pause, not in a spin.
        Err(e) if e.kind() == async_nats::client::RequestErrorKind::NoResponders => {
            tokio::time::sleep(NO_LEADER_PAUSE).await;
            Ok(Published::Unanswered)
        }
        Err(e) => Err(backend("publish", e)),
    }
}

/// A batch id: 128 random bits in hex (JetStream allows up to 64 characters).
fn batch_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

#[derive(Deserialize)]
struct Ack {
    #[serde(default)]
    seq: u64,
    #[serde(default)]
    duplicate: bool,
    error: Option<ApiError>,
}

#[derive(Deserialize)]
struct ApiError {
    #[serde(default)]
    err_code: u64,
    #[serde(default)]
    description: String,
}

/// Reads JetStream's answer to an append's last message.
pub(crate) fn answer(payload: &[u8]) -> Result<Published, StoreError> {
    let ack: Ack = serde_json::from_slice(payload).map_err(|e| {
        StoreError::Backend(format!(
            "JetStream answered an append with something that is not an ack ({e}): {}",
            String::from_utf8_lossy(payload)
        ))
    })?;
    match ack.error {
        Some(e) if WRONG_LAST_SEQUENCE.contains(&e.err_code) => Ok(Published::Stale),
        Some(e) if e.err_code == BATCH_DUPLICATE => Ok(Published::Duplicate),
        Some(e) => Err(StoreError::Backend(format!(
            "JetStream refused the append (error {}): {}",
            e.err_code, e.description
        ))),
        None if ack.duplicate => Ok(Published::Duplicate),
        None => Ok(Published::Stored {
            last_sequence: ack.seq,
        }),
    }
}

pub(crate) fn backend(what: &str, error: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(format!("NATS {what}: {error}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subjects_hex_encode_the_stream_name() {
        assert_eq!(subject("ssw.LOG", "t a.>"), "ssw.LOG.ev.7420612e3e");
    }

    #[test]
    fn acks_errors_and_duplicates_are_told_apart() {
        assert_eq!(
            answer(br#"{"stream":"S","seq":7}"#).unwrap(),
            Published::Stored { last_sequence: 7 }
        );
        assert_eq!(
            answer(br#"{"stream":"S","seq":7,"duplicate":true}"#).unwrap(),
            Published::Duplicate
        );
        assert_eq!(
            answer(br#"{"error":{"code":400,"err_code":10071,"description":"wrong last sequence: 3"}}"#)
                .unwrap(),
            Published::Stale
        );
        assert!(matches!(
            answer(br#"{"error":{"code":503,"err_code":10008,"description":"no quorum"}}"#),
            Err(StoreError::Backend(m)) if m.contains("no quorum")
        ));
        assert!(matches!(answer(b"nonsense"), Err(StoreError::Backend(_))));
    }
}
