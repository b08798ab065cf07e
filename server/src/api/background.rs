//! Work a request starts and does not await: execution sessions (their streams outlive the
//! call that opened them), sessions parked for their robot to resume, and retraining.
//!
//! Invariant: a stopping server waits for all of it ([`Background::drain`]) before `serve`
//! returns, so the rollouts those sessions store and the classifiers retraining appends land
//! in the log, and no detached thread is left holding the store when its owner drops it
//! (the last handle on a store used to be dropped by whichever retraining ended last).

use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::task::JoinSet;

/// The server's background work.
#[derive(Clone, Default)]
pub struct Background(Arc<Mutex<JoinSet<()>>>);

impl Background {
    fn lock(&self) -> MutexGuard<'_, JoinSet<()>> {
        let mut set = self.0.lock().unwrap_or_else(|p| p.into_inner());
        // Finished work is reaped here, so a long-running server does not pile it up.
        while let Some(done) = set.try_join_next() {
            report(done);
        }
        set
    }

    /// Runs `work` on the runtime.
    pub(crate) fn spawn(&self, work: impl Future<Output = ()> + Send + 'static) {
        self.lock().spawn(work);
    }

    /// Runs `work` on a blocking thread.
    pub(crate) fn spawn_blocking(&self, work: impl FnOnce() + Send + 'static) {
        self.lock().spawn_blocking(work);
    }

    /// Waits until no background work runs, including work started meanwhile (a parked
    /// session that stores its rollout at shutdown and so schedules a retraining).
    pub async fn drain(&self) {
        loop {
            let mut set = std::mem::take(&mut *self.lock());
            if set.is_empty() {
                return;
            }
            tracing::info!(
                tasks = set.len(),
                "waiting for background work (sessions, retraining) to finish"
            );
            while let Some(done) = set.join_next().await {
                report(done);
            }
        }
    }
}

fn report(done: Result<(), tokio::task::JoinError>) {
    if let Err(e) = done {
        tracing::error!(error = %e, "background work failed");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[tokio::test]
    async fn drain_waits_for_work_and_for_the_work_it_starts() {
        let background = Background::default();
        let done = Arc::new(AtomicUsize::new(0));
        let (b, d) = (background.clone(), done.clone());
        background.spawn(async move {
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            d.fetch_add(1, Ordering::SeqCst);
            let d = d.clone();
            // Started while `drain` already waits.
            b.spawn_blocking(move || {
                std::thread::sleep(std::time::Duration::from_millis(50));
                d.fetch_add(1, Ordering::SeqCst);
            });
        });
        background.drain().await;
        assert_eq!(done.load(Ordering::SeqCst), 2);
        assert!(background.lock().is_empty());
    }
}
