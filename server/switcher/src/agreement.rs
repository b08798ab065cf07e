//! Whether a quantised (int8) backbone may stand in for the fp32 one: only where the
//! Switcher's decisions agree.
//!
//! Dynamic int8 quantisation halves the forward time on a CPU but moves every embedding a
//! little; what matters is whether that changes a decision. [`decision_agreement`] trains
//! one classifier per backbone on the same labelled frames (each in its own embedding, as
//! retraining would) and lets both decide the same query frames; [`qualify`] hands the
//! candidate backbone out only when the share of identical decisions (same successor, same
//! anomaly verdict) reaches a minimum, and refuses it with the measured agreement otherwise.

use std::path::Path;

use super::config::{Input, SwitcherConfig};
use super::decide::{Decision, Switcher};
use super::error::{Result, SwitcherError};
use super::train::{train, Example};
use super::{Embedder, Embedding};
use seeswitch_digest::Digest;

/// The agreement [`qualify`] asks for by default: at most one decision in fifty may differ.
pub const MIN_AGREEMENT: f64 = 0.98;

/// The frames decisions are compared on.
pub struct AgreementSet<'a> {
    /// Labelled training frames (encoded images), as a DS window's successors give them.
    pub train: &'a [(&'a str, &'a [u8])],
    /// Query frames (encoded images), in- and out-of-distribution.
    pub queries: &'a [&'a [u8]],
    /// The timestep every query is decided at (inside the window).
    pub t: u64,
}

/// How often two backbones' decisions agree.
#[derive(Clone, Debug, PartialEq)]
pub struct Agreement {
    /// Queries decided.
    pub queries: usize,
    /// Queries with the same successor and the same anomaly verdict.
    pub agreeing: usize,
    /// Of those, the queries where the successor alone differs (anomaly verdicts equal).
    pub successor_differs: usize,
    /// The queries where the anomaly verdict differs.
    pub anomaly_differs: usize,
}

impl Agreement {
    /// Share of identical decisions, in [0, 1] (1 for no queries: nothing disagrees).
    pub fn rate(&self) -> f64 {
        if self.queries == 0 {
            1.0
        } else {
            self.agreeing as f64 / self.queries as f64
        }
    }
}

/// Per config, the decisions of a classifier trained with it on `set.train`, all in the
/// embedding of `e` (each frame embedded once).
fn decisions(
    e: &Embedder,
    configs: &[SwitcherConfig],
    set: &AgreementSet<'_>,
) -> Result<Vec<Vec<Decision>>> {
    let frames: Vec<&[u8]> = set.train.iter().map(|(_, f)| *f).collect();
    // Each input the configs read, embedded once: (training frames, queries).
    let mut spaces: Vec<(Input, Vec<Embedding>, Vec<Embedding>)> = Vec::new();
    for input in Input::ALL {
        if configs.iter().any(|c| c.input == input) {
            spaces.push((
                input,
                e.embed(&frames, input)?,
                e.embed(set.queries, input)?,
            ));
        }
    }
    configs
        .iter()
        .map(|config| {
            let (_, embedded, queries) = spaces
                .iter()
                .find(|(input, _, _)| *input == config.input)
                .expect("every config's input was embedded");
            let examples: Vec<Example<'_>> = set
                .train
                .iter()
                .zip(embedded)
                .map(|((label, f), emb)| Example::new(label, Digest::of(f), emb))
                .collect();
            let switcher = Switcher::new(train(config, &examples)?, set.t..=set.t);
            queries.iter().map(|q| switcher.decide(q, set.t)).collect()
        })
        .collect()
}

/// Per config, how often the decisions of the backbones `reference` and `candidate` on
/// `set` agree.
pub fn decision_agreement(
    reference: &Embedder,
    candidate: &Embedder,
    configs: &[SwitcherConfig],
    set: &AgreementSet<'_>,
) -> Result<Vec<Agreement>> {
    let a = decisions(reference, configs, set)?;
    let b = decisions(candidate, configs, set)?;
    Ok(a.iter().zip(&b).map(|(a, b)| compare(a, b)).collect())
}

fn compare(a: &[Decision], b: &[Decision]) -> Agreement {
    let mut out = Agreement {
        queries: a.len(),
        agreeing: 0,
        successor_differs: 0,
        anomaly_differs: 0,
    };
    let label = |d: &Decision| d.successor.as_ref().map(|s| s.index);
    for (a, b) in a.iter().zip(b) {
        if a.anomaly != b.anomaly {
            out.anomaly_differs += 1;
        } else if label(a) != label(b) {
            out.successor_differs += 1;
        } else {
            out.agreeing += 1;
        }
    }
    out
}

impl Agreement {
    /// `Ok` when the rate reaches `min_agreement`; otherwise [`SwitcherError::Disagrees`]
    /// naming `model`, so the caller keeps the reference backbone.
    pub fn admit(&self, model: &Path, min_agreement: f64) -> Result<()> {
        if self.rate() < min_agreement {
            tracing::warn!(
                model = %model.display(),
                agreement = self.rate(),
                min_agreement,
                "the quantised backbone's decisions disagree with fp32; it is not used"
            );
            return Err(SwitcherError::Disagrees {
                model: model.to_path_buf(),
                agreement: self.rate(),
                min: min_agreement,
                queries: self.queries,
            });
        }
        tracing::info!(model = %model.display(), agreement = self.rate(), "the quantised backbone agrees with fp32");
        Ok(())
    }
}

/// `candidate` (the int8 backbone), only if its decisions agree with `reference`'s on `set`
/// at least `min_agreement` of the time (see [`Agreement::admit`]).
pub fn qualify(
    reference: &Embedder,
    candidate: Embedder,
    config: &SwitcherConfig,
    set: &AgreementSet<'_>,
    min_agreement: f64,
) -> Result<(Embedder, Agreement)> {
    let agreement = decision_agreement(reference, &candidate, std::slice::from_ref(config), set)?
        .pop()
        .unwrap_or(Agreement {
            queries: 0,
            agreeing: 0,
            successor_differs: 0,
            anomaly_differs: 0,
        });
    agreement.admit(&candidate.config().model, min_agreement)?;
    Ok((candidate, agreement))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{embedder, frame};
    use crate::Method;

    /// Labelled encoded frames.
    type Labelled = Vec<(&'static str, Vec<u8>)>;

    fn set_frames() -> (Labelled, Vec<Vec<u8>>) {
        let labels = ["a", "b"];
        let train = (0..2)
            .flat_map(|c| (0..4).map(move |t| (labels[c], frame(c, t as f32))))
            .collect();
        // Views between the training timesteps of both scenes, and a third scene.
        let queries = [(0, 0.5), (1, 1.5), (0, 2.5), (1, 0.5), (2, 1.0)]
            .iter()
            .map(|&(c, t)| frame(c, t))
            .collect();
        (train, queries)
    }

    #[test]
    fn switcher_a_backbone_agrees_with_itself_and_a_bar_above_it_refuses() {
        let (train, queries) = set_frames();
        let train: Vec<(&str, &[u8])> = train.iter().map(|(l, f)| (*l, f.as_slice())).collect();
        let queries: Vec<&[u8]> = queries.iter().map(Vec::as_slice).collect();
        let set = AgreementSet {
            train: &train,
            queries: &queries,
            t: 3,
        };
        let config = SwitcherConfig {
            method: Method::Attn,
            ..SwitcherConfig::default()
        };
        let same = Embedder::new(embedder().config().clone()).unwrap();
        let (_, a) = qualify(embedder(), same, &config, &set, 1.0).unwrap();
        assert_eq!((a.queries, a.agreeing, a.rate()), (5, 5, 1.0));
        // Asking for more than every decision agreeing must refuse, with the measurement.
        match a.admit(&embedder().config().model, 1.5) {
            Err(SwitcherError::Disagrees {
                agreement, queries, ..
            }) => assert_eq!((agreement, queries), (1.0, 5)),
            other => panic!("expected a refusal, got {other:?}"),
        }
    }
}
