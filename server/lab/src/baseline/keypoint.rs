//! The keypoint-matching Switcher (paper Sec. IV-C, "SIFT matching"): ORB features of every
//! training image, kept per class; a query is matched to each training image (nearest
//! Hamming neighbour, Lowe's ratio test), and a class scores the largest RANSAC-homography
//! inlier count over its images. The prediction is the class of highest score.

use image::{imageops, GrayImage, RgbImage};

use super::homography::{ransac, Point, RansacConfig};
use super::orb::{detect_and_describe, Descriptor, Keypoint, OrbConfig};

/// The baseline's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeypointConfig {
    /// Feature detection.
    pub orb: OrbConfig,
    /// A match is kept when its distance is below this fraction of the second best.
    pub ratio: f32,
    /// Largest Hamming distance of a kept match (of 256 bits).
    pub max_distance: u32,
    /// The homography fit.
    pub ransac: RansacConfig,
}

impl Default for KeypointConfig {
    /// ORB defaults, ratio 0.8, distance ≤ 64, RANSAC 500 × 3 px.
    fn default() -> Self {
        KeypointConfig {
            orb: OrbConfig::default(),
            ratio: 0.8,
            max_distance: 64,
            ransac: RansacConfig::default(),
        }
    }
}

type Features = Vec<(Keypoint, Descriptor)>;

/// Training images' features, per class.
#[derive(Clone, Debug)]
pub struct KeypointClassifier {
    config: KeypointConfig,
    /// Per class, per training image, its features.
    classes: Vec<Vec<Features>>,
}

fn features(img: &RgbImage, config: &OrbConfig) -> Features {
    let gray: GrayImage = imageops::grayscale(img);
    detect_and_describe(&gray, config)
}

impl KeypointClassifier {
    /// Extracts the features of `images`, one list per class (class `c` is index `c`).
    pub fn train(config: KeypointConfig, images: &[Vec<&RgbImage>]) -> KeypointClassifier {
        let classes = images
            .iter()
            .map(|class| class.iter().map(|i| features(i, &config.orb)).collect())
            .collect();
        KeypointClassifier { config, classes }
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes.len()
    }

    /// Per class, the largest inlier count of a query over that class's training images,
    /// and the index of the largest (the lowest among equals).
    pub fn classify(&self, query: &RgbImage) -> (usize, Vec<usize>) {
        let q = features(query, &self.config.orb);
        let scores: Vec<usize> = self
            .classes
            .iter()
            .map(|class| class.iter().map(|t| self.inliers(&q, t)).max().unwrap_or(0))
            .collect();
        let mut best = 0;
        for (i, s) in scores.iter().enumerate() {
            if *s > scores[best] {
                best = i;
            }
        }
        (best, scores)
    }

    /// Inliers of the homography between a query's and one training image's ratio-test
    /// matches.
    fn inliers(&self, query: &Features, train: &Features) -> usize {
        if train.len() < 2 {
            return 0;
        }
        let mut pairs: Vec<(Point, Point)> = Vec::new();
        for (kq, dq) in query {
            let (mut best, mut second, mut at) = (u32::MAX, u32::MAX, 0);
            for (i, (_, dt)) in train.iter().enumerate() {
                let d = dq.hamming(dt);
                if d < best {
                    second = best;
                    best = d;
                    at = i;
                } else if d < second {
                    second = d;
                }
            }
            if best <= self.config.max_distance && (best as f32) < self.config.ratio * second as f32
            {
                let kt = &train[at].0;
                pairs.push((
                    [f64::from(kq.x), f64::from(kq.y)],
                    [f64::from(kt.x), f64::from(kt.y)],
                ));
            }
        }
        ransac(&pairs, &self.config.ransac).map_or(0, |f| f.inlier_count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::orb::tests::texture;
    use image::{DynamicImage, Rgb};

    fn rgb(g: &GrayImage) -> RgbImage {
        DynamicImage::ImageLuma8(g.clone()).to_rgb8()
    }

    /// `img` moved by (dx, dy), uncovered pixels grey.
    fn shifted(img: &RgbImage, dx: u32, dy: u32) -> RgbImage {
        RgbImage::from_fn(img.width(), img.height(), |x, y| {
            if x >= dx && y >= dy {
                *img.get_pixel(x - dx, y - dy)
            } else {
                Rgb([128, 128, 128])
            }
        })
    }

    #[test]
    fn baseline_keypoints_pick_the_class_whose_scene_the_query_shows() {
        let a = rgb(&texture(1, 160));
        let b = rgb(&texture(2, 160));
        let clf = KeypointClassifier::train(KeypointConfig::default(), &[vec![&a], vec![&b]]);
        assert_eq!(clf.classes(), 2);
        for (query, class) in [(shifted(&a, 6, 4), 0), (shifted(&b, 3, 7), 1)] {
            let (c, scores) = clf.classify(&query);
            assert_eq!(c, class, "{scores:?}");
            assert!(
                scores[class] >= 20 && scores[class] > 3 * scores[1 - class],
                "{scores:?}"
            );
        }
        // A scene of neither class gets few inliers from both.
        let (_, scores) = clf.classify(&rgb(&texture(7, 160)));
        assert!(scores.iter().all(|s| *s < 15), "{scores:?}");
    }
}
