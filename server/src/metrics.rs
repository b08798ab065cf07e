//! Operational figures in the Prometheus text exposition format (version 0.0.4), written by
//! hand: a few counters, gauges and histograms need no metrics framework.
//!
//! Appends are counted by [`MeteredStore`], a decorator every writer of the server goes
//! through; decision latency, retraining durations and sessions are recorded where they happen.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, OnceLock};

use seeswitch_store::{
    AppendResult, Direction, EventStore, ExpectedVersion, NewEvent, RecordedEvent, StoreError,
};

/// A cumulative histogram over fixed bucket bounds, in seconds.
pub struct Histogram {
    bounds: &'static [f64],
    counts: Vec<AtomicU64>,
    sum_us: AtomicU64,
    count: AtomicU64,
}

/// Bounds for decision latency: from a cached classifier (sub-ms) to a CPU DINOv2 forward.
const LATENCY_BOUNDS: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
];
/// Bounds for retraining: a head on cached embeddings to MIL's minutes.
const RETRAIN_BOUNDS: &[f64] = &[0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0];

impl Histogram {
    fn new(bounds: &'static [f64]) -> Self {
        Histogram {
            bounds,
            counts: bounds.iter().map(|_| AtomicU64::new(0)).collect(),
            sum_us: AtomicU64::new(0),
            count: AtomicU64::new(0),
        }
    }

    /// Records one observation of `us` microseconds.
    pub fn observe_us(&self, us: u64) {
        let s = us as f64 / 1e6;
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            if s <= *b {
                c.fetch_add(1, Relaxed);
            }
        }
        self.sum_us.fetch_add(us, Relaxed);
        self.count.fetch_add(1, Relaxed);
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {}", c.load(Relaxed));
        }
        let n = self.count.load(Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {n}");
        let _ = writeln!(
            out,
            "{name}_sum {}\n{name}_count {n}",
            self.sum_us.load(Relaxed) as f64 / 1e6
        );
    }
}

/// Probe of the store's size on disk, in bytes.
pub type SizeProbe = Box<dyn Fn() -> Option<u64> + Send + Sync>;

/// Every figure the server exports.
pub struct Metrics {
    appends: AtomicU64,
    appended_events: AtomicU64,
    append_errors: AtomicU64,
    /// Per-observation decision latency of execution sessions.
    pub decision_latency: Histogram,
    /// Wall time of each background retraining.
    pub retraining: Histogram,
    active_sessions: AtomicI64,
    refused_calls: AtomicU64,
    store_size: OnceLock<SizeProbe>,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            appends: AtomicU64::new(0),
            appended_events: AtomicU64::new(0),
            append_errors: AtomicU64::new(0),
            decision_latency: Histogram::new(LATENCY_BOUNDS),
            retraining: Histogram::new(RETRAIN_BOUNDS),
            active_sessions: AtomicI64::new(0),
            refused_calls: AtomicU64::new(0),
            store_size: OnceLock::new(),
        }
    }
}

/// Counts one execution session as active while it lives.
pub struct SessionGuard(Arc<Metrics>);

impl Drop for SessionGuard {
    fn drop(&mut self) {
        self.0.active_sessions.fetch_sub(1, Relaxed);
    }
}

impl Metrics {
    /// Sets how the store's size is measured (once; later calls are ignored).
    pub fn set_store_size(&self, probe: SizeProbe) {
        let _ = self.store_size.set(probe);
    }

    /// Marks a session active until the guard drops.
    pub fn session(self: &Arc<Self>) -> SessionGuard {
        self.active_sessions.fetch_add(1, Relaxed);
        SessionGuard(self.clone())
    }

    /// Counts a call refused by authentication, authorisation or a limit.
    pub fn refused(&self) {
        self.refused_calls.fetch_add(1, Relaxed);
    }

    /// The exposition: every figure, with `head` events in the log.
    pub fn render(&self, head: u64) -> String {
        let mut out = String::new();
        let mut counter = |name: &str, help: &str, kind: &str, v: String| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}"
            );
        };
        counter(
            "seeswitch_appends_total",
            "Durable appends acknowledged (rate() gives appends/s).",
            "counter",
            self.appends.load(Relaxed).to_string(),
        );
        counter(
            "seeswitch_appended_events_total",
            "Events in acknowledged appends.",
            "counter",
            self.appended_events.load(Relaxed).to_string(),
        );
        counter(
            "seeswitch_append_errors_total",
            "Appends refused or failed.",
            "counter",
            self.append_errors.load(Relaxed).to_string(),
        );
        counter(
            "seeswitch_active_sessions",
            "Execution sessions open now.",
            "gauge",
            self.active_sessions.load(Relaxed).to_string(),
        );
        counter(
            "seeswitch_refused_calls_total",
            "Calls refused: unauthenticated, unauthorised or over a limit.",
            "counter",
            self.refused_calls.load(Relaxed).to_string(),
        );
        counter(
            "seeswitch_store_events",
            "Events in the log.",
            "gauge",
            head.to_string(),
        );
        if let Some(size) = self.store_size.get().and_then(|p| p()) {
            counter(
                "seeswitch_store_size_bytes",
                "Size of the store on disk.",
                "gauge",
                size.to_string(),
            );
        }
        self.decision_latency.render(
            &mut out,
            "seeswitch_decision_latency_seconds",
            "Time from an observation to its directive, per observation.",
        );
        self.retraining.render(
            &mut out,
            "seeswitch_retraining_seconds",
            "Wall time of each background Switcher retraining.",
        );
        out
    }
}

/// Answers `GET /metrics` on `listener` with the exposition of `metrics` (head of `store`)
/// until `shutdown` resolves. HTTP/1.1, one request per connection: all a scraper needs.
pub async fn serve_metrics(
    listener: tokio::net::TcpListener,
    metrics: Arc<Metrics>,
    store: Arc<dyn EventStore>,
    shutdown: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(shutdown);
    loop {
        let (mut conn, peer) = tokio::select! {
            _ = &mut shutdown => return,
            accepted = listener.accept() => match accepted {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!(error = %e, "metrics: accept failed");
                    continue;
                }
            },
        };
        let (metrics, store) = (metrics.clone(), store.clone());
        tokio::spawn(async move {
            if let Err(e) = answer(&mut conn, &metrics, &*store).await {
                tracing::debug!(%peer, error = %e, "metrics: request failed");
            }
        });
    }
}

/// Reads one request head and writes the response.
async fn answer(
    conn: &mut tokio::net::TcpStream,
    metrics: &Metrics,
    store: &dyn EventStore,
) -> std::io::Result<()> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    // A request head is small; a client that sends more, or stalls, is cut off.
    while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 8192 {
        let n = tokio::time::timeout(std::time::Duration::from_secs(5), conn.read(&mut buf))
            .await
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "slow client"))??;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let line = head.split(|b| *b == b'\r').next().unwrap_or_default();
    let (status, kind, body) = if line.starts_with(b"GET /metrics ") {
        (
            "200 OK",
            "text/plain; version=0.0.4; charset=utf-8",
            metrics.render(store.head()),
        )
    } else {
        (
            "404 Not Found",
            "text/plain; charset=utf-8",
            "only GET /metrics is served here\n".to_string(),
        )
    };
    let response = format!(
        "HTTP/1.1 {status}\r\ncontent-type: {kind}\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    conn.write_all(response.as_bytes()).await?;
    conn.shutdown().await
}

/// An event store that counts appends into [`Metrics`] and otherwise passes through.
pub struct MeteredStore {
    inner: Arc<dyn EventStore>,
    metrics: Arc<Metrics>,
}

impl MeteredStore {
    /// `inner`, counted into `metrics`.
    pub fn new(inner: Arc<dyn EventStore>, metrics: Arc<Metrics>) -> Self {
        MeteredStore { inner, metrics }
    }
}

impl EventStore for MeteredStore {
    fn append(
        &self,
        stream: &str,
        expected: ExpectedVersion,
        events: Vec<NewEvent>,
    ) -> Result<AppendResult, StoreError> {
        let r = self.inner.append(stream, expected, events);
        match &r {
            Ok(a) => {
                self.metrics.appends.fetch_add(1, Relaxed);
                self.metrics.appended_events.fetch_add(a.count, Relaxed);
            }
            Err(_) => {
                self.metrics.append_errors.fetch_add(1, Relaxed);
            }
        }
        r
    }

    fn read_stream(
        &self,
        stream: &str,
        from: u64,
        direction: Direction,
        max: usize,
    ) -> Result<Vec<RecordedEvent>, StoreError> {
        self.inner.read_stream(stream, from, direction, max)
    }

    fn read_all(&self, from: u64, max: usize) -> Result<Vec<RecordedEvent>, StoreError> {
        self.inner.read_all(from, max)
    }

    fn stream_version(&self, stream: &str) -> Result<Option<u64>, StoreError> {
        self.inner.stream_version(stream)
    }

    fn streams(&self) -> Result<Vec<(String, u64)>, StoreError> {
        self.inner.streams()
    }

    fn head(&self) -> u64 {
        self.inner.head()
    }

    fn watch_head(&self) -> tokio::sync::watch::Receiver<u64> {
        self.inner.watch_head()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative_and_sum_in_seconds() {
        let m = Metrics::default();
        m.decision_latency.observe_us(3_000); // 3 ms
        m.decision_latency.observe_us(200_000); // 200 ms
        let text = m.render(7);
        assert!(text.contains("seeswitch_decision_latency_seconds_bucket{le=\"0.0025\"} 0\n"));
        assert!(text.contains("seeswitch_decision_latency_seconds_bucket{le=\"0.005\"} 1\n"));
        assert!(text.contains("seeswitch_decision_latency_seconds_bucket{le=\"0.25\"} 2\n"));
        assert!(text.contains("seeswitch_decision_latency_seconds_bucket{le=\"+Inf\"} 2\n"));
        assert!(text.contains("seeswitch_decision_latency_seconds_sum 0.203\n"));
        assert!(text.contains("seeswitch_store_events 7\n"));
    }

    #[test]
    fn sessions_count_while_their_guard_lives() {
        let m = Arc::new(Metrics::default());
        let g = m.session();
        assert!(m.render(0).contains("seeswitch_active_sessions 1\n"));
        drop(g);
        assert!(m.render(0).contains("seeswitch_active_sessions 0\n"));
    }
}
