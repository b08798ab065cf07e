//! Subscriptions: catch up from a position, then follow the log live.
//!
//! A subscription is a cursor into the log plus a wake-up on each durable commit; it never
//! holds more than one page of events. Because it always reads the log itself (never a copy
//! pushed to it), the hand-over from catch-up to live can have no gap and no duplicate, and a
//! slow subscriber costs memory for one page, not for everything it has not read yet.

use std::collections::VecDeque;
use std::sync::Arc;

use tokio::sync::watch;

use super::{Direction, EventStore, RecordedEvent, StoreError};

/// Which events a subscription follows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SubscriptionFilter {
    /// Every stream, in global order; the cursor is a global position.
    All,
    /// One stream, in version order; the cursor is a stream version.
    Stream(String),
}

/// Events read per page.
const PAGE: usize = 256;
/// Bytes of events read per page (at least one event): a subscriber's memory does not grow
/// with the size of events.
const PAGE_BYTES: usize = 256 << 10;

/// A live cursor over the log.
pub struct Subscription {
    store: Arc<dyn EventStore>,
    filter: SubscriptionFilter,
    next: u64,
    head: watch::Receiver<u64>,
    page: VecDeque<RecordedEvent>,
}

impl Subscription {
    /// Follows `filter` from `from` (a global position for `All`, a version for `Stream`).
    pub fn new(store: Arc<dyn EventStore>, filter: SubscriptionFilter, from: u64) -> Self {
        let head = store.watch_head();
        Subscription {
            store,
            filter,
            next: from,
            head,
            page: VecDeque::new(),
        }
    }

    /// The next event, without waiting: `None` when the subscriber has caught up.
    pub fn try_next(&mut self) -> Result<Option<RecordedEvent>, StoreError> {
        if self.page.is_empty() {
            self.fill()?;
        }
        Ok(self.page.pop_front())
    }

    /// The next event, waiting for it to be appended if need be.
    pub async fn next(&mut self) -> Result<RecordedEvent, StoreError> {
        loop {
            // Mark the current head seen *before* reading, so a commit that lands between the
            // read and the wait still wakes us.
            self.head.borrow_and_update();
            if let Some(e) = self.try_next()? {
                return Ok(e);
            }
            self.head
                .changed()
                .await
                .map_err(|_| StoreError::Backend("the store was closed".into()))?;
        }
    }

    fn fill(&mut self) -> Result<(), StoreError> {
        let events = match &self.filter {
            SubscriptionFilter::All => {
                super::read_all_within(&*self.store, self.next, PAGE, PAGE_BYTES)?
            }
            SubscriptionFilter::Stream(s) => {
                let store = &*self.store;
                match super::read_stream_within(
                    store,
                    s,
                    self.next,
                    Direction::Forward,
                    PAGE,
                    PAGE_BYTES,
                ) {
                    Err(StoreError::StreamNotFound(_)) => Vec::new(),
                    other => other?,
                }
            }
        };
        if let Some(last) = events.last() {
            self.next = match self.filter {
                SubscriptionFilter::All => last.position + 1,
                SubscriptionFilter::Stream(_) => last.version + 1,
            };
        }
        self.page.extend(events);
        Ok(())
    }
}
