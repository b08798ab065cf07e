//! `seeswitch eval growing-classes`: the paper's controlled experiment (Sec. V-A). The 8 board
//! states (door open/closed × peg at `l_A`/absent × probe at `l_B`/absent) are put in a
//! seeded order; for k = 2..8 the first k compete. Each state has one demonstration (the
//! look over the board, on the nominal scene) and N test executions (the demonstration
//! replayed on a fresh scene, its camera re-seated by about a pixel as a real repeat's is,
//! optionally with distractors, lighting and more camera jitter). The frames of the decision
//! state's dwell train every head; each test frame is one decision.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use crate::baseline::{AegpClassifier, AegpConfig, KeypointClassifier, KeypointConfig};
use anyhow::Context;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use seeswitch_digest::Digest;
use seeswitch_sim::dataset::{controlled_states, replay};
use seeswitch_sim::{
    contact_sheet, BoardState, Demonstrator, NoiseConfig, RgbImage, SceneConfig, Sim,
    VariationConfig,
};
use seeswitch_switcher::synth::png;
use seeswitch_switcher::{
    train, AttnConfig, Embedder, Embedding, EmbeddingCache, Example, Gating, Input, Method, Reduce,
    SwitcherConfig, PAPER_ATTN_KEEP,
};
use serde::Serialize;

use super::{bar, write_json};
use crate::by_input::{inputs_read, ByInput};

/// Frames of the dwell at the inspection pose (1 s at 20 Hz): the decision state's window.
const DWELL: usize = 20;

/// The default `--repeat-jitter`, metres.
pub const REPEAT_JITTER: f64 = 0.0004;

/// Options of `eval growing-classes`.
#[derive(clap::Args, Debug)]
pub struct GrowingArgs {
    /// Seed of the class order, the scenes, the demonstrator and every head.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Test executions per class (the paper: 5).
    #[arg(long, default_value_t = 5)]
    pub executions: usize,
    /// Output folder (created): `growing-classes.json`, `growing-classes.png`, `states.png`.
    #[arg(long)]
    pub out: PathBuf,
    /// Distractor objects on the test executions' scenes.
    #[arg(long, default_value_t = 0)]
    pub distractors: usize,
    /// Vary the lighting of the test executions.
    #[arg(long)]
    pub lighting: bool,
    /// Camera-mount jitter of the test executions, metres (rotation 10× this, radians).
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// The jitter every test execution gets at least, so that repeats differ as real ones
    /// do: the default re-seats the camera by up to 0.4 mm and turns it by up to 0.004 rad
    /// a axis (at the eye camera's 58° over 224 px, 0.9 px). 0: the demonstration's exact
    /// path, so the test executions of a state are copies of one another.
    #[arg(long, default_value_t = REPEAT_JITTER)]
    pub repeat_jitter: f64,
    /// Frames taken from each recording's decision window, evenly spaced (2..=20).
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Fewest competing classes.
    #[arg(long, default_value_t = 2)]
    pub min_classes: usize,
    /// Most competing classes.
    #[arg(long, default_value_t = 8)]
    pub max_classes: usize,
    /// Heads to evaluate, comma separated (default: all; see `--help` of `eval`).
    #[arg(long, value_delimiter = ',')]
    pub heads: Vec<String>,
    /// Epochs of the MIL head (the reference's 1000 take minutes per class count here).
    #[arg(long, default_value_t = 1000)]
    pub mil_epochs: usize,
    /// Epochs of the AEGP baseline's autoencoder.
    #[arg(long, default_value_t = AegpConfig::default().autoencoder.epochs)]
    pub aegp_epochs: usize,
    /// Embedding cache folder (default: OUT/embeddings); share it between runs.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// ONNX Runtime intra-op threads of the backbone.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

/// A head under evaluation: a Switcher config, or one of the baselines.
#[derive(Clone, Debug)]
enum Head {
    /// A Switcher head; `aligned`: decided as execution decides, time-aligned
    /// ([`SwitcherConfig::time_align`]) with each frame's position in the dwell window as its
    /// time (the same for every state: every look takes the same path).
    Switcher {
        config: SwitcherConfig,
        aligned: bool,
    },
    Keypoint,
    Aegp(AegpConfig),
}

/// Every head by name, in table order: the paper's heads as the authors' code runs them
/// (gray input, their maths: `mean`, `concat`, `attn` in its four gating × reduction
/// variants at keep 0.4, MIL); named options that are not the paper's (`-colour`: the colour
/// input; `-0.2`: the authors' class default keep; `@t`: time-aligned decisions); our
/// `contrast`; the keypoint and AEGP baselines.
fn all_heads(seed: u64, mil_epochs: usize, aegp_epochs: usize) -> Vec<(String, Head)> {
    let switcher = |config: SwitcherConfig, aligned: bool| {
        let mut config = SwitcherConfig { seed, ..config };
        config.mil.epochs = mil_epochs;
        if aligned {
            config.time_align = Some(seeswitch_switcher::config::DEFAULT_TIME_ALIGN);
        }
        Head::Switcher { config, aligned }
    };
    let attn = |gating, reduce| SwitcherConfig {
        attn: AttnConfig {
            gating,
            reduce,
            attn_keep: PAPER_ATTN_KEEP,
        },
        ..SwitcherConfig::paper(Method::Attn)
    };
    let paper = |m| switcher(SwitcherConfig::paper(m), false);
    let mut v: Vec<(String, Head)> = vec![
        ("mean".into(), paper(Method::Mean)),
        ("concat".into(), paper(Method::Concat)),
    ];
    for (g, gn) in [(Gating::Hard, "hard"), (Gating::Soft, "soft")] {
        for (r, rn) in [(Reduce::Mean, "mean"), (Reduce::Max, "max")] {
            v.push((format!("attn-{gn}-{rn}"), switcher(attn(g, r), false)));
        }
    }
    v.push(("mil".into(), paper(Method::Mil)));
    let hard_mean = attn(Gating::Hard, Reduce::Mean);
    let colour = SwitcherConfig {
        input: Input::Colour,
        ..hard_mean
    };
    let keep_02 = SwitcherConfig {
        attn: AttnConfig {
            attn_keep: 0.2,
            ..hard_mean.attn
        },
        ..hard_mean
    };
    v.push(("attn-hard-mean-colour".into(), switcher(colour, false)));
    v.push(("attn-hard-mean-0.2".into(), switcher(keep_02, false)));
    // The time-aligned decisions of execution, beside the paper's whole-window prototypes.
    v.push((
        "mean@t".into(),
        switcher(SwitcherConfig::paper(Method::Mean), true),
    ));
    v.push((
        "concat@t".into(),
        switcher(SwitcherConfig::paper(Method::Concat), true),
    ));
    v.push(("attn-hard-mean@t".into(), switcher(hard_mean, true)));
    v.push((
        "contrast".into(),
        switcher(SwitcherConfig::default(), false),
    ));
    v.push((
        "contrast@t".into(),
        switcher(SwitcherConfig::default(), true),
    ));
    v.push(("keypoint".into(), Head::Keypoint));
    let mut aegp = AegpConfig::default();
    aegp.autoencoder.seed = seed;
    aegp.autoencoder.epochs = aegp_epochs;
    v.push(("aegp".into(), Head::Aegp(aegp)));
    v
}

/// The name of the label-shuffled control (the `mean` head trained on permuted labels).
const SHUFFLED: &str = "mean-shuffled";

/// Embeddings of a sequence of frames, per input the heads read.
type Embedded = ByInput<Vec<Arc<Embedding>>>;

/// One recording's decision-window frames.
struct Frames {
    images: Vec<RgbImage>,
    /// Per input the heads read, the frames' embeddings.
    embeddings: Embedded,
    digests: Vec<Digest>,
}

/// One board state's data.
struct State {
    name: String,
    demo: Frames,
    executions: Vec<Frames>,
}

/// One state's recorded frames, before embedding.
struct Recorded {
    name: String,
    demo: Vec<RgbImage>,
    executions: Vec<Vec<RgbImage>>,
}

/// Predicts the class (an index into the competing states) of a test recording's frame.
type Predictor = Box<dyn Fn(&Frames, usize) -> anyhow::Result<usize>>;

/// One class's counts.
#[derive(Serialize, Debug, Clone)]
struct ClassResult {
    state: String,
    correct_frames: usize,
    frames: usize,
    successful_executions: usize,
    executions: usize,
    /// How many of its test frames were given each competing class, in the order of the
    /// head's classes (this class's entry is `correct_frames`): its row of the confusion
    /// matrix, to see which classes it is mistaken for.
    predicted: Vec<usize>,
}

/// One head at one class count.
#[derive(Serialize, Debug, Clone)]
struct HeadResult {
    head: String,
    classes: usize,
    /// Fraction of test frames assigned their own class.
    frame_accuracy: f64,
    /// Fraction of test executions most of whose frames were assigned their own class.
    execution_success: f64,
    per_class: Vec<ClassResult>,
    train_ms: f64,
}

#[derive(Serialize)]
struct Report {
    seed: u64,
    executions: usize,
    frames_per_window: usize,
    mil_epochs: usize,
    aegp_epochs: usize,
    test_variation: VariationConfig,
    /// The seeded class order: k classes are the first k.
    order: Vec<String>,
    results: Vec<HeadResult>,
    embedded_frames: u64,
    wall_s: f64,
}

/// Indices of `n` frames evenly spaced inside the dwell that ends at `len`.
fn window_indices(len: usize, n: usize) -> Vec<usize> {
    let start = len.saturating_sub(DWELL);
    (0..n).map(|j| start + (j + 1) * DWELL / (n + 1)).collect()
}

/// Records every state's demonstration and test executions (frames only).
fn record(
    a: &GrowingArgs,
    states: &[BoardState],
    test_variation: &VariationConfig,
) -> anyhow::Result<Vec<Recorded>> {
    let pb = bar((states.len() * (1 + a.executions)) as u64, "recording");
    let mut out = Vec::new();
    for (si, board) in states.iter().enumerate() {
        let scene = |k: usize, variation: VariationConfig| SceneConfig {
            seed: a
                .seed
                .wrapping_mul(1000)
                .wrapping_add((si * 100 + k) as u64),
            board: *board,
            variation,
            fr3_dir: None,
            cable: None,
        };
        let mut sim = Sim::new(&scene(0, VariationConfig::default()))
            .with_context(|| format!("building the scene of {}", board.name()))?;
        let mut demo = Demonstrator::new(a.seed.wrapping_add(si as u64), NoiseConfig::default());
        let look = demo.look_over_board(&mut sim)?;
        let idx = window_indices(look.len(), a.frames);
        let pick = |s: &[seeswitch_sim::SimSample]| -> Vec<RgbImage> {
            idx.iter().map(|&i| s[i].frame.clone()).collect()
        };
        let demo_frames = pick(&look);
        pb.inc(1);
        let mut execs = Vec::new();
        for k in 1..=a.executions {
            let mut sim = Sim::new(&scene(k, test_variation.clone()))?;
            let run = replay(&mut sim, &look)?;
            execs.push(pick(&run));
            pb.inc(1);
        }
        out.push(Recorded {
            name: board.name(),
            demo: demo_frames,
            executions: execs,
        });
    }
    pb.finish_and_clear();
    Ok(out)
}

/// Embeds every frame as each of `inputs` through the cache, in batches (each frame encoded
/// once), showing progress: the embeddings per input, and the frames' digests.
fn embed_all(
    cache: &EmbeddingCache,
    embedder: &Embedder,
    images: &[&RgbImage],
    inputs: &[Input],
) -> anyhow::Result<(Embedded, Vec<Digest>)> {
    let pb = bar(images.len() as u64, "embedding");
    let mut embeddings = ByInput::new();
    for &input in inputs {
        embeddings.insert(input, Vec::with_capacity(images.len()));
    }
    let mut digests = Vec::with_capacity(images.len());
    for chunk in images.chunks(8) {
        let encoded: Vec<Vec<u8>> = chunk.iter().map(|i| png(i)).collect();
        let refs: Vec<&[u8]> = encoded.iter().map(Vec::as_slice).collect();
        for (input, e) in embeddings.iter_mut() {
            e.extend(cache.embed_frames(embedder, &refs, input)?);
        }
        digests.extend(encoded.iter().map(|e| Digest::of(e)));
        pb.inc(chunk.len() as u64);
    }
    pb.finish_and_clear();
    Ok((embeddings, digests))
}

/// Scores one head on the first `k` states of `states`.
fn evaluate(
    name: &str,
    head: &Head,
    states: &[&State],
    shuffle_seed: Option<u64>,
) -> anyhow::Result<HeadResult> {
    let started = Instant::now();
    let k = states.len();
    let predict = predictor(name, head, states, shuffle_seed)?;
    let mut per_class = Vec::with_capacity(k);
    for (truth, s) in states.iter().enumerate() {
        per_class.push(score_class(&predict, truth, s, k)?);
    }
    let ratio = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    let sum = |f: fn(&ClassResult) -> usize| per_class.iter().map(f).sum::<usize>();
    Ok(HeadResult {
        head: name.to_string(),
        classes: k,
        frame_accuracy: ratio(sum(|c| c.correct_frames), sum(|c| c.frames)),
        execution_success: ratio(sum(|c| c.successful_executions), sum(|c| c.executions)),
        per_class,
        train_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

/// Trains `head` on the demonstrations of `states` (a Switcher head's labels permuted with
/// `shuffle_seed`, when given) and returns how it decides a test frame.
fn predictor(
    name: &str,
    head: &Head,
    states: &[&State],
    shuffle_seed: Option<u64>,
) -> anyhow::Result<Predictor> {
    let demos = || -> Vec<Vec<&RgbImage>> {
        states
            .iter()
            .map(|s| s.demo.images.iter().collect())
            .collect()
    };
    Ok(match head {
        Head::Switcher { config, aligned } => {
            switcher_predictor(name, config, *aligned, states, shuffle_seed)?
        }
        Head::Keypoint => {
            let clf = KeypointClassifier::train(KeypointConfig::default(), &demos());
            Box::new(move |f: &Frames, j: usize| Ok(clf.classify(&f.images[j]).0))
        }
        Head::Aegp(config) => {
            let clf = AegpClassifier::train(*config, &demos())
                .with_context(|| format!("training {name}"))?;
            Box::new(move |f: &Frames, j: usize| Ok(clf.classify(&f.images[j]).class))
        }
    })
}

/// A Switcher head trained on the demonstration frames of `states`, each at its position in
/// the window; it decides whole-window, or time-aligned where `aligned`.
fn switcher_predictor(
    name: &str,
    config: &SwitcherConfig,
    aligned: bool,
    states: &[&State],
    shuffle_seed: Option<u64>,
) -> anyhow::Result<Predictor> {
    let mut labels: Vec<&str> = states
        .iter()
        .flat_map(|s| s.demo.images.iter().map(|_| s.name.as_str()))
        .collect();
    if let Some(seed) = shuffle_seed {
        labels.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    }
    let examples: Vec<Example<'_>> = states
        .iter()
        .flat_map(|s| {
            let embedded = s.demo.embeddings.get(config.input);
            s.demo.digests.iter().zip(embedded).enumerate()
        })
        .zip(&labels)
        .map(|((j, (d, e)), l)| Example::new(l, *d, e).at(j as u32))
        .collect();
    let clf = train(config, &examples).with_context(|| format!("training {name}"))?;
    let index: BTreeMap<String, usize> = states
        .iter()
        .enumerate()
        .map(|(i, s)| (s.name.clone(), i))
        .collect();
    Ok(Box::new(move |f: &Frames, j: usize| {
        let e = &f.embeddings.get(clf.config().input)[j];
        let c = if aligned {
            clf.assess_at(e, j as u64)?.0
        } else {
            clf.classify(e)?.0
        };
        Ok(index[&clf.labels()[c]])
    }))
}

/// Decides every test frame of state `s` (class `truth` of `k`): its counts.
fn score_class(
    predict: &Predictor,
    truth: usize,
    s: &State,
    k: usize,
) -> anyhow::Result<ClassResult> {
    let mut r = ClassResult {
        state: s.name.clone(),
        correct_frames: 0,
        frames: 0,
        successful_executions: 0,
        executions: s.executions.len(),
        predicted: vec![0; k],
    };
    for exec in &s.executions {
        let mut correct = 0;
        for j in 0..exec.images.len() {
            let class = predict(exec, j)?;
            correct += usize::from(class == truth);
            *r.predicted
                .get_mut(class)
                .context("a head answered a class it was not trained on")? += 1;
        }
        r.correct_frames += correct;
        r.frames += exec.images.len();
        r.successful_executions += usize::from(2 * correct > exec.images.len());
    }
    Ok(r)
}

/// Runs the experiment.
pub fn run(a: GrowingArgs, host: &crate::Host<'_>) -> anyhow::Result<()> {
    let started = Instant::now();
    anyhow::ensure!(
        (2..=DWELL).contains(&a.frames),
        "--frames must be in 2..=20 (training needs two frames per class; the window has 20)"
    );
    anyhow::ensure!(a.executions >= 1, "--executions must be at least 1");
    let all_states = controlled_states();
    anyhow::ensure!(
        2 <= a.min_classes && a.min_classes <= a.max_classes && a.max_classes <= all_states.len(),
        "need 2 <= --min-classes <= --max-classes <= {}",
        all_states.len()
    );
    let heads = selected_heads(&a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    let mut order = all_states;
    order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(a.seed));
    let order = &order[..a.max_classes];
    anyhow::ensure!(
        a.jitter >= 0.0 && a.repeat_jitter >= 0.0,
        "--jitter and --repeat-jitter are distances, at least 0"
    );
    let test_variation = VariationConfig {
        distractors: a.distractors,
        lighting: a.lighting,
        camera_jitter: a.jitter.max(a.repeat_jitter),
        colours: false,
    };
    tracing::info!(
        seed = a.seed,
        ?test_variation,
        "recording {} states",
        order.len()
    );
    let recorded = record(&a, order, &test_variation)?;
    let (states, cache) = embed_states(&a, host, recorded, &inputs_of(&heads))?;
    write_contact_sheet(&a, &states)?;

    let ks: Vec<usize> = (a.min_classes..=a.max_classes).collect();
    let results = evaluate_all(&a, &heads, &states, &ks)?;
    let mut names: Vec<String> = heads.iter().map(|(n, _)| n.clone()).collect();
    names.push(SHUFFLED.into());
    print_table(&names, &ks, &results);
    write_plot(&a, &names, &results)?;
    let report = Report {
        seed: a.seed,
        executions: a.executions,
        frames_per_window: a.frames,
        mil_epochs: a.mil_epochs,
        aegp_epochs: a.aegp_epochs,
        test_variation,
        order: order.iter().map(BoardState::name).collect(),
        results,
        embedded_frames: cache.stats().computed,
        wall_s: started.elapsed().as_secs_f64(),
    };
    write_json(&a.out.join("growing-classes.json"), &report)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// The heads `--heads` names, in its order (every head when it names none).
fn selected_heads(a: &GrowingArgs) -> anyhow::Result<Vec<(String, Head)>> {
    let known = all_heads(a.seed, a.mil_epochs, a.aegp_epochs);
    if a.heads.is_empty() {
        return Ok(known);
    }
    a.heads
        .iter()
        .map(|h| {
            known.iter().find(|(n, _)| n == h).cloned().ok_or_else(|| {
                let names: Vec<&str> = known.iter().map(|(n, _)| n.as_str()).collect();
                anyhow::anyhow!("unknown head '{h}'; known: {}", names.join(", "))
            })
        })
        .collect()
}

/// The inputs the Switcher heads among `heads` read, and the shuffled control (`mean`).
fn inputs_of(heads: &[(String, Head)]) -> Vec<Input> {
    let control = SwitcherConfig::paper(Method::Mean);
    let configs = heads.iter().filter_map(|(_, h)| match h {
        Head::Switcher { config, .. } => Some(config),
        _ => None,
    });
    inputs_read(configs.chain([&control]))
}

/// Embeds every recorded frame as each of `inputs` through the embedding cache (`--cache`,
/// else OUT/embeddings): the states with their embedded frames, and the cache.
fn embed_states(
    a: &GrowingArgs,
    host: &crate::Host<'_>,
    recorded: Vec<Recorded>,
    inputs: &[Input],
) -> anyhow::Result<(Vec<State>, EmbeddingCache)> {
    let embedder = (host.load_embedder)(a.threads).context("loading the DINOv2 backbone")?;
    let cache_dir = a.cache.clone().unwrap_or_else(|| a.out.join("embeddings"));
    let total_frames = recorded.len() * (1 + a.executions) * a.frames;
    let cache = EmbeddingCache::open(&cache_dir, total_frames * inputs.len())
        .with_context(|| format!("opening the embedding cache {}", cache_dir.display()))?;
    let images: Vec<&RgbImage> = recorded
        .iter()
        .flat_map(|r| r.demo.iter().chain(r.executions.iter().flatten()))
        .collect();
    let (mut by_input, mut digests) = embed_all(&cache, &embedder, &images, inputs)?;
    let mut take = |images: Vec<RgbImage>| {
        let n = images.len();
        let mut embeddings = ByInput::new();
        for (input, e) in by_input.iter_mut() {
            embeddings.insert(input, e.drain(..n).collect());
        }
        Frames {
            embeddings,
            digests: digests.drain(..n).collect(),
            images,
        }
    };
    let mut states = Vec::new();
    for r in recorded {
        let demo = take(r.demo);
        let executions = r.executions.into_iter().map(&mut take).collect();
        states.push(State {
            name: r.name,
            demo,
            executions,
        });
    }
    Ok((states, cache))
}

/// `states.png`: each state's demonstration frame beside its first test execution's.
fn write_contact_sheet(a: &GrowingArgs, states: &[State]) -> anyhow::Result<()> {
    let sheet: Vec<RgbImage> = states
        .iter()
        .flat_map(|s| [s.demo.images[0].clone(), s.executions[0].images[0].clone()])
        .collect();
    contact_sheet(&sheet, 4)
        .save(a.out.join("states.png"))
        .context("writing states.png")?;
    Ok(())
}

/// Every head, and the label-shuffled control, at every class count `ks` (the first k
/// states), with a progress bar.
fn evaluate_all(
    a: &GrowingArgs,
    heads: &[(String, Head)],
    states: &[State],
    ks: &[usize],
) -> anyhow::Result<Vec<HeadResult>> {
    let pb = bar((ks.len() * (heads.len() + 1)) as u64, "evaluating");
    let mut results = Vec::new();
    for &k in ks {
        let subset: Vec<&State> = states[..k].iter().collect();
        for (name, head) in heads {
            pb.set_message(format!("{name} k={k}"));
            results.push(evaluate(name, head, &subset, None)?);
            pb.inc(1);
        }
        let mean = all_heads(a.seed, a.mil_epochs, a.aegp_epochs)
            .swap_remove(0)
            .1;
        results.push(evaluate(SHUFFLED, &mean, &subset, Some(a.seed ^ k as u64))?);
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(results)
}

/// `growing-classes.png`: per head, the % of test frames decided right against the class
/// count.
fn write_plot(a: &GrowingArgs, names: &[String], results: &[HeadResult]) -> anyhow::Result<()> {
    let series: Vec<(String, Vec<(u32, f64)>)> = names
        .iter()
        .map(|n| {
            let pts = results
                .iter()
                .filter(|r| &r.head == n)
                .map(|r| (r.classes as u32, 100.0 * r.frame_accuracy))
                .collect();
            (n.clone(), pts)
        })
        .collect();
    let title = format!(
        "decision success, seed {}, {} test executions/class, distractors {}{}{}",
        a.seed,
        a.executions,
        a.distractors,
        if a.lighting { ", lighting" } else { "" },
        if a.jitter > 0.0 { ", jitter" } else { "" }
    );
    super::plot::lines(
        &a.out.join("growing-classes.png"),
        &title,
        "competing classes",
        "test frames decided correctly (%)",
        &series,
    )
}

/// The paper's table: one row per head, one column per class count, % of test frames.
fn print_table(names: &[String], ks: &[usize], results: &[HeadResult]) {
    let mut header = format!("{:<16}", "head \\ classes");
    for k in ks {
        header.push_str(&format!(" {k:>6}"));
    }
    println!("{header}");
    for n in names {
        let mut row = format!("{n:<16}");
        for k in ks {
            let cell = results
                .iter()
                .find(|r| &r.head == n && r.classes == *k)
                .map_or("-".into(), |r| format!("{:.1}", 100.0 * r.frame_accuracy));
            row.push_str(&format!(" {cell:>6}"));
        }
        println!("{row}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_frames_are_evenly_spaced_inside_the_dwell() {
        assert_eq!(window_indices(100, 4), vec![84, 88, 92, 96]);
        assert_eq!(window_indices(100, 19), (81..100).collect::<Vec<_>>());
        let heads = all_heads(3, 10, 5);
        assert_eq!(heads.len(), 16);
        for (name, head) in &heads {
            // A head named as the paper's runs as the authors' code does.
            if let Head::Switcher { config, .. } = head {
                let paper = !name.contains("contrast")
                    && !name.contains('@')
                    && !name.contains("-colour")
                    && !name.contains("-0.2");
                if paper {
                    assert_eq!(
                        (config.input, config.recipe),
                        (Input::Gray, seeswitch_switcher::Recipe::Authors),
                        "{name}"
                    );
                    if config.method == Method::Attn {
                        assert_eq!(config.attn.attn_keep, PAPER_ATTN_KEEP, "{name}");
                    }
                }
            }
        }
        assert!(heads.iter().any(|(n, _)| n == "concat@t"));
        assert!(heads.iter().any(|(n, _)| n == "contrast@t"));
        assert!(heads.iter().any(|(n, _)| n == "attn-soft-max"));
    }
}
