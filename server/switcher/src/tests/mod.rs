//! The Switcher end to end on the real backbone: training every head on synthetic DS
//! windows, determinism and serialisation, anomaly detection, the per-timestep monitor, and
//! the embedding cache in front of the backbone. Plus head tests on constructed embeddings.

use super::testutil::{constructed, embed, embedder, frame};
use super::*;
use seeswitch_digest::Digest;

/// `classes` scenes × timesteps `ts`, as (label, digest, embedding).
fn window(classes: usize, ts: &[f32]) -> Vec<(String, Digest, Embedding)> {
    let mut frames = Vec::new();
    let mut labels = Vec::new();
    for c in 0..classes {
        for &t in ts {
            frames.push(frame(c, t));
            labels.push(format!("part-{c}"));
        }
    }
    let es = embed(&frames);
    labels
        .into_iter()
        .zip(&frames)
        .zip(es)
        .map(|((l, f), e)| (l, Digest::of(f), e))
        .collect()
}

/// Decodes `bytes` as a store would: `c`'s token blobs at hand.
fn reload(bytes: &[u8], c: &TrainedClassifier) -> Result<TrainedClassifier, SwitcherError> {
    let blobs: std::collections::HashMap<Digest, Vec<u8>> = c.token_blobs().collect();
    TrainedClassifier::from_stored(bytes, |d| {
        blobs.get(d).cloned().ok_or(SwitcherError::TokenBlob {
            digest: *d,
            reason: "not at hand".into(),
        })
    })
}

fn examples(w: &[(String, Digest, Embedding)]) -> Vec<Example<'_>> {
    w.iter()
        .map(|(l, d, e)| Example::new(l.as_str(), *d, e))
        .collect()
}

fn configs() -> Vec<SwitcherConfig> {
    let mut out = Vec::new();
    for method in [Method::Mean, Method::Concat, Method::Contrast] {
        out.push(SwitcherConfig {
            method,
            ..SwitcherConfig::default()
        });
    }
    for gating in [Gating::Hard, Gating::Soft] {
        for reduce in [Reduce::Mean, Reduce::Max] {
            out.push(SwitcherConfig {
                method: Method::Attn,
                attn: AttnConfig {
                    gating,
                    reduce,
                    attn_keep: 0.2,
                },
                ..SwitcherConfig::default()
            });
        }
    }
    // MIL with a higher learning rate and fewer epochs than the paper's, so a debug-build
    // test trains in seconds; the paper's settings are the default (checked below).
    out.push(SwitcherConfig {
        method: Method::Mil,
        seed: 3,
        mil: MilConfig {
            hidden: 8,
            lr: 2e-2,
            epochs: 30,
            ..MilConfig::default()
        },
        ..SwitcherConfig::default()
    });
    out
}

#[test]
fn switcher_every_head_selects_the_right_branch_on_real_embeddings() {
    let even: Vec<f32> = (0..11).map(|t| (2 * t) as f32).collect();
    let train_set = window(3, &even);
    let held_out = window(3, &[1.0, 7.0, 13.0, 19.0]);
    for cfg in configs() {
        // MIL trains on every other frame only: its backprop is slow in a debug build.
        let ex: Vec<Example<'_>> = examples(&train_set)
            .into_iter()
            .enumerate()
            .filter(|(i, _)| cfg.method != Method::Mil || i % 2 == 0)
            .map(|(_, e)| e)
            .collect();
        let c = train(&cfg, &ex).unwrap();
        let m = c.metrics();
        let n = if cfg.method == Method::Mil {
            vec![6, 5, 6]
        } else {
            vec![11, 11, 11]
        };
        assert_eq!(m.n_per_class, n);
        assert_eq!(m.thresholds.len(), 3);
        let s = Switcher::new(c.clone(), 0..=20);
        let mut correct = 0;
        for (label, _, e) in &held_out {
            let d = s.decide(e, 5).unwrap();
            assert!(d.active);
            let (class, _) = c.classify(e).unwrap();
            correct += usize::from(&c.labels()[class] == label);
            if let Some(succ) = &d.successor {
                assert_eq!(succ.index, class);
            }
        }
        let accuracy = correct as f32 / held_out.len() as f32;
        eprintln!(
            "{:?} {:?}: train {} held-out {accuracy}",
            cfg.method, cfg.attn, m.train_accuracy
        );
        // Pooling every patch (mean, concat, soft gating) lets the shared background weigh
        // in, so those only need to beat chance (1/3) clearly, as does MIL trained for 30
        // epochs (a debug build); hard attention gating must be right (the paper's best).
        if cfg.method == Method::Attn && cfg.attn.gating == Gating::Hard {
            assert_eq!((m.train_accuracy, accuracy), (1.0, 1.0), "{cfg:?}");
        } else {
            assert!(
                m.train_accuracy >= 0.66 && accuracy >= 0.66,
                "{cfg:?}: {accuracy}"
            );
        }
        // Outside its window the DS has no say.
        let d = s.decide(&held_out[0].2, 21).unwrap();
        assert!(!d.active && d.successor.is_none() && d.predicted.is_none() && !d.anomaly);
    }
    assert_eq!(MilConfig::default().epochs, 1000);
    assert_eq!(MilConfig::default().hidden, 128);
}

#[test]
fn switcher_training_is_deterministic_and_round_trips() {
    let train_set = window(2, &[0.0, 2.0, 4.0, 6.0]);
    let query = window(2, &[3.0]);
    for cfg in configs() {
        let ex = examples(&train_set);
        let a = train(&cfg, &ex).unwrap();
        // The order examples arrive in does not matter.
        let mut reversed = ex.clone();
        reversed.reverse();
        let b = train(&cfg, &reversed).unwrap();
        assert_eq!(a.digest(), b.digest(), "{cfg:?}");
        let bytes = a.to_bytes();
        let back = reload(&bytes, &a).unwrap();
        assert_eq!(back.digest(), a.digest());
        assert_eq!(back, a);
        for (_, _, e) in &query {
            let (s1, s2) = (
                Switcher::new(a.clone(), 0..=10),
                Switcher::new(back.clone(), 0..=10),
            );
            assert_eq!(s1.decide(e, 3).unwrap(), s2.decide(e, 3).unwrap());
        }
        // Every strict prefix is refused with a typed error, never a panic.
        for cut in [0, 7, 8, 40, bytes.len() / 2, bytes.len() - 1] {
            assert!(matches!(
                reload(&bytes[..cut], &a),
                Err(SwitcherError::Corrupt(_))
            ));
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(reload(&longer, &a).is_err());
    }
    // Another seed gives another MIL head.
    let mil = configs().pop().unwrap();
    let a = train(&mil, &examples(&train_set)).unwrap();
    let b = train(&SwitcherConfig { seed: 4, ..mil }, &examples(&train_set)).unwrap();
    assert_ne!(a.digest(), b.digest());
}

#[test]
fn switcher_anomaly_detector_passes_known_views_and_flags_a_new_scene() {
    let even: Vec<f32> = (0..11).map(|t| (2 * t) as f32).collect();
    let train_set = window(2, &even);
    let cfg = SwitcherConfig::default();
    let c = train(&cfg, &examples(&train_set)).unwrap();
    let s = Switcher::new(c, 0..=20);
    let held_out = window(2, &[3.0, 9.0, 15.0]);
    let passed = held_out
        .iter()
        .filter(|(_, _, e)| !s.decide(e, 4).unwrap().anomaly)
        .count();
    assert_eq!(passed, held_out.len(), "in-distribution views flagged");
    // Another board (background) with other objects on it.
    let other = synth::png(&synth::render(
        320,
        240,
        Some(999),
        &synth::board_scene(41, 7, 0.0),
    ));
    let d = s.decide(&embed(&[other])[0], 4).unwrap();
    assert!(d.anomaly && d.successor.is_none(), "{d:?}");
    // The best class is still reported, for execution after the user approves the view.
    let best = d
        .predicted
        .as_ref()
        .expect("an active window predicts a class");
    assert_eq!(
        d.scores[best.index],
        d.scores.iter().copied().fold(f32::MIN, f32::max)
    );
    assert!(d.anomaly_scores.iter().all(|x| *x < d.threshold + 0.2));
}

#[test]
fn switcher_monitor_flags_an_unexpected_scene_before_any_ds() {
    let demo: Vec<f32> = (0..20).map(|t| t as f32).collect();
    let demo = window(1, &demo);
    let frames: Vec<(u64, &Embedding)> = demo
        .iter()
        .enumerate()
        .map(|(t, (_, _, e))| (t as u64, e))
        .collect();
    let m = Monitor::new(&SwitcherConfig::default(), &frames, 3).unwrap();
    // A rollout of the same part, between recorded timesteps.
    let rollout = embed(&[frame(0, 8.5)]);
    let v = m.check(&rollout[0], 8).unwrap();
    assert!(v.active && !v.anomaly && v.references == 7, "{v:?}");
    // The same board with other objects: unexpected.
    let changed = embed(&[frame(1, 8.0)]);
    let v = m.check(&changed[0], 8).unwrap();
    assert!(v.active && v.anomaly, "{v:?}");
    // Far past the part's end there is nothing to compare with.
    assert!(!m.check(&rollout[0], 100).unwrap().active);
}

#[test]
fn switcher_cache_means_retraining_never_reruns_the_backbone() {
    let dir = tempfile::tempdir().unwrap();
    let cache =
        EmbeddingCache::open(EmbeddingCache::dir_beside(&dir.path().join("store")), 64).unwrap();
    let frames: Vec<Vec<u8>> = (0..4).map(|i| frame(i % 2, i as f32)).collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let first = cache
        .embed_frames(embedder(), &refs, Input::Colour)
        .unwrap();
    assert_eq!(cache.stats().computed, 4);
    let second = cache
        .embed_frames(embedder(), &refs, Input::Colour)
        .unwrap();
    assert_eq!(
        cache.stats().computed,
        4,
        "a cached frame went through the backbone again"
    );
    assert_eq!(cache.stats().memory_hits, 4);
    assert_eq!(first, second);
    // A new process (cache reopened): answered from files.
    let reopened =
        EmbeddingCache::open(EmbeddingCache::dir_beside(&dir.path().join("store")), 64).unwrap();
    let third = reopened
        .embed_frames(embedder(), &refs, Input::Colour)
        .unwrap();
    assert_eq!(reopened.stats().computed, 0);
    assert_eq!(reopened.stats().disk_hits, 4);
    assert_eq!(first, third);
    let ex: Vec<Example<'_>> = third
        .iter()
        .zip(&frames)
        .enumerate()
        .map(|(i, (e, f))| Example::new(if i % 2 == 0 { "a" } else { "b" }, Digest::of(f), e))
        .collect();
    assert!(train(&SwitcherConfig::default(), &ex).is_ok());
}

#[test]
fn switcher_heads_on_constructed_embeddings_give_known_answers() {
    // Class "x": patches along axis 0 with attention on the first 51; class "y": along axis 1.
    // A distractor along axis 2 fills the unattended patches of both, so only gating sees
    // the difference cleanly.
    let make = |axis: usize, jitter: usize| {
        constructed(
            move |k| if k < 51 { axis } else { 2 + (k + jitter) % 2 },
            |_, k| if k < 51 { 0.015 } else { 0.0005 },
        )
    };
    let xs: Vec<Embedding> = (0..3).map(|j| make(0, j)).collect();
    let ys: Vec<Embedding> = (0..3).map(|j| make(1, j)).collect();
    let mut ex: Vec<Example<'_>> = Vec::new();
    for (i, e) in xs.iter().enumerate() {
        ex.push(Example::new("x", Digest::of(&[0, i as u8]), e));
    }
    for (i, e) in ys.iter().enumerate() {
        ex.push(Example::new("y", Digest::of(&[1, i as u8]), e));
    }
    for cfg in configs() {
        let c = train(&cfg, &ex).unwrap();
        assert_eq!(c.labels(), ["x", "y"]);
        let (cx, _) = c.classify(&make(0, 5)).unwrap();
        let (cy, _) = c.classify(&make(1, 5)).unwrap();
        assert_eq!((cx, cy), (0, 1), "{cfg:?}");
    }
    // The attn head's prototype is exactly the attended direction.
    let attn_cfg = SwitcherConfig {
        method: Method::Attn,
        ..SwitcherConfig::default()
    };
    let attn = train(&attn_cfg, &ex).unwrap();
    let (_, scores) = attn.classify(&make(0, 1)).unwrap();
    assert!(
        (scores[0] - 1.0).abs() < 1e-6 && scores[1].abs() < 1e-6,
        "{scores:?}"
    );
    // Contrast, the default: the query is x wherever x and y differ, a margin of one
    // separation for x and minus one for y.
    assert_eq!(SwitcherConfig::default().method, Method::Contrast);
    let contrast = train(&SwitcherConfig::default(), &ex).unwrap();
    let (_, scores) = contrast.classify(&make(0, 1)).unwrap();
    assert!(
        (scores[0] - 1.0).abs() < 1e-5 && (scores[1] + 1.0).abs() < 1e-5,
        "{scores:?}"
    );
    // Bad inputs are typed errors.
    assert!(matches!(
        train(&SwitcherConfig::default(), &[]),
        Err(SwitcherError::TrainingData(_))
    ));
    assert!(matches!(
        train(&SwitcherConfig::default(), &ex[..4]),
        Err(SwitcherError::TrainingData(_))
    ));
    let bad = SwitcherConfig {
        percentile_keep: 0.0,
        ..SwitcherConfig::default()
    };
    assert!(matches!(train(&bad, &ex), Err(SwitcherError::Config(_))));
    let short = Embedding {
        cls: vec![0.0; 3],
        patches: vec![],
        attn: vec![],
        local: vec![],
    };
    assert!(matches!(
        attn.classify(&short),
        Err(SwitcherError::BadQuery(_))
    ));
    // `mean` reads the last layer's tokens only: a non-finite one is refused, a non-finite
    // `local` token is not read.
    let mean = train(
        &SwitcherConfig {
            method: Method::Mean,
            ..SwitcherConfig::default()
        },
        &ex,
    )
    .unwrap();
    let mut q = make(0, 1);
    q.local[0] = f32::NAN;
    assert_eq!(mean.classify(&q).unwrap().0, 0);
    q.patches[0] = f32::NAN;
    assert!(matches!(mean.classify(&q), Err(SwitcherError::BadQuery(_))));
    // A non-finite `local` token where x and y differ (place 0) is refused by contrast,
    // whose decision reads it; one where they agree (place 200) is not read.
    for (place, refused) in [(0, true), (200, false)] {
        let mut q = make(0, 1);
        q.local[place * DIM] = f32::NAN;
        let r = contrast.classify(&q);
        assert_eq!(
            matches!(r, Err(SwitcherError::BadQuery(_))),
            refused,
            "place {place}: {r:?}"
        );
    }
}

#[test]
fn switcher_time_aligned_decision_follows_the_frames_taken_at_the_same_time() {
    // Two successors of a DS at t = 0. Most patches show the viewpoint (axis 10 along the
    // original branch; the recovery turns to axis 11 after its first frame), the rest the
    // scene the DS is about (axis 0: door open, axis 1: door closed).
    let view = |viewpoint: usize, scene: usize| {
        constructed(move |k| if k < 200 { viewpoint } else { scene }, |_, _| 1.0)
    };
    let open: Vec<Embedding> = (0..=10).map(|_| view(10, 0)).collect();
    let closed: Vec<Embedding> = (0..=10)
        .map(|t| view(if t == 0 { 10 } else { 11 }, 1))
        .collect();
    let mut ex = Vec::new();
    for (t, e) in open.iter().enumerate() {
        ex.push(Example::new("s0b", Digest::of(&[0, t as u8]), e).at(t as u32));
    }
    for (t, e) in closed.iter().enumerate() {
        ex.push(Example::new("s1", Digest::of(&[1, t as u8]), e).at(t as u32));
    }
    let cfg = SwitcherConfig {
        method: Method::Mean,
        ..SwitcherConfig::default()
    };
    let c = train(&cfg, &ex).unwrap();
    assert_eq!(c.times().map(<[u32]>::len), Some(22));
    let s = Switcher::new(c.clone(), 0..=10);
    // The door closed, seen from the original branch's pose at the DS: the whole-window
    // prototype of the recovery is mostly its turned viewpoint, so it loses...
    let query = view(10, 1);
    assert_eq!(c.labels()[c.classify(&query).unwrap().0], "s0b");
    // ...while the recovery's own frame at t = 0 is the same view.
    let d = s.decide(&query, 0).unwrap();
    assert_eq!(d.predicted.unwrap().label, "s1");
    assert!((d.scores[1] - 1.0).abs() < 1e-6, "{:?}", d.scores);
    // The door open along the original branch stays on it at every step of the window.
    for t in 0..=10 {
        assert_eq!(
            s.decide(&view(10, 0), t).unwrap().predicted.unwrap().label,
            "s0b"
        );
    }
    // Alignment off: the paper's whole-window prototypes, whatever the times.
    let plain = train(
        &SwitcherConfig {
            time_align: None,
            ..cfg
        },
        &ex,
    )
    .unwrap();
    let d = Switcher::new(plain, 0..=10).decide(&query, 0).unwrap();
    assert_eq!(d.predicted.unwrap().label, "s0b");
    // Times and alignment survive serialisation; without either, the bytes are the
    // version-1 format, so classifiers recorded before alignment still rebuild bit for bit.
    let back = reload(&c.to_bytes(), &c).unwrap();
    assert_eq!((back.digest(), back.times()), (c.digest(), c.times()));
    let untimed: Vec<Example<'_>> = ex.iter().map(|x| Example { t: None, ..*x }).collect();
    let old = train(
        &SwitcherConfig {
            time_align: None,
            ..cfg
        },
        &untimed,
    )
    .unwrap();
    assert!(old.to_bytes().starts_with(b"SSWCLS01"));
    assert_eq!(
        reload(&old.to_bytes(), &old).unwrap().digest(),
        old.digest()
    );
}

#[test]
fn switcher_training_refuses_a_non_finite_value_the_classifier_is_made_from() {
    // Two classes, three examples each; the attention picks places 0..51, which hard gating
    // keeps (attn_keep 0.2 of 256 is 51).
    let attention = |_: usize, k: usize| if k < 51 { 1.0 } else { 0.0 };
    let mut es: Vec<Embedding> = (0..6)
        .map(|i| constructed(|k| if k < 51 { i / 3 } else { 2 + i % 3 }, attention))
        .collect();
    let train_on = |es: &[Embedding], method| {
        let ex: Vec<Example<'_>> = es
            .iter()
            .enumerate()
            .map(|(i, e)| Example::new(["a", "b"][i / 3], Digest::of(&[i as u8]), e))
            .collect();
        let cfg = SwitcherConfig {
            method,
            ..SwitcherConfig::default()
        };
        train(&cfg, &ex)
    };
    assert!(train_on(&es, Method::Attn).is_ok());
    // A NaN in a patch hard gating drops: `attn` never reads it, `contrast` keeps every token.
    es[4].patches[200 * DIM] = f32::NAN;
    assert!(train_on(&es, Method::Attn).is_ok());
    assert!(matches!(
        train_on(&es, Method::Contrast),
        Err(SwitcherError::BadQuery(_))
    ));
    // A NaN in a kept patch or in the attention is refused by `attn` too.
    for poison in [
        |e: &mut Embedding| e.patches[3 * DIM] = f32::NAN,
        |e: &mut Embedding| e.attn[7] = f32::NAN,
    ] {
        let mut bad = es.clone();
        poison(&mut bad[1]);
        assert!(matches!(
            train_on(&bad, Method::Attn),
            Err(SwitcherError::BadQuery(_))
        ));
    }
}

#[test]
fn switcher_contrast_classifier_names_its_tokens_by_digest_and_a_retraining_adds_only_new_frames() {
    // 200 training frames (the windows of seven recordings). Copied in, their patch tokens
    // were 77 MiB a classifier, once per retraining; named by digest, the classifier's own
    // bytes are its examples' attn representations and names.
    let embeddings: Vec<Embedding> = (0..201)
        .map(|i| constructed(|k| (k + i) % DIM, |_, k| (k % 7) as f32))
        .collect();
    let labels = ["s0b", "s1"];
    let ex: Vec<Example<'_>> = embeddings
        .iter()
        .enumerate()
        .map(|(i, e)| Example::new(labels[i % 2], Digest::of(&i.to_le_bytes()), e))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let store =
        seeswitch_store::SledStore::open(dir.path(), seeswitch_store::StoreOptions::default())
            .unwrap();
    use seeswitch_store::BlobStore;
    let stored = |c: &TrainedClassifier| {
        let mut new = 0;
        for (d, blob) in c.token_blobs() {
            assert_eq!(blob.len(), train::TOKEN_BLOB_BYTES);
            new += usize::from(!store.has_blob(&d).unwrap());
            store.put_blob(&blob).unwrap();
        }
        (store.put_blob(&c.to_bytes()).unwrap(), new)
    };
    let c = train(&SwitcherConfig::default(), &ex[..200]).unwrap();
    assert!(c.to_bytes().len() < 1 << 20, "{} bytes", c.to_bytes().len());
    let (digest, new) = stored(&c);
    assert_eq!((c.token_blob_digests().len(), new), (200, 200));
    // A retraining with one frame more stores one token blob more.
    let more = train(&SwitcherConfig::default(), &ex).unwrap();
    assert_eq!(stored(&more).1, 1);
    // Loaded through the store, it is the classifier trained, and decides as it does.
    let load = |d: &Digest| {
        TrainedClassifier::from_stored(&store.get_blob(d).unwrap().unwrap(), |t| {
            Ok(store.get_blob(t).unwrap().unwrap())
        })
    };
    let back = load(&digest).unwrap();
    assert_eq!(back, c);
    assert_eq!(
        back.assess(&embeddings[200]).unwrap(),
        c.assess(&embeddings[200]).unwrap()
    );
    // Without its blobs it is refused by name, not decoded into another classifier.
    assert!(matches!(
        TrainedClassifier::from_bytes(&c.to_bytes()),
        Err(SwitcherError::TokenBlob { .. })
    ));
    // A blob that is not the one named is refused.
    let wrong = c.token_blob_digests()[0];
    let swapped = TrainedClassifier::from_stored(&c.to_bytes(), |d| {
        let t = if *d == wrong {
            c.token_blob_digests()[1]
        } else {
            *d
        };
        Ok(store.get_blob(&t).unwrap().unwrap())
    });
    assert!(
        matches!(swapped, Err(SwitcherError::TokenBlob { digest, .. }) if digest == wrong),
        "{swapped:?}"
    );
}

#[test]
fn switcher_paper_heads_keep_their_input_and_recipe_in_their_bytes() {
    let train_set = window(2, &[0.0, 2.0, 4.0]);
    let ex = examples(&train_set);
    for method in [Method::Mean, Method::Concat, Method::Attn, Method::Mil] {
        let mut cfg = SwitcherConfig::paper(method);
        cfg.mil.epochs = 5;
        assert_eq!((cfg.input, cfg.recipe), (Input::Gray, Recipe::Authors));
        assert_eq!(
            (cfg.attn.attn_keep, cfg.time_align),
            (PAPER_ATTN_KEEP, None)
        );
        let c = train(&cfg, &ex).unwrap();
        let bytes = c.to_bytes();
        assert_eq!(&bytes[..8], b"SSWCLS03", "{method:?}");
        let back = TrainedClassifier::from_bytes(&bytes).unwrap();
        assert_eq!(back, c, "{method:?}");
        assert_eq!(back.digest(), c.digest());
        // The input and recipe bytes end the record; any other value is refused.
        for at in [bytes.len() - 2, bytes.len() - 1] {
            let mut bad = bytes.clone();
            bad[at] = 7;
            assert!(matches!(
                TrainedClassifier::from_bytes(&bad),
                Err(SwitcherError::Corrupt(_))
            ));
        }
        // The authors' gate: the best class below its threshold of own-class scores.
        let (class, scores, a) = c.assess(&train_set[0].2).unwrap();
        let threshold = c.metrics().thresholds[class];
        assert_eq!(a.anomaly, scores[class] < threshold, "{method:?}");
    }
    // Our head has no authors' recipe; the same head on another input is a named option.
    let contrast = SwitcherConfig {
        recipe: Recipe::Authors,
        ..SwitcherConfig::default()
    };
    assert!(matches!(contrast.validate(), Err(SwitcherError::Config(_))));
    assert_eq!(
        SwitcherConfig::paper(Method::Contrast),
        SwitcherConfig::default()
    );
    assert_eq!(Method::from_name("attn"), Some(Method::Attn));
    assert_eq!(Method::from_name("dinov2"), None);
}

mod recorded;
