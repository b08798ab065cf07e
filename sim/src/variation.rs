//! What a seed changes in a scene, besides the task-board state: distractor objects, lighting,
//! a jitter of the eye-in-hand camera's mounting, and colours and textures. Drawn once from
//! the seed with ChaCha8 (its stream is fixed across platforms and `rand` versions), so the
//! same seed and config give the same MJCF text and so the same frames, bit for bit.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Which appearance factors a seed may vary, and how much.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariationConfig {
    /// Number of distractor objects (static, visual only) scattered on the table and board.
    pub distractors: usize,
    /// Vary the key light's direction and brightness and the ambient level.
    pub lighting: bool,
    /// Largest offset of the eye-in-hand camera's mount, metres (rotation: 10 × this, radians).
    pub camera_jitter: f64,
    /// Vary the table texture and the board, bowl, object and cable colours.
    pub colours: bool,
}

impl Default for VariationConfig {
    /// No variation: the nominal scene of the paper's controlled experiment.
    fn default() -> Self {
        VariationConfig {
            distractors: 0,
            lighting: false,
            camera_jitter: 0.0,
            colours: false,
        }
    }
}

impl VariationConfig {
    /// Every factor on, at moderate strength (for robustness data).
    pub fn all() -> Self {
        VariationConfig {
            distractors: 4,
            lighting: true,
            camera_jitter: 0.004,
            colours: true,
        }
    }
}

/// The shape of a distractor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DistractorShape {
    /// A box with these half sizes.
    Box([f64; 3]),
    /// An upright cylinder (radius, half height).
    Cylinder(f64, f64),
    /// A sphere of this radius.
    Sphere(f64),
}

/// One distractor resting on the table or the board.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distractor {
    /// Shape and size.
    pub shape: DistractorShape,
    /// Centre of its footprint on the supporting surface (x, y, world frame).
    pub xy: [f64; 2],
    /// Colour (RGBA).
    pub rgba: [f64; 4],
}

/// A drawn appearance: everything the seed decided.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Appearance {
    /// Key light direction (pointing from the light into the scene).
    pub light_dir: [f64; 3],
    /// Key light diffuse level.
    pub light_diffuse: f64,
    /// Ambient level of the headlight.
    pub ambient: f64,
    /// Eye-in-hand camera mount offset (hand frame, metres).
    pub eye_offset: [f64; 3],
    /// Eye-in-hand camera mount rotation (rotation vector, hand frame, radians).
    pub eye_rotation: [f64; 3],
    /// Table checker colours.
    pub table_rgb: [[f64; 3]; 2],
    /// Task-board colour.
    pub board_rgb: [f64; 3],
    /// Door colour.
    pub door_rgb: [f64; 3],
    /// Peg colour.
    pub peg_rgb: [f64; 3],
    /// Probe body colour.
    pub probe_rgb: [f64; 3],
    /// Bowl colour.
    pub bowl_rgb: [f64; 3],
    /// Cable colour.
    pub cable_rgb: [f64; 3],
    /// The distractors.
    pub distractors: Vec<Distractor>,
}

/// Places a distractor must keep clear of (slots, measurement point, bowl, post, the robot's
/// base), with the clearance radius: distractors are never in a demonstrator's way.
const KEEP_CLEAR: [([f64; 2], f64); 7] = [
    (crate::scene::SLOT_A, 0.07),
    (crate::scene::SLOT_B, 0.07),
    (crate::scene::MEASURE_POINT, 0.16),
    (crate::scene::BOWL, 0.12),
    (crate::scene::POST, 0.06),
    ([0.0, 0.0], 0.25),
    ([0.30, 0.0], 0.08),
];

impl Appearance {
    /// Draws the appearance for `seed` under `config`; factors that are off keep their
    /// nominal value, so the default config gives the nominal scene for every seed.
    pub fn draw(seed: u64, config: &VariationConfig) -> Appearance {
        let mut a = Appearance::nominal();
        // One stream per factor: turning one factor on or off leaves the others unchanged.
        let rng =
            |salt: u64| ChaCha8Rng::seed_from_u64(seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        if config.lighting {
            let r = &mut rng(1);
            a.light_dir = [r.gen_range(-0.5..0.5), r.gen_range(-0.5..0.5), -1.0];
            a.light_diffuse = r.gen_range(0.3..0.7);
            a.ambient = r.gen_range(0.15..0.45);
        }
        if config.camera_jitter > 0.0 {
            let r = &mut rng(2);
            let j = config.camera_jitter;
            a.eye_offset = [r.gen_range(-j..j), r.gen_range(-j..j), r.gen_range(-j..j)];
            let k = 10.0 * j;
            a.eye_rotation = [r.gen_range(-k..k), r.gen_range(-k..k), r.gen_range(-k..k)];
        }
        if config.colours {
            let r = &mut rng(3);
            let jitter = |c: [f64; 3], r: &mut ChaCha8Rng| {
                c.map(|v| (v + r.gen_range(-0.15..0.15)).clamp(0.0, 1.0))
            };
            a.table_rgb = [jitter(a.table_rgb[0], r), jitter(a.table_rgb[1], r)];
            a.board_rgb = jitter(a.board_rgb, r);
            a.door_rgb = jitter(a.door_rgb, r);
            a.peg_rgb = jitter(a.peg_rgb, r);
            a.probe_rgb = jitter(a.probe_rgb, r);
            a.bowl_rgb = jitter(a.bowl_rgb, r);
            // Drawn last: the colours above stay what they were before the cable existed.
            a.cable_rgb = jitter(a.cable_rgb, r);
        }
        let r = &mut rng(4);
        while a.distractors.len() < config.distractors {
            let xy = [r.gen_range(0.22..0.70), r.gen_range(-0.40..0.40)];
            let clear = KEEP_CLEAR
                .iter()
                .all(|(c, rad)| ((xy[0] - c[0]).powi(2) + (xy[1] - c[1]).powi(2)).sqrt() > *rad);
            let far_from_others = a
                .distractors
                .iter()
                .all(|d| ((xy[0] - d.xy[0]).powi(2) + (xy[1] - d.xy[1]).powi(2)).sqrt() > 0.06);
            // Draw shape and colour whether or not the spot is kept, so the stream stays simple.
            let shape = match r.gen_range(0..3) {
                0 => DistractorShape::Box([
                    r.gen_range(0.01..0.03),
                    r.gen_range(0.01..0.03),
                    r.gen_range(0.008..0.025),
                ]),
                1 => DistractorShape::Cylinder(r.gen_range(0.01..0.025), r.gen_range(0.01..0.03)),
                _ => DistractorShape::Sphere(r.gen_range(0.012..0.025)),
            };
            let rgba = [
                r.gen_range(0.0..1.0),
                r.gen_range(0.0..1.0),
                r.gen_range(0.0..1.0),
                1.0,
            ];
            if clear && far_from_others {
                a.distractors.push(Distractor { shape, xy, rgba });
            }
        }
        a
    }

    /// The nominal appearance (no variation).
    pub fn nominal() -> Appearance {
        Appearance {
            light_dir: [0.2, 0.1, -1.0],
            light_diffuse: 0.5,
            ambient: 0.35,
            eye_offset: [0.0; 3],
            eye_rotation: [0.0; 3],
            table_rgb: [[0.55, 0.45, 0.35], [0.50, 0.40, 0.31]],
            board_rgb: [0.20, 0.22, 0.25],
            door_rgb: [0.75, 0.75, 0.72],
            peg_rgb: [0.95, 0.55, 0.10],
            probe_rgb: [0.10, 0.35, 0.85],
            bowl_rgb: [0.85, 0.85, 0.85],
            cable_rgb: [0.55, 0.20, 0.65],
            distractors: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_appearance_and_factors_are_independent() {
        let all = VariationConfig::all();
        assert_eq!(Appearance::draw(7, &all), Appearance::draw(7, &all));
        assert_ne!(Appearance::draw(7, &all), Appearance::draw(8, &all));
        let lights_only = VariationConfig {
            lighting: true,
            ..VariationConfig::default()
        };
        let a = Appearance::draw(7, &lights_only);
        assert_eq!(a.light_dir, Appearance::draw(7, &all).light_dir);
        assert_eq!(a.peg_rgb, Appearance::nominal().peg_rgb);
        assert_eq!(
            Appearance::draw(3, &VariationConfig::default()),
            Appearance::nominal()
        );
        assert_eq!(Appearance::draw(3, &all).distractors.len(), 4);
    }
}
