//! `seeswitch eval teaching`: the teaching effort of a store's demonstrations per modality,
//! as the paper's Table II (bottom) and Sec. V report it — duration, path length and SPARC
//! smoothness, mean ± std — per task and over all tasks (`--out`/teaching.json and a table).
//!
//! Demonstrations are the recordings parts were cut from (first demonstrations and
//! recoveries); rollouts are the robot's, not a teacher's, and are left out.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use anyhow::Context;
use seeswitch_domain::graph::{RecordingId, TeachingMetrics};
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_server::recording_blobs::read_samples;

/// `seeswitch eval teaching`.
#[derive(Clone, Debug, clap::Args)]
pub struct TeachingArgs {
    /// A stopped server's store.
    #[arg(long)]
    pub store: PathBuf,
    /// Where teaching.json goes.
    #[arg(long)]
    pub out: PathBuf,
}

/// Mean and standard deviation (n − 1) of some values; `None` for none.
fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    let n = values.len() as f64;
    if values.is_empty() {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Some((mean, var.sqrt()))
}

/// The demonstrations of one modality (of one task, or of all).
#[derive(Default)]
struct Tally {
    duration_s: Vec<f64>,
    path_length_m: Vec<f64>,
    sparc: Vec<f64>,
}

impl Tally {
    fn add(&mut self, m: &TeachingMetrics) {
        self.duration_s.push(m.duration_s);
        self.path_length_m.push(m.path_length_m);
        self.sparc.extend(m.sparc);
    }

    fn json(&self) -> serde_json::Value {
        let pair = |v: &[f64]| mean_std(v).map(|(m, s)| serde_json::json!({"mean": m, "std": s}));
        serde_json::json!({
            "demonstrations": self.duration_s.len(),
            "duration_s": pair(&self.duration_s),
            "path_length_m": pair(&self.path_length_m),
            "sparc": pair(&self.sparc),
        })
    }

    fn row(&self, label: &str) -> String {
        let cell = |v: &[f64], digits: usize| match mean_std(v) {
            Some((m, s)) => format!("{m:.digits$} ± {s:.digits$}"),
            None => "-".into(),
        };
        format!(
            "{label:<36} {:>4} {:>16} {:>16} {:>16}",
            self.duration_s.len(),
            cell(&self.duration_s, 1),
            cell(&self.path_length_m, 2),
            cell(&self.sparc, 1)
        )
    }
}

/// Runs `seeswitch eval teaching`.
pub fn run(a: TeachingArgs) -> anyhow::Result<()> {
    let store = crate::store_cmd::open_existing(&a.store)?;
    let projection = Projection::new(store.clone(), 0);
    // (task, modality) and (modality) tallies.
    let mut per_task: BTreeMap<(String, String), Tally> = BTreeMap::new();
    let mut overall: BTreeMap<String, Tally> = BTreeMap::new();
    let tasks: Vec<String> = store
        .streams()?
        .into_iter()
        .map(|(s, _)| s)
        .filter(|s| !seeswitch_domain::streams::is_system_stream(s))
        .collect();
    for task in &tasks {
        let g = projection.graph(task, AsOf::Latest)?;
        let taught: BTreeSet<&RecordingId> = g.parts().values().map(|p| &p.recording).collect();
        for id in taught {
            let r = &g.recordings()[id];
            let samples = read_samples(&*store, &r.trajectory)
                .with_context(|| format!("reading the demonstration {id} of {task}"))?;
            let m = TeachingMetrics::of(&samples);
            let modality = r.modality.name().to_string();
            per_task
                .entry((task.clone(), modality.clone()))
                .or_default()
                .add(&m);
            overall.entry(modality).or_default().add(&m);
        }
    }
    println!(
        "{:<36} {:>4} {:>16} {:>16} {:>16}",
        "task / modality", "n", "duration [s]", "path [m]", "SPARC"
    );
    for ((task, modality), t) in &per_task {
        println!("{}", t.row(&format!("{task} / {modality}")));
    }
    for (modality, t) in &overall {
        println!("{}", t.row(&format!("all / {modality}")));
    }
    let json = serde_json::json!({
        "store": a.store,
        "per_task": per_task.iter().map(|((task, m), t)| serde_json::json!({"task": task, "modality": m, "metrics": t.json()})).collect::<Vec<_>>(),
        "per_modality": overall.iter().map(|(m, t)| (m.clone(), t.json())).collect::<serde_json::Map<_, _>>(),
    });
    std::fs::create_dir_all(&a.out)?;
    let path = a.out.join("teaching.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)?;
    println!("report in {}", path.display());
    Ok(())
}
