//! The paper's prototype heads as the authors' code computes them ([`Recipe::Authors`]:
//! `imitrob/nocode_robot_programming`, `state_decision/dino_model.py`): each head pools a
//! frame's L2-normalised patch tokens into one L2-normalised vector; a class's prototype is
//! the L2-normalised mean of its training vectors; a query's score for a class is the cosine
//! of the two; and the anomaly gate compares the best class's score with that class's
//! threshold, the `percentile_keep` quantile of its own training frames' scores.
//!
//! `tests/parity.rs` at the workspace root reproduces the authors' decisions, logits and
//! thresholds on frames they ran (`tests/fixtures/authors-parity/`). Our own heads'
//! representations are in [`super::heads`] ([`Recipe::Ours`]).
//!
//! [`Recipe::Authors`]: super::Recipe::Authors
//! [`Recipe::Ours`]: super::Recipe::Ours

use super::anomaly::percentile_keep_index;
use super::config::{AttnConfig, Gating, Method, Reduce};
use super::embed::l2_normalise;
use super::error::Result;
use super::heads::{checked, class_prototypes};
use super::{Embedding, DIM, HEADS, PATCHES};

/// The authors' `eps` of the gating weights' denominators.
const EPS: f32 = 1e-8;

/// The authors' grayscale byte of an RGB pixel: `(0.2126·R + 0.7152·G) + 0.0722·B` in f32,
/// each product and sum rounded on its own (Rust never fuses them into a multiply-add
/// unless asked), clipped to [0, 255], cut to a byte by truncation.
pub fn luma([r, g, b]: [u8; 3]) -> u8 {
    let y = (0.2126f32 * f32::from(r) + 0.7152f32 * f32::from(g)) + 0.0722f32 * f32::from(b);
    // `as` truncates toward zero and saturates: the clip and the cast in one.
    y.clamp(0.0, 255.0) as u8
}

/// The pooled, L2-normalised vector a paper head compares: `mean` the token mean, `concat`
/// the tokens one after another, `attn` the tokens weighted by [`attention_weights`]. MIL
/// learns its own pooling; its stored vector is `mean`'s.
pub fn pooled(method: Method, attn: &AttnConfig, e: &Embedding) -> Vec<f32> {
    let mut out = match method {
        Method::Concat => e.patches.clone(),
        Method::Attn => weighted_sum(e, &attention_weights(attn, e)),
        Method::Mean | Method::Mil | Method::Contrast => {
            weighted_sum(e, &[1.0 / PATCHES as f32; PATCHES])
        }
    };
    l2_normalise(&mut out);
    out
}

/// [`pooled`] of a query whose values are not trusted yet: every value it is made from must
/// be finite (for `attn`: the attention, and the pooled vector, so a non-finite kept token
/// is caught without reading all of them).
pub fn checked_pooled(method: Method, attn: &AttnConfig, e: &Embedding) -> Result<Vec<f32>> {
    checked(e, method == Method::Attn, || pooled(method, attn, e))
}

/// The authors' CLS→patch attention of a frame: reduced over heads (mean or max), then
/// min-max scaled to [0, 1] (the maximum clamped to at least 1e-8), in f32 as theirs.
pub fn scaled_attention(reduce: Reduce, e: &Embedding) -> Vec<f32> {
    let mut w: Vec<f32> = (0..PATCHES)
        .map(|k| {
            let per_head = (0..HEADS).map(|h| e.attn[h * PATCHES + k]);
            match reduce {
                Reduce::Mean => per_head.sum::<f32>() / HEADS as f32,
                Reduce::Max => per_head.fold(f32::NEG_INFINITY, f32::max),
            }
        })
        .collect();
    let min = w.iter().copied().fold(f32::INFINITY, f32::min);
    w.iter_mut().for_each(|x| *x -= min);
    let max = w.iter().copied().fold(f32::NEG_INFINITY, f32::max).max(EPS);
    w.iter_mut().for_each(|x| *x /= max);
    w
}

/// How many patches the authors' gating keeps at least: `round(256·keep)` (halves to even,
/// as torch rounds), within 1..=256. Every patch tied with the last of them is kept too.
pub fn keep_count(attn_keep: f64) -> usize {
    ((PATCHES as f64 * attn_keep) as f32)
        .round_ties_even()
        .clamp(1.0, PATCHES as f32) as usize
}

/// The pooling weights of the `attn` head: the patches whose [`scaled_attention`] is at least
/// the [`keep_count`]-th largest (all of them at `keep` 1); hard gating weighs them equally,
/// soft gating by their scaled attention, each divided by the sum plus 1e-8.
pub fn attention_weights(cfg: &AttnConfig, e: &Embedding) -> Vec<f32> {
    let w = scaled_attention(cfg.reduce, e);
    let keep: Vec<bool> = if cfg.attn_keep < 1.0 {
        // The K-th largest weight, found in O(n): every patch at least as heavy is kept.
        let k = keep_count(cfg.attn_keep);
        let mut by_weight = w.clone();
        let (_, kth, _) = by_weight.select_nth_unstable_by(k - 1, |a, b| b.total_cmp(a));
        let kth = *kth;
        w.iter().map(|x| *x >= kth).collect()
    } else {
        vec![true; PATCHES]
    };
    let mut out: Vec<f32> = match cfg.gating {
        Gating::Hard => keep.iter().map(|k| f32::from(u8::from(*k))).collect(),
        Gating::Soft => w
            .iter()
            .zip(&keep)
            .map(|(x, k)| if *k { *x } else { 0.0 })
            .collect(),
    };
    let sum: f32 = out.iter().sum();
    out.iter_mut().for_each(|x| *x /= sum + EPS);
    out
}

/// Σ_k w_k · token_k, summed in f64.
fn weighted_sum(e: &Embedding, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0f64; DIM];
    for (k, &wk) in w.iter().enumerate() {
        if wk != 0.0 {
            for (o, x) in out.iter_mut().zip(e.patch(k)) {
                *o += f64::from(wk) * f64::from(*x);
            }
        }
    }
    out.into_iter().map(|x| x as f32).collect()
}

/// Per class, the L2-normalised mean of its rows' pooled vectors (`classes[i]`: row `i`'s
/// class).
pub fn prototypes(rows: &[Vec<f32>], classes: &[usize], n_classes: usize) -> Vec<Vec<f32>> {
    let mut out = class_prototypes(rows, classes, n_classes);
    out.iter_mut().for_each(|p| l2_normalise(p));
    out
}

/// Per class, the threshold of the authors' gate: its training frames' own-class scores
/// (`own[i]`: frame `i`'s score for its class `classes[i]`) sorted ascending, read at
/// [`percentile_keep_index`]. A class without frames gets −∞ (nothing is below it).
pub fn own_class_thresholds(
    own: &[f32],
    classes: &[usize],
    n_classes: usize,
    percentile_keep: f64,
) -> Vec<f32> {
    (0..n_classes)
        .map(|c| {
            let mut s: Vec<f32> = own
                .iter()
                .zip(classes)
                .filter(|(_, k)| **k == c)
                .map(|(x, _)| *x)
                .collect();
            s.sort_by(f32::total_cmp);
            s.get(percentile_keep_index(percentile_keep, s.len()))
                .copied()
                .unwrap_or(f32::NEG_INFINITY)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::constructed;

    #[test]
    fn switcher_authors_keep_count_rounds_half_to_even() {
        assert_eq!(keep_count(0.2), 51); // 51.2
        assert_eq!(keep_count(0.3), 77); // 76.8: floor would give 76
        assert_eq!(keep_count(0.4), 102); // 102.4
        assert_eq!(keep_count(1.0), 256);
        assert_eq!(keep_count(1e-9), 1);
        assert_eq!(keep_count(2.5 / 256.0), 2); // 2.5 → 2
    }

    #[test]
    fn switcher_authors_gating_keeps_every_patch_tied_with_the_last_kept() {
        // Patches 0..60 share the top attention: K = 51 keeps all 60 of them.
        let e = constructed(
            |k| k % DIM,
            |_, k| if k < 60 { 0.5 } else { 0.01 * (k % 7) as f32 },
        );
        let cfg = AttnConfig {
            gating: Gating::Hard,
            reduce: Reduce::Mean,
            attn_keep: 0.2,
        };
        let w = attention_weights(&cfg, &e);
        assert_eq!(w.iter().filter(|x| **x > 0.0).count(), 60);
        assert!((w[0] - 1.0 / 60.0).abs() < 1e-7);
        // Soft gating weighs the kept patches by their min-max-scaled attention: all 1 here.
        let soft = attention_weights(
            &AttnConfig {
                gating: Gating::Soft,
                ..cfg
            },
            &e,
        );
        assert_eq!(soft, w);
        let scaled = scaled_attention(Reduce::Max, &e);
        assert_eq!(scaled.iter().copied().fold(0.0, f32::max), 1.0);
        assert_eq!(scaled.iter().copied().fold(1.0, f32::min), 0.0);
    }

    #[test]
    fn switcher_authors_pooled_vectors_and_prototypes_are_unit_length() {
        let e = constructed(|k| k % 3, |h, k| (h + k) as f32);
        for method in [Method::Mean, Method::Concat, Method::Attn] {
            let p = pooled(method, &AttnConfig::default(), &e);
            let n: f64 = p.iter().map(|x| f64::from(*x).powi(2)).sum();
            assert!((n - 1.0).abs() < 1e-6, "{method:?}");
        }
        let rows = vec![vec![1.0, 0.0], vec![0.0, 1.0], vec![3.0, 4.0]];
        let p = prototypes(&rows, &[0, 0, 1], 2);
        assert!((p[0][0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        assert!((p[1][1] - 0.8).abs() < 1e-6);
        // n = 5 at 0.1 reads index 0 (round(0.4)); a class without frames gates nothing.
        let t = own_class_thresholds(&[0.9, 0.5, 0.7, 0.6, 0.8, 0.3], &[0, 0, 0, 0, 0, 1], 3, 0.1);
        assert_eq!(t, vec![0.5, 0.3, f32::NEG_INFINITY]);
    }
}
