//! `seeswitch graph`: a task graph as of a version, as Graphviz DOT, SVG (rendered by
//! Graphviz's `dot`, which `.ci/setup.sh` installs) or JSON, with what changed since another
//! version coloured in; read from a running server or from a stopped server's store.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use seeswitch_client::{Endpoint, GraphAt, TeachClient};
use seeswitch_proto::v1 as pb;
use seeswitch_server::api::{diff_to_pb, graph_to_pb};
use seeswitch_server::projection::{AsOf, Projection};
use seeswitch_store::EventStore;

use crate::source::Source;
use seeswitch_client::graph_view::{self, Changes};

/// What `graph` writes.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Format {
    /// Graphviz DOT.
    Dot,
    /// SVG, laid out by Graphviz's `dot`.
    Svg,
    /// JSON: parts, decision states with their windows, edges, and the changes.
    Json,
}

/// `seeswitch graph`.
#[derive(Clone, Debug, clap::Args)]
pub struct GraphArgs {
    /// The task.
    #[arg(long)]
    pub task: String,
    /// The graph after this many of the task's events (its version); the latest if left out.
    #[arg(long)]
    pub as_of: Option<u64>,
    /// Another version: colour what changed between it and --as-of (the newer of the two is
    /// drawn; what only the older has is drawn dashed red).
    #[arg(long)]
    pub diff: Option<u64>,
    /// dot, svg or json.
    #[arg(long, value_enum, default_value = "dot")]
    pub format: Format,
    /// Write here instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub source: Source,
}

/// The graphs and diff `graph` draws, however they were read.
struct Read {
    shown: pb::Graph,
    older: Option<(pb::Graph, pb::GraphDiff)>,
}

/// Runs `seeswitch graph`.
pub fn run(a: GraphArgs) -> anyhow::Result<()> {
    let read = match (&a.source.store, &a.source.server) {
        (Some(store), _) => read_store(store, &a)?,
        (None, Some(server)) => read_server(&a.source.endpoint(server)?, &a)?,
        (None, None) => anyhow::bail!("give --store DIR (a stopped server's) or --server URL"),
    };
    let changes = read
        .older
        .as_ref()
        .map(|(older, changes)| Changes { older, changes });
    let bytes = match a.format {
        Format::Dot => graph_view::dot(&read.shown, changes.as_ref()).into_bytes(),
        Format::Svg => graph_view::svg(&graph_view::dot(&read.shown, changes.as_ref()))?,
        Format::Json => {
            let mut j =
                serde_json::to_vec_pretty(&graph_view::json(&read.shown, changes.as_ref()))?;
            j.push(b'\n');
            j
        }
    };
    match &a.out {
        Some(path) => {
            std::fs::write(path, &bytes).with_context(|| format!("writing {}", path.display()))
        }
        None => Ok(std::io::stdout().write_all(&bytes)?),
    }
}

/// The (shown, older) versions: the newer of --as-of and --diff is shown.
fn versions(a: &GraphArgs, latest: u64) -> anyhow::Result<(u64, Option<u64>)> {
    let as_of = a.as_of.unwrap_or(latest);
    for v in [Some(as_of), a.diff].into_iter().flatten() {
        anyhow::ensure!(
            v <= latest,
            "task {} has {latest} events: version {v} is ahead of it",
            a.task
        );
    }
    Ok(match a.diff {
        Some(d) if d > as_of => (d, Some(as_of)),
        Some(d) => (as_of, Some(d)),
        None => (as_of, None),
    })
}

fn read_store(dir: &Path, a: &GraphArgs) -> anyhow::Result<Read> {
    let store: Arc<dyn EventStore> = crate::store_cmd::open_existing(dir)?;
    let projection = Projection::new(store, 0);
    let latest = projection.graph(&a.task, AsOf::Latest)?.version();
    let (shown, older) = versions(a, latest)?;
    let graph = |v| -> anyhow::Result<pb::Graph> {
        Ok(graph_to_pb(&*projection.graph(&a.task, AsOf::Version(v))?))
    };
    let older = match older {
        Some(o) => Some((graph(o)?, diff_to_pb(&projection.diff(&a.task, o, shown)?))),
        None => None,
    };
    Ok(Read {
        shown: graph(shown)?,
        older,
    })
}

fn read_server(endpoint: &Endpoint, a: &GraphArgs) -> anyhow::Result<Read> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mut c = TeachClient::connect(endpoint).await?;
        let latest = c.graph(&a.task, GraphAt::Latest).await?.version;
        let (shown, older) = versions(a, latest)?;
        let older = match older {
            Some(o) => Some((
                c.graph(&a.task, GraphAt::Version(o)).await?,
                c.diff(&a.task, o, shown).await?,
            )),
            None => None,
        };
        Ok(Read {
            shown: c.graph(&a.task, GraphAt::Version(shown)).await?,
            older,
        })
    })
}
