//! `seeswitch bench switcher`: the Switcher's costs on this machine. Per head, training time
//! on DS-window-sized datasets and inference per query from cached embeddings; the
//! backbone's forward time per image at 1 and 2 intra-op threads (fp32, and int8 when
//! `.ci/setup.sh` made it), set against the bare ONNX Runtime forward of the same session on
//! a ready tensor, so the embedder's own overhead (decode, resize, normalise, copy out)
//! shows as a ratio. Frames are synthetic scenes rendered from a seed.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use seeswitch_digest::Digest;
use seeswitch_switcher::agreement::{self, AgreementSet, MIN_AGREEMENT};
use seeswitch_switcher::embed::{input_tensor, preprocess};
use seeswitch_switcher::synth::{board_scene, png, render};
use seeswitch_switcher::{
    train, AttnConfig, Embedder, EmbedderConfig, Embedding, EmbeddingCache, Example, Gating, Input,
    Method, Reduce, Switcher, SwitcherConfig, PAPER_ATTN_KEEP,
};
use serde_json::{json, Map, Value};

use crate::by_input::ByInput;

/// Options of `bench switcher`.
#[derive(clap::Args)]
pub struct SwitcherBenchArgs {
    /// Print the figures as one JSON object on the last line.
    #[arg(long)]
    pub json: bool,
    /// Fewer repetitions and MIL epochs. MIL trains for 100 epochs (20 with --quick), not the
    /// paper's 1000: full-batch epochs cost the same each, so the figures give the time per
    /// epoch and the 1000-epoch time projected from it.
    #[arg(long)]
    pub quick: bool,
}

/// Frames per class: a DS window of e = 10 (11 timesteps).
const WINDOW: usize = 11;

fn frame(class: usize, t: f32) -> Vec<u8> {
    png(&render(320, 240, Some(77), &board_scene(5, class, t)))
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Labels of the three DS-window classes.
const LABELS: [&str; 3] = ["part-a", "part-b", "part-c"];

/// Runs the Switcher benchmark, with the model and library the binary finds (as `doctor`
/// reports them), also outside cargo.
pub fn run(args: SwitcherBenchArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    let base = (host.load_embedder)(1)
        .context("loading the DINOv2 backbone")?
        .config()
        .clone();
    let reps = if args.quick { 5 } else { 20 };
    let variants = model_variants(&base);
    let backbone = measure_backbone(&base, &variants, reps)?;
    let window = WindowFrames::embed(&base)?;
    let heads = head_configs(args.quick);
    let head_figs = measure_heads(&heads, &window, args.quick)?;
    let int8_agreement = match variants.get(1) {
        Some((_, model)) => Some(int8_agreement(
            &window.embedder,
            model,
            &window.frames,
            &window.queries_bytes,
            &LABELS,
        )?),
        None => None,
    };

    let stats = window.cache.stats();
    if args.json {
        let all = json!({
            "bench": "switcher",
            "quick": args.quick,
            "frames_per_class": WINDOW,
            "backbone_ms_per_image": backbone,
            "heads": head_figs,
            "int8_agreement": int8_agreement,
            "cache": {"computed": stats.computed, "memory_hits": stats.memory_hits, "disk_hits": stats.disk_hits},
        });
        println!("{all}");
    }
    Ok(())
}

/// The backbones to time: fp32, and its int8 sibling where `.ci/setup.sh` made it.
fn model_variants(base: &EmbedderConfig) -> Vec<(&'static str, PathBuf)> {
    let mut variants = vec![("fp32", base.model.clone())];
    let int8 = int8_sibling(&base.model);
    if int8.is_file() {
        variants.push(("int8", int8));
    } else {
        eprintln!(
            "bench switcher: no {} (made by .ci/setup.sh); int8 skipped",
            int8.display()
        );
    }
    variants
}

/// Median times of one backbone session on one image, in ms.
struct BackboneTimes {
    /// Decode, resize and normalise.
    preprocess: f64,
    /// The embedder's whole path, encoded frame to embedding.
    embed: f64,
    /// ONNX Runtime's forward alone, on a ready tensor.
    bare: f64,
}

/// Times every backbone variant at 1 and 2 intra-op threads, prints the table and returns
/// the figures by variant and thread count.
fn measure_backbone(
    base: &EmbedderConfig,
    variants: &[(&str, PathBuf)],
    reps: usize,
) -> anyhow::Result<Map<String, Value>> {
    let probe = frame(0, 0.0);
    let mut backbone = Map::new();
    println!("backbone forward, ms per image (median of {reps}):");
    println!(
        "{:<6} {:>7} {:>11} {:>10} {:>12} {:>8}",
        "model", "threads", "preprocess", "embed", "bare ORT", "ratio"
    );
    for (name, model) in variants {
        let mut per_threads = Map::new();
        for threads in [1usize, 2] {
            eprintln!("bench switcher: {name} backbone at {threads} thread(s)…");
            let e = Embedder::new(EmbedderConfig {
                model: model.clone(),
                intra_threads: threads,
                ..base.clone()
            })?;
            let BackboneTimes {
                preprocess: pre,
                embed: emb,
                bare,
            } = time_backbone(&e, &probe, reps)?;
            println!(
                "{name:<6} {threads:>7} {pre:>11.2} {emb:>10.2} {bare:>12.2} {:>8.3}",
                emb / bare
            );
            per_threads.insert(
                format!("threads_{threads}"),
                json!({"preprocess_ms": pre, "embed_ms": emb, "bare_forward_ms": bare, "embed_over_bare": emb / bare}),
            );
        }
        backbone.insert((*name).to_string(), Value::Object(per_threads));
    }
    Ok(backbone)
}

/// After two warm-up rounds, the medians over `reps` of preprocessing, embedding and the
/// bare forward of `probe` through `e`.
fn time_backbone(e: &Embedder, probe: &[u8], reps: usize) -> anyhow::Result<BackboneTimes> {
    // The served default's input (`contrast`); the gray one costs the same but a byte pass.
    let input = preprocess(probe, Input::Colour)?;
    let tensor = input_tensor(&input, 1)?;
    for _ in 0..2 {
        e.forward_only(&tensor)?;
        e.embed(&[probe], Input::Colour)?;
    }
    let (mut pre, mut emb, mut bare) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        let t = Instant::now();
        preprocess(probe, Input::Colour)?;
        pre.push(ms(t));
        let t = Instant::now();
        e.embed(&[probe], Input::Colour)?;
        emb.push(ms(t));
        let t = Instant::now();
        e.forward_only(&tensor)?;
        bare.push(ms(t));
    }
    Ok(BackboneTimes {
        preprocess: median(pre),
        embed: median(emb),
        bare: median(bare),
    })
}

/// The DS-window datasets, embedded once through the cache (as retraining would find them).
struct WindowFrames {
    /// Per input, the training embeddings, one per entry of `frames`.
    embedded: ByInput<Vec<Arc<Embedding>>>,
    /// Per input, the held-out embeddings, four per class, one per entry of `queries_bytes`.
    queries: ByInput<Vec<Arc<Embedding>>>,
    /// `WINDOW` frames per class, with their class.
    frames: Vec<(usize, Vec<u8>)>,
    /// Four held-out views per class, class by class.
    queries_bytes: Vec<Vec<u8>>,
    /// The cache the embeddings went through.
    cache: EmbeddingCache,
    /// The folder holding the cache's files (removed after the cache is dropped).
    _dir: tempfile::TempDir,
    /// The fp32 backbone at 2 threads.
    embedder: Embedder,
}

impl WindowFrames {
    /// Renders three classes' DS-window frames and held-out views and embeds them.
    fn embed(base: &EmbedderConfig) -> anyhow::Result<Self> {
        eprintln!("bench switcher: embedding the DS-window frames…");
        let embedder = Embedder::new(EmbedderConfig {
            intra_threads: 2,
            ..base.clone()
        })?;
        let dir = tempfile::tempdir()?;
        let cache = EmbeddingCache::open(dir.path().join("embeddings"), 256)?;
        let classes = LABELS.len();
        let mut frames = Vec::new();
        for c in 0..classes {
            for t in 0..WINDOW {
                frames.push((c, frame(c, t as f32)));
            }
        }
        let queries_bytes: Vec<Vec<u8>> = (0..classes)
            .flat_map(|c| (0..4).map(move |i| frame(c, i as f32 * 3.0 + 0.5)))
            .collect();
        let refs: Vec<&[u8]> = frames.iter().map(|(_, f)| f.as_slice()).collect();
        let qrefs: Vec<&[u8]> = queries_bytes.iter().map(Vec::as_slice).collect();
        let (mut embedded, mut queries) = (ByInput::new(), ByInput::new());
        for input in Input::ALL {
            embedded.insert(input, cache.embed_frames(&embedder, &refs, input)?);
            queries.insert(input, cache.embed_frames(&embedder, &qrefs, input)?);
        }
        Ok(Self {
            embedded,
            queries,
            frames,
            queries_bytes,
            cache,
            _dir: dir,
            embedder,
        })
    }
}

/// The heads to time, by name: the paper's prototype heads, the attention variants and MIL
/// (100 epochs, 20 with `quick`) as the authors run them, and our `contrast`.
fn head_configs(quick: bool) -> Vec<(String, SwitcherConfig)> {
    let with = SwitcherConfig::paper;
    let mut heads = vec![
        ("mean".to_string(), with(Method::Mean)),
        ("concat".to_string(), with(Method::Concat)),
        ("contrast".to_string(), with(Method::Contrast)),
    ];
    heads.extend(attn_heads());
    let mut mil = with(Method::Mil);
    mil.mil.epochs = if quick { 20 } else { 100 };
    heads.push(("mil".to_string(), mil));
    heads
}

/// The paper's attention head at each gating (hard, soft) and reduction (mean, max), keeping
/// [`PAPER_ATTN_KEEP`].
fn attn_heads() -> Vec<(String, SwitcherConfig)> {
    let mut heads = Vec::new();
    for gating in [Gating::Hard, Gating::Soft] {
        for reduce in [Reduce::Mean, Reduce::Max] {
            let name = format!(
                "attn_{}_{}",
                if gating == Gating::Hard {
                    "hard"
                } else {
                    "soft"
                },
                if reduce == Reduce::Mean {
                    "mean"
                } else {
                    "max"
                }
            );
            heads.push((
                name,
                SwitcherConfig {
                    attn: AttnConfig {
                        gating,
                        reduce,
                        attn_keep: PAPER_ATTN_KEEP,
                    },
                    ..SwitcherConfig::paper(Method::Attn)
                },
            ));
        }
    }
    heads
}

/// Trains and queries every head on 2 and 3 classes, prints the table and returns the
/// figures by head and class count.
fn measure_heads(
    heads: &[(String, SwitcherConfig)],
    window: &WindowFrames,
    quick: bool,
) -> anyhow::Result<Map<String, Value>> {
    let mut head_figs = Map::new();
    println!("heads ({WINDOW} frames per class; inference per query on cached embeddings):");
    println!(
        "{:<15} {:>7} {:>12} {:>12} {:>10}",
        "head", "classes", "train ms", "infer ms", "held-out"
    );
    for (name, cfg) in heads {
        let mut per_classes = Map::new();
        for n_classes in [2usize, 3] {
            let fig = measure_head(name, cfg, window, n_classes, quick)?;
            per_classes.insert(format!("classes_{n_classes}"), fig);
        }
        head_figs.insert(name.clone(), Value::Object(per_classes));
    }
    Ok(head_figs)
}

/// One head on the first `n_classes` classes: median training time (one run for MIL, else
/// 10, 3 with `quick`), inference time per held-out query and held-out accuracy; printed
/// as a table row and returned as its figures.
fn measure_head(
    name: &str,
    cfg: &SwitcherConfig,
    window: &WindowFrames,
    n_classes: usize,
    quick: bool,
) -> anyhow::Result<Value> {
    let ex: Vec<Example<'_>> = window
        .frames
        .iter()
        .zip(window.embedded.get(cfg.input))
        .filter(|((c, _), _)| *c < n_classes)
        .map(|((c, f), e)| Example::new(LABELS[*c], Digest::of(f), e))
        .collect();
    let runs = if cfg.method == Method::Mil {
        1
    } else if quick {
        3
    } else {
        10
    };
    eprintln!("bench switcher: training {name} on {n_classes} classes ({runs} run(s))…");
    let mut times = Vec::new();
    let mut trained = None;
    for _ in 0..runs {
        let t = Instant::now();
        trained = Some(train(cfg, &ex)?);
        times.push(ms(t));
    }
    let trained = trained.context("no training run")?;
    let switcher = Switcher::new(trained, 0..=WINDOW as u64);
    let queries = window.queries.get(cfg.input);
    let (infer, acc) = held_out(&switcher, queries, n_classes)?;
    let train_ms = median(times);
    println!("{name:<15} {n_classes:>7} {train_ms:>12.2} {infer:>12.4} {acc:>10.2}");
    let mut fig = json!({"train_ms": train_ms, "infer_ms": infer, "held_out_accuracy": acc});
    if cfg.method == Method::Mil {
        add_mil_epochs(&mut fig, cfg, train_ms, n_classes);
    }
    Ok(fig)
}

/// Inference time per query (ms, over five rounds) and accuracy of `switcher` on the
/// held-out views of the first `n_classes` classes.
fn held_out(
    switcher: &Switcher,
    queries: &[Arc<Embedding>],
    n_classes: usize,
) -> anyhow::Result<(f64, f64)> {
    let qs: Vec<_> = queries
        .iter()
        .enumerate()
        .filter(|(i, _)| i / 4 < n_classes)
        .collect();
    let t = Instant::now();
    let mut correct = 0;
    let rounds = 5;
    for _ in 0..rounds {
        correct = 0;
        for (i, q) in &qs {
            let d = switcher.decide(q, 5)?;
            correct +=
                usize::from(d.successor.as_ref().map(|s| s.label.as_str()) == Some(LABELS[i / 4]));
        }
    }
    let infer = ms(t) / (rounds * qs.len()) as f64;
    Ok((infer, correct as f64 / qs.len() as f64))
}

/// MIL's epoch count, time per epoch and the 1000-epoch time projected from it, added to
/// its figures and printed under its row.
fn add_mil_epochs(fig: &mut Value, cfg: &SwitcherConfig, train_ms: f64, n_classes: usize) {
    fig["epochs"] = json!(cfg.mil.epochs);
    let per_epoch = train_ms / cfg.mil.epochs as f64;
    fig["train_ms_per_epoch"] = json!(per_epoch);
    fig["train_ms_1000_epochs_projected"] = json!(per_epoch * 1000.0);
    println!(
        "{:<15} {n_classes:>7} {:>12.0} (1000 epochs, projected from {})",
        "",
        per_epoch * 1000.0,
        cfg.mil.epochs
    );
}

/// Agreement of every prototype head's decisions, fp32 backbone against int8, on the
/// DS-window frames (training), the held-out views and a scene no class shows (queries);
/// whether [`agreement::qualify`] would let int8 be used.
fn int8_agreement(
    fp32: &Embedder,
    int8_model: &std::path::Path,
    frames: &[(usize, Vec<u8>)],
    held_out: &[Vec<u8>],
    labels: &[&str],
) -> anyhow::Result<Value> {
    eprintln!("bench switcher: decisions fp32 vs int8…");
    // A board no class was taught on: the anomaly verdicts must agree too.
    let foreign: Vec<Vec<u8>> = (0..3)
        .flat_map(|c| (0..4).map(move |i| (c, i as f32 * 2.5)))
        .map(|(c, t)| png(&render(320, 240, Some(78), &board_scene(11, c, t))))
        .collect();
    let train: Vec<(&str, &[u8])> = frames
        .iter()
        .map(|(c, f)| (labels[*c], f.as_slice()))
        .collect();
    let queries: Vec<&[u8]> = held_out.iter().chain(&foreign).map(Vec::as_slice).collect();
    let set = AgreementSet {
        train: &train,
        queries: &queries,
        t: 5,
    };
    let int8 = Embedder::new(EmbedderConfig {
        model: int8_model.to_path_buf(),
        ..fp32.config().clone()
    })?;
    let mut figs = Map::new();
    println!(
        "int8 vs fp32 decisions ({} queries, {} of them a foreign scene):",
        queries.len(),
        foreign.len()
    );
    let heads = [
        ("attn_hard_mean", Method::Attn, Gating::Hard),
        ("attn_soft_mean", Method::Attn, Gating::Soft),
        ("mean", Method::Mean, Gating::Hard),
    ];
    let configs: Vec<SwitcherConfig> = heads
        .iter()
        .map(|&(_, method, gating)| {
            let mut c = SwitcherConfig::paper(method);
            c.attn.gating = gating;
            c
        })
        .collect();
    let agreements = agreement::decision_agreement(fp32, &int8, &configs, &set)?;
    for ((name, _, _), a) in heads.iter().zip(&agreements) {
        let used = a.admit(int8_model, MIN_AGREEMENT).is_ok();
        println!(
            "  {name:<15} agree {:>3}/{:<3} ({:.3}; successor differs {}, anomaly differs {}): int8 {}",
            a.agreeing,
            a.queries,
            a.rate(),
            a.successor_differs,
            a.anomaly_differs,
            if used { "usable" } else { "refused" }
        );
        figs.insert(
            name.to_string(),
            json!({"queries": a.queries, "agreeing": a.agreeing, "rate": a.rate(),
                   "successor_differs": a.successor_differs, "anomaly_differs": a.anomaly_differs,
                   "min_agreement": MIN_AGREEMENT, "int8_used": used}),
        );
    }
    Ok(Value::Object(figs))
}

/// `…/dinov2_vits14.onnx` → `…/dinov2_vits14_int8.onnx`, where `.ci/setup.sh` puts it.
fn int8_sibling(model: &std::path::Path) -> PathBuf {
    let stem = model
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    model.with_file_name(format!("{stem}_int8.onnx"))
}
