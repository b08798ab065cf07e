//! The prototype heads (paper Sec. III-D): an image representation per method, a prototype
//! per class (the average of its training representations), and prediction by the maximum
//! cosine similarity to the prototypes.

use super::config::{AttnConfig, Gating, Method, Reduce};
use super::error::{Result, SwitcherError};
use super::{Embedding, DIM, HEADS, PATCHES};

/// The representation the prototype heads and the anomaly detector compare.
///
/// `mean`: the mean of the L2-normalised patch tokens. `concat`: the patch tokens one after
/// another (`PATCHES·DIM` values). `attn`: patches pooled by their CLS attention (see
/// [`attention_weights`]). `mil` learns its own pooling; its anomaly detector compares `mean`
/// representations, the unlearned embedding the MIL head starts from. `contrast` decides on
/// the patch tokens themselves (see [`super::contrast`]); its anomaly detector and monitor
/// compare `attn` representations, the paper's best.
pub fn representation(method: Method, attn: &AttnConfig, e: &Embedding) -> Vec<f32> {
    match method {
        Method::Mean | Method::Mil => weighted_pool(e, &[1.0 / PATCHES as f32; PATCHES]),
        Method::Concat => e.patches.clone(),
        Method::Attn | Method::Contrast => weighted_pool(e, &attention_weights(attn, e)),
    }
}

/// [`representation`] of a query whose values are not trusted yet: its shapes are checked,
/// and every value the representation is made from must be finite.
///
/// Why `attn` does not check the whole embedding: it reads the attention and the patches it
/// keeps (a fifth of them with hard gating), and a full check would read all 790 KB of the
/// embedding, several times the cost of the decision itself. A non-finite kept patch makes
/// the pooled representation non-finite, so checking that (and the attention) covers every
/// value the decision depends on.
pub fn checked_representation(
    method: Method,
    attn: &AttnConfig,
    e: &Embedding,
) -> Result<Vec<f32>> {
    // `contrast` decides on the `local` tokens at its few active places; the classifier
    // checks its scores, which are finite only when those tokens are.
    let gated = matches!(method, Method::Attn | Method::Contrast);
    checked(e, gated, || representation(method, attn, e))
}

/// `make()` of a query whose values are not trusted yet: its shapes are checked, and then
/// either every last-layer patch token (`gated` false: `mean`, `concat`, MIL read them all,
/// and checking the `local` tokens too would double what a query check reads) or the
/// attention and the representation made (`gated`: a non-finite kept token makes the pooled
/// vector non-finite).
pub(crate) fn checked(
    e: &Embedding,
    gated: bool,
    make: impl FnOnce() -> Vec<f32>,
) -> Result<Vec<f32>> {
    e.check_shapes()?;
    let bad = |what: &str| Err(SwitcherError::BadQuery(format!("{what} is not finite")));
    if !gated {
        if !all_finite(&e.patches) {
            return bad("a patch token");
        }
        return Ok(make());
    }
    if !all_finite(&e.attn) {
        return bad("an attention value");
    }
    let r = make();
    if !all_finite(&r) {
        return bad("a patch token the attention keeps");
    }
    Ok(r)
}

/// True when no value is NaN or infinite (no early exit, so the loop vectorises).
pub(crate) fn all_finite(v: &[f32]) -> bool {
    v.iter().fold(true, |ok, x| ok & x.is_finite())
}

/// One weight per patch from the CLS→patch attention, summing to one.
///
/// Heads are reduced by mean or max. Hard gating keeps the `max(1, ⌊attn_keep·256⌋)` patches
/// of highest weight (ties to the lower patch index, so the choice is deterministic) with
/// equal weights; soft gating keeps every patch, weighted by its attention.
pub fn attention_weights(cfg: &AttnConfig, e: &Embedding) -> Vec<f32> {
    let mut w = vec![0f32; PATCHES];
    for (k, wk) in w.iter_mut().enumerate() {
        let per_head = (0..HEADS).map(|h| e.attn[h * PATCHES + k]);
        *wk = match cfg.reduce {
            Reduce::Mean => per_head.sum::<f32>() / HEADS as f32,
            Reduce::Max => per_head.fold(f32::NEG_INFINITY, f32::max),
        };
    }
    match cfg.gating {
        Gating::Hard => {
            let keep = attn_keep_count(cfg.attn_keep);
            // (weight descending, index ascending) is a strict total order, so the `keep`
            // patches a partial selection finds are the ones a full sort would put first:
            // the same set in O(n) instead of O(n log n).
            let mut order: [u8; PATCHES] = std::array::from_fn(|k| k as u8);
            let rank = |a: &u8, b: &u8| w[*b as usize].total_cmp(&w[*a as usize]).then(a.cmp(b));
            if keep < PATCHES {
                order.select_nth_unstable_by(keep, rank);
            }
            let mut out = vec![0f32; PATCHES];
            for &k in &order[..keep] {
                out[k as usize] = 1.0 / keep as f32;
            }
            out
        }
        Gating::Soft => {
            // Attention is a softmax output (non-negative); clamp anyway so a foreign
            // embedding cannot give negative weights.
            w.iter_mut().for_each(|x| *x = x.max(0.0));
            let sum: f32 = w.iter().sum();
            if sum > 0.0 {
                w.iter_mut().for_each(|x| *x /= sum);
            } else {
                w.fill(1.0 / PATCHES as f32);
            }
            w
        }
    }
}

/// How many patches hard gating keeps: `max(1, ⌊attn_keep·256⌋)` (as the reference's
/// `int(attn_keep * n)`), so 0.2 keeps 51 patches and a tiny fraction still keeps one.
pub fn attn_keep_count(attn_keep: f64) -> usize {
    ((attn_keep * PATCHES as f64).floor() as usize).clamp(1, PATCHES)
}

fn weighted_pool(e: &Embedding, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; DIM];
    for (k, &wk) in w.iter().enumerate() {
        if wk != 0.0 {
            for (o, x) in out.iter_mut().zip(e.patch(k)) {
                *o += wk * x;
            }
        }
    }
    out
}

/// Cosine similarity; 0 when either vector is zero (no direction to compare).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let mut out = [0f32];
    cosines(a, &[b], &mut out);
    out[0]
}

/// `out[i] = cosine(query, set[i])`.
///
/// Why four at a time: each sum is an f64 chain added in element order (so a result never
/// depends on how many vectors are compared with it: thresholds, and so classifier digests,
/// stay what they were), and such a chain is bound by the latency of one add per element.
/// Four vectors' chains side by side keep the adder busy, and the query's own norm is
/// summed once per group instead of once per vector.
pub fn cosines(query: &[f32], set: &[&[f32]], out: &mut [f32]) {
    for (group, out) in set.chunks(4).zip(out.chunks_mut(4)) {
        // A short last group is padded with the query; those results are dropped.
        let g: [&[f32]; 4] = std::array::from_fn(|j| group.get(j).copied().unwrap_or(query));
        // As `zip` would: the common length (all representations of one head are equal).
        let m = g.iter().map(|v| v.len()).fold(query.len(), usize::min);
        let (mut ab, mut bb, mut aa) = ([0f64; 4], [0f64; 4], 0f64);
        for i in 0..m {
            let x = f64::from(query[i]);
            aa += x * x;
            for j in 0..4 {
                let y = f64::from(g[j][i]);
                ab[j] += x * y;
                bb[j] += y * y;
            }
        }
        for (j, o) in out.iter_mut().enumerate() {
            *o = if aa == 0.0 || bb[j] == 0.0 {
                0.0
            } else {
                (ab[j] / (aa.sqrt() * bb[j].sqrt())) as f32
            };
        }
    }
}

/// The average of representations (all the same length); empty input gives an empty vector.
pub fn prototype(reps: &[&[f32]]) -> Vec<f32> {
    let Some(first) = reps.first() else {
        return Vec::new();
    };
    let mut out = vec![0f64; first.len()];
    for r in reps {
        for (o, x) in out.iter_mut().zip(r.iter()) {
            *o += f64::from(*x);
        }
    }
    out.iter().map(|s| (s / reps.len() as f64) as f32).collect()
}

/// Per class, the [`prototype`] of its rows (`classes[i]`: row `i`'s class), summed in row
/// order.
pub fn class_prototypes(rows: &[Vec<f32>], classes: &[usize], n_classes: usize) -> Vec<Vec<f32>> {
    (0..n_classes)
        .map(|c| {
            let members: Vec<&[f32]> = rows
                .iter()
                .zip(classes)
                .filter(|(_, k)| **k == c)
                .map(|(r, _)| r.as_slice())
                .collect();
            prototype(&members)
        })
        .collect()
}

/// Cosine similarity of `query` to each prototype, and the index of the largest (the lowest
/// index among equals).
pub fn nearest_prototype(query: &[f32], prototypes: &[Vec<f32>]) -> (usize, Vec<f32>) {
    let set: Vec<&[f32]> = prototypes.iter().map(Vec::as_slice).collect();
    let mut scores = vec![0f32; set.len()];
    cosines(query, &set, &mut scores);
    (argmax(&scores), scores)
}

/// Index of the largest value (the first among equals; 0 for an empty slice).
pub(crate) fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::testutil::constructed;

    #[test]
    fn switcher_mean_representation_is_the_patch_average() {
        // Half the patches point along axis 0, half along axis 1.
        let e = constructed(|k| k % 2, |_, _| 1.0 / PATCHES as f32);
        let r = representation(Method::Mean, &AttnConfig::default(), &e);
        assert!((r[0] - 0.5).abs() < 1e-6 && (r[1] - 0.5).abs() < 1e-6);
        assert!(r[2..].iter().all(|x| *x == 0.0));
        assert_eq!(
            representation(Method::Concat, &AttnConfig::default(), &e).len(),
            PATCHES * DIM
        );
    }

    #[test]
    fn switcher_hard_gating_keeps_the_top_attention_patches() {
        // Patches 0..51 point along axis 7 and get high attention in one head only.
        let e = constructed(
            |k| if k < 51 { 7 } else { 3 },
            |h, k| if k < 51 && h == 2 { 0.9 } else { 0.01 },
        );
        assert_eq!(attn_keep_count(0.2), 51);
        assert_eq!(attn_keep_count(1e-9), 1);
        assert_eq!(attn_keep_count(1.0), PATCHES);
        for reduce in [Reduce::Mean, Reduce::Max] {
            let cfg = AttnConfig {
                gating: Gating::Hard,
                reduce,
                attn_keep: 0.2,
            };
            let r = representation(Method::Attn, &cfg, &e);
            assert!((r[7] - 1.0).abs() < 1e-5, "{reduce:?}: {}", r[7]);
            assert!(r[3].abs() < 1e-6);
        }
        // Soft gating weighs the 51 attended patches by their share of the attention.
        let soft = AttnConfig {
            gating: Gating::Soft,
            reduce: Reduce::Max,
            attn_keep: 0.2,
        };
        let r = representation(Method::Attn, &soft, &e);
        let expected = 51.0 * 0.9 / (51.0 * 0.9 + 205.0 * 0.01);
        assert!((r[7] - expected).abs() < 1e-5);
    }

    /// The one-vector-at-a-time cosine: f64 sums in element order.
    fn reference_cosine(a: &[f32], b: &[f32]) -> f32 {
        let (mut ab, mut aa, mut bb) = (0f64, 0f64, 0f64);
        for (x, y) in a.iter().zip(b) {
            let (x, y) = (f64::from(*x), f64::from(*y));
            ab += x * y;
            aa += x * x;
            bb += y * y;
        }
        if aa == 0.0 || bb == 0.0 {
            0.0
        } else {
            (ab / (aa.sqrt() * bb.sqrt())) as f32
        }
    }

    #[test]
    fn switcher_batched_cosines_equal_single_ones_bit_for_bit() {
        let mut rng = SplitMix64::new(9);
        let query: Vec<f32> = (0..DIM).map(|_| rng.symmetric(1.0)).collect();
        for n in [1, 3, 4, 7, 33] {
            let set: Vec<Vec<f32>> = (0..n)
                .map(|_| (0..DIM).map(|_| rng.symmetric(1.0)).collect())
                .collect();
            let refs: Vec<&[f32]> = set.iter().map(Vec::as_slice).collect();
            let mut out = vec![f32::NAN; n];
            cosines(&query, &refs, &mut out);
            for (o, v) in out.iter().zip(&set) {
                assert_eq!(o.to_bits(), reference_cosine(&query, v).to_bits());
            }
        }
        assert_eq!(
            cosine(&[1.0, 2.0, 3.0], &[1.0, 2.0]),
            reference_cosine(&[1.0, 2.0, 3.0], &[1.0, 2.0])
        );
    }

    #[test]
    fn switcher_hard_gating_keeps_what_a_full_sort_keeps() {
        let mut rng = SplitMix64::new(4);
        for keep in [0.2, 0.5, 1.0 / 256.0, 1.0] {
            // Coarse values, so many weights tie and the index order decides.
            let vals: Vec<f32> = (0..HEADS * PATCHES)
                .map(|_| (rng.next_f32() * 8.0).floor())
                .collect();
            let e = constructed(|k| k % DIM, |h, k| vals[h * PATCHES + k]);
            let cfg = AttnConfig {
                gating: Gating::Hard,
                reduce: Reduce::Mean,
                attn_keep: keep,
            };
            let w: Vec<f32> = (0..PATCHES)
                .map(|k| (0..HEADS).map(|h| e.attn[h * PATCHES + k]).sum::<f32>() / HEADS as f32)
                .collect();
            let mut order: Vec<usize> = (0..PATCHES).collect();
            order.sort_by(|&a, &b| w[b].total_cmp(&w[a]).then(a.cmp(&b)));
            let n = attn_keep_count(keep);
            let mut expected = vec![0f32; PATCHES];
            for &k in &order[..n] {
                expected[k] = 1.0 / n as f32;
            }
            assert_eq!(attention_weights(&cfg, &e), expected, "attn_keep {keep}");
        }
    }

    #[test]
    fn switcher_prototype_prediction_is_argmax_cosine() {
        let protos = vec![vec![1.0, 0.0], vec![0.0, 1.0], vec![0.6, 0.8]];
        let (c, s) = nearest_prototype(&[0.5, 0.9], &protos);
        assert_eq!(c, 2);
        assert_eq!(s.len(), 3);
        assert_eq!(prototype(&[&[1.0, 3.0], &[3.0, 1.0]]), vec![2.0, 2.0]);
        assert_eq!(cosine(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(argmax(&[1.0, 3.0, 3.0]), 1);
    }
}
