//! The `contrast` head: successors are told apart where their prototypes differ most.
//!
//! Not one of the paper's heads; added because every pooled head collapses when the test
//! scenes carry objects the demonstrations did not (`docs/experiments/growing-classes.md`).
//! DINOv2's last-layer patch tokens are contextual: a new object anywhere on the board moves
//! the tokens of the whole board towards "a board with more objects on it", so the prototype
//! of a successor whose scene has the probe wins over the one without it almost everywhere,
//! except at the probe's own place. There the query still says "no probe".
//!
//! So each pair of successors `(a, b)` is decided at its own places: place `k` of the 16×16
//! grid weighs `(1 − cos(P_a[k], P_b[k]))^γ` (normalised to sum to one), where `P` are the
//! per-place prototypes (mean of the class's L2-normalised patch tokens). With
//! [`CONTRAST_FOCUS`] `γ` = 16, a place whose prototypes are half as different as the pair's
//! most different place weighs 2⁻¹⁶ of it: the decision rests on where the scenes really
//! differ (the door, the peg, the probe), not on the context spread over the board; places
//! under half that separation are left out altogether. At each
//! place the query's `cos(q[k], P_a[k]) − cos(q[k], P_b[k])` is divided by the place's
//! separation `1 − cos(P_a[k], P_b[k])`: about +1 where the query looks like `a`, −1 where
//! it looks like `b`, so a pair told apart by a small peg counts as much as one told apart
//! by the whole door. The pair's margin is the weighted mean of these; a class's score is the
//! mean of its margins against every other class, and the largest score wins. Everything
//! is derived from the training examples, so nothing beyond them is learned or stored.
//!
//! The places are compared on the tokens of block [`LOCAL_LAYER`](super::embed::LOCAL_LAYER)
//! (4 of 0..11, [`Embedding::local`](super::Embedding::local)), not the last layer's. Even
//! at the places that decide, the last layer's tokens lean towards the scene's context: with
//! four distractors far from `l_B` the tokens at `l_B` said "probe there" on a scene without
//! the probe (growing classes, seed 7, where `contrast` on the last layer decided 89.5 % of
//! the frames at 8 classes). An earlier block's token says more about its own patch and less
//! about the image, and a small turn of the camera moves it less. Block 4 was chosen among
//! blocks 2, 4, 6, 8, 10 and the last on seeds 1–3 (`docs/experiments/contrast.md`); its
//! `attn` fallback, the anomaly detector and the monitor stay on the last layer. Classifiers
//! recorded on the last layer's tokens keep them (`train`'s `TokenLayer`).
//!
//! Where successors turn apart inside the DS window, the places their (time-aligned)
//! prototypes differ most can be the places the viewpoint is changing: a robot a step behind
//! its demonstration differs from it at just those places, and there looks like the other
//! successor (in the demo, the taught scene switched to the recovery). That shows in the
//! training examples themselves: at those places a class's own examples (frames a step
//! apart) stray from its prototype about as far as the other class's prototype is. So for
//! each pair the weighted mean, over its deciding places, of the farther class's own spread
//! (`1 − cos` of its farthest example to its prototype) is compared with the weighted mean
//! separation; at [`MAX_OWN_SPREAD`] of it or more, the places cannot be trusted and the pair
//! is decided on the `attn` representation instead: `cos(q̄, Ā_a) − cos(q̄, Ā_b)`, divided by
//! `1 − cos(Ā_a, Ā_b)` to the same units, where `Ā` are the classes' `attn` prototypes. On
//! a dwell the examples stand still and the ratio stays small (under 0.2 in every pair of the
//! growing-classes runs); at the demo's failing decision it was 0.93.

use super::heads::{cosine, prototype};
use super::{DIM, PATCHES};

/// The exponent `γ` of the place weights: how sharply a pair's decision focuses on the places
/// where its two prototypes differ most (see the module doc).
///
/// Why 16: 0 is `concat` (every place alike). On six growing-classes runs at 8 classes (seeds
/// 0 and 1 with 4 distractors, seed 2 with 8, seed 3 with varied lighting, seeds 0 and 1
/// clean), γ = 8, 16, 32, 64 decided 95.6, 97.8, 97.3, 97.0 % of the frames on average.
/// Seeds not among these are `docs/experiments/contrast.md`'s check. That was on the last layer's tokens; it
/// was not chosen again for block 4's.
pub const CONTRAST_FOCUS: i32 = 16;

/// How far, relative to the pair's separation, the classes' own examples may stray from
/// their prototypes at the places that decide the pair before the pair is decided on the
/// `attn` representation instead (see the module doc). A half: an example of one class that
/// is halfway to the other at those places.
pub const MAX_OWN_SPREAD: f64 = 0.5;

/// Per-place prototypes and the pairwise place weights derived from them.
#[derive(Clone, Debug, PartialEq)]
pub struct ContrastHead {
    /// Per class, `PATCHES·DIM` values: the mean of its examples' patch tokens.
    prototypes: Vec<Vec<f32>>,
    /// Per class, the prototype of its `attn` representations, as given.
    pooled: Vec<Vec<f32>>,
    /// `pooled_factors[a·C + b]`: for a pair decided on the `attn` representation, one over
    /// the separation `1 − cos` of its two pooled prototypes; zero for a contrasted pair.
    pooled_factors: Vec<f32>,
    /// `norms[a·PATCHES + k]`: the length of class `a`'s prototype at place `k`.
    norms: Vec<f64>,
    /// `weights[(a·C + b)·PATCHES + k]`: place `k`'s factor in the contest of `a` and `b`,
    /// its weight divided by its separation (symmetric; zero on the diagonal).
    weights: Vec<f32>,
    /// The places some pair gives a factor other than zero, ascending: the only places a
    /// decision reads.
    active: Vec<usize>,
}

impl ContrastHead {
    /// The head of these classes' examples (per class, each example's `PATCHES·DIM` patch
    /// tokens, as the `concat` representation) and of the classes' `attn` prototypes
    /// (`pooled`, one per class), which decide the pairs the patch tokens cannot be trusted
    /// with. Deterministic: the prototypes are the means of the examples in the given order,
    /// so a head rebuilt from its stored examples is the same head.
    pub fn new(examples: &[Vec<&[f32]>], pooled: Vec<Vec<f32>>) -> Self {
        let prototypes: Vec<Vec<f32>> = examples.iter().map(|m| prototype(m)).collect();
        let norms: Vec<f64> = prototypes.iter().flat_map(|p| place_norms(p)).collect();
        let c = prototypes.len();
        let of = |a: usize| {
            (
                prototypes[a].as_slice(),
                &norms[a * PATCHES..(a + 1) * PATCHES],
            )
        };
        // own[a][k]: how far class a's farthest example is from its prototype at place k.
        let own: Vec<Vec<f64>> = (0..c)
            .map(|a| {
                examples[a].iter().fold(vec![0f64; PATCHES], |far, e| {
                    let sep = separations((e, &place_norms(e)), of(a));
                    far.iter().zip(&sep).map(|(f, s)| f.max(*s)).collect()
                })
            })
            .collect();
        let mut weights = vec![0f32; c * c * PATCHES];
        let mut pooled_factors = vec![0f32; c * c];
        for a in 0..c {
            for b in (a + 1)..c {
                let sep = separations(of(a), of(b));
                let w = pair_weights(&sep);
                // The weighted means, over the deciding places, of the pair's separation and
                // of its classes' own spread (a factor times its separation is the weight).
                let (mut between, mut spread) = (0.0, 0.0);
                for k in 0..PATCHES {
                    let weight = f64::from(w[k]) * sep[k];
                    between += weight * sep[k];
                    spread += weight * own[a][k].max(own[b][k]);
                }
                if between > 0.0 && spread >= MAX_OWN_SPREAD * between {
                    let sep = 1.0 - f64::from(cosine(&pooled[a], &pooled[b]));
                    let f = if sep > 0.0 { (1.0 / sep) as f32 } else { 0.0 };
                    pooled_factors[a * c + b] = f;
                    pooled_factors[b * c + a] = f;
                    continue;
                }
                for (k, wk) in w.iter().enumerate() {
                    weights[(a * c + b) * PATCHES + k] = *wk;
                    weights[(b * c + a) * PATCHES + k] = *wk;
                }
            }
        }
        let active = (0..PATCHES)
            .filter(|k| weights.chunks(PATCHES).any(|w| w[*k] != 0.0))
            .collect();
        ContrastHead {
            prototypes,
            pooled,
            pooled_factors,
            norms,
            weights,
            active,
        }
    }

    /// Every class's score for a query (`PATCHES·DIM` values, as the `concat`
    /// representation; `pooled`: its `attn` representation): the mean of its pairwise margins
    /// (about +1 for a query that looks like the class wherever it differs from the others).
    /// One class alone scores 0.
    pub fn scores(&self, query: &[f32], pooled: &[f32]) -> Vec<f32> {
        let c = self.prototypes.len();
        if c < 2 {
            return vec![0.0; c];
        }
        let qn: Vec<f64> = self
            .active
            .iter()
            .map(|&k| dot(place(query, k), place(query, k)).sqrt())
            .collect();
        // sims[a][i] = cos(q[k], P_a[k]) at the i-th active place k.
        let sims: Vec<Vec<f64>> = (0..c)
            .map(|a| {
                let p = &self.prototypes[a];
                self.active
                    .iter()
                    .zip(&qn)
                    .map(|(&k, qn)| {
                        let q = place(query, k);
                        let n = qn * self.norms[a * PATCHES + k];
                        // A zero token has no direction; a non-finite one must stay
                        // non-finite, so the classifier's check of the scores refuses it.
                        if n == 0.0 {
                            0.0
                        } else {
                            dot(q, place(p, k)) / n
                        }
                    })
                    .collect()
            })
            .collect();
        // Only the pairs decided on the pooled representation read it.
        let pooled_sims: Vec<f64> = if self.pooled_factors.iter().any(|f| *f != 0.0) {
            self.pooled
                .iter()
                .map(|p| f64::from(cosine(pooled, p)))
                .collect()
        } else {
            vec![0.0; c]
        };
        (0..c)
            .map(|a| {
                let total: f64 = (0..c)
                    .filter(|b| *b != a)
                    .map(|b| {
                        let w = &self.weights[(a * c + b) * PATCHES..(a * c + b + 1) * PATCHES];
                        let placed: f64 = self
                            .active
                            .iter()
                            .enumerate()
                            .map(|(i, &k)| f64::from(w[k]) * (sims[a][i] - sims[b][i]))
                            .sum();
                        placed
                            + f64::from(self.pooled_factors[a * c + b])
                                * (pooled_sims[a] - pooled_sims[b])
                    })
                    .sum();
                (total / (c - 1) as f64) as f32
            })
            .collect()
    }
}

/// The length of each of the `PATCHES` places of `v`.
fn place_norms(v: &[f32]) -> Vec<f64> {
    v.chunks(DIM).map(|p| dot(p, p).sqrt()).collect()
}

/// Each place's separation `1 − cos` of two representations (each with its place norms;
/// a zero place has cosine 0 with anything).
fn separations((a, an): (&[f32], &[f64]), (b, bn): (&[f32], &[f64])) -> Vec<f64> {
    (0..PATCHES)
        .map(|k| {
            let n = an[k] * bn[k];
            let cos = if n > 0.0 {
                dot(place(a, k), place(b, k)) / n
            } else {
                0.0
            };
            (1.0 - cos).max(0.0)
        })
        .collect()
}

/// The places' factors in the contest of two prototypes whose places are `sep` apart: the
/// weight `(1 − cos)^γ / Σ(1 − cos)^γ` of each place, divided by the place's separation
/// `1 − cos`, so that a cosine difference becomes the fraction of the way from one
/// prototype to the other. A place less than half as separated as the pair's most separated
/// one gets zero: its weight would be below 2⁻γ of that place's, and leaving it out lets a
/// decision read a few places instead of all 256. All zero when the prototypes point alike
/// everywhere: nothing tells them apart.
fn pair_weights(sep: &[f64]) -> Vec<f32> {
    // Relative to the largest separation: a high power of a small one underflows f64.
    let max = sep.iter().copied().fold(0.0, f64::max);
    if max <= 0.0 {
        return vec![0.0; PATCHES];
    }
    let raw: Vec<f64> = sep
        .iter()
        .map(|d| {
            let r = d / max;
            if r < 0.5 {
                0.0
            } else {
                r.powi(CONTRAST_FOCUS)
            }
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter()
        .zip(sep)
        .map(|(r, d)| if *d > 0.0 { (r / sum / d) as f32 } else { 0.0 })
        .collect()
}

/// Place `k`'s `DIM` values of a `PATCHES·DIM` representation.
fn place(v: &[f32], k: usize) -> &[f32] {
    &v[k * DIM..(k + 1) * DIM]
}

/// f64 dot product in element order (deterministic).
fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A representation whose place `k` is the unit vector along `dir(k)`.
    fn rep(dir: impl Fn(usize) -> usize) -> Vec<f32> {
        let mut v = vec![0f32; PATCHES * DIM];
        for k in 0..PATCHES {
            v[k * DIM + dir(k)] = 1.0;
        }
        v
    }

    /// A pooled representation: the unit vector along `i` of `DIM`.
    fn axis(i: usize) -> Vec<f32> {
        let mut v = vec![0f32; DIM];
        v[i] = 1.0;
        v
    }

    #[test]
    fn switcher_contrast_decides_at_the_place_where_the_prototypes_differ() {
        // Two scenes that differ at place 40 only (axis 5 vs axis 6); the rest of the board
        // is axis 0 in both. The query has the "b" object at place 40, but context moved
        // the whole board (a third of its places) towards a's.
        let a = rep(|k| if k == 40 { 5 } else { 0 });
        let b = rep(|k| if k == 40 { 6 } else { 0 });
        let mut query = rep(|k| if k == 40 { 6 } else { 0 });
        // Blend a's unrelated direction 9 into 100 places; a's prototype shares it there.
        let mut a_ctx = a.clone();
        for k in 100..200 {
            for v in [&mut query, &mut a_ctx] {
                v[k * DIM] = 0.6;
                v[k * DIM + 9] = 0.8;
            }
        }
        // Whole-board cosine (concat) prefers a; the contrast head prefers b.
        let concat = |p: &[f32]| super::super::heads::cosine(&query, p);
        assert!(concat(&a_ctx) > concat(&b));
        // The pooled representation says "a": a contrasted pair does not read it.
        let head = ContrastHead::new(&[vec![&a_ctx], vec![&b]], vec![axis(0), axis(1)]);
        assert_eq!(head.pooled_factors, vec![0.0; 4]);
        let s = head.scores(&query, &axis(0));
        assert!(s[1] > s[0], "{s:?}");
        assert!(
            (s[0] + s[1]).abs() < 1e-6,
            "two classes' margins are opposite: {s:?}"
        );
    }

    #[test]
    fn switcher_contrast_weighs_the_differing_places_and_scores_in_units_of_separation() {
        let a = rep(|k| k % 3);
        // b differs from a at places 0..10 completely (separation 1), at 10..20 by 0.6 and at
        // 20..30 by 0.4, under half the largest: those are left out.
        let mut b = rep(|k| if k < 10 { 7 } else { k % 3 });
        for (places, cos) in [(10..20, 0.4f32), (20..30, 0.6)] {
            for k in places {
                b[k * DIM + k % 3] = cos;
                b[k * DIM + 8] = (1.0 - cos * cos).sqrt();
            }
        }
        let head = ContrastHead::new(
            &[vec![&a], vec![&b], vec![&a]],
            vec![axis(0), axis(1), axis(0)],
        );
        // a against b: weights 1 and 0.6^γ, normalised, each divided by its separation.
        let w01 = &head.weights[PATCHES..2 * PATCHES];
        let small = 0.6f64.powi(CONTRAST_FOCUS);
        let sum = 10.0 * (1.0 + small);
        let close = |w: f32, x: f64| (f64::from(w) - x).abs() < 1e-6 * x;
        assert!(
            w01[..10].iter().all(|w| close(*w, 1.0 / sum)),
            "{:?}",
            &w01[..10]
        );
        assert!(w01[10..20].iter().all(|w| close(*w, small / sum / 0.6)));
        assert!(w01[20..].iter().all(|w| *w == 0.0));
        assert_eq!(head.active, (0..20).collect::<Vec<_>>());
        // a against itself: nothing tells them apart.
        assert!(head.weights[2 * PATCHES..3 * PATCHES]
            .iter()
            .all(|w| *w == 0.0));
        // The query is b itself: margin 1 against a (twice: a is classes 0 and 2).
        let s = head.scores(&b, &axis(0));
        assert!((s[1] - 1.0).abs() < 1e-4, "{s:?}");
        assert!(
            (s[0] + 0.5).abs() < 1e-4 && (s[2] + 0.5).abs() < 1e-4,
            "{s:?}"
        );
        assert_eq!(
            ContrastHead::new(&[vec![&rep(|_| 0)]], vec![axis(0)]).scores(&rep(|_| 1), &axis(1)),
            vec![0.0]
        );
    }

    /// Two classes that differ at places 0..4 only: there `a`'s two examples point along
    /// `first` and `second` (in the plane of axes 1 and 2, normalised), and `b`'s one example
    /// along `e1 + e2 + 0.5·e3`; everywhere else all are axis 0.
    fn pair(first: [f32; 2], second: [f32; 2]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let at = |v: [f32; 3]| {
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            let mut r = rep(|_| 0);
            for k in 0..4 {
                r[k * DIM] = 0.0;
                for (i, x) in v.iter().enumerate() {
                    r[k * DIM + 1 + i] = x / n;
                }
            }
            r
        };
        (
            at([first[0], first[1], 0.0]),
            at([second[0], second[1], 0.0]),
            at([1.0, 1.0, 0.5]),
        )
    }

    #[test]
    fn switcher_contrast_contrasts_a_dwell_and_decides_diverging_views_on_the_pooled_representation(
    ) {
        // The pooled prototypes: cos 0.6 apart.
        let (pa, mut pb) = (axis(0), axis(0));
        pb[0] = 0.6;
        pb[1] = 0.8;
        // A dwell: a's two frames are alike, so its prototype holds at the deciding places.
        let (a0, a1, b) = pair([1.0, 1.0], [1.0, 1.0]);
        let dwell = ContrastHead::new(&[vec![&a0, &a1], vec![&b]], vec![pa.clone(), pb.clone()]);
        assert_eq!(dwell.active, vec![0, 1, 2, 3]);
        assert_eq!(dwell.pooled_factors, vec![0.0; 4]);
        // The query has b's tokens: the places decide, whatever the pooled query says.
        let s = dwell.scores(&b, &pa);
        assert!((s[1] - 1.0).abs() < 1e-5, "{s:?}");
        // Diverging views: a's two frames (a step apart) show the deciding places along e1
        // and along e2. Each is farther from a's prototype, e1 + e2 (1 − cos 45° = 0.29),
        // than b is (0.06): a robot a step off its demonstration looks like b there. The
        // pair is decided on the pooled representation.
        let (a0, a1, b) = pair([1.0, 0.0], [0.0, 1.0]);
        let diverging =
            ContrastHead::new(&[vec![&a0, &a1], vec![&b]], vec![pa.clone(), pb.clone()]);
        assert!(diverging.active.is_empty(), "{:?}", diverging.active);
        let f = 1.0 / (1.0 - 0.6);
        assert!((diverging.pooled_factors[1] - f).abs() < 1e-5);
        assert_eq!(diverging.pooled_factors[0], 0.0);
        // In units of the pooled separation: ±1 for a query pooled like a class.
        let s = diverging.scores(&b, &pa);
        assert!(
            (s[0] - 1.0).abs() < 1e-5 && (s[1] + 1.0).abs() < 1e-5,
            "{s:?}"
        );
        let s = diverging.scores(&a0, &pb);
        assert!((s[1] - 1.0).abs() < 1e-5, "{s:?}");
    }
}
