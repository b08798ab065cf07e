//! Where a store is — `sled:DIR` (or a bare directory) or `nats://HOST:PORT[,nats://…][#STREAM]`
//! — and opening it as either backend.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use seeswitch_store::{BlobStore, EventStore, SledStore, StoreOptions};
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// The JetStream stream a `nats://` store is kept in unless told otherwise.
pub const DEFAULT_NATS_STREAM: &str = "SEESWITCH";

/// A store's address, as `--store` and `store = …` give it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreLocation {
    /// An embedded sled store in this directory.
    Sled(PathBuf),
    /// A JetStream log on these servers (comma-separated URLs), in this stream.
    Nats { url: String, stream: String },
}

impl StoreLocation {
    /// `nats://…` (or `tls://…`) is a JetStream cluster; `sled:DIR` or any other text a
    /// directory. The JetStream stream is the URL's `#STREAM`, else `stream`, else
    /// `SEESWITCH`.
    pub fn parse(text: &str, stream: Option<String>) -> Self {
        if text.starts_with("nats://") || text.starts_with("tls://") {
            let (url, named) = match text.split_once('#') {
                Some((url, name)) => (url, Some(name.to_string())),
                None => (text, None),
            };
            StoreLocation::Nats {
                url: url.to_string(),
                stream: named
                    .or(stream)
                    .unwrap_or_else(|| DEFAULT_NATS_STREAM.to_string()),
            }
        } else {
            StoreLocation::Sled(PathBuf::from(text.strip_prefix("sled:").unwrap_or(text)))
        }
    }

    /// Where derived data (the embedding cache) goes by default: beside a sled store, in the
    /// working directory for a JetStream one.
    pub fn local_name(&self, extension: &str) -> PathBuf {
        match self {
            StoreLocation::Sled(dir) => dir.with_extension(extension),
            StoreLocation::Nats { stream, .. } => {
                PathBuf::from(format!("{}.{extension}", stream.to_lowercase()))
            }
        }
    }
}

impl std::fmt::Display for StoreLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StoreLocation::Sled(dir) => write!(f, "sled:{}", dir.display()),
            StoreLocation::Nats { url, stream } => write!(f, "{url}#{stream}"),
        }
    }
}

/// An open store of either backend.
pub enum OpenStore {
    Sled(Arc<SledStore>),
    Nats(Arc<NatsStore>),
}

impl OpenStore {
    /// Opens (creating if missing) the store at `location`.
    pub fn open(location: &StoreLocation) -> anyhow::Result<Self> {
        Ok(match location {
            StoreLocation::Sled(dir) => OpenStore::Sled(Arc::new(
                SledStore::open(dir, StoreOptions::default())
                    .with_context(|| format!("opening the store in {}", dir.display()))?,
            )),
            StoreLocation::Nats { url, stream } => {
                let options = NatsOptions {
                    stream: stream.clone(),
                    ..NatsOptions::new(url)
                };
                OpenStore::Nats(Arc::new(
                    NatsStore::open(options)
                        .with_context(|| format!("opening the JetStream log at {location}"))?,
                ))
            }
        })
    }

    /// Opens the store at `location`, which must exist: a sled directory that is there (its
    /// server stopped), or a JetStream log.
    pub fn open_existing(location: &StoreLocation) -> anyhow::Result<Self> {
        match location {
            StoreLocation::Sled(dir) => Ok(OpenStore::Sled(Arc::new(
                crate::store_cmd::open_existing(dir)?,
            ))),
            StoreLocation::Nats { .. } => Self::open(location),
        }
    }

    /// Its events.
    pub fn events(&self) -> Arc<dyn EventStore> {
        match self {
            OpenStore::Sled(s) => s.clone(),
            OpenStore::Nats(s) => s.clone(),
        }
    }

    /// Its blobs.
    pub fn blobs(&self) -> Arc<dyn BlobStore> {
        match self {
            OpenStore::Sled(s) => s.clone(),
            OpenStore::Nats(s) => s.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_jetstream_and_everything_else_a_directory() {
        assert_eq!(
            StoreLocation::parse("nats://a:4222,nats://b:4222", None),
            StoreLocation::Nats {
                url: "nats://a:4222,nats://b:4222".into(),
                stream: "SEESWITCH".into()
            }
        );
        assert_eq!(
            StoreLocation::parse("nats://a:4222#LAB2", Some("X".into())),
            StoreLocation::Nats {
                url: "nats://a:4222".into(),
                stream: "LAB2".into()
            }
        );
        assert_eq!(
            StoreLocation::parse("sled:/var/lib/s", None),
            StoreLocation::Sled("/var/lib/s".into())
        );
        assert_eq!(
            StoreLocation::parse("lab.store", Some("X".into())),
            StoreLocation::Sled("lab.store".into())
        );
        assert_eq!(
            StoreLocation::parse("nats://a", Some("LAB".into())).local_name("embeddings"),
            PathBuf::from("lab.embeddings")
        );
    }
}
