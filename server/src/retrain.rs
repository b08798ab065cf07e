//! Retraining the Switcher from the task graph (paper Sec. III-D), as events.
//!
//! The training set of a DS's classifier is the frames of its permitted successors inside its
//! context window `W_d = {t_d..t_d+e}`: each successor's demonstration, and each rollout
//! aggregated into it (Refine). A rollout is a whole execution on the task timeline, so its
//! sample `i` is at task time `i`.
//!
//! Invariant: training is deterministic given (config, examples), so the `SwitcherRetrained`
//! record is enough to rebuild a bit-identical classifier by replay; [`Trainer::rebuild`]
//! checks the digest, and the trained parameters are kept as a blob named by it.

use std::sync::Arc;

use crate::codec::{self, CodecError};
use seeswitch_digest::Digest;
use seeswitch_domain::graph::{DsId, PartId, Retraining, Sample, TaskGraph};
use seeswitch_store::{BlobStore, StoreError};
use seeswitch_switcher::{
    Embedder, EmbeddingCache, SwitcherConfig, SwitcherError, TrainedClassifier,
};

/// Why a classifier could not be (re)built.
#[derive(Debug, thiserror::Error)]
pub enum RetrainError {
    /// The DS is not in the graph.
    #[error("decision state '{0}' is not in the graph")]
    UnknownDs(String),
    /// A blob the training set needs is missing.
    #[error("blob {0} is missing from the store: the log references data the store lost")]
    MissingBlob(Digest),
    /// A trajectory blob that does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The Switcher refused (too few examples, bad frames, model problems).
    #[error(transparent)]
    Switcher(#[from] SwitcherError),
    /// A rebuilt classifier that differs from the one recorded: training is not reproducible.
    #[error("rebuilding the classifier of '{ds}' gave {got}, the log recorded {recorded}")]
    NotReproducible {
        /// The DS.
        ds: String,
        /// Digest recorded in the log.
        recorded: Digest,
        /// Digest of the rebuilt classifier.
        got: Digest,
    },
    /// The record's frames were embedded by another backbone than this server's, so training
    /// again cannot give the recorded classifier (which still loads and decides as recorded).
    #[error("the classifier of '{ds}' was trained on backbone {recorded}, this server runs {current}: it cannot be rebuilt here, only loaded")]
    OtherBackbone {
        /// The DS.
        ds: String,
        /// Backbone digest recorded in the log.
        recorded: Digest,
        /// This server's backbone digest.
        current: Digest,
    },
}

/// A classifier [`Trainer::retrain`] trained and stored, with the record that names it.
pub struct Retrained {
    /// The classifier.
    pub classifier: TrainedClassifier,
    /// What to append as `SwitcherRetrained`.
    pub record: Retraining,
    /// Every blob the record's event must reference (so backups copy them and verify
    /// checks them): the classifier's bytes, then its token blobs.
    pub blobs: Vec<Digest>,
}

/// Trains DS classifiers over one store's frames with one embedder.
pub struct Trainer {
    embedder: Arc<Embedder>,
    cache: Arc<EmbeddingCache>,
    blobs: Arc<dyn BlobStore>,
    config: SwitcherConfig,
}

impl Trainer {
    /// A trainer with the Switcher configuration `config`.
    pub fn new(
        embedder: Arc<Embedder>,
        cache: Arc<EmbeddingCache>,
        blobs: Arc<dyn BlobStore>,
        config: SwitcherConfig,
    ) -> Self {
        Trainer {
            embedder,
            cache,
            blobs,
            config,
        }
    }

    /// The embedder (shared with execution, so both see the same embedding space).
    pub fn embedder(&self) -> &Arc<Embedder> {
        &self.embedder
    }

    /// The embedding cache.
    pub fn cache(&self) -> &Arc<EmbeddingCache> {
        &self.cache
    }

    /// The Switcher configuration new classifiers are trained with.
    pub fn config(&self) -> &SwitcherConfig {
        &self.config
    }

    fn blob(&self, d: &Digest) -> Result<Vec<u8>, RetrainError> {
        self.blobs.get_blob(d)?.ok_or(RetrainError::MissingBlob(*d))
    }

    /// The samples of a recording's trajectory blob.
    pub fn trajectory(&self, digest: &Digest) -> Result<Vec<Sample>, RetrainError> {
        Ok(codec::decode_trajectory(&self.blob(digest)?)?)
    }

    /// The training set of `ds`: (successor, frame digest, task time) of every successor
    /// frame in `W_d`.
    pub fn training_set(
        &self,
        g: &TaskGraph,
        ds: &DsId,
    ) -> Result<Vec<(PartId, Digest, u32)>, RetrainError> {
        let d = g
            .decision_state(ds)
            .ok_or_else(|| RetrainError::UnknownDs(ds.to_string()))?;
        let window = d.context_window();
        let mut out = Vec::new();
        for p in d.successors.iter().filter_map(|id| g.part(id)) {
            let demo = &g.recordings()[&p.recording];
            let samples = self.trajectory(&demo.trajectory)?;
            for t in window.clone() {
                if let Some(i) = p.sample_at(t) {
                    out.push((p.id.clone(), samples[i as usize].frame, t));
                }
            }
            for r in &p.rollouts {
                let samples = self.trajectory(&g.recordings()[r].trajectory)?;
                for t in window.clone() {
                    if let Some(s) = samples.get(t as usize) {
                        out.push((p.id.clone(), s.frame, t));
                    }
                }
            }
        }
        Ok(out)
    }

    /// Trains on `examples` taken at `timesteps` (parallel; empty: unknown), embedding
    /// through the cache as `config.input` says, with `config`.
    fn train_on(
        &self,
        config: &SwitcherConfig,
        examples: &[(PartId, Digest)],
        timesteps: &[u32],
    ) -> Result<TrainedClassifier, RetrainError> {
        let mut frames = Vec::with_capacity(examples.len());
        for (_, d) in examples {
            frames.push(self.blob(d)?);
        }
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let embedded = self
            .cache
            .embed_frames(&self.embedder, &refs, config.input)?;
        let labelled: Vec<seeswitch_switcher::Example<'_>> = examples
            .iter()
            .zip(&embedded)
            .enumerate()
            .map(|(i, ((label, d), e))| {
                let x = seeswitch_switcher::Example::new(label.as_str(), *d, e);
                match timesteps.get(i) {
                    Some(t) => x.at(*t),
                    None => x,
                }
            })
            .collect();
        Ok(seeswitch_switcher::train(config, &labelled)?)
    }

    /// Trains the classifier of `ds` on the graph as it is, stores its token blobs and then
    /// its parameters as blobs, and returns it with the record to append as
    /// `SwitcherRetrained`. A token blob an earlier classifier stored is not stored again.
    pub fn retrain(&self, g: &TaskGraph, ds: &DsId) -> Result<Retrained, RetrainError> {
        let (examples, timesteps): (Vec<_>, Vec<_>) = self
            .training_set(g, ds)?
            .into_iter()
            .map(|(p, d, t)| ((p, d), t))
            .unzip();
        let classifier = self.train_on(&self.config, &examples, &timesteps)?;
        for (_, blob) in classifier.token_blobs() {
            self.blobs.put_blob(&blob)?;
        }
        let digest = self.blobs.put_blob(&classifier.to_bytes())?;
        let blobs = std::iter::once(digest)
            .chain(classifier.token_blob_digests().iter().copied())
            .collect();
        let metrics = classifier.metrics();
        let record = Retraining {
            ds: ds.clone(),
            method: self.config.method.name().to_string(),
            config: format!("{:?}", self.config),
            seed: self.config.seed,
            examples,
            timesteps,
            backbone: self.embedder.model_digest(),
            classifier: digest,
            train_accuracy: metrics.train_accuracy,
            thresholds: metrics.thresholds,
        };
        Ok(Retrained {
            classifier,
            record,
            blobs,
        })
    }

    /// Whether the classifier `g` holds for `ds` was trained on what training now would be
    /// (the same examples at the same times, the same configuration and backbone): then
    /// training again gives the same classifier, and another server (or an earlier attempt)
    /// has already done it.
    pub fn is_current(&self, g: &TaskGraph, ds: &DsId) -> Result<bool, RetrainError> {
        let Some(recorded) = g.classifier(ds) else {
            return Ok(false);
        };
        let same_recipe = recorded.config == format!("{:?}", self.config)
            && recorded.backbone == self.embedder.model_digest();
        if !same_recipe {
            return Ok(false);
        }
        let set = self.training_set(g, ds)?;
        let same_set = set.len() == recorded.examples.len()
            && set
                .iter()
                .zip(&recorded.examples)
                .all(|((p, d, _), (rp, rd))| p == rp && d == rd)
            && (recorded.timesteps.is_empty()
                || set
                    .iter()
                    .map(|(_, _, t)| *t)
                    .eq(recorded.timesteps.iter().copied()));
        Ok(same_set)
    }

    /// Rebuilds the classifier a `SwitcherRetrained` record describes by training again on its
    /// inputs with its config, and checks it is bit-identical to the one recorded.
    pub fn rebuild(&self, r: &Retraining) -> Result<TrainedClassifier, RetrainError> {
        let current = self.embedder.model_digest();
        if r.backbone != current {
            return Err(RetrainError::OtherBackbone {
                ds: r.ds.to_string(),
                recorded: r.backbone,
                current,
            });
        }
        let recorded = self.load(r)?;
        let rebuilt = self
            .train_on(recorded.config(), &r.examples, &r.timesteps)?
            .keeping_tokens_as(&recorded);
        let got = rebuilt.digest();
        if got != r.classifier {
            return Err(RetrainError::NotReproducible {
                ds: r.ds.to_string(),
                recorded: r.classifier,
                got,
            });
        }
        Ok(rebuilt)
    }

    /// The classifier a record names, loaded from its blob and the token blobs it names (no
    /// retraining).
    pub fn load(&self, r: &Retraining) -> Result<TrainedClassifier, RetrainError> {
        let bytes = self.blob(&r.classifier)?;
        let token_blob = |d: &Digest| {
            let missing = |reason: String| SwitcherError::TokenBlob { digest: *d, reason };
            self.blobs
                .get_blob(d)
                .map_err(|e| missing(e.to_string()))?
                .ok_or_else(|| missing("missing from the store".into()))
        };
        Ok(TrainedClassifier::from_stored(&bytes, token_blob)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::{AsOf, Projection};
    use crate::tasks::{CommandMeta, Tasks};
    use seeswitch_domain::graph::testkit::{part, rec};
    use seeswitch_domain::graph::{Command, Modality, Pose, Recording, TaskId};
    use seeswitch_store::{EventStore, MemoryStore, SledStore, StoreOptions};
    use seeswitch_switcher::testutil::{frame, shared_embedder};

    /// A recording of `len` samples whose frames show scene `class`, stored as blobs.
    fn recording(store: &MemoryStore, id: &str, len: u32, class: usize) -> Recording {
        let samples: Vec<Sample> = (0..len)
            .map(|t| Sample {
                t,
                pose: Pose {
                    position: [0.5, 0.0, 0.3],
                    orientation: [1.0, 0.0, 0.0, 0.0],
                },
                gripper: 0.0,
                frame: store.put_blob(&frame(class, t as f32)).unwrap(),
            })
            .collect();
        Recording {
            id: rec(id),
            trajectory: store.put_blob(&codec::encode_trajectory(&samples)).unwrap(),
            len,
            modality: Modality::Scripted,
        }
    }

    fn meta(id: &str) -> CommandMeta {
        CommandMeta {
            command_id: id.into(),
            actor: "test".into(),
            correlation_id: String::new(),
            expected_version: None,
            blob_refs: vec![],
        }
    }

    #[test]
    fn retraining_is_an_event_and_replay_rebuilds_the_same_classifier() {
        let store = Arc::new(MemoryStore::default());
        let events: Arc<dyn EventStore> = store.clone();
        let tasks = Tasks::new(events.clone(), Arc::new(Projection::new(events, 8)));
        let task = TaskId::new("peg").unwrap();
        let demo = recording(&store, "d0", 40, 0);
        let rescue = recording(&store, "r1", 25, 1);
        for (i, c) in [
            Command::CreateTask {
                name: "peg pick".into(),
                context_window: 10,
            },
            Command::RecordDemonstration {
                recording: demo,
                part: part("s0"),
                recovery: None,
            },
            seeswitch_domain::graph::testkit::raise("a1", "s0", 15),
            Command::ConfirmAnomaly {
                anomaly: seeswitch_domain::graph::testkit::anomaly("a1"),
                recovery: Some(seeswitch_domain::graph::RecoveryDemonstration {
                    recording: rescue,
                    part: part("s1"),
                    ids: seeswitch_domain::graph::BranchIds {
                        ds: seeswitch_domain::graph::testkit::ds("d1"),
                        tail: part("s0b"),
                    },
                }),
            },
        ]
        .into_iter()
        .enumerate()
        {
            tasks.execute(&task, c, &meta(&format!("c{i}"))).unwrap();
        }
        let g = tasks.projection().graph("peg", AsOf::Latest).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cache = Arc::new(EmbeddingCache::open(dir.path(), 256).unwrap());
        let blobs: Arc<dyn BlobStore> = store.clone();
        let trainer = Trainer::new(
            shared_embedder().clone(),
            cache.clone(),
            blobs,
            SwitcherConfig::default(),
        );
        let ds = seeswitch_domain::graph::testkit::ds("d1");

        let set = trainer.training_set(&g, &ds).unwrap();
        assert_eq!(
            set.iter().filter(|(l, _, _)| l.as_str() == "s0b").count(),
            11,
            "s0b covers all of W_d"
        );
        assert_eq!(
            set.iter().filter(|(l, _, _)| l.as_str() == "s1").count(),
            11,
            "so does s1 (K = t_d)"
        );

        let Retrained {
            classifier,
            record,
            blobs,
        } = trainer.retrain(&g, &ds).unwrap();
        assert_eq!(record.classifier, classifier.digest());
        assert_eq!(record.backbone, trainer.embedder().model_digest());
        // The classifier names its examples' tokens by digest instead of copying them: its
        // own bytes are small, and every token blob it names is stored before it.
        assert_eq!(blobs[0], record.classifier);
        assert_eq!(blobs.len(), 1 + set.len());
        assert!(blobs.iter().all(|d| store.has_blob(d).unwrap()));
        let own = store.get_blob(&record.classifier).unwrap().unwrap().len();
        assert!(own < 200 * 1024, "{own} bytes: tokens copied in");
        // Without its token blobs it does not load, and says which blob is missing.
        let bare = Arc::new(MemoryStore::default());
        bare.put_blob(&classifier.to_bytes()).unwrap();
        let bare = Trainer::new(
            shared_embedder().clone(),
            cache.clone(),
            bare,
            SwitcherConfig::default(),
        );
        let missing = bare.load(&record).err().unwrap().to_string();
        assert!(missing.contains(&blobs[1].to_hex()), "{missing}");
        assert_eq!(trainer.load(&record).unwrap(), classifier);
        tasks
            .execute(
                &task,
                Command::RecordRetraining(Box::new(record.clone())),
                &CommandMeta {
                    blob_refs: blobs.clone(),
                    ..meta("c-retrain")
                },
            )
            .unwrap();

        // A backup copies every blob the retraining's event references: restored, the
        // classifier loads there, token blobs and all.
        let backups = tempfile::tempdir().unwrap();
        let (copy, restored) = (backups.path().join("b"), backups.path().join("r"));
        seeswitch_store::backup::backup(store.as_ref(), store.as_ref(), &copy, &mut |_, _| {})
            .unwrap();
        seeswitch_store::backup::restore(&copy, &restored, StoreOptions::default()).unwrap();
        let restored = Trainer::new(
            shared_embedder().clone(),
            cache.clone(),
            Arc::new(SledStore::open(&restored, StoreOptions::default()).unwrap()),
            SwitcherConfig::default(),
        );
        assert_eq!(restored.load(&record).unwrap(), classifier);

        // Replay: the record read back from the log rebuilds a bit-identical classifier,
        // from cached embeddings (the backbone does not run again).
        let replayed = tasks.projection().graph("peg", AsOf::Latest).unwrap();
        let logged = replayed.classifier(&ds).unwrap();
        assert_eq!(*logged, record);
        assert!(!trainer.is_current(&g, &ds).unwrap(), "before the record");
        assert!(
            trainer.is_current(&replayed, &ds).unwrap(),
            "the same set: not again"
        );
        let other = Trainer::new(
            shared_embedder().clone(),
            cache.clone(),
            store.clone(),
            SwitcherConfig::paper(seeswitch_switcher::Method::Mean),
        );
        assert!(
            !other.is_current(&replayed, &ds).unwrap(),
            "another recipe trains again"
        );
        let computed = cache.stats().computed;
        assert_eq!(trainer.rebuild(logged).unwrap().digest(), record.classifier);
        assert_eq!(
            cache.stats().computed,
            computed,
            "retraining never re-runs the backbone"
        );
        // A record of another backbone (an older cut) is refused by name, not retrained into
        // a classifier that differs.
        let older = Retraining {
            backbone: Digest::of(b"an older cut"),
            ..logged.clone()
        };
        assert!(matches!(
            trainer.rebuild(&older),
            Err(RetrainError::OtherBackbone { current, .. }) if current == record.backbone
        ));
        assert!(trainer.load(&older).is_ok());

        // And it tells the branches apart on views it was not trained on.
        let views: Vec<Vec<u8>> = vec![frame(0, 17.5), frame(1, 17.5)];
        let refs: Vec<&[u8]> = views.iter().map(Vec::as_slice).collect();
        let e = trainer
            .embedder()
            .embed(&refs, classifier.config().input)
            .unwrap();
        let labels = classifier.labels().to_vec();
        assert_eq!(labels[classifier.classify(&e[0]).unwrap().0], "s0b");
        assert_eq!(labels[classifier.classify(&e[1]).unwrap().0], "s1");

        // A paper head embeds the frames gray: a space of its own in the cache, recorded in
        // the classifier, so replay embeds them gray again and rebuilds it bit for bit —
        // also on a server whose own head is another.
        let paper = Trainer::new(
            shared_embedder().clone(),
            cache.clone(),
            store.clone(),
            SwitcherConfig::paper(seeswitch_switcher::Method::Attn),
        );
        let Retrained {
            classifier: gray,
            record: gray_record,
            blobs: gray_blobs,
        } = paper.retrain(&g, &ds).unwrap();
        assert_eq!(
            gray_blobs,
            vec![gray_record.classifier],
            "no token blobs but contrast's"
        );
        assert_eq!(gray.config().input, seeswitch_switcher::Input::Gray);
        assert!(
            gray_record.config.contains("Gray"),
            "{}",
            gray_record.config
        );
        assert!(
            cache.stats().computed > computed,
            "gray frames are embedded anew"
        );
        let computed = cache.stats().computed;
        assert_eq!(
            trainer.rebuild(&gray_record).unwrap().digest(),
            gray.digest()
        );
        assert_eq!(cache.stats().computed, computed);
    }
}
