//! Pages of the log bounded in **bytes** as well as in events: what a reader that serves
//! other people (History's reads, subscriptions) takes from the store at once, so memory
//! does not grow with the size of events. A page always holds at least one event (a single
//! event larger than the budget is still readable), and reads past its budget by at most one
//! small chunk, sized from the events already read (two at first, so a log of large events
//! costs a reader two of them, not sixteen).

use super::{Direction, EventStore, RecordedEvent, StoreError};

/// Most events read from the store per chunk while a page fills.
const CHUNK: usize = 16;
/// Events in the first chunk, before their size is known.
const FIRST_CHUNK: usize = 2;

/// Bytes an event holds in memory, roughly: its payload and its strings.
pub fn event_bytes(e: &RecordedEvent) -> usize {
    let n = &e.event;
    64 + e.stream.len()
        + n.id.len()
        + n.event_type.len()
        + n.actor.len()
        + n.correlation_id.len()
        + n.payload.len()
        + n.blob_refs.len() * 32
}

/// Up to `max` events of all streams from `from`, stopping once they hold `max_bytes`.
pub fn read_all_within(
    store: &dyn EventStore,
    from: u64,
    max: usize,
    max_bytes: usize,
) -> Result<Vec<RecordedEvent>, StoreError> {
    fill(max, max_bytes, |done, n| {
        store.read_all(from + done as u64, n)
    })
}

/// Up to `max` events of `stream` from version `from` in `direction`, stopping once they
/// hold `max_bytes`.
pub fn read_stream_within(
    store: &dyn EventStore,
    stream: &str,
    from: u64,
    direction: Direction,
    max: usize,
    max_bytes: usize,
) -> Result<Vec<RecordedEvent>, StoreError> {
    fill(max, max_bytes, |done, n| {
        let at = match direction {
            Direction::Forward => from + done as u64,
            // Backward from `from`: past the first version there is nothing more to read.
            Direction::Backward => match from.checked_sub(done as u64) {
                Some(at) => at,
                None => return Ok(Vec::new()),
            },
        };
        store.read_stream(stream, at, direction, n)
    })
}

/// Takes chunks from `read` (given how many events the page has, and how many to read)
/// until the page is full.
fn fill(
    max: usize,
    max_bytes: usize,
    mut read: impl FnMut(usize, usize) -> Result<Vec<RecordedEvent>, StoreError>,
) -> Result<Vec<RecordedEvent>, StoreError> {
    let mut page = Vec::new();
    let mut bytes = 0usize;
    while page.len() < max {
        let n = next_chunk(page.len(), bytes, max_bytes).min(max - page.len());
        let chunk = read(page.len(), n)?;
        let short = chunk.len() < n;
        for e in chunk {
            let size = event_bytes(&e);
            if page.len() == max || (!page.is_empty() && bytes + size > max_bytes) {
                return Ok(page);
            }
            bytes += size;
            page.push(e);
        }
        if short {
            break;
        }
    }
    Ok(page)
}

/// How many events to read next: as many as the budget left holds at the mean size so far.
fn next_chunk(events: usize, bytes: usize, max_bytes: usize) -> usize {
    if events == 0 {
        return FIRST_CHUNK;
    }
    let mean = (bytes / events).max(1);
    (max_bytes.saturating_sub(bytes) / mean).clamp(1, CHUNK)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ExpectedVersion, MemoryStore, NewEvent};

    fn store_of(sizes: &[usize]) -> MemoryStore {
        let store = MemoryStore::default();
        for (i, size) in sizes.iter().enumerate() {
            let e = NewEvent {
                id: format!("e{i}"),
                event_type: "T".into(),
                schema_version: 1,
                actor: "a".into(),
                correlation_id: String::new(),
                payload: vec![7; *size],
                blob_refs: Vec::new(),
            };
            store.append("s", ExpectedVersion::Any, vec![e]).unwrap();
        }
        store
    }

    #[test]
    fn a_page_stops_at_its_byte_budget_but_always_holds_one_event() {
        let store = store_of(&[1000; 40]);
        let page = read_all_within(&store, 0, 100, 5_000).unwrap();
        assert_eq!(page.len(), 4, "four 1 kB events fit 5 kB");
        assert_eq!(page[0].position, 0);
        let page = read_all_within(&store, 10, 100, 10).unwrap();
        assert_eq!(page.len(), 1, "one event over the budget is still read");
        assert_eq!(page[0].position, 10);
        let page = read_all_within(&store, 0, 25, usize::MAX).unwrap();
        assert_eq!(page.len(), 25, "the count bounds it too, across chunks");
        assert_eq!(
            read_all_within(&store, 38, 100, usize::MAX).unwrap().len(),
            2
        );
    }

    #[test]
    fn stream_pages_read_either_way() {
        let store = store_of(&[10; 40]);
        let fwd = read_stream_within(&store, "s", 5, Direction::Forward, 30, usize::MAX).unwrap();
        assert_eq!(
            fwd.iter().map(|e| e.version).collect::<Vec<_>>(),
            (5..35).collect::<Vec<_>>()
        );
        let back =
            read_stream_within(&store, "s", 20, Direction::Backward, 30, usize::MAX).unwrap();
        assert_eq!(
            back.iter().map(|e| e.version).collect::<Vec<_>>(),
            (0..=20).rev().collect::<Vec<_>>()
        );
    }
}
