//! ORB features (Rublee et al. 2011): FAST-9 corners on an image pyramid, ranked by the
//! Harris response, oriented by the intensity centroid, and described by 256 binary
//! intensity tests on the smoothed image, rotated by the corner's orientation.
//!
//! The test pattern is drawn here from a fixed seed (Gaussian around the corner, as in the
//! BRIEF paper's best sampling), not the learned pattern OpenCV ships.

use std::sync::OnceLock;

use image::{imageops, GrayImage};

use seeswitch_switcher::rng::SplitMix64;

/// Radius of the disc the orientation and the tests see, pixels of a pyramid level.
const PATCH_RADIUS: i32 = 15;
/// Corners nearer the border than this are dropped: a rotated test point reaches
/// `PATCH_RADIUS·√2` from the centre.
const MARGIN: i32 = 22;
/// The 16 pixels of the radius-3 Bresenham circle, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// Detection parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbConfig {
    /// Most features per image (over all levels, shared in proportion to level area).
    pub max_features: usize,
    /// FAST's intensity threshold (0–255).
    pub fast_threshold: u8,
    /// Pyramid levels.
    pub levels: usize,
    /// Downscale factor between levels.
    pub scale: f32,
}

impl Default for OrbConfig {
    /// 300 features, threshold 20, 3 levels at 1.3× (sized for 224×224 eye-in-hand frames).
    fn default() -> Self {
        OrbConfig {
            max_features: 300,
            fast_threshold: 20,
            levels: 3,
            scale: 1.3,
        }
    }
}

/// A detected corner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    /// Position in the full-resolution image, pixels.
    pub x: f32,
    /// Position in the full-resolution image, pixels.
    pub y: f32,
    /// Orientation, radians.
    pub angle: f32,
    /// Harris response (larger: more corner-like).
    pub response: f32,
    /// Pyramid level it was found on.
    pub level: usize,
}

/// A 256-bit binary descriptor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Descriptor(pub [u64; 4]);

impl Descriptor {
    /// Number of differing bits.
    pub fn hamming(&self, other: &Descriptor) -> u32 {
        self.0
            .iter()
            .zip(&other.0)
            .map(|(a, b)| (a ^ b).count_ones())
            .sum()
    }
}

/// The 256 test pairs, drawn once: coordinates from N(0, (31/5)²), clipped to the patch.
fn pattern() -> &'static [[(f32, f32); 2]; 256] {
    static PATTERN: OnceLock<[[(f32, f32); 2]; 256]> = OnceLock::new();
    PATTERN.get_or_init(|| {
        let mut rng = SplitMix64::new(0x0_B81E_F000);
        let sigma = 31.0 / 5.0;
        let mut gauss = move || {
            // Box–Muller; 1 - u keeps the logarithm finite.
            let u = 1.0 - rng.next_f32();
            let v = rng.next_f32();
            let g = (-2.0 * u.ln()).sqrt() * (2.0 * std::f32::consts::PI * v).cos();
            (g * sigma).clamp(-(PATCH_RADIUS as f32), PATCH_RADIUS as f32)
        };
        let mut p = [[(0f32, 0f32); 2]; 256];
        for pair in p.iter_mut() {
            *pair = [(gauss(), gauss()), (gauss(), gauss())];
        }
        p
    })
}

/// Whether `(x, y)` passes the FAST-9 segment test: 9 contiguous circle pixels all brighter
/// than the centre by more than `t`, or all darker.
fn is_fast_corner(img: &GrayImage, x: i32, y: i32, t: i16) -> bool {
    let c = img.get_pixel(x as u32, y as u32).0[0] as i16;
    let sign = |(dx, dy): (i32, i32)| {
        let v = img.get_pixel((x + dx) as u32, (y + dy) as u32).0[0] as i16;
        if v > c + t {
            1i8
        } else if v < c - t {
            -1
        } else {
            0
        }
    };
    let s: Vec<i8> = CIRCLE.iter().map(|&o| sign(o)).collect();
    // Runs may wrap around: walk the circle twice.
    let (mut run, mut last) = (0, 0i8);
    for k in 0..32 {
        let v = s[k % 16];
        if v != 0 && v == last {
            run += 1;
        } else {
            run = usize::from(v != 0);
        }
        last = v;
        if run >= 9 {
            return true;
        }
    }
    false
}

/// Harris response `det(M) − 0.04·tr(M)²` of the gradient products over a 7×7 window.
fn harris(img: &GrayImage, x: i32, y: i32) -> f32 {
    let at = |x: i32, y: i32| img.get_pixel(x as u32, y as u32).0[0] as f32;
    let (mut a, mut b, mut c) = (0f32, 0f32, 0f32);
    for dy in -3..=3 {
        for dx in -3..=3 {
            let (px, py) = (x + dx, y + dy);
            let ix = (at(px + 1, py) - at(px - 1, py)) / 2.0;
            let iy = (at(px, py + 1) - at(px, py - 1)) / 2.0;
            a += ix * ix;
            b += iy * iy;
            c += ix * iy;
        }
    }
    a * b - c * c - 0.04 * (a + b) * (a + b)
}

/// Orientation of the intensity centroid of the disc around `(x, y)`.
fn orientation(img: &GrayImage, x: i32, y: i32) -> f32 {
    let (mut m10, mut m01) = (0f32, 0f32);
    for dy in -PATCH_RADIUS..=PATCH_RADIUS {
        for dx in -PATCH_RADIUS..=PATCH_RADIUS {
            if dx * dx + dy * dy <= PATCH_RADIUS * PATCH_RADIUS {
                let v = img.get_pixel((x + dx) as u32, (y + dy) as u32).0[0] as f32;
                m10 += dx as f32 * v;
                m01 += dy as f32 * v;
            }
        }
    }
    m01.atan2(m10)
}

/// The rotated BRIEF tests on the smoothed level image.
fn describe(smooth: &GrayImage, x: i32, y: i32, angle: f32) -> Descriptor {
    let (s, c) = angle.sin_cos();
    let at = |(px, py): (f32, f32)| {
        let rx = (c * px - s * py).round() as i32;
        let ry = (s * px + c * py).round() as i32;
        smooth.get_pixel((x + rx) as u32, (y + ry) as u32).0[0]
    };
    let mut d = [0u64; 4];
    for (i, [p, q]) in pattern().iter().enumerate() {
        if at(*p) < at(*q) {
            d[i / 64] |= 1 << (i % 64);
        }
    }
    Descriptor(d)
}

/// The corners of one pyramid level that pass FAST and survive 3×3 non-maximum suppression
/// of their Harris response, strongest first (ties: row-major order).
fn level_corners(img: &GrayImage, threshold: u8) -> Vec<(i32, i32, f32)> {
    let (w, h) = (img.width() as i32, img.height() as i32);
    if w <= 2 * MARGIN || h <= 2 * MARGIN {
        return Vec::new();
    }
    let mut score = vec![f32::NEG_INFINITY; (w * h) as usize];
    for y in MARGIN..h - MARGIN {
        for x in MARGIN..w - MARGIN {
            if is_fast_corner(img, x, y, i16::from(threshold)) {
                score[(y * w + x) as usize] = harris(img, x, y);
            }
        }
    }
    let mut out = Vec::new();
    for y in MARGIN..h - MARGIN {
        for x in MARGIN..w - MARGIN {
            let s = score[(y * w + x) as usize];
            if s == f32::NEG_INFINITY {
                continue;
            }
            let is_max = (-1..=1).all(|dy| {
                (-1..=1).all(|dx| {
                    let o = score[((y + dy) * w + x + dx) as usize];
                    (dx == 0 && dy == 0) || o < s || (o == s && (dy, dx) > (0, 0))
                })
            });
            if is_max {
                out.push((x, y, s));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out
}

/// Detects and describes up to `config.max_features` ORB features of `gray`.
pub fn detect_and_describe(gray: &GrayImage, config: &OrbConfig) -> Vec<(Keypoint, Descriptor)> {
    let levels = config.levels.max(1);
    let area: Vec<f32> = (0..levels)
        .map(|l| config.scale.powi(-2 * l as i32))
        .collect();
    let total: f32 = area.iter().sum();
    let mut out = Vec::new();
    for (l, share) in area.iter().enumerate() {
        let f = config.scale.powi(l as i32);
        let img = if l == 0 {
            gray.clone()
        } else {
            let (w, h) = (
                (gray.width() as f32 / f).round() as u32,
                (gray.height() as f32 / f).round() as u32,
            );
            imageops::resize(gray, w.max(1), h.max(1), imageops::FilterType::Triangle)
        };
        let smooth = imageops::blur(&img, 2.0);
        let quota = ((config.max_features as f32) * share / total).round() as usize;
        for (x, y, response) in level_corners(&img, config.fast_threshold)
            .into_iter()
            .take(quota)
        {
            let angle = orientation(&img, x, y);
            out.push((
                Keypoint {
                    x: x as f32 * f,
                    y: y as f32 * f,
                    angle,
                    response,
                    level: l,
                },
                describe(&smooth, x, y, angle),
            ));
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use image::Luma;

    /// Random grey rectangles on grey: corners everywhere, none alike.
    pub(crate) fn texture(seed: u64, side: u32) -> GrayImage {
        let mut rng = SplitMix64::new(seed);
        let mut img = GrayImage::from_pixel(side, side, Luma([128]));
        for _ in 0..60 {
            let x0 = (rng.next_f32() * side as f32) as u32;
            let y0 = (rng.next_f32() * side as f32) as u32;
            let w = 6 + (rng.next_f32() * 24.0) as u32;
            let h = 6 + (rng.next_f32() * 24.0) as u32;
            let v = (rng.next_f32() * 255.0) as u8;
            for y in y0..(y0 + h).min(side) {
                for x in x0..(x0 + w).min(side) {
                    img.put_pixel(x, y, Luma([v]));
                }
            }
        }
        img
    }

    #[test]
    fn baseline_fast_finds_the_corners_of_a_square_and_nothing_on_flat_ground() {
        let cfg = OrbConfig {
            levels: 1,
            ..OrbConfig::default()
        };
        let flat = GrayImage::from_pixel(128, 128, Luma([90]));
        assert!(detect_and_describe(&flat, &cfg).is_empty());
        let mut square = flat.clone();
        for y in 40..90 {
            for x in 40..90 {
                square.put_pixel(x, y, Luma([220]));
            }
        }
        let found = detect_and_describe(&square, &cfg);
        let corners = [(40.0, 40.0), (89.0, 40.0), (40.0, 89.0), (89.0, 89.0)];
        for (cx, cy) in corners {
            assert!(
                found
                    .iter()
                    .any(|(k, _)| (k.x - cx).abs() <= 2.0 && (k.y - cy).abs() <= 2.0),
                "no corner near ({cx}, {cy}): {found:?}"
            );
        }
        // The middle of an edge is not a corner.
        assert!(found
            .iter()
            .all(|(k, _)| !((k.x - 65.0).abs() < 8.0 && (k.y - 40.0).abs() < 2.0)));
    }

    #[test]
    fn baseline_descriptors_survive_rotation() {
        let img = texture(3, 160);
        let rot = imageops::rotate90(&img);
        let cfg = OrbConfig::default();
        let a = detect_and_describe(&img, &cfg);
        let b = detect_and_describe(&rot, &cfg);
        assert!(a.len() > 50, "{} features", a.len());
        // rotate90 maps (x, y) to (h − 1 − y, x).
        let mut consistent = 0;
        for (ka, da) in &a {
            let (kb, _) = b
                .iter()
                .min_by_key(|(_, db)| da.hamming(db))
                .expect("features in the rotated image");
            let (ex, ey) = (159.0 - ka.y, ka.x);
            if (kb.x - ex).abs() <= 3.0 && (kb.y - ey).abs() <= 3.0 {
                consistent += 1;
            }
        }
        assert!(
            consistent * 2 > a.len(),
            "{consistent} of {} nearest matches are where the rotation puts them",
            a.len()
        );
        let d = Descriptor([u64::MAX, 0, 1, 0]);
        assert_eq!(d.hamming(&Descriptor([0; 4])), 65);
    }
}
