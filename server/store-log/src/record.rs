//! One record of the log as bytes: the frame around it and its two bodies, an event and a
//! blob. Pure: no files here.
//!
//! ```text
//! frame  = body length: u32 LE | crc32 of body: u32 LE | body
//! body   = kind: u8 | event or blob
//! event  = stream ordinal: varint | [stream name: text, when kind has NAMED]
//!          | version: varint | recorded_at_us: i64 LE | schema_version: varint
//!          | id, event_type, actor, correlation_id: text
//!          | blob refs: varint count, 32 bytes each | payload: the rest of the body
//! blob   = digest: 32 bytes | the blob's bytes: the rest of the body
//! text   = varint length | UTF-8 bytes
//! ```
//!
//! An event's global position is not stored: it is the number of events before it in the
//! log. Its stream is named once, in the stream's first event (`NAMED`), and by ordinal (the
//! order in which streams first appear) after that. The last event of an append has `END`:
//! recovery keeps an append only up to its `END`, so an append is all or nothing.

use seeswitch_digest::Digest;
use seeswitch_store::{NewEvent, StoreError};

/// Bytes before a frame's body: its length and checksum.
pub const FRAME_HEADER: usize = 8;
/// Largest body a frame may have (a length past it is damage, not a record).
pub const MAX_BODY: usize = 1 << 30;

const KIND_EVENT: u8 = 1;
const KIND_BLOB: u8 = 2;
const KIND_MASK: u8 = 0x0f;
/// The last event of its append.
const END: u8 = 0x10;
/// The first event of its stream: it carries the stream's name.
const NAMED: u8 = 0x20;

/// An event's fields as the log stores them, borrowed from a frame's body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventBody<'a> {
    /// The stream's ordinal (streams in the order they first appear in the log).
    pub stream: u32,
    /// The stream's name, in its first event only.
    pub name: Option<&'a str>,
    /// Whether this is the last event of its append.
    pub end: bool,
    /// Version within the stream.
    pub version: u64,
    /// Microseconds since the Unix epoch.
    pub recorded_at_us: i64,
    /// Schema version of the payload.
    pub schema_version: u32,
    /// Client-chosen id.
    pub id: &'a str,
    /// Event type.
    pub event_type: &'a str,
    /// Who wrote it.
    pub actor: &'a str,
    /// The command or session it belongs to.
    pub correlation_id: &'a str,
    /// The referenced blobs' digests, 32 bytes each.
    pub blob_refs: &'a [u8],
    /// The payload.
    pub payload: &'a [u8],
}

impl EventBody<'_> {
    /// The referenced blobs, in order.
    pub fn digests(&self) -> impl Iterator<Item = Digest> + '_ {
        self.blob_refs.chunks_exact(32).map(|c| {
            let mut bytes = [0u8; 32];
            bytes.copy_from_slice(c);
            Digest(bytes)
        })
    }
}

/// A record's body, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Body<'a> {
    /// An event.
    Event(EventBody<'a>),
    /// A blob and its digest (as written; the reader checks it).
    Blob(Digest, &'a [u8]),
}

/// Where an event goes in the log and what it is: the input of [`encode_event`].
pub struct EventPlace<'a> {
    /// The stream's ordinal.
    pub stream: u32,
    /// The stream's name when this is its first event.
    pub name: Option<&'a str>,
    /// Whether it is the last event of its append.
    pub end: bool,
    /// Version within the stream.
    pub version: u64,
    /// Its timestamp.
    pub recorded_at_us: i64,
}

fn put_varint(out: &mut Vec<u8>, mut n: u64) {
    while n >= 0x80 {
        out.push((n as u8) | 0x80);
        n >>= 7;
    }
    out.push(n as u8);
}

fn put_text(out: &mut Vec<u8>, text: &[u8]) {
    put_varint(out, text.len() as u64);
    out.extend_from_slice(text);
}

/// Appends the frame of one body written by `body` to `out`.
fn frame(out: &mut Vec<u8>, body: impl FnOnce(&mut Vec<u8>)) {
    let start = out.len();
    out.extend_from_slice(&[0u8; FRAME_HEADER]);
    body(out);
    let len = (out.len() - start - FRAME_HEADER) as u32;
    let crc = crc32fast::hash(&out[start + FRAME_HEADER..]);
    out[start..start + 4].copy_from_slice(&len.to_le_bytes());
    out[start + 4..start + 8].copy_from_slice(&crc.to_le_bytes());
}

/// Appends the frame of `event` at `place` to `out`.
pub fn encode_event(out: &mut Vec<u8>, place: &EventPlace<'_>, event: &NewEvent) {
    frame(out, |out| {
        let mut kind = KIND_EVENT;
        if place.end {
            kind |= END;
        }
        if place.name.is_some() {
            kind |= NAMED;
        }
        out.push(kind);
        put_varint(out, u64::from(place.stream));
        if let Some(name) = place.name {
            put_text(out, name.as_bytes());
        }
        put_varint(out, place.version);
        out.extend_from_slice(&place.recorded_at_us.to_le_bytes());
        put_varint(out, u64::from(event.schema_version));
        for text in [
            &event.id,
            &event.event_type,
            &event.actor,
            &event.correlation_id,
        ] {
            put_text(out, text.as_bytes());
        }
        put_varint(out, event.blob_refs.len() as u64);
        for d in &event.blob_refs {
            out.extend_from_slice(d.as_bytes());
        }
        out.extend_from_slice(&event.payload);
    });
}

/// Appends the frame of a blob to `out`.
pub fn encode_blob(out: &mut Vec<u8>, digest: &Digest, bytes: &[u8]) {
    frame(out, |out| {
        out.push(KIND_BLOB);
        out.extend_from_slice(digest.as_bytes());
        out.extend_from_slice(bytes);
    });
}

/// The bytes a blob's frame takes.
pub fn blob_frame_len(bytes: usize) -> usize {
    FRAME_HEADER + 1 + 32 + bytes
}

/// What is at the start of `bytes`, read as a frame.
#[derive(Debug, PartialEq, Eq)]
pub enum Frame<'a> {
    /// A whole frame whose checksum holds: its body, and the frame's length in bytes.
    Whole(&'a [u8], usize),
    /// Zeros: the pre-written space past the last record.
    Empty,
    /// Anything else: a frame cut short, or bytes that are not one.
    Damaged(String),
}

/// Reads the frame at the start of `bytes`.
pub fn read_frame(bytes: &[u8]) -> Frame<'_> {
    if bytes.len() < FRAME_HEADER {
        return if bytes.iter().all(|b| *b == 0) {
            Frame::Empty
        } else {
            Frame::Damaged(format!("{} bytes, too few for a frame", bytes.len()))
        };
    }
    let len = u32::from_le_bytes(bytes[..4].try_into().expect("4 bytes")) as usize;
    let crc = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes"));
    if len == 0 && crc == 0 {
        return Frame::Empty;
    }
    if len > MAX_BODY || len > bytes.len() - FRAME_HEADER {
        return Frame::Damaged(format!(
            "a frame of {len} bytes where {} remain",
            bytes.len() - FRAME_HEADER
        ));
    }
    let body = &bytes[FRAME_HEADER..FRAME_HEADER + len];
    if crc32fast::hash(body) != crc {
        return Frame::Damaged("the frame's checksum does not match its bytes".into());
    }
    Frame::Whole(body, FRAME_HEADER + len)
}

/// A cursor over a body.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn varint(&mut self) -> Result<u64, String> {
        let mut n = 0u64;
        for (i, b) in self.bytes.iter().enumerate().take(10) {
            n |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                self.bytes = &self.bytes[i + 1..];
                return Ok(n);
            }
        }
        Err("a number runs past its bytes".into())
    }

    fn take(&mut self, len: usize) -> Result<&'a [u8], String> {
        if len > self.bytes.len() {
            return Err(format!(
                "{len} bytes wanted where {} remain",
                self.bytes.len()
            ));
        }
        let (head, rest) = self.bytes.split_at(len);
        self.bytes = rest;
        Ok(head)
    }

    fn text(&mut self) -> Result<&'a str, String> {
        let len = usize::try_from(self.varint()?).map_err(|_| "a text too long".to_string())?;
        std::str::from_utf8(self.take(len)?).map_err(|e| format!("a text not UTF-8: {e}"))
    }

    fn u32(&mut self) -> Result<u32, String> {
        u32::try_from(self.varint()?).map_err(|_| "a number over 32 bits".to_string())
    }
}

/// Decodes a frame's body.
pub fn decode(body: &[u8]) -> Result<Body<'_>, String> {
    let (&kind, rest) = body.split_first().ok_or("an empty body")?;
    let mut r = Reader { bytes: rest };
    match kind & KIND_MASK {
        KIND_EVENT => decode_event(kind, &mut r).map(Body::Event),
        KIND_BLOB => {
            let digest = Digest::from_slice(r.take(32)?).map_err(|e| e.to_string())?;
            Ok(Body::Blob(digest, r.bytes))
        }
        other => Err(format!("unknown record kind {other}")),
    }
}

fn decode_event<'a>(kind: u8, r: &mut Reader<'a>) -> Result<EventBody<'a>, String> {
    let stream = r.u32()?;
    let name = if kind & NAMED != 0 {
        Some(r.text()?)
    } else {
        None
    };
    let version = r.varint()?;
    let recorded_at_us = i64::from_le_bytes(r.take(8)?.try_into().expect("8 bytes"));
    let schema_version = r.u32()?;
    let id = r.text()?;
    let event_type = r.text()?;
    let actor = r.text()?;
    let correlation_id = r.text()?;
    let refs = usize::try_from(r.varint()?).map_err(|_| "too many blob references")?;
    let blob_refs = r.take(refs.checked_mul(32).ok_or("too many blob references")?)?;
    Ok(EventBody {
        stream,
        name,
        end: kind & END != 0,
        version,
        recorded_at_us,
        schema_version,
        id,
        event_type,
        actor,
        correlation_id,
        blob_refs,
        payload: r.bytes,
    })
}

/// The id of the event whose frame is at `offset` of `segment`, if one whole is there.
pub fn id_in(segment: &[u8], offset: usize) -> Option<String> {
    let Frame::Whole(body, _) = read_frame(segment.get(offset..)?) else {
        return None;
    };
    match decode(body) {
        Ok(Body::Event(e)) => Some(e.id.to_string()),
        _ => None,
    }
}

/// A decoding failure at `location` as the store reports it.
pub fn corrupt(location: String, reason: impl Into<String>) -> StoreError {
    StoreError::Corrupt {
        location,
        reason: reason.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn event(payload: Vec<u8>, refs: usize) -> NewEvent {
        NewEvent {
            id: "id-1".into(),
            event_type: "DemonstrationRecorded".into(),
            schema_version: 3,
            actor: "teacher:ana".into(),
            correlation_id: "c-9".into(),
            payload,
            blob_refs: (0..refs).map(|i| Digest::of(&[i as u8])).collect(),
        }
    }

    proptest! {
        #[test]
        fn an_event_decodes_to_what_was_encoded(
            payload in proptest::collection::vec(any::<u8>(), 0..300),
            refs in 0usize..4,
            stream in any::<u32>(),
            version in any::<u64>(),
            at in any::<i64>(),
            end in any::<bool>(),
            named in any::<bool>(),
        ) {
            let e = event(payload, refs);
            let place = EventPlace { stream, name: named.then_some("task-7"), end, version, recorded_at_us: at };
            let mut out = Vec::new();
            encode_event(&mut out, &place, &e);
            let Frame::Whole(body, len) = read_frame(&out) else { panic!("not whole") };
            prop_assert_eq!(len, out.len());
            let Body::Event(got) = decode(body).unwrap() else { panic!("not an event") };
            prop_assert_eq!(got.stream, stream);
            prop_assert_eq!(got.name, place.name);
            prop_assert_eq!((got.end, got.version, got.recorded_at_us), (end, version, at));
            prop_assert_eq!(got.schema_version, 3);
            prop_assert_eq!((got.id, got.event_type, got.actor, got.correlation_id),
                ("id-1", "DemonstrationRecorded", "teacher:ana", "c-9"));
            prop_assert_eq!(got.digests().collect::<Vec<_>>(), e.blob_refs);
            prop_assert_eq!(got.payload, &e.payload[..]);
        }

        #[test]
        fn any_bytes_read_as_a_frame_or_damage_and_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            if let Frame::Whole(body, _) = read_frame(&bytes) {
                let _ = decode(body);
            }
            let _ = decode(&bytes);
        }

        #[test]
        fn a_flipped_bit_is_damage(flip in 0usize..(8 * 60)) {
            let mut out = Vec::new();
            encode_event(&mut out, &EventPlace { stream: 1, name: None, end: true, version: 2, recorded_at_us: 5 }, &event(vec![1; 10], 1));
            let i = flip / 8 % out.len();
            out[i] ^= 1 << (flip % 8);
            prop_assert!(!matches!(read_frame(&out), Frame::Whole(..)));
        }
    }

    #[test]
    fn a_blob_round_trips_and_zeros_are_empty() {
        let mut out = Vec::new();
        let d = Digest::of(b"frame");
        encode_blob(&mut out, &d, b"frame");
        assert_eq!(out.len(), blob_frame_len(5));
        let Frame::Whole(body, _) = read_frame(&out) else {
            panic!()
        };
        assert_eq!(decode(body).unwrap(), Body::Blob(d, b"frame"));
        assert_eq!(read_frame(&[0u8; 20]), Frame::Empty);
        assert_eq!(read_frame(&[0u8; 3]), Frame::Empty);
        assert!(matches!(read_frame(&out[..10]), Frame::Damaged(_)));
    }
}
