//! The paper's heads decide as the authors' code does, frame for frame, on
//! `tests/fixtures/authors-parity/` (a copy of `shared/fixtures/authors-parity/`; its README
//! gives the rules and the tolerance): the authors' `dino_model.py`, run unchanged on 40
//! training and 40 test frames of our simulator with our ONNX backbone in place of theirs.
//!
//! For every entry of `expected.json`'s `heads`: the grayscale bytes hash as theirs, the
//! thresholds and every frame's logits are within the tolerance, and every test frame gets
//! their label, ungated and gated (a decision within the tolerance of its boundary, which
//! the fixture marks fragile, may go either way).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use seeswitch_digest::Digest;
use seeswitch_switcher::{
    authors, train, AttnConfig, Embedder, Embedding, Example, Gating, Input, Method, Reduce,
    SwitcherConfig, TrainedClassifier,
};
use serde_json::Value;
use sha2::{Digest as _, Sha256};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/authors-parity")
}

fn str_of<'a>(v: &'a Value, key: &str) -> &'a str {
    v[key]
        .as_str()
        .unwrap_or_else(|| panic!("{key} is not a string"))
}

fn f32s(v: &Value) -> Vec<f32> {
    let list = v.as_array().expect("a list of numbers");
    list.iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

/// The config of one fixture head: the paper head with the entry's input and arguments.
fn config_of(head: &Value) -> SwitcherConfig {
    let kwargs = &head["authors_kwargs"];
    let method = match str_of(head, "authors_class") {
        "DINOFeaturePresence" => Method::Mean,
        "DINOFeaturePresenceConcat" => Method::Concat,
        "DINOFeaturePresenceAttnGated" => Method::Attn,
        other => panic!("no head for the authors' class {other}"),
    };
    let mut config = SwitcherConfig::paper(method);
    if method == Method::Attn {
        config.attn = AttnConfig {
            gating: match str_of(kwargs, "attn_mode") {
                "hard" => Gating::Hard,
                _ => Gating::Soft,
            },
            reduce: match str_of(kwargs, "head_reduce") {
                "mean" => Reduce::Mean,
                _ => Reduce::Max,
            },
            attn_keep: kwargs["attn_keep"].as_f64().unwrap(),
        };
    }
    config.percentile_keep = head["percentile_keep"].as_f64().unwrap();
    config.input = match str_of(head, "input") {
        "gray" => Input::Gray,
        "colour" => Input::Colour,
        other => panic!("input {other}"),
    };
    config
}

/// Every frame of the fixture: file name → (truth, PNG bytes), its hashes checked.
fn frames(expected: &Value) -> BTreeMap<String, (String, Vec<u8>)> {
    let mut out = BTreeMap::new();
    for f in expected["frames"].as_array().unwrap() {
        let file = str_of(f, "file");
        let png = std::fs::read(fixture().join(file)).unwrap();
        assert_eq!(Digest::of(&png).to_hex(), str_of(f, "png_blake3"), "{file}");
        let rgb = image::load_from_memory(&png).unwrap().to_rgb8();
        let gray: Vec<u8> = rgb.pixels().map(|p| authors::luma(p.0)).collect();
        let sha = Sha256::digest(&gray);
        let hex: String = sha.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, str_of(f, "gray_u8_sha256"), "{file}: grayscale bytes");
        out.insert(file.to_string(), (str_of(f, "truth").to_string(), png));
    }
    out
}

/// Every frame embedded as `input`, by file name.
fn embed_all(
    embedder: &Embedder,
    frames: &BTreeMap<String, (String, Vec<u8>)>,
    input: Input,
) -> BTreeMap<String, Embedding> {
    let refs: Vec<&[u8]> = frames.values().map(|(_, png)| png.as_slice()).collect();
    let embedded = embedder.embed(&refs, input).unwrap();
    frames.keys().cloned().zip(embedded).collect()
}

/// What one head must reproduce.
struct Check<'a> {
    head: &'a Value,
    name: String,
    classifier: TrainedClassifier,
    /// Our class index of each of the authors' classes (theirs are in `class_order`).
    ours: Vec<usize>,
    tolerance: f32,
}

impl Check<'_> {
    /// Our scores in the authors' class order.
    fn in_their_order(&self, scores: &[f32]) -> Vec<f32> {
        self.ours.iter().map(|&i| scores[i]).collect()
    }

    fn close(&self, what: &str, ours: &[f32], theirs: &[f32]) {
        assert_eq!(ours.len(), theirs.len(), "{}: {what}", self.name);
        for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
            assert!(
                (a - b).abs() <= self.tolerance,
                "{}: {what}[{i}] is {a}, the authors' {b}",
                self.name
            );
        }
    }

    fn thresholds(&self) {
        let ours = self.in_their_order(&self.classifier.metrics().thresholds);
        self.close("thresholds", &ours, &f32s(&self.head["thresholds"]));
    }

    /// Every training frame's logits, and every test frame's logits and labels.
    fn frames(&self, embeddings: &BTreeMap<String, Embedding>) {
        for f in self.head["train_frames"].as_array().unwrap() {
            let (_, scores, _) = self
                .classifier
                .assess(&embeddings[str_of(f, "file")])
                .unwrap();
            let what = format!("logits of {}", str_of(f, "file"));
            self.close(&what, &self.in_their_order(&scores), &f32s(&f["logits"]));
        }
        for f in self.head["test_frames"].as_array().unwrap() {
            let file = str_of(f, "file");
            let (class, scores, anomaly) = self.classifier.assess(&embeddings[file]).unwrap();
            let what = format!("logits of {file}");
            self.close(&what, &self.in_their_order(&scores), &f32s(&f["logits"]));
            let label = self.classifier.labels()[class].as_str();
            if !f["fragile_argmax"].as_bool().unwrap() {
                assert_eq!(label, str_of(f, "predicted"), "{}: {file}", self.name);
            }
            let gated = if anomaly.anomaly { "anomaly" } else { label };
            if !f["fragile_gate"].as_bool().unwrap() {
                assert_eq!(
                    gated,
                    str_of(f, "predicted_gated"),
                    "{}: {file} gated",
                    self.name
                );
            }
            if let Some(kept) = f["kept_patches"].as_u64() {
                let cfg = self.classifier.config();
                let w = authors::attention_weights(&cfg.attn, &embeddings[file]);
                let n = w.iter().filter(|x| **x > 0.0).count();
                assert_eq!(n as u64, kept, "{}: {file} kept patches", self.name);
            }
        }
    }
}

#[test]
fn authors_parity_every_paper_head_decides_as_the_authors_code() {
    let text = std::fs::read_to_string(fixture().join("expected.json")).unwrap();
    let expected: Value = serde_json::from_str(&text).unwrap();
    let frames = frames(&expected);
    let embedder = Embedder::from_env(2)
        .unwrap_or_else(|e| panic!("the parity test needs the real backbone: {e}"));
    let gray = embed_all(&embedder, &frames, Input::Gray);
    let colour = embed_all(&embedder, &frames, Input::Colour);
    let tolerance = expected["tolerance"]["logit_abs"].as_f64().unwrap() as f32;
    let threshold_tolerance = expected["tolerance"]["threshold_abs"].as_f64().unwrap() as f32;
    assert_eq!(tolerance, threshold_tolerance, "one tolerance checks both");
    let order: Vec<&str> = expected["class_order"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let heads = expected["heads"].as_array().unwrap();
    for head in heads {
        let config = config_of(head);
        let name = format!("{} ({})", str_of(head, "head"), str_of(head, "input"));
        let embeddings = match config.input {
            Input::Gray => &gray,
            Input::Colour => &colour,
        };
        let examples: Vec<Example<'_>> = frames
            .iter()
            .filter(|(file, _)| file.starts_with("train/"))
            .map(|(file, (truth, png))| Example::new(truth, Digest::of(png), &embeddings[file]))
            .collect();
        assert_eq!(
            examples.len(),
            head["train_frames"].as_array().unwrap().len()
        );
        let classifier = train(&config, &examples).unwrap();
        let labels = classifier.labels();
        let ours = order
            .iter()
            .map(|c| labels.iter().position(|l| l == c).unwrap())
            .collect();
        let check = Check {
            head,
            name,
            classifier,
            ours,
            tolerance,
        };
        check.thresholds();
        check.frames(embeddings);
    }
    println!("authors-parity: {} heads reproduced", heads.len());
    assert_eq!(heads.len(), 9);
}
