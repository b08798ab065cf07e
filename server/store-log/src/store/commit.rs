//! The group commit ([`seeswitch_store::group_commit`]): a leader plans and places each
//! waiting append against the index with the ones before it, writes them to the last
//! segment and makes them all durable with one `fdatasync`; then it answers them and hands
//! the lead on.
//!
//! Why not hand the lead on before the `fdatasync` (as the sled store does, so that the next
//! group is written while this one syncs): measured (`bench store`, two binaries alternating,
//! two runs each), it made sixteen writers' groups smaller and slower: 29.8 k and 22.3 k
//! appends/s against 40.6 k and 33.7 k. On two cores the next leader only takes the CPU the
//! syncing one waits with.
//!
//! Invariant: an append is answered only after the `fdatasync` that made it durable, and
//! `durable` (what readers see) moves only then.

use super::*;
use seeswitch_store::group_commit::Request;

/// A group written to the last segment, not yet durable.
struct Written {
    results: Vec<Result<AppendResult, StoreError>>,
    /// The index's length after it: the durable head once it is synced.
    end: u64,
    file: Arc<std::fs::File>,
    /// Why it cannot be made durable, if it cannot.
    failure: Option<String>,
}

impl LogStore {
    /// Appends through the group commit; returns once durable.
    pub(super) fn append_durably(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        self.check_writable()?;
        append::check_append(&self.limits, stream, &events)?;
        self.commit.append(stream, expected, events, |group, _| {
            let written = self.write_group(group);
            self.sync_group(written)
        })
    }

    /// Plans, places and writes every append of `group` (not yet durable).
    fn write_group(&self, group: &mut [Request]) -> Written {
        let mut results = Vec::with_capacity(group.len());
        let mut tail = lock(&self.tail);
        let mut index = write(&self.index);
        let mut failure = None;
        for request in group.iter_mut() {
            if let Err(e) = self.check_writable() {
                results.push(Err(e));
                continue;
            }
            let events = std::mem::take(&mut request.events);
            let planned = self.plan(&tail, &index, request, events);
            results.push(match planned {
                Ok(Plan::Write(records, result)) => {
                    match self.place(&mut tail, &mut index, &request.stream, &records) {
                        Ok(()) => Ok(result),
                        Err(e) => {
                            failure = Some(e.to_string());
                            self.fail(&e.to_string());
                            Err(e)
                        }
                    }
                }
                Ok(Plan::AlreadyAppended(result)) => Ok(result),
                Err(e) => Err(e),
            });
        }
        let end = index.len();
        drop(index);
        if let Err(e) = tail.write() {
            self.fail(&e.to_string());
            failure = Some(e.to_string());
        }
        Written {
            results,
            end,
            file: tail.file(),
            failure,
        }
    }

    /// Makes a written group durable, publishes it, and gives the answers to send.
    fn sync_group(&self, written: Written) -> Vec<Result<AppendResult, StoreError>> {
        let Written {
            mut results,
            end,
            file,
            mut failure,
        } = written;
        if failure.is_none() {
            if let Err(e) = file.sync_data() {
                let why = format!("fdatasync of the log: {e}");
                self.fail(&why);
                failure = Some(why);
            }
        }
        let failure = failure.or_else(|| self.check_writable().err().map(|e| e.to_string()));
        match failure {
            None => self.publish(end),
            Some(why) => {
                for r in results.iter_mut().filter(|r| r.is_ok()) {
                    *r = Err(StoreError::Backend(format!(
                        "the append was not made durable: {why}"
                    )));
                }
            }
        }
        results
    }

    /// What `request` means for the log as placed so far.
    fn plan(
        &self,
        tail: &Tail,
        index: &Index,
        request: &Request,
        events: Vec<NewEvent>,
    ) -> Result<Plan, StoreError> {
        let maps = self.maps();
        let view = WriterView {
            index,
            maps: &maps,
            tail,
            files: &self.files,
        };
        let now = append::stamp(index.last_recorded_at_us());
        append::plan(
            &view,
            &self.limits,
            &request.stream,
            request.expected,
            events,
            index.len(),
            now,
        )
    }

    /// Encodes `records` (one append to `stream`), places their frames and indexes them.
    /// The frames of one append are placed together, in one segment (a new one as large as
    /// they need when they do not fit), so recovery finds every append within one segment.
    pub(super) fn place(
        &self,
        tail: &mut Tail,
        index: &mut Index,
        stream: &str,
        records: &[RecordedEvent],
    ) -> Result<(), StoreError> {
        let (ordinal, mut name) = match index.ordinal(stream) {
            Some(o) => (o, None),
            None => (index.next_ordinal(), Some(stream)),
        };
        let named = name.is_some();
        let mut frames = Vec::new();
        let mut starts = Vec::with_capacity(records.len());
        for (i, r) in records.iter().enumerate() {
            starts.push(frames.len() as u64);
            let place = EventPlace {
                stream: ordinal,
                name: name.take(),
                end: i + 1 == records.len(),
                version: r.version,
                recorded_at_us: r.recorded_at_us,
            };
            record::encode_event(&mut frames, &place, &r.event);
        }
        let (segment, offset) = split(tail.place(&frames, index.len(), &self.maps)?);
        if named {
            index.add_stream(stream);
        }
        let tail: &Tail = tail;
        // Read only when another id has the same hash (rare), so the maps only then.
        let id_at = |at: Loc| {
            event_at(&self.maps(), Some(tail), at)
                .ok()
                .map(|e| e.id.to_string())
        };
        for (r, start) in records.iter().zip(starts) {
            let at = loc(segment as u32, offset as u64 + start);
            index.push_event(ordinal, &r.event.id, at, r.recorded_at_us, &id_at);
        }
        Ok(())
    }

    fn publish(&self, end: u64) {
        if end > self.durable.load(Ordering::Acquire) {
            self.durable.store(end, Ordering::Release);
            self.head.send_replace(end);
        }
    }
}
