//! Group commit without a writer thread, for a backend that makes appends durable itself
//! (the sled store, the log store): an appender that finds no one writing becomes the
//! **leader**, takes the appends waiting (its own first) and writes them as one group, while
//! those that queued meanwhile wait; the leader then answers each and hands the lead to the
//! first of them. A lone appender pays no hand-off between threads; N concurrent ones share
//! one sync. What a group's write and sync are is the backend's ([`GroupCommit::append`]'s
//! `lead`); when the lead passes on (before the sync or after) is too ([`Leading::hand_on`]).
//!
//! Invariant: each queued append is answered exactly once — by its group's leader, or, when a
//! leader panics, refused — and a panicked leader leaves no one waiting for a lead.

use std::collections::VecDeque;
use std::sync::{mpsc, Mutex};

use super::{AppendResult, ExpectedVersion, NewEvent, StoreError};

/// An append waiting in the queue, or in the group its leader writes.
pub struct Request {
    /// The stream appended to.
    pub stream: String,
    /// What the appender expects of it.
    pub expected: ExpectedVersion,
    /// The events (taken by the leader as it plans them).
    pub events: Vec<NewEvent>,
    reply: mpsc::SyncSender<Reply>,
}

/// What a queued appender is told, once.
enum Reply {
    /// Its append's outcome.
    Done(Result<AppendResult, StoreError>),
    /// It leads now: its request is first in the queue.
    Lead,
}

#[derive(Default)]
struct Queue {
    waiting: VecDeque<Request>,
    leading: bool,
    /// Set when a leader panicked: the writer's state is unknown, so nothing more is taken.
    poisoned: bool,
}

/// The queue of one store's appends.
pub struct GroupCommit {
    queue: Mutex<Queue>,
    max_group: usize,
}

/// The lead, held while a group is written: handed on to the next appender once
/// ([`hand_on`](Self::hand_on), or when dropped).
pub struct Leading<'a> {
    commit: &'a GroupCommit,
    handed: bool,
}

fn lost() -> StoreError {
    StoreError::Backend("the writer stopped before this append was durable: retry it".into())
}

impl GroupCommit {
    /// A queue whose groups hold at most `max_group` appends.
    pub fn new(max_group: usize) -> Self {
        GroupCommit {
            queue: Mutex::default(),
            max_group: max_group.max(1),
        }
    }

    fn queue(&self) -> std::sync::MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Appends as one of a group: queued, then either answered by another leader or made the
    /// leader, which runs `lead` on its group (its own request first) and answers every one
    /// with the results `lead` returns, in order.
    pub fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
        lead: impl FnOnce(&mut [Request], &mut Leading<'_>) -> Vec<Result<AppendResult, StoreError>>,
    ) -> Result<AppendResult, StoreError> {
        let (reply, answer) = mpsc::sync_channel(1);
        let leads = {
            let mut queue = self.queue();
            if queue.poisoned {
                return Err(StoreError::Backend(
                    "a writer panicked while writing: reopen the store".into(),
                ));
            }
            queue.waiting.push_back(Request {
                stream: stream.to_string(),
                expected,
                events,
                reply,
            });
            !std::mem::replace(&mut queue.leading, true)
        };
        if !leads {
            match answer.recv() {
                Ok(Reply::Done(result)) => return result,
                Ok(Reply::Lead) => {}
                Err(_) => return Err(lost()),
            }
        }
        let mut group: Vec<Request> = {
            let mut queue = self.queue();
            let n = queue.waiting.len().min(self.max_group);
            queue.waiting.drain(..n).collect()
        };
        let mut leading = Leading {
            commit: self,
            handed: false,
        };
        let results = lead(&mut group, &mut leading);
        drop(leading);
        for (request, result) in group.into_iter().zip(results) {
            // An appender that gave up waiting is not told; its events are durable regardless.
            let _ = request.reply.send(Reply::Done(result));
        }
        match answer.recv() {
            Ok(Reply::Done(result)) => result,
            _ => Err(lost()),
        }
    }
}

impl Leading<'_> {
    /// Hands the lead to the first appender that queued meanwhile (or leaves the queue
    /// without a leader); the group being written is still this leader's to finish.
    pub fn hand_on(&mut self) {
        if std::mem::replace(&mut self.handed, true) {
            return;
        }
        let mut queue = self.commit.queue();
        match queue.waiting.front() {
            Some(next) => {
                let _ = next.reply.send(Reply::Lead);
            }
            None => queue.leading = false,
        }
    }
}

impl Drop for Leading<'_> {
    /// A leader that panicked refuses every appender waiting and every later one (the
    /// writer's state is unknown), rather than leave them waiting for a lead.
    fn drop(&mut self) {
        if !std::thread::panicking() {
            self.hand_on();
            return;
        }
        let mut queue = self.commit.queue();
        queue.poisoned = true;
        queue.leading = false;
        for request in queue.waiting.drain(..) {
            let failed = StoreError::Backend("an appender panicked while writing".into());
            let _ = request.reply.send(Reply::Done(Err(failed)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Arc, Barrier};

    fn result(count: u64) -> AppendResult {
        AppendResult {
            first_position: 0,
            last_version: 0,
            count,
        }
    }

    #[test]
    fn concurrent_appenders_share_groups_and_each_is_answered_once() {
        let commit = Arc::new(GroupCommit::new(64));
        let groups = Arc::new(AtomicUsize::new(0));
        let start = Arc::new(Barrier::new(8));
        let handles: Vec<_> = (0..8u64)
            .map(|i| {
                let (commit, groups, start) = (commit.clone(), groups.clone(), start.clone());
                std::thread::spawn(move || {
                    start.wait();
                    (0..50)
                        .map(|_| {
                            let r = commit.append("s", ExpectedVersion::Any, vec![], |group, _| {
                                groups.fetch_add(1, Ordering::Relaxed);
                                std::thread::sleep(std::time::Duration::from_micros(200));
                                group.iter().map(|_| Ok(result(i))).collect()
                            });
                            r.unwrap();
                        })
                        .count()
                })
            })
            .collect();
        let answered: usize = handles.into_iter().map(|h| h.join().unwrap()).sum();
        assert_eq!(answered, 400);
        assert!(
            groups.load(Ordering::Relaxed) < 400,
            "some appends shared a group"
        );
    }

    #[test]
    fn a_panicking_leader_refuses_the_rest_instead_of_leaving_them_waiting() {
        let commit = GroupCommit::new(8);
        let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            commit.append("s", ExpectedVersion::Any, vec![], |_, _| panic!("boom"))
        }));
        assert!(panicked.is_err());
        let after = commit.append("s", ExpectedVersion::Any, vec![], |g, _| {
            g.iter().map(|_| Ok(result(1))).collect()
        });
        assert!(after.unwrap_err().to_string().contains("panicked"));
    }
}
