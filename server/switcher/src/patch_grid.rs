//! A frame as the monitor compares it: its 16×16 grid of `local` patch tokens (after block
//! [`LOCAL_LAYER`](super::embed::LOCAL_LAYER)), kept as bytes, and the **patch match** of a
//! view against it.
//!
//! The patch match of a query against a reference: for each of the query's patches, its best
//! cosine among the reference's patches at the same grid place or one place away (so a camera
//! a few pixels off still lines up), then the [`MATCH_RANK`]-th worst of those 256 values. A
//! change of the scene — a peg in another slot, a door shut — leaves a few patches with no
//! counterpart nearby and so a low match, where a pooled vector of the whole view averages
//! it away among a camera's small shifts and a lamp's brightness.

use super::error::{Result, SwitcherError};
use super::{Embedding, DIM, PATCHES};

/// Side of the patch grid.
const SIDE: usize = 16;

/// The rank, from the worst, of the patch whose match is the view's (0: the worst): the
/// third-worst of 256, so one or two patches of sensor noise do not decide.
pub const MATCH_RANK: usize = 2;

/// Scale of the tokens' bytes: a unit token's components are in `-1..=1`.
const SCALE: f32 = 127.0;

/// A frame's L2-normalised `local` tokens, each component a signed byte (`round(127·x)`):
/// 96 KiB a frame instead of 384 KiB; a cosine moves by well under 0.01, and one is an
/// integer dot product.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PatchGrid {
    tokens: Vec<i8>,
}

impl PatchGrid {
    /// The grid of `embedding`, whose `local` tokens must be finite and of the backbone's
    /// shape.
    pub fn of(embedding: &Embedding) -> Result<Self> {
        embedding.check_shapes()?;
        let local = &embedding.local;
        if local.iter().any(|x| !x.is_finite()) {
            return Err(SwitcherError::BadQuery(
                "a local token value is not finite".into(),
            ));
        }
        let tokens = local
            .iter()
            .map(|x| (x.clamp(-1.0, 1.0) * SCALE).round() as i8)
            .collect();
        Ok(PatchGrid { tokens })
    }

    fn token(&self, k: usize) -> &[i8] {
        &self.tokens[k * DIM..(k + 1) * DIM]
    }

    /// The patch match of `query` against this grid (see the module's documentation).
    pub fn matched(&self, query: &PatchGrid) -> f32 {
        let mut best = [0f32; PATCHES];
        for (p, slot) in best.iter_mut().enumerate() {
            let q = query.token(p);
            let (x, y) = ((p % SIDE) as isize, (p / SIDE) as isize);
            let mut m = i32::MIN;
            for ny in (y - 1).max(0)..=(y + 1).min(SIDE as isize - 1) {
                for nx in (x - 1).max(0)..=(x + 1).min(SIDE as isize - 1) {
                    let r = self.token(ny as usize * SIDE + nx as usize);
                    m = m.max(dot(q, r));
                }
            }
            *slot = m as f32 / (SCALE * SCALE);
        }
        best.select_nth_unstable_by(MATCH_RANK, f32::total_cmp);
        best[MATCH_RANK]
    }
}

/// `q · r` of two byte tokens, unscaled (at most 384·127², well inside an `i32`).
fn dot(q: &[i8], r: &[i8]) -> i32 {
    q.iter()
        .zip(r)
        .map(|(&a, &b)| i32::from(a) * i32::from(b))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An embedding whose local token at each place is a unit vector along axis `f(place)`.
    fn grid_embedding(f: impl Fn(usize) -> usize) -> Embedding {
        let mut local = vec![0f32; PATCHES * DIM];
        for p in 0..PATCHES {
            local[p * DIM + f(p) % DIM] = 1.0;
        }
        Embedding {
            cls: vec![0.0; DIM],
            patches: vec![0.0; PATCHES * DIM],
            attn: vec![0.0; super::super::HEADS * PATCHES],
            local,
        }
    }

    #[test]
    fn a_view_shifted_by_one_place_still_matches_and_a_changed_patch_does_not() {
        let reference = PatchGrid::of(&grid_embedding(|p| p)).unwrap();
        // The same view, one grid place to the right (the left column repeats).
        let grid = |e: &Embedding| PatchGrid::of(e).unwrap();
        let shifted = grid_embedding(|p| if p % SIDE == 0 { p } else { p - 1 });
        assert!((reference.matched(&grid(&shifted)) - 1.0).abs() < 1e-6);
        // Three places show something the reference has nowhere near: the match is the
        // third-worst patch's, 0.
        let changed = grid_embedding(|p| if p < 3 { 300 + p } else { p });
        assert!(reference.matched(&grid(&changed)).abs() < 1e-6);
        // Two such places are outvoted.
        let two = grid_embedding(|p| if p < 2 { 300 + p } else { p });
        assert!((reference.matched(&grid(&two)) - 1.0).abs() < 1e-6);
    }

    proptest::proptest! {
        /// A grid matches itself at about 1 (what its bytes lose), and every match is a cosine.
        #[test]
        fn a_grid_matches_itself_best(seed in 0u64..1000, other in 0u64..1000) {
            let unit_tokens = |seed: u64| {
                let mut rng = crate::rng::SplitMix64::new(seed);
                let mut e = grid_embedding(|_| 0);
                for token in e.local.chunks_mut(DIM) {
                    for x in token.iter_mut() {
                        *x = rng.next_f32() - 0.5;
                    }
                    let n = token.iter().map(|x| x * x).sum::<f32>().sqrt();
                    token.iter_mut().for_each(|x| *x /= n);
                }
                PatchGrid::of(&e).unwrap()
            };
            let (a, b) = (unit_tokens(seed), unit_tokens(other));
            let own = a.matched(&a);
            proptest::prop_assert!((own - 1.0).abs() < 0.02, "{}", own);
            let cross = a.matched(&b);
            proptest::prop_assert!((-1.02..=1.02).contains(&cross), "{}", cross);
            if seed != other {
                proptest::prop_assert!(cross < own);
            }
        }
    }

    #[test]
    fn a_non_finite_token_is_refused() {
        let mut e = grid_embedding(|p| p);
        e.local[5] = f32::NAN;
        assert!(PatchGrid::of(&e).is_err());
    }
}
