//! Deterministic synthetic eye-in-hand scenes: coloured shapes on a textured background,
//! rendered in Rust from a seed, for the Switcher's tests and `bench switcher` (the
//! authors' images are not redistributable, and a test must not depend on a download).

use image::{ImageEncoder, Rgb, RgbImage};

use super::rng::SplitMix64;

/// A filled shape, in coordinates relative to the image (0..1 on both axes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shape {
    /// Disc or axis-aligned square.
    pub round: bool,
    /// Centre, x.
    pub cx: f32,
    /// Centre, y.
    pub cy: f32,
    /// Radius (disc) or half side (square), relative to the image width.
    pub size: f32,
    /// Fill colour.
    pub color: [u8; 3],
}

impl Shape {
    /// Whether the pixel centre (`px`, `py`) of a `width`×`height` image lies inside.
    pub fn covers(&self, px: u32, py: u32, width: u32, height: u32) -> bool {
        let w = width as f32;
        let dx = px as f32 + 0.5 - self.cx * w;
        let dy = py as f32 + 0.5 - self.cy * height as f32;
        let r = self.size * w;
        if self.round {
            dx * dx + dy * dy <= r * r
        } else {
            dx.abs() <= r && dy.abs() <= r
        }
    }
}

/// The background: `None` is plain mid-grey; `Some(seed)` a deterministic texture (coloured
/// horizontal stripes plus per-pixel noise), like a table top.
pub fn render(width: u32, height: u32, background: Option<u64>, shapes: &[Shape]) -> RgbImage {
    let (base, freq, phase) = match background {
        None => ([128u8, 128, 128], 0.0, 0.0),
        Some(s) => {
            let mut r = SplitMix64::new(s);
            let base = [
                60 + (r.next_u64() % 80) as u8,
                60 + (r.next_u64() % 80) as u8,
                60 + (r.next_u64() % 80) as u8,
            ];
            (
                base,
                0.05 + r.next_f32() * 0.1,
                r.next_f32() * std::f32::consts::TAU,
            )
        }
    };
    let noise_seed = background.unwrap_or(0);
    RgbImage::from_fn(width, height, |px, py| {
        // The last shape is on top.
        if let Some(s) = shapes
            .iter()
            .rev()
            .find(|s| s.covers(px, py, width, height))
        {
            return Rgb(s.color);
        }
        if background.is_none() {
            return Rgb(base);
        }
        // Horizontal stripes: a mirrored board is the same board, as a mirrored scene should be.
        let stripe = (py as f32 * freq + phase).sin() * 18.0;
        let h = SplitMix64::new(noise_seed ^ (u64::from(px) << 32 | u64::from(py))).next_u64();
        let noise = (h % 25) as f32 - 12.0;
        Rgb(base.map(|c| (f32::from(c) + stripe + noise).clamp(0.0, 255.0) as u8))
    })
}

/// The shapes of scene `class` of a synthetic task board, seen at timestep `t`: each class
/// has its own objects (colours, kinds, places, from `seed` and `class`); `t` moves the
/// camera slightly, as along a demonstrated trajectory (fractional `t` is a view between
/// two recorded timesteps, as a later rollout gives).
pub fn board_scene(seed: u64, class: usize, t: f32) -> Vec<Shape> {
    let mut r = SplitMix64::new(seed.wrapping_mul(31).wrapping_add(class as u64 + 1));
    let drift = t * 0.004;
    (0..3)
        .map(|_| Shape {
            round: r.next_u64() & 1 == 0,
            cx: 0.2 + r.next_f32() * 0.6 + drift,
            cy: 0.2 + r.next_f32() * 0.4 + drift * 0.5,
            size: 0.10 + r.next_f32() * 0.08,
            color: [
                (r.next_u64() % 256) as u8,
                (r.next_u64() % 256) as u8,
                (r.next_u64() % 256) as u8,
            ],
        })
        .collect()
}

/// PNG bytes of an image.
pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    // Encoding into a Vec cannot fail for a well-formed RgbImage.
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map(|()| out)
        .unwrap_or_default()
}

/// JPEG bytes of an image (quality 90).
pub fn jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map(|()| out)
        .unwrap_or_default()
}
