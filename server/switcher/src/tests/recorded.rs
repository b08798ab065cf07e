//! Classifiers recorded before the paper heads took the authors' preprocessing and maths
//! (`tests/fixtures/classifiers-v1/`): they load, rebuild bit for bit from their frames and
//! config, and decide as they did when they were recorded.
//!
//! The fixture was written by [`write_recorded_classifiers_fixture`] at a75901d (commit
//! cee7e9c: colour input, this project's pooling, floor K, leave-one-out anomaly scores);
//! its configs are today's [`Recipe::Ours`] on [`Input::Colour`], so rerunning it rewrites
//! the same bytes.
//!
//! Bit for bit holds where the backbone gives the recording machine's bits: ONNX Runtime's
//! kernels differ between CPUs (an AMD EPYC with AVX-512 moves DINOv2's outputs by a few
//! ULPs from the recording's), and the frames are embedded anew by each run. Where the loaded
//! classifiers' scores on today's query embeddings are not the recorded bits, the backbone
//! differs here: decisions must then still be the recorded classes and anomaly flags with
//! every score within [`SCORE_TOLERANCE`], and the rebuilt classifiers decide the same way
//! (their bytes, made from other embeddings, cannot be the recorded ones).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::*;
use crate::testutil::{embedder, frame};
use seeswitch_digest::Digest;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/classifiers-v1")
}

/// The recorded heads: every paper head of the time, whole-window and timed formats.
fn recorded_configs() -> Vec<(&'static str, SwitcherConfig)> {
    let base = SwitcherConfig {
        input: Input::Colour,
        recipe: Recipe::Ours,
        ..SwitcherConfig::default()
    };
    let attn = |gating, reduce| SwitcherConfig {
        method: Method::Attn,
        attn: AttnConfig {
            gating,
            reduce,
            attn_keep: 0.2,
        },
        ..base
    };
    vec![
        (
            "mean",
            SwitcherConfig {
                method: Method::Mean,
                time_align: None,
                ..base
            },
        ),
        (
            "mean-timed",
            SwitcherConfig {
                method: Method::Mean,
                ..base
            },
        ),
        (
            "concat",
            SwitcherConfig {
                method: Method::Concat,
                time_align: None,
                ..base
            },
        ),
        ("attn-hard-mean", attn(Gating::Hard, Reduce::Mean)),
        ("attn-soft-max", attn(Gating::Soft, Reduce::Max)),
        (
            "attn-hard-mean-0.3",
            SwitcherConfig {
                attn: AttnConfig {
                    attn_keep: 0.3,
                    ..attn(Gating::Hard, Reduce::Mean).attn
                },
                time_align: None,
                ..attn(Gating::Hard, Reduce::Mean)
            },
        ),
        (
            "mil",
            SwitcherConfig {
                method: Method::Mil,
                seed: 5,
                mil: MilConfig {
                    hidden: 8,
                    lr: 2e-2,
                    epochs: 20,
                    ..MilConfig::default()
                },
                ..base
            },
        ),
    ]
}

/// (label, file name, task time) of the training frames; the query frames' names.
fn training_frames() -> Vec<(String, String, u32)> {
    let mut out = Vec::new();
    for class in 0..3 {
        for (i, t) in [0u32, 3, 6, 9].into_iter().enumerate() {
            out.push((format!("part-{class}"), format!("train-{class}-{i}.png"), t));
        }
    }
    out
}

const QUERIES: [(&str, u32); 4] = [
    ("query-0.png", 4),
    ("query-1.png", 5),
    ("query-2.png", 8),
    ("query-new.png", 4),
];

/// The frames the fixture holds, written once from the synthetic board.
fn write_frames(dir: &Path) {
    for (class, chunk) in training_frames().chunks(4).enumerate() {
        for (_, name, t) in chunk {
            std::fs::write(dir.join(name), frame(class, *t as f32)).unwrap();
        }
    }
    for (i, (name, t)) in QUERIES.iter().enumerate() {
        // Scene 4 is no class's: a view every head should find unfamiliar.
        let scene = if i < 3 { i } else { 4 };
        std::fs::write(dir.join(name), frame(scene, *t as f32 + 0.5)).unwrap();
    }
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(name).display()))
}

/// One line per (classifier, query): whole-window and time-aligned class, anomaly flag and
/// scores as f32 bits.
fn decisions(name: &str, c: &TrainedClassifier, queries: &[Embedding]) -> String {
    let mut out = String::new();
    for ((q, (_, t)), e) in QUERIES.iter().enumerate().zip(queries) {
        for (how, (class, scores, a)) in [
            ("whole", c.assess(e).unwrap()),
            ("at", c.assess_at(e, u64::from(*t)).unwrap()),
        ] {
            let bits = |v: &[f32]| {
                v.iter()
                    .map(|x| format!("{:08x}", x.to_bits()))
                    .collect::<Vec<_>>()
                    .join(",")
            };
            writeln!(
                out,
                "{name} {q} {how} class={class} anomaly={} scores={} anomaly_scores={}",
                a.anomaly,
                bits(&scores),
                bits(&a.scores)
            )
            .unwrap();
        }
    }
    out
}

/// A training frame: label, frame digest, task time, embedding.
type TrainingFrame = (String, Digest, u32, Embedding);

/// The fixture's training frames embedded as `input`, and its query frames.
fn embedded(dir: &Path, input: Input) -> (Vec<TrainingFrame>, Vec<Embedding>) {
    let frames: Vec<(String, Vec<u8>, u32)> = training_frames()
        .into_iter()
        .map(|(l, n, t)| (l, read(dir, &n), t))
        .collect();
    let refs: Vec<&[u8]> = frames.iter().map(|(_, f, _)| f.as_slice()).collect();
    let train = embedder().embed(&refs, input).unwrap();
    let qframes: Vec<Vec<u8>> = QUERIES.iter().map(|(n, _)| read(dir, n)).collect();
    let qrefs: Vec<&[u8]> = qframes.iter().map(Vec::as_slice).collect();
    let queries = embedder().embed(&qrefs, input).unwrap();
    let train = frames
        .into_iter()
        .zip(train)
        .map(|((l, f, t), e)| (l, Digest::of(&f), t, e))
        .collect();
    (train, queries)
}

/// A classifier trained with `config` on the fixture's frames, as retraining by replay
/// would: each frame embedded as the config says, at its task time.
fn trained(
    config: &SwitcherConfig,
    frames: &[(String, Digest, u32, Embedding)],
) -> TrainedClassifier {
    let examples: Vec<Example<'_>> = frames
        .iter()
        .map(|(l, d, t, e)| Example::new(l, *d, e).at(*t))
        .collect();
    train(config, &examples).unwrap()
}

/// Trains every recorded head on the fixture's frames: (name, classifier), and the
/// query embeddings.
fn train_all(dir: &Path) -> (Vec<(&'static str, TrainedClassifier)>, Vec<Embedding>) {
    let (frames, queries) = embedded(dir, Input::Colour);
    let all = recorded_configs()
        .into_iter()
        .map(|(n, cfg)| (n, trained(&cfg, &frames)))
        .collect();
    (all, queries)
}

/// How far a score may move where this CPU's backbone differs from the recording's in the
/// last bits (a few ULPs of the embeddings make a few ULPs of a score, about 1e-7).
const SCORE_TOLERANCE: f32 = 1e-5;

/// Checks that `got` decides as `want` (lines of [`decisions`]): equal, or — unless `exact`
/// — the same classes and anomaly flags with every score within [`SCORE_TOLERANCE`].
fn assert_decides_as(got: &str, want: &str, exact: bool, what: &str) {
    if exact || got == want {
        assert_eq!(got, want, "{what}");
        return;
    }
    let scores = |field: &str| -> Vec<f32> {
        field
            .split(',')
            .filter(|h| !h.is_empty())
            .map(|h| f32::from_bits(u32::from_str_radix(h, 16).unwrap()))
            .collect()
    };
    assert_eq!(got.lines().count(), want.lines().count(), "{what}");
    for (g, w) in got.lines().zip(want.lines()) {
        for (a, b) in g.split(' ').zip(w.split(' ')) {
            match (a.split_once('='), b.split_once('=')) {
                (Some((k, x)), Some((_, y))) if k.ends_with("scores") => {
                    let (x, y) = (scores(x), scores(y));
                    assert_eq!(x.len(), y.len(), "{what}: {g} / {w}");
                    for (x, y) in x.iter().zip(&y) {
                        assert!((x - y).abs() <= SCORE_TOLERANCE, "{what}: {g} / {w}");
                    }
                }
                _ => assert_eq!(a, b, "{what}: {g} / {w}"),
            }
        }
    }
}

/// The lines of `decisions.txt` of the classifier `name`.
fn recorded_decisions(expected: &str, name: &str) -> String {
    expected
        .lines()
        .filter(|l| l.starts_with(&format!("{name} ")))
        .map(|l| format!("{l}\n"))
        .collect()
}

#[test]
fn switcher_classifiers_recorded_before_the_authors_recipe_rebuild_bit_for_bit_and_decide_as_recorded(
) {
    let dir = fixture_dir();
    let digests = std::fs::read_to_string(dir.join("digests.txt")).unwrap();
    let expected = std::fs::read_to_string(dir.join("decisions.txt")).unwrap();
    let (frames, queries) = embedded(&dir, Input::Colour);
    let mut checked = 0;
    // Whether today's backbone gives the recorded bits: set by the first loaded classifier.
    let mut exact: Option<bool> = None;
    for (line, (name, today)) in digests.lines().zip(recorded_configs()) {
        let (recorded_name, digest) = line.split_once(' ').unwrap();
        assert_eq!(recorded_name, name);
        // The recorded bytes name their own config, which says what to embed and how.
        let file = dir.join(format!("{name}.cls"));
        let config = match std::fs::read(&file) {
            Ok(bytes) => {
                assert_eq!(Digest::of(&bytes).to_hex(), digest, "{name}");
                let loaded = TrainedClassifier::from_bytes(&bytes).unwrap();
                assert_eq!(loaded.to_bytes(), bytes, "{name}: re-encoded");
                let want = recorded_decisions(&expected, name);
                let got = decisions(name, &loaded, &queries);
                let same_bits = *exact.get_or_insert(got == want);
                assert_decides_as(&got, &want, same_bits, &format!("{name}: loaded"));
                *loaded.config()
            }
            // Too large to keep (concat): its config is today's of the same name.
            Err(_) => today,
        };
        assert_eq!(
            (config.input, config.recipe),
            (Input::Colour, Recipe::Ours),
            "{name}"
        );
        let rebuilt = trained(&config, &frames);
        let same_bits = exact.expect("the first recorded classifier has its bytes");
        if same_bits {
            assert_eq!(rebuilt.digest().to_hex(), digest, "{name}: rebuilt");
        }
        let want = recorded_decisions(&expected, name);
        let got = decisions(name, &rebuilt, &queries);
        assert_decides_as(&got, &want, same_bits, &format!("{name}: rebuilt"));
        checked += 1;
    }
    assert_eq!(checked, recorded_configs().len());
    if exact == Some(true) {
        eprintln!("recorded classifiers: {checked} rebuilt bit for bit, decisions as recorded");
    } else {
        eprintln!("recorded classifiers: this CPU's backbone differs from the recording's in the last bits; {checked} decide as recorded, scores within {SCORE_TOLERANCE}");
    }
}

/// Writes the fixture: frames, each classifier's digest (and its bytes, where small), and
/// the decisions. Run by hand, once, on the code the fixture records.
#[test]
#[ignore = "writes tests/fixtures/classifiers-v1; run by hand only"]
fn write_recorded_classifiers_fixture() {
    let dir = fixture_dir();
    std::fs::create_dir_all(&dir).unwrap();
    write_frames(&dir);
    let (trained, queries) = train_all(&dir);
    let mut digests = String::new();
    let mut expected = String::new();
    for (name, c) in &trained {
        writeln!(digests, "{name} {}", c.digest().to_hex()).unwrap();
        let bytes = c.to_bytes();
        if bytes.len() < 200_000 {
            std::fs::write(dir.join(format!("{name}.cls")), &bytes).unwrap();
        }
        expected.push_str(&decisions(name, c, &queries));
    }
    std::fs::write(dir.join("digests.txt"), digests).unwrap();
    std::fs::write(dir.join("decisions.txt"), expected).unwrap();
}
