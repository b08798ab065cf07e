//! Where a store is — `log:DIR`, `sled:DIR`, a bare directory (whichever of the two it
//! holds; a new one is a log store) or `nats://HOST:PORT[,nats://…][#STREAM]` — and opening
//! it as that backend.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use seeswitch_store::{BlobStore, EventStore, SledStore, Store, StoreOptions};
use seeswitch_store_log::{LogOptions, LogStore};
use seeswitch_store_nats::{NatsOptions, NatsStore};

/// The JetStream stream a `nats://` store is kept in unless told otherwise.
pub const DEFAULT_NATS_STREAM: &str = "SEESWITCH";

/// A store's address, as `--store` and `store = …` give it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreLocation {
    /// The embedded log store in this directory (the default for a new one).
    Log(PathBuf),
    /// An embedded sled store in this directory (stores made before the log store).
    Sled(PathBuf),
    /// A JetStream log on these servers (comma-separated URLs), in this stream.
    Nats { url: String, stream: String },
}

impl StoreLocation {
    /// `nats://…` (or `tls://…`) is a JetStream cluster; `log:DIR`, `sled:DIR` or any other
    /// text a directory, whose backend is the one it holds ([`StoreLocation::directory`]).
    /// The JetStream stream is the URL's `#STREAM`, else `stream`, else `SEESWITCH`.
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
        } else if let Some(dir) = text.strip_prefix("log:") {
            StoreLocation::Log(dir.into())
        } else if let Some(dir) = text.strip_prefix("sled:") {
            StoreLocation::Sled(dir.into())
        } else {
            Self::directory(Path::new(text))
        }
    }

    /// The store in `dir`: a sled store where sled's files are, else a log store (new
    /// directories included).
    pub fn directory(dir: &Path) -> Self {
        if dir.join("conf").is_file() || dir.join("db").is_file() {
            StoreLocation::Sled(dir.into())
        } else {
            StoreLocation::Log(dir.into())
        }
    }

    /// The directory of an embedded store (`None` for a JetStream log).
    pub fn dir(&self) -> Option<&Path> {
        match self {
            StoreLocation::Log(dir) | StoreLocation::Sled(dir) => Some(dir),
            StoreLocation::Nats { .. } => None,
        }
    }

    /// Where derived data (the embedding cache) goes by default: beside an embedded store,
    /// in the working directory for a JetStream one.
    pub fn local_name(&self, extension: &str) -> PathBuf {
        match self {
            StoreLocation::Log(dir) | StoreLocation::Sled(dir) => dir.with_extension(extension),
            StoreLocation::Nats { stream, .. } => {
                PathBuf::from(format!("{}.{extension}", stream.to_lowercase()))
            }
        }
    }
}

impl std::fmt::Display for StoreLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StoreLocation::Log(dir) => write!(f, "log:{}", dir.display()),
            StoreLocation::Sled(dir) => write!(f, "sled:{}", dir.display()),
            StoreLocation::Nats { url, stream } => write!(f, "{url}#{stream}"),
        }
    }
}

/// An open store of any backend.
pub enum OpenStore {
    Log(Arc<LogStore>),
    Sled(Arc<SledStore>),
    Nats(Arc<NatsStore>),
}

impl OpenStore {
    /// Opens (creating if missing) the store at `location`.
    pub fn open(location: &StoreLocation) -> anyhow::Result<Self> {
        Ok(match location {
            StoreLocation::Log(dir) => OpenStore::Log(Arc::new(
                LogStore::open(dir, LogOptions::default())
                    .with_context(|| format!("opening the store in {}", dir.display()))?,
            )),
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

    /// Opens the store at `location`, which must exist: a directory that is there (its
    /// server stopped), or a JetStream log.
    pub fn open_existing(location: &StoreLocation) -> anyhow::Result<Self> {
        if let Some(dir) = location.dir() {
            anyhow::ensure!(
                dir.is_dir(),
                "no store at {}: pass the directory given to `seeswitch serve --store`",
                dir.display()
            );
        }
        Self::open(location).context("if a server is running on it, stop it first")
    }

    /// Opens the store in `dir` (creating a log store if there is none) for a command that
    /// writes or reads it while no server runs on it.
    pub fn open_dir(dir: &Path) -> anyhow::Result<Arc<dyn Store>> {
        Ok(Self::open(&StoreLocation::directory(dir))
            .context("if a server is running on it, stop it first")?
            .into_store())
    }

    /// Events and blobs as one handle.
    pub fn into_store(self) -> Arc<dyn Store> {
        match self {
            OpenStore::Log(s) => s,
            OpenStore::Sled(s) => s,
            OpenStore::Nats(s) => s,
        }
    }

    /// Its events.
    pub fn events(&self) -> Arc<dyn EventStore> {
        match self {
            OpenStore::Log(s) => s.clone(),
            OpenStore::Sled(s) => s.clone(),
            OpenStore::Nats(s) => s.clone(),
        }
    }

    /// Its blobs.
    pub fn blobs(&self) -> Arc<dyn BlobStore> {
        match self {
            OpenStore::Log(s) => s.clone(),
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
            StoreLocation::parse("log:/var/lib/s", None),
            StoreLocation::Log("/var/lib/s".into())
        );
        // A directory is what it holds; a new one a log store.
        assert_eq!(
            StoreLocation::parse("lab.store", Some("X".into())),
            StoreLocation::Log("lab.store".into())
        );
        let dir = tempfile::tempdir().unwrap();
        drop(SledStore::open(dir.path(), StoreOptions::default()).unwrap());
        assert_eq!(
            StoreLocation::parse(dir.path().to_str().unwrap(), None),
            StoreLocation::Sled(dir.path().into())
        );
        assert_eq!(
            StoreLocation::parse("nats://a", Some("LAB".into())).local_name("embeddings"),
            PathBuf::from("lab.embeddings")
        );
    }
}
