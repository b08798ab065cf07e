//! Embeddings keyed by (embedding space, frame digest): files in a directory beside the store,
//! behind an in-memory front. It is derived data — any file can be deleted and is rebuilt
//! by running the backbone again — so it is plain files, written to a temporary name and
//! renamed (never a half-written file under a real name), with a checksum that turns a torn
//! or corrupt file into a cache miss.
//!
//! An embedding space is the model fed one [`Input`] ([`space`]): the colour input's is the
//! model digest itself, as it was before there was another input, so a cache written then
//! still answers; the gray input's is a digest of the model's and the input's name.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use super::augment::View;
use super::config::Input;
use super::embed::{Embedder, Embedding};
use super::error::{Result, SwitcherError};
use super::{DIM, HEADS, PATCHES};
use seeswitch_digest::Digest;

/// Version 2 adds the `local` tokens; a version-1 file (no `local`) is a miss and is
/// rewritten, like any file this cannot read.
const MAGIC: &[u8; 8] = b"SSWEMB02";
const FLOATS: usize = DIM + 2 * PATCHES * DIM + HEADS * PATCHES;
const FILE_LEN: usize = MAGIC.len() + 4 * FLOATS + 32;
/// Frames embedded per backbone call on a miss: one batch amortises the session call
/// without holding many decoded frames at once.
const BATCH: usize = 8;

/// The embedding space of `model` fed `input`: the first half of a cache key.
pub fn space(model: Digest, input: Input) -> Digest {
    match input {
        Input::Colour => model,
        Input::Gray => {
            let mut named = model.as_bytes().to_vec();
            named.extend_from_slice(b"/input=gray-bt709-f32-truncated");
            Digest::of(&named)
        }
    }
}

/// How the cache answered so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Answered from memory.
    pub memory_hits: u64,
    /// Answered from a file.
    pub disk_hits: u64,
    /// Frames the backbone had to embed.
    pub computed: u64,
}

type Key = (Digest, Digest);

struct Front {
    map: HashMap<Key, (Arc<Embedding>, u64)>,
    tick: u64,
    stats: CacheStats,
}

/// The embedding cache.
pub struct EmbeddingCache {
    dir: PathBuf,
    capacity: usize,
    front: Mutex<Front>,
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl EmbeddingCache {
    /// The cache directory that belongs beside the store at `store_dir`
    /// (`<store>.embeddings`).
    pub fn dir_beside(store_dir: &Path) -> PathBuf {
        let mut name = store_dir
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_else(|| "store".into());
        name.push(".embeddings");
        store_dir.with_file_name(name)
    }

    /// Opens (creating) a cache in `dir` that keeps up to `capacity` embeddings in memory
    /// (each about 790 KiB: two sets of patch tokens).
    pub fn open(dir: impl Into<PathBuf>, capacity: usize) -> Result<Self> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|source| SwitcherError::Cache {
            path: dir.clone(),
            source,
        })?;
        Ok(EmbeddingCache {
            dir,
            capacity: capacity.max(1),
            front: Mutex::new(Front {
                map: HashMap::new(),
                tick: 0,
                stats: CacheStats::default(),
            }),
        })
    }

    /// Counts of memory hits, file hits and backbone runs.
    pub fn stats(&self) -> CacheStats {
        self.lock().stats
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Front> {
        // Poisoning only means a panic elsewhere; the map is still consistent.
        self.front.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn path(&self, (model, frame): &Key) -> PathBuf {
        let f = frame.to_hex();
        self.dir
            .join(model.to_hex())
            .join(&f[..2])
            .join(format!("{f}.emb"))
    }

    /// The cached embedding of `frame` under `model`, if any.
    pub fn get(&self, model: Digest, frame: Digest) -> Result<Option<Arc<Embedding>>> {
        let key = (model, frame);
        {
            let mut front = self.lock();
            front.tick += 1;
            let tick = front.tick;
            if let Some((e, t)) = front.map.get_mut(&key) {
                *t = tick;
                let e = e.clone();
                front.stats.memory_hits += 1;
                return Ok(Some(e));
            }
        }
        let path = self.path(&key);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(SwitcherError::Cache { path, source }),
        };
        let Some(e) = decode(&bytes) else {
            // Torn or corrupt: a miss; the next insert overwrites it.
            tracing::warn!(path = %path.display(), "embedding cache file is corrupt; it will be rebuilt");
            return Ok(None);
        };
        let e = Arc::new(e);
        let mut front = self.lock();
        front.stats.disk_hits += 1;
        self.remember(&mut front, key, e.clone());
        Ok(Some(e))
    }

    /// Stores an embedding (file first, then memory).
    pub fn insert(&self, model: Digest, frame: Digest, e: Embedding) -> Result<Arc<Embedding>> {
        e.check()?;
        let key = (model, frame);
        let path = self.path(&key);
        let dir = path.parent().unwrap_or(&self.dir).to_path_buf();
        let io = |source| SwitcherError::Cache {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(&dir).map_err(io)?;
        let tmp = dir.join(format!(
            ".{}.{}.{}.tmp",
            frame.to_hex(),
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&encode(&e))?;
            std::fs::rename(&tmp, &path)
        };
        if let Err(err) = write() {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(err));
        }
        let e = Arc::new(e);
        let mut front = self.lock();
        self.remember(&mut front, key, e.clone());
        Ok(e)
    }

    fn remember(&self, front: &mut Front, key: Key, e: Arc<Embedding>) {
        front.tick += 1;
        let tick = front.tick;
        front.map.insert(key, (e, tick));
        if front.map.len() > self.capacity {
            // Evict the least recently used: a linear scan, fine at the few thousand
            // entries a DS-sized working set needs.
            if let Some(oldest) = front
                .map
                .iter()
                .min_by_key(|(_, (_, t))| *t)
                .map(|(k, _)| *k)
            {
                front.map.remove(&oldest);
            }
        }
    }

    /// Embeddings of encoded frames, from the cache where present; the misses go through
    /// the backbone in batches and are stored. Frames are named by the BLAKE3 of their bytes
    /// (the blob store's digest); `input` is what the backbone is fed.
    pub fn embed_frames(
        &self,
        embedder: &Embedder,
        frames: &[&[u8]],
        input: Input,
    ) -> Result<Vec<Arc<Embedding>>> {
        let digests: Vec<Digest> = frames.iter().map(|f| Digest::of(f)).collect();
        self.embed_named(embedder, input, &digests, |batch| {
            let frames: Vec<&[u8]> = batch.iter().map(|&i| frames[i]).collect();
            embedder.embed(&frames, input)
        })
    }

    /// Embeddings of `view` of each encoded frame ([`View::apply`] to its network input),
    /// from the cache where present (keyed by [`View::digest_of`] the frame's digest).
    pub fn embed_views(
        &self,
        embedder: &Embedder,
        frames: &[&[u8]],
        input: Input,
        view: &View,
    ) -> Result<Vec<Arc<Embedding>>> {
        let digests: Vec<Digest> = frames
            .iter()
            .map(|f| view.digest_of(&Digest::of(f)))
            .collect();
        self.embed_named(embedder, input, &digests, |batch| {
            let mut tensor = Vec::with_capacity(batch.len() * crate::embed::INPUT_LEN);
            for &i in batch {
                tensor.extend(view.apply(&crate::embed::preprocess(frames[i], input)?));
            }
            embedder.embed_preprocessed(&tensor, batch.len())
        })
    }

    /// The embedding named by each of `digests` in `input`'s space: hits from the cache, the
    /// misses made by `embed` (given their indices) in batches, and stored.
    fn embed_named(
        &self,
        embedder: &Embedder,
        input: Input,
        digests: &[Digest],
        embed: impl Fn(&[usize]) -> Result<Vec<Embedding>>,
    ) -> Result<Vec<Arc<Embedding>>> {
        let model = space(embedder.model_digest(), input);
        let mut out: Vec<Option<Arc<Embedding>>> = Vec::with_capacity(digests.len());
        let mut missing = Vec::new();
        for (i, d) in digests.iter().enumerate() {
            let e = self.get(model, *d)?;
            if e.is_none() {
                missing.push(i);
            }
            out.push(e);
        }
        for chunk in missing.chunks(BATCH) {
            let embedded = embed(chunk)?;
            self.lock().stats.computed += chunk.len() as u64;
            for (&i, e) in chunk.iter().zip(embedded) {
                out[i] = Some(self.insert(model, digests[i], e)?);
            }
        }
        // Every slot was filled by a hit or by the loop above.
        Ok(out.into_iter().flatten().collect())
    }
}

fn encode(e: &Embedding) -> Vec<u8> {
    let mut b = Vec::with_capacity(FILE_LEN);
    b.extend_from_slice(MAGIC);
    for x in e
        .cls
        .iter()
        .chain(&e.patches)
        .chain(&e.attn)
        .chain(&e.local)
    {
        b.extend_from_slice(&x.to_le_bytes());
    }
    let sum = *blake3::hash(&b).as_bytes();
    b.extend_from_slice(&sum);
    b
}

fn decode(b: &[u8]) -> Option<Embedding> {
    if b.len() != FILE_LEN || &b[..MAGIC.len()] != MAGIC {
        return None;
    }
    let (body, sum) = b.split_at(FILE_LEN - 32);
    if blake3::hash(body).as_bytes() != sum {
        return None;
    }
    let mut floats = body[MAGIC.len()..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
    let mut take = |n: usize| floats.by_ref().take(n).collect::<Vec<f32>>();
    Some(Embedding {
        cls: take(DIM),
        patches: take(PATCHES * DIM),
        attn: take(HEADS * PATCHES),
        local: take(PATCHES * DIM),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake(v: f32) -> Embedding {
        Embedding {
            cls: vec![v; DIM],
            patches: vec![v; PATCHES * DIM],
            attn: vec![v; HEADS * PATCHES],
            local: vec![-v; PATCHES * DIM],
        }
    }

    #[test]
    fn switcher_cache_round_trips_and_survives_reopen_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let (m, f) = (Digest::of(b"model"), Digest::of(b"frame"));
        let c = EmbeddingCache::open(dir.path(), 1).unwrap();
        assert!(c.get(m, f).unwrap().is_none());
        c.insert(m, f, fake(0.5)).unwrap();
        assert_eq!(*c.get(m, f).unwrap().unwrap(), fake(0.5));
        c.insert(m, Digest::of(b"other"), fake(0.25)).unwrap(); // evicts the first from memory
        assert_eq!(*c.get(m, f).unwrap().unwrap(), fake(0.5));
        assert_eq!(c.stats().disk_hits, 1);
        // Another model digest is another key.
        assert!(c.get(Digest::of(b"model2"), f).unwrap().is_none());
        let reopened = EmbeddingCache::open(dir.path(), 8).unwrap();
        assert_eq!(*reopened.get(m, f).unwrap().unwrap(), fake(0.5));
        // A flipped byte is a miss, not a wrong embedding.
        let path = reopened.path(&(m, f));
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[100] ^= 1;
        std::fs::write(&path, bytes).unwrap();
        assert!(EmbeddingCache::open(dir.path(), 8)
            .unwrap()
            .get(m, f)
            .unwrap()
            .is_none());
        assert!(c
            .insert(
                m,
                f,
                Embedding {
                    cls: vec![],
                    patches: vec![],
                    attn: vec![],
                    local: vec![]
                }
            )
            .is_err());
        assert_eq!(
            EmbeddingCache::dir_beside(Path::new("/data/store")),
            PathBuf::from("/data/store.embeddings")
        );
    }
}
