//! `bench store --backend nats`: the JetStream store beside the sled store, the same
//! workload in the same run, on a cluster of `--nats URL` or on one the bench starts (3
//! nodes on loopback, R3, `sync_interval: always`), and the lag of a subscription on a
//! second server's replica.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use seeswitch_store::{EventStore, ExpectedVersion, Subscription, SubscriptionFilter};
use seeswitch_store_nats::cluster::LocalCluster;
use seeswitch_store_nats::{NatsOptions, NatsStore};

use super::{event, Backend, Conn};

/// Events whose lag the subscription figure measures.
const LAG_EVENTS: usize = 400;

/// Where the JetStream log under test runs.
pub(super) struct Nats {
    /// The cluster the bench started (stopped when this is dropped), if it started one.
    _cluster: Option<LocalCluster>,
    url: String,
    stream: String,
    /// Whether the bench's own cluster syncs every write (`sync_interval: always`); unknown
    /// for `--nats`.
    pub sync: &'static str,
    pub replicas: usize,
}

impl Nats {
    /// The cluster at `url`, or a new 3-node one under `dir`.
    pub fn start(url: Option<String>, dir: &std::path::Path) -> anyhow::Result<Self> {
        let stream = format!("BENCH{:08x}", rand::random::<u32>());
        match url {
            Some(url) => Ok(Nats {
                _cluster: None,
                url,
                stream,
                sync: "as the cluster is configured",
                replicas: 3,
            }),
            None => {
                let cluster = LocalCluster::start(dir, 3)
                    .context("starting a 3-node nats-server cluster on loopback")?;
                Ok(Nats {
                    url: cluster.url(),
                    _cluster: Some(cluster),
                    stream,
                    sync: "always",
                    replicas: 3,
                })
            }
        }
    }

    /// A server's store on the bench's log (each call: another server's replica).
    pub fn open(&self) -> anyhow::Result<NatsStore> {
        NatsStore::open(NatsOptions {
            stream: self.stream.clone(),
            replicas: self.replicas,
            ..NatsOptions::new(&self.url)
        })
        .with_context(|| format!("opening the JetStream log at {}", self.url))
    }
}

impl Nats {
    /// The anchor: sequential publishes of `PAYLOAD`-byte messages, each waiting for its
    /// JetStream ack, to a stream of the same replicas on the same cluster — what one
    /// writer's durable append costs at least. Per second.
    pub fn publish_ack_rate(&self, count: usize) -> anyhow::Result<f64> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        runtime.block_on(async {
            let servers: Vec<async_nats::ServerAddr> = self
                .url
                .split(',')
                .map(|u| u.trim().parse())
                .collect::<Result<_, _>>()?;
            let client = async_nats::connect(servers).await?;
            let js = async_nats::jetstream::new(client.clone());
            let name = format!("{}_ANCHOR", self.stream);
            let subject = format!("ssw.{name}.x");
            js.create_stream(async_nats::jetstream::stream::Config {
                name: name.clone(),
                subjects: vec![subject.clone()],
                num_replicas: self.replicas,
                storage: async_nats::jetstream::stream::StorageType::File,
                ..Default::default()
            })
            .await?;
            let start = Instant::now();
            for _ in 0..count {
                let payload = vec![7u8; super::PAYLOAD_BYTES];
                js.publish(subject.clone(), payload.into()).await?.await?;
            }
            let rate = count as f64 / start.elapsed().as_secs_f64();
            let _ = js.delete_stream(&name).await;
            anyhow::Ok(rate)
        })
    }
}

impl Backend for NatsStore {
    fn connect(&self) -> anyhow::Result<Box<dyn Conn + '_>> {
        Ok(Box::new(super::StoreConn(self)))
    }
}

/// Milliseconds from a writer's append call on one server to the event reaching a
/// subscription on another server's replica: (p50, p99).
pub(super) fn subscription_lag(
    writer: &NatsStore,
    reader: Arc<NatsStore>,
) -> anyhow::Result<(f64, f64)> {
    let sent: Arc<Mutex<HashMap<String, Instant>>> = Arc::default();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let from = reader.head();
    let mut lags = Vec::with_capacity(LAG_EVENTS);
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let sent_w = sent.clone();
        let writing = scope.spawn(move || -> anyhow::Result<()> {
            for i in 0..LAG_EVENTS {
                let id = format!("lag-{i}");
                sent_w.lock().unwrap().insert(id.clone(), Instant::now());
                writer.append(
                    "lag",
                    ExpectedVersion::Any,
                    vec![event(id, b"", Vec::new())],
                )?;
                // A robot's pace, not a flood: the lag of one event, not of a queue.
                std::thread::sleep(Duration::from_millis(2));
            }
            Ok(())
        });
        runtime.block_on(async {
            let events: Arc<dyn EventStore> = reader.clone();
            let mut subscription = Subscription::new(events, SubscriptionFilter::All, from);
            while lags.len() < LAG_EVENTS {
                let e = tokio::time::timeout(Duration::from_secs(30), subscription.next())
                    .await
                    .context("no event reached the subscription in 30 s")??;
                let at = Instant::now();
                if let Some(t) = sent.lock().unwrap().get(&e.event.id) {
                    lags.push(at.duration_since(*t).as_secs_f64() * 1e3);
                }
            }
            anyhow::Ok(())
        })?;
        writing
            .join()
            .map_err(|_| anyhow::anyhow!("the lag writer panicked"))?
    })?;
    lags.sort_by(f64::total_cmp);
    let at = |q: f64| lags[((lags.len() - 1) as f64 * q).round() as usize];
    Ok((at(0.5), at(0.99)))
}
