//! What Switcher retrainings add to a store: the figure `summary.json` (demo) and
//! `execution.json` (`eval execution`) report, read from the store a run left.

use std::collections::HashSet;
use std::path::Path;

use anyhow::Context;
use seeswitch_digest::Digest;
use seeswitch_store::BlobStore;

/// What Switcher retrainings added to a store, per retraining on average.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Growth {
    /// Retrainings counted.
    pub retrainings: u64,
    /// The classifier's own blob and its event.
    pub classifier_bytes: u64,
    /// Token blobs it named that no event before it referenced: what its new frames add.
    pub new_token_bytes: u64,
}

impl Growth {
    /// Bytes a retraining added in all: its own and its new frames' token blobs.
    pub fn per_retrain_bytes(&self) -> u64 {
        self.classifier_bytes + self.new_token_bytes
    }

    /// As `summary.json` and `execution.json` record it.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "retrainings": self.retrainings,
            "classifier_and_event_bytes": self.classifier_bytes,
            "new_token_blob_bytes": self.new_token_bytes,
        })
    }
}

/// The mean bytes a Switcher retraining added to the store: its classifier blob and event,
/// and the token blobs it names that no earlier event referenced. `None` without
/// retrainings.
pub fn retrain_growth(store_dir: &Path) -> anyhow::Result<Option<Growth>> {
    use prost::Message;
    let store = crate::store_cmd::open_existing(store_dir)?;
    let (mut n, mut own, mut new) = (0u64, 0u64, 0u64);
    let mut seen = HashSet::new();
    let mut from = 0;
    loop {
        let page = store.read_all(from, 512)?;
        let Some(last) = page.last() else { break };
        from = last.position + 1;
        for e in &page {
            if e.event.event_type == "SwitcherRetrained" {
                let record = seeswitch_proto::v1::SwitcherRetrained::decode(&*e.event.payload)?;
                let digest = Digest::from_slice(&record.classifier)
                    .context("a retraining names its classifier by a 32-byte digest")?;
                n += 1;
                own += (blob_len(&*store, &digest)? + e.event.payload.len()) as u64;
                for d in e.event.blob_refs.iter().filter(|d| **d != digest) {
                    if !seen.contains(d) {
                        new += blob_len(&*store, d)? as u64;
                    }
                }
            }
            seen.extend(e.event.blob_refs.iter().copied());
        }
    }
    Ok((n > 0).then(|| Growth {
        retrainings: n,
        classifier_bytes: own / n,
        new_token_bytes: new / n,
    }))
}

fn blob_len(store: &dyn BlobStore, digest: &Digest) -> anyhow::Result<usize> {
    Ok(store
        .get_blob(digest)?
        .with_context(|| format!("blob {digest} of a retraining is missing"))?
        .len())
}
