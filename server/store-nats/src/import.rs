//! Copying a log recorded elsewhere (a sled store, a backup) into an empty JetStream log,
//! exactly: every position, version, id and time, and every blob.

use std::collections::HashSet;

use async_nats::header::{HeaderMap, NATS_EXPECTED_LAST_SEQUENCE, NATS_MESSAGE_ID};
use seeswitch_store::{wire, BlobStore, CopyOrder, EventStore, RecordedEvent, StoreError};

use crate::publish::{self, Published};
use crate::NatsStore;

impl NatsStore {
    /// Fills this log, which must hold no events, with `blobs` and then `events` exactly as
    /// they were recorded, checked by [`CopyOrder`] as the sled store's `restore_log` is. Each event is published at its position (`Nats-Expected-Last-Sequence`), so a
    /// writer appending meanwhile stops the copy instead of shifting it. `progress(events)`
    /// is called every 1 000 events. Returns the number of events.
    pub fn import_log(
        &self,
        blobs: impl IntoIterator<Item = Result<Vec<u8>, StoreError>>,
        events: impl IntoIterator<Item = Result<RecordedEvent, StoreError>>,
        progress: &mut dyn FnMut(u64),
    ) -> Result<u64, StoreError> {
        let shared = self.shared.clone();
        self.call(async move { shared.catch_up().await })?;
        if self.head() != 0 {
            return Err(StoreError::Invalid(format!(
                "the JetStream log already holds {} events: copy into a new stream (--nats-stream)",
                self.head()
            )));
        }
        let mut stored = HashSet::new();
        for bytes in blobs {
            stored.insert(self.put_blob(&bytes?)?);
        }
        let mut order = CopyOrder::default();
        for event in events {
            let event = event?;
            order.accept(&event, |d| Ok(stored.contains(d) || self.has_blob(d)?))?;
            let shared = self.shared.clone();
            self.call(async move { shared.copy(event).await })?;
            if order.next() % 1000 == 0 {
                progress(order.next());
            }
        }
        let shared = self.shared.clone();
        let count = order.next();
        self.call(async move { shared.replica.wait_applied(count).await })?;
        progress(count);
        Ok(count)
    }
}

impl crate::store::Shared {
    /// Publishes `event` at its position until it is there: a publish left unanswered (a
    /// leader lost) may have stored it, which the caught-up replica then shows.
    async fn copy(&self, event: RecordedEvent) -> Result<(), StoreError> {
        for _ in 0..30 {
            match self.publish_at(&event).await? {
                Published::Unanswered => {
                    self.catch_up().await?;
                    let replica = self.replica.lock();
                    if let Some(stored) = replica.event(event.position) {
                        if stored.event.id == event.event.id {
                            return Ok(());
                        }
                    }
                }
                _ => return Ok(()),
            }
        }
        Err(StoreError::Backend(format!(
            "JetStream did not answer the copy of the event at position {} 30 times",
            event.position
        )))
    }

    /// Publishes `event` as JetStream sequence `position + 1`, with its time.
    async fn publish_at(&self, event: &RecordedEvent) -> Result<Published, StoreError> {
        let mut headers = HeaderMap::new();
        headers.insert(NATS_MESSAGE_ID, publish::message_id(&event.event.id));
        headers.insert(NATS_EXPECTED_LAST_SEQUENCE, event.position.to_string());
        let body = wire::encode_event(&event.stream, &event.event, event.recorded_at_us);
        let subject = publish::subject(&self.prefix, &event.stream);
        let within = publish::ANSWER_WITHIN;
        match publish::request(&self.client, subject, headers, body.into(), within).await? {
            Published::Unanswered => Ok(Published::Unanswered),
            stored @ Published::Stored { last_sequence } if last_sequence == event.position + 1 => {
                Ok(stored)
            }
            other => Err(StoreError::Invalid(format!(
                "event at position {} could not be copied to its place ({other:?}): another \
                 writer is appending to this JetStream log; stop it and copy into a new stream",
                event.position
            ))),
        }
    }
}
