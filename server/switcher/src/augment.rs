//! Views of a recorded frame as another execution would see it: the camera a little off and
//! the light a little different. The monitor calibrates on them (a recorded frame's view
//! against the part's frames is the evidence a real execution's view gives), so its
//! thresholds allow what a re-seated camera and a changed lamp do to a view, and no more.
//!
//! The sizes come from the hardware, not from scores: a camera mount re-seated by about
//! 2 mm tilts by about 0.02 rad, which at the 224-pixel network input of a ~60° lens moves
//! the image by about 4 pixels; room lighting changes brightness by some 15 %.

use super::embed::{IMAGENET_MEAN, IMAGENET_STD, INPUT_LEN};
use super::INPUT_SIDE;
use seeswitch_digest::Digest;

/// One perturbation of a network input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Image translation, pixels of the 224×224 input (x right, y down).
    pub shift_px: (f32, f32),
    /// Rotation about the image centre, radians.
    pub roll_rad: f32,
    /// Brightness factor.
    pub gain: f32,
}

/// The views the monitor calibrates on: each shifts, rolls and relights the frame, in
/// opposite directions.
pub const CAMERA_VIEWS: [View; 2] = [
    View {
        shift_px: (4.0, 2.0),
        roll_rad: 0.02,
        gain: 1.15,
    },
    View {
        shift_px: (-3.0, -4.0),
        roll_rad: -0.02,
        gain: 0.85,
    },
];

impl View {
    /// The name of `frame`'s view under this perturbation (what the embedding cache keys it
    /// by): a digest of the frame's digest and the perturbation's values.
    pub fn digest_of(&self, frame: &Digest) -> Digest {
        let mut bytes = Vec::with_capacity(32 + 16 + 8);
        bytes.extend_from_slice(b"seeswitch-view-v1");
        bytes.extend_from_slice(frame.as_bytes());
        for x in [self.shift_px.0, self.shift_px.1, self.roll_rad, self.gain] {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        Digest::of(&bytes)
    }

    /// The view of a preprocessed network input (channel-major, ImageNet-normalised, as
    /// [`super::embed::preprocess`] makes it): resampled bilinearly, edges repeated, and
    /// relit in the pixel range `0..=1`.
    pub fn apply(&self, input: &[f32]) -> Vec<f32> {
        assert_eq!(input.len(), INPUT_LEN, "a preprocessed network input");
        let side = INPUT_SIDE;
        let plane = side * side;
        let centre = (side as f32 - 1.0) / 2.0;
        let (sin, cos) = self.roll_rad.sin_cos();
        let mut out = vec![0f32; INPUT_LEN];
        for y in 0..side {
            for x in 0..side {
                // Where the output pixel comes from: the inverse of shift-then-roll.
                let (dx, dy) = (
                    x as f32 - centre - self.shift_px.0,
                    y as f32 - centre - self.shift_px.1,
                );
                let sx = cos * dx + sin * dy + centre;
                let sy = -sin * dx + cos * dy + centre;
                for c in 0..3 {
                    let v = bilinear(&input[c * plane..(c + 1) * plane], side, sx, sy);
                    let pixel = v * IMAGENET_STD[c] + IMAGENET_MEAN[c];
                    let lit = (pixel * self.gain).clamp(0.0, 1.0);
                    out[c * plane + y * side + x] = (lit - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
                }
            }
        }
        out
    }
}

/// `plane` (side × side) at (x, y), bilinearly, with its edge pixels repeated outside it.
fn bilinear(plane: &[f32], side: usize, x: f32, y: f32) -> f32 {
    let max = (side - 1) as f32;
    let (x, y) = (x.clamp(0.0, max), y.clamp(0.0, max));
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(side - 1), (y0 + 1).min(side - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize| plane[yy * side + xx];
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> Vec<f32> {
        let side = INPUT_SIDE;
        (0..INPUT_LEN)
            .map(|i| ((i % (side * side)) % side) as f32 / side as f32)
            .collect()
    }

    #[test]
    fn the_identity_view_changes_nothing() {
        let input = ramp();
        let id = View {
            shift_px: (0.0, 0.0),
            roll_rad: 0.0,
            gain: 1.0,
        };
        let out = id.apply(&input);
        let worst = input
            .iter()
            .zip(&out)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-5, "{worst}");
    }

    #[test]
    fn a_shift_moves_the_image_and_the_views_are_named_apart() {
        let input = ramp();
        let right = View {
            shift_px: (4.0, 0.0),
            roll_rad: 0.0,
            gain: 1.0,
        };
        let out = right.apply(&input);
        // Pixel 100 of row 50 now shows what pixel 96 showed.
        let at = |v: &[f32], x: usize| v[50 * INPUT_SIDE + x];
        assert!((at(&out, 100) - at(&input, 96)).abs() < 1e-5);
        let frame = Digest::of(b"frame");
        assert_ne!(
            CAMERA_VIEWS[0].digest_of(&frame),
            CAMERA_VIEWS[1].digest_of(&frame)
        );
        assert_ne!(CAMERA_VIEWS[0].digest_of(&frame), frame);
    }
}
