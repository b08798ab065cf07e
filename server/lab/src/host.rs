//! What the lab takes from the binary that runs it: how this build finds its model and opens
//! an existing store, so that the lab resolves files exactly as `serve` and `doctor` do.

use std::path::Path;
use std::sync::Arc;

use seeswitch_store::Store;
use seeswitch_switcher::Embedder;

/// The binary's ways of finding what an experiment needs.
pub struct Host<'a> {
    /// Loads the DINOv2 backbone with this many intra-op threads (flags, environment,
    /// config or the build's defaults, as `seeswitch doctor` reports them).
    pub load_embedder: &'a dyn Fn(usize) -> anyhow::Result<Embedder>,
    /// Opens the store in a directory that must already hold one (its server stopped).
    pub open_store: &'a dyn Fn(&Path) -> anyhow::Result<Arc<dyn Store>>,
}
