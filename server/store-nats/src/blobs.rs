//! Blobs in a JetStream stream of their own (`<STREAM>_BLOBS`), named by digest: a blob that
//! fits one message is the message `<prefix>.blob.<hex>`; a larger one is chunks
//! `<prefix>.blob.<hex>.<i>` followed by that head message, empty, whose header says how many
//! chunks there are. The head is published only after every chunk is acknowledged, so a head
//! that is there means the whole blob is. Every read goes to the stream's leader (not a
//! direct get from a replica that may lag), so a blob acknowledged anywhere is found.
//!
//! Chosen over the JetStream object store, which creates a consumer for every get: 12 MiB/s
//! of 64 KiB blobs here, where one request per chunk gives what `bench store` shows.

use async_nats::header::HeaderMap;
use async_nats::jetstream::stream::{LastRawMessageErrorKind, Stream};
use async_nats::jetstream::{self, stream};
use seeswitch_digest::Digest;
use seeswitch_store::StoreError;

use crate::publish::{backend, Published};

/// How long a blob message (up to 4 MiB, synced on every replica) may take to be answered.
const BLOB_ANSWER_WITHIN: std::time::Duration = std::time::Duration::from_secs(10);

/// The header of a head message: the number of chunks (absent: the head is the blob).
const CHUNKS: &str = "Ssw-Chunks";

/// Where the blobs are and how big a message may be.
pub(crate) struct Blobs {
    stream: Stream,
    client: async_nats::Client,
    prefix: String,
    chunk_bytes: usize,
    /// The largest blob a put takes: what a get may hold at most, whatever a head says.
    max_blob_bytes: usize,
}

impl Blobs {
    /// The blob stream of log `name` (created if missing), in messages of at most
    /// `chunk_bytes`, blobs of at most `max_blob_bytes`.
    pub(crate) async fn open(
        js: &jetstream::Context,
        client: async_nats::Client,
        name: &str,
        replicas: usize,
        (chunk_bytes, max_blob_bytes): (usize, usize),
    ) -> Result<Self, async_nats::Error> {
        let prefix = format!("ssw.{name}.blob");
        let stream = js
            .get_or_create_stream(stream::Config {
                name: format!("{name}_BLOBS"),
                subjects: vec![format!("{prefix}.>")],
                storage: stream::StorageType::File,
                num_replicas: replicas,
                // A second put of a digest (two servers racing) replaces the first, not adds.
                max_messages_per_subject: 1,
                deny_delete: true,
                deny_purge: true,
                ..stream::Config::default()
            })
            .await?;
        Ok(Blobs {
            stream,
            client,
            prefix,
            chunk_bytes,
            max_blob_bytes,
        })
    }

    fn head(&self, digest: &Digest) -> String {
        format!("{}.{}", self.prefix, digest.to_hex())
    }

    /// The head message of `digest`, if stored.
    async fn head_message(
        &self,
        digest: &Digest,
    ) -> Result<Option<jetstream::message::StreamMessage>, StoreError> {
        self.last(&self.head(digest)).await
    }

    async fn last(
        &self,
        subject: &str,
    ) -> Result<Option<jetstream::message::StreamMessage>, StoreError> {
        // Asked again every 2 s while the stream elects a leader: a question sent to one that
        // just died is never answered.
        let started = tokio::time::Instant::now();
        loop {
            let asked = self.stream.get_last_raw_message_by_subject(subject);
            let why = match tokio::time::timeout(crate::publish::ANSWER_WITHIN, asked).await {
                Ok(Ok(message)) => return Ok(Some(message)),
                Ok(Err(e)) if e.kind() == LastRawMessageErrorKind::NoMessageFound => {
                    return Ok(None)
                }
                Ok(Err(e)) => e.to_string(),
                Err(_) => "no answer".to_string(),
            };
            if started.elapsed() >= crate::store::APPEND_LIMIT {
                return Err(backend("blob read", why));
            }
            tracing::warn!(subject, why, "JetStream did not give a blob; asking again");
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
    }

    /// Whether `digest` is stored.
    pub(crate) async fn has(&self, digest: &Digest) -> Result<bool, StoreError> {
        Ok(self.head_message(digest).await?.is_some())
    }

    /// Stores `bytes` under `digest` unless they are there already.
    pub(crate) async fn put(&self, digest: &Digest, bytes: &[u8]) -> Result<(), StoreError> {
        if self.has(digest).await? {
            return Ok(());
        }
        let head = self.head(digest);
        if bytes.len() <= self.chunk_bytes {
            return self.publish(head, HeaderMap::new(), bytes).await;
        }
        let chunks = bytes.chunks(self.chunk_bytes);
        let count = chunks.len();
        for (i, chunk) in chunks.enumerate() {
            self.publish(format!("{head}.{i}"), HeaderMap::new(), chunk)
                .await?;
        }
        let mut headers = HeaderMap::new();
        headers.insert(CHUNKS, count.to_string());
        self.publish(head, headers, &[]).await
    }

    async fn publish(
        &self,
        subject: String,
        headers: HeaderMap,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        let body: bytes::Bytes = bytes.to_vec().into();
        let started = tokio::time::Instant::now();
        loop {
            let (s, h, b) = (subject.clone(), headers.clone(), body.clone());
            match crate::publish::request(&self.client, s, h, b, BLOB_ANSWER_WITHIN).await? {
                Published::Stored { .. } | Published::Duplicate => return Ok(()),
                // A leader lost or an election under way: a blob's message may be stored
                // twice (reads take the last), never half.
                Published::Unanswered if started.elapsed() < crate::store::APPEND_LIMIT => {
                    tracing::warn!(
                        subject,
                        "JetStream did not answer a blob's message; sending it again"
                    );
                }
                Published::Stale | Published::Unanswered => {
                    return Err(StoreError::Backend(
                        "JetStream did not take a blob: retry".into(),
                    ))
                }
            }
        }
    }

    /// The bytes stored under `digest`, unchecked (the caller checks them against it).
    pub(crate) async fn get(&self, digest: &Digest) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(head) = self.head_message(digest).await? else {
            return Ok(None);
        };
        let Some(count) = head.headers.get(CHUNKS) else {
            return Ok(Some(head.payload.to_vec()));
        };
        let corrupt = |reason: String| StoreError::Corrupt {
            location: format!("blob {digest}"),
            reason,
        };
        let count: usize = count
            .as_str()
            .parse()
            .map_err(|_| corrupt(format!("chunk count {:?} is not a number", count.as_str())))?;
        // A head (written by any client of the stream) cannot make a get hold more than
        // the largest blob a put takes.
        let most = count.saturating_mul(self.chunk_bytes);
        if most > self.max_blob_bytes.saturating_add(self.chunk_bytes) {
            return Err(corrupt(format!(
                "its head names {count} chunks, more than a blob of at most {} bytes has",
                self.max_blob_bytes
            )));
        }
        let mut bytes = Vec::with_capacity(most.min(self.max_blob_bytes));
        for i in 0..count {
            let chunk = self
                .last(&format!("{}.{i}", self.head(digest)))
                .await?
                .ok_or_else(|| corrupt(format!("chunk {i} of {count} is missing")))?;
            if bytes.len() + chunk.payload.len() > self.max_blob_bytes {
                return Err(corrupt(format!(
                    "its chunks hold more than a blob of at most {} bytes",
                    self.max_blob_bytes
                )));
            }
            bytes.extend_from_slice(&chunk.payload);
        }
        Ok(Some(bytes))
    }
}
