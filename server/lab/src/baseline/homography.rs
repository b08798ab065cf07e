//! Planar homographies: the normalised direct linear transform from point correspondences,
//! and RANSAC around it (a seeded, fixed number of 4-point hypotheses, then a least-squares
//! refit on the best consensus set), so the inlier count is reproducible.

use seeswitch_switcher::rng::SplitMix64;

/// A 2-D point (pixels).
pub type Point = [f64; 2];

/// A 3×3 homography, row-major, `h[8] == 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [f64; 9]);

impl Homography {
    /// Maps `p`; `None` when it goes to infinity.
    pub fn apply(&self, p: Point) -> Option<Point> {
        let h = &self.0;
        let w = h[6] * p[0] + h[7] * p[1] + h[8];
        if w.abs() < 1e-12 {
            return None;
        }
        Some([
            (h[0] * p[0] + h[1] * p[1] + h[2]) / w,
            (h[3] * p[0] + h[4] * p[1] + h[5]) / w,
        ])
    }

    /// Distance between the image of `from` and `to` (infinite when `from` maps to infinity).
    pub fn transfer_error(&self, from: Point, to: Point) -> f64 {
        self.apply(from)
            .map_or(f64::INFINITY, |q| (q[0] - to[0]).hypot(q[1] - to[1]))
    }
}

/// The similarity that moves points to their centroid and scales their mean distance to √2
/// (Hartley's normalisation: it makes the DLT's linear system well conditioned).
fn normaliser(points: impl Iterator<Item = Point> + Clone) -> [f64; 3] {
    let n = points.clone().count().max(1) as f64;
    let (sx, sy) = points
        .clone()
        .fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
    let (cx, cy) = (sx / n, sy / n);
    let mean = points.map(|p| (p[0] - cx).hypot(p[1] - cy)).sum::<f64>() / n;
    let s = if mean > 1e-12 {
        std::f64::consts::SQRT_2 / mean
    } else {
        1.0
    };
    [s, -s * cx, -s * cy]
}

/// The least-squares homography mapping each `.0` to its `.1` (at least 4 pairs; exact for
/// 4), by the normalised DLT with `h33 = 1`. `None` for degenerate configurations.
pub fn fit(pairs: &[(Point, Point)]) -> Option<Homography> {
    if pairs.len() < 4 {
        return None;
    }
    let na = normaliser(pairs.iter().map(|p| p.0));
    let nb = normaliser(pairs.iter().map(|p| p.1));
    let norm = |t: &[f64; 3], p: Point| [t[0] * p[0] + t[1], t[0] * p[1] + t[2]];
    // Normal equations AᵀA h = Aᵀb of the 2n×8 system (two rows per correspondence).
    let mut ata = [[0f64; 8]; 8];
    let mut atb = [0f64; 8];
    for (a, b) in pairs {
        let [x, y] = norm(&na, *a);
        let [u, v] = norm(&nb, *b);
        let rows = [
            ([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y], u),
            ([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y], v),
        ];
        for (r, rhs) in rows {
            for i in 0..8 {
                atb[i] += r[i] * rhs;
                for j in 0..8 {
                    ata[i][j] += r[i] * r[j];
                }
            }
        }
    }
    let h = solve8(ata, atb)?;
    // Undo the normalisations: H = Tb⁻¹ · Hn · Ta.
    let hn = [h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0];
    let ta = [na[0], 0.0, na[1], 0.0, na[0], na[2], 0.0, 0.0, 1.0];
    let tb_inv = [
        1.0 / nb[0],
        0.0,
        -nb[1] / nb[0],
        0.0,
        1.0 / nb[0],
        -nb[2] / nb[0],
        0.0,
        0.0,
        1.0,
    ];
    let m = mul3(&mul3(&tb_inv, &hn), &ta);
    if m[8].abs() < 1e-12 || m.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(Homography(m.map(|x| x / m[8])))
}

fn mul3(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut c = [0f64; 9];
    for i in 0..3 {
        for j in 0..3 {
            c[i * 3 + j] = (0..3).map(|k| a[i * 3 + k] * b[k * 3 + j]).sum();
        }
    }
    c
}

/// Gaussian elimination with partial pivoting; `None` when the system is (near) singular.
fn solve8(mut a: [[f64; 8]; 8], mut b: [f64; 8]) -> Option<[f64; 8]> {
    for col in 0..8 {
        let pivot = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-10 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (pivot_row, pivot_b) = (a[col], b[col]);
        for row in col + 1..8 {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[row] -= f * pivot_b;
        }
    }
    let mut x = [0f64; 8];
    for row in (0..8).rev() {
        let s: f64 = (row + 1..8).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// RANSAC's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacConfig {
    /// 4-point hypotheses drawn.
    pub iterations: usize,
    /// Largest transfer error of an inlier, pixels.
    pub threshold: f64,
    /// Seed of the hypothesis draws.
    pub seed: u64,
}

impl Default for RansacConfig {
    /// 500 hypotheses, 3 px, seed 0.
    fn default() -> Self {
        RansacConfig {
            iterations: 500,
            threshold: 3.0,
            seed: 0,
        }
    }
}

/// The best model and which pairs agree with it.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// The homography refitted on the consensus set.
    pub homography: Homography,
    /// Per pair, whether it is an inlier of `homography`.
    pub inliers: Vec<bool>,
}

impl RansacFit {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|x| **x).count()
    }
}

/// Twice the signed area of a triangle: near zero when three points are collinear.
fn area2(a: Point, b: Point, c: Point) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Robust homography from correspondences with outliers; `None` when no hypothesis has more
/// than its own 4 points (fewer than 5 pairs never give a fit).
pub fn ransac(pairs: &[(Point, Point)], config: &RansacConfig) -> Option<RansacFit> {
    if pairs.len() < 5 {
        return None;
    }
    let mut rng = SplitMix64::new(config.seed);
    let consensus = |h: &Homography| -> Vec<bool> {
        pairs
            .iter()
            .map(|(a, b)| h.transfer_error(*a, *b) <= config.threshold)
            .collect()
    };
    let mut best: Option<(usize, Homography)> = None;
    for _ in 0..config.iterations {
        let mut idx = [0usize; 4];
        for k in 0..4 {
            loop {
                let i = (rng.next_u64() % pairs.len() as u64) as usize;
                if !idx[..k].contains(&i) {
                    idx[k] = i;
                    break;
                }
            }
        }
        let sample: Vec<(Point, Point)> = idx.iter().map(|&i| pairs[i]).collect();
        // Three collinear points on either side make the 4-point system degenerate.
        let degenerate = |side: fn(&(Point, Point)) -> Point| {
            let p: Vec<Point> = sample.iter().map(side).collect();
            [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
                .iter()
                .any(|&(a, b, c)| area2(p[a], p[b], p[c]).abs() < 1.0)
        };
        if degenerate(|p| p.0) || degenerate(|p| p.1) {
            continue;
        }
        let Some(h) = fit(&sample) else { continue };
        let n = consensus(&h).iter().filter(|x| **x).count();
        if best.as_ref().is_none_or(|(m, _)| n > *m) {
            best = Some((n, h));
        }
    }
    let (n, h) = best?;
    if n <= 4 {
        return None;
    }
    let inliers = consensus(&h);
    let members: Vec<(Point, Point)> = pairs
        .iter()
        .zip(&inliers)
        .filter(|(_, i)| **i)
        .map(|(p, _)| *p)
        .collect();
    // The refit uses every inlier; keep it only if it does not lose consensus.
    let fit = match fit(&members) {
        Some(refit) if consensus(&refit).iter().filter(|x| **x).count() >= n => RansacFit {
            inliers: consensus(&refit),
            homography: refit,
        },
        _ => RansacFit {
            homography: h,
            inliers,
        },
    };
    Some(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Homography {
        Homography([1.1, 0.05, 12.0, -0.03, 0.95, -7.0, 1e-4, -2e-4, 1.0])
    }

    fn grid() -> Vec<Point> {
        (0..36)
            .map(|i| [10.0 + 37.0 * (i % 6) as f64, 8.0 + 41.0 * (i / 6) as f64])
            .collect()
    }

    #[test]
    fn baseline_dlt_recovers_a_known_homography() {
        let h = truth();
        let pairs: Vec<(Point, Point)> = grid()
            .into_iter()
            .map(|p| (p, h.apply(p).unwrap()))
            .collect();
        let est = fit(&pairs).unwrap();
        for (a, b) in &pairs {
            assert!(est.transfer_error(*a, *b) < 1e-6);
        }
        // Exactly determined from 4 points; degenerate (collinear) input is refused.
        let est4 = fit(&pairs[..1]
            .iter()
            .chain(&pairs[5..6])
            .chain(&pairs[30..31])
            .chain(&pairs[35..36])
            .copied()
            .collect::<Vec<_>>())
        .unwrap();
        assert!(est4.transfer_error(pairs[14].0, pairs[14].1) < 1e-6);
        let line: Vec<(Point, Point)> =
            (0..5).map(|i| ([i as f64, 0.0], [i as f64, 0.0])).collect();
        assert!(fit(&line).is_none());
    }

    #[test]
    fn baseline_ransac_separates_inliers_from_outliers_reproducibly() {
        let h = truth();
        let mut rng = SplitMix64::new(9);
        let mut pairs = Vec::new();
        let mut is_inlier = Vec::new();
        for (i, p) in grid().into_iter().enumerate() {
            if i % 3 == 0 {
                // An outlier: matched to a random place.
                pairs.push((
                    p,
                    [rng.next_f32() as f64 * 224.0, rng.next_f32() as f64 * 224.0],
                ));
                is_inlier.push(false);
            } else {
                let q = h.apply(p).unwrap();
                let noise = [rng.symmetric(0.5) as f64, rng.symmetric(0.5) as f64];
                pairs.push((p, [q[0] + noise[0], q[1] + noise[1]]));
                is_inlier.push(true);
            }
        }
        let cfg = RansacConfig::default();
        let fit = ransac(&pairs, &cfg).unwrap();
        assert_eq!(fit.inliers, is_inlier);
        assert_eq!(fit.inlier_count(), 24);
        assert_eq!(ransac(&pairs, &cfg), Some(fit));
        // Pure noise has no large consensus.
        let noise: Vec<(Point, Point)> = (0..30)
            .map(|_| {
                let mut r = || rng.next_f32() as f64 * 224.0;
                ([r(), r()], [r(), r()])
            })
            .collect();
        assert!(ransac(&noise, &cfg).is_none_or(|f| f.inlier_count() < 10));
    }
}
