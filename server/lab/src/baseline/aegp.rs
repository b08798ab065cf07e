//! The autoencoder + Gaussian-process Switcher (AEGP, paper Sec. IV-C, after its ref.
//! "ilesia"): an autoencoder trained on the decision-state window's images compresses each
//! frame to a latent code, and a GP over the latent codes decides the class.
//!
//! Here, small enough to train in seconds on a CPU: every image is resized (triangle filter)
//! to `side × side` RGB in [0, 1] and flattened; the fully connected [`Autoencoder`] is
//! trained on the training images only; the [`GpClassifier`] is fitted to their codes. A
//! query's class is the largest posterior mean; the posterior variance is its anomaly score.
//!
//! Departures from the paper, which fits "a variational multitask GP with inducing points
//! (one latent function per class)": with one demonstration per class a window holds tens of
//! images, so the exact GP is cheap and inducing points (an approximation for many points)
//! would only lose accuracy; and the classification likelihood is replaced by a Gaussian one
//! on ±1 targets (one latent function per class still, with a shared kernel), which has a
//! closed-form posterior and needs no variational optimisation.

use image::{imageops, RgbImage};

use super::autoencoder::{Autoencoder, AutoencoderConfig};
use super::gp::{GpClassifier, GpConfig, GpPrediction};

/// Why an AEGP model could not be trained.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AegpError {
    /// No training data, no classes, or a zero-sized layer or image.
    #[error("nothing to train on: no classes, no images, or a zero-sized layer")]
    Empty,
    /// A class without training images.
    #[error("class {0} has no training images")]
    EmptyClass(usize),
    /// Training vectors of different lengths, or labels and inputs of different counts.
    #[error("training inputs differ in size, or labels and inputs in count")]
    InputSizes,
    /// A label outside `0..classes`.
    #[error("label {label} is not one of the {classes} classes")]
    Label {
        /// The label given.
        label: usize,
        /// Number of classes.
        classes: usize,
    },
    /// The kernel matrix could not be factored (non-finite codes or a zero noise term).
    #[error("the GP's kernel matrix is not positive definite")]
    NotPositiveDefinite,
}

/// The baseline's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AegpConfig {
    /// Images are resized to `side × side` pixels before the autoencoder.
    pub side: u32,
    /// The autoencoder (its seed is the baseline's seed).
    pub autoencoder: AutoencoderConfig,
    /// The GP classifier.
    pub gp: GpConfig,
}

impl Default for AegpConfig {
    /// 32 × 32 RGB (3072 inputs), the default autoencoder and GP.
    fn default() -> Self {
        AegpConfig {
            side: 32,
            autoencoder: AutoencoderConfig::default(),
            gp: GpConfig::default(),
        }
    }
}

/// One query's decision.
#[derive(Clone, Debug, PartialEq)]
pub struct AegpPrediction {
    /// The class of largest posterior mean (the lowest index among equals).
    pub class: usize,
    /// Posterior mean of each class's latent function.
    pub scores: Vec<f64>,
    /// Posterior variance at the query's code, in [0, 1]: the anomaly score (high: the query
    /// is unlike every training image).
    pub variance: f64,
}

/// A trained AEGP Switcher.
#[derive(Clone, Debug)]
pub struct AegpClassifier {
    side: u32,
    autoencoder: Autoencoder,
    gp: GpClassifier,
    losses: Vec<f32>,
}

/// `img` resized to `side × side`, as RGB values in [0, 1], row by row.
fn pixels(img: &RgbImage, side: u32) -> Vec<f32> {
    let small = imageops::resize(img, side, side, imageops::FilterType::Triangle);
    small
        .as_raw()
        .iter()
        .map(|&v| f32::from(v) / 255.0)
        .collect()
}

impl AegpClassifier {
    /// Trains on `images`, one list per class (class `c` is index `c`).
    pub fn train(config: AegpConfig, images: &[Vec<&RgbImage>]) -> Result<Self, AegpError> {
        if images.is_empty() || config.side == 0 {
            return Err(AegpError::Empty);
        }
        if let Some(c) = images.iter().position(Vec::is_empty) {
            return Err(AegpError::EmptyClass(c));
        }
        let mut data = Vec::new();
        let mut labels = Vec::new();
        for (c, class) in images.iter().enumerate() {
            for img in class {
                data.push(pixels(img, config.side));
                labels.push(c);
            }
        }
        let (autoencoder, losses) = Autoencoder::train(&config.autoencoder, &data)?;
        let codes: Vec<Vec<f32>> = data.iter().map(|x| autoencoder.encode(x)).collect();
        let gp = GpClassifier::fit(&config.gp, &codes, &labels, images.len())?;
        tracing::debug!(
            classes = images.len(),
            images = data.len(),
            first_loss = losses.first().copied(),
            last_loss = losses.last().copied(),
            length_scale = gp.length_scale(),
            "trained the AEGP baseline"
        );
        Ok(AegpClassifier {
            side: config.side,
            autoencoder,
            gp,
            losses,
        })
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.gp.classes()
    }

    /// The autoencoder's reconstruction loss (mean squared error per value) before each
    /// training epoch.
    pub fn losses(&self) -> &[f32] {
        &self.losses
    }

    /// The latent code of `img`.
    pub fn encode(&self, img: &RgbImage) -> Vec<f32> {
        self.autoencoder.encode(&pixels(img, self.side))
    }

    /// Decides `query`.
    pub fn classify(&self, query: &RgbImage) -> AegpPrediction {
        let GpPrediction { mean, variance } = self.gp.predict(&self.encode(query));
        let mut class = 0;
        for (i, m) in mean.iter().enumerate() {
            if *m > mean[class] {
                class = i;
            }
        }
        AegpPrediction {
            class,
            scores: mean,
            variance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;
    use seeswitch_switcher::rng::SplitMix64;

    /// A 48 × 48 noisy grey image with a 14-pixel square: red near the top left (class 0) or
    /// blue near the bottom right (class 1), moved by up to 4 pixels each way.
    fn toy(class: usize, seed: u64) -> RgbImage {
        let mut rng = SplitMix64::new(seed);
        let (cx, cy) = if class == 0 { (10, 10) } else { (26, 26) };
        let x0 = (cx as f32 + rng.symmetric(4.0)) as u32;
        let y0 = (cy as f32 + rng.symmetric(4.0)) as u32;
        let colour = if class == 0 {
            Rgb([220, 40, 40])
        } else {
            Rgb([40, 40, 220])
        };
        RgbImage::from_fn(48, 48, |x, y| {
            if (x0..x0 + 14).contains(&x) && (y0..y0 + 14).contains(&y) {
                colour
            } else {
                let v = (128.0 + rng.symmetric(20.0)) as u8;
                Rgb([v, v, v])
            }
        })
    }

    fn small(seed: u64) -> AegpConfig {
        AegpConfig {
            side: 12,
            autoencoder: AutoencoderConfig {
                hidden: 16,
                latent: 4,
                epochs: 80,
                learning_rate: 5e-3,
                seed,
            },
            gp: GpConfig::default(),
        }
    }

    fn trained(seed: u64) -> AegpClassifier {
        let train: Vec<Vec<RgbImage>> = (0..2)
            .map(|c| (0..3).map(|i| toy(c, 100 * c as u64 + i)).collect())
            .collect();
        let refs: Vec<Vec<&RgbImage>> = train.iter().map(|c| c.iter().collect()).collect();
        AegpClassifier::train(small(seed), &refs).unwrap()
    }

    #[test]
    fn baseline_aegp_classifies_distinct_toy_scenes_far_above_chance() {
        let clf = trained(1);
        assert_eq!(clf.classes(), 2);
        let losses = clf.losses();
        assert!(losses.last().unwrap() < &(0.5 * losses[0]), "{losses:?}");
        let mut correct = 0;
        let mut variance = 0.0;
        for c in 0..2 {
            for i in 0..10 {
                let p = clf.classify(&toy(c, 1000 + 100 * c as u64 + i));
                correct += usize::from(p.class == c);
                variance += p.variance / 20.0;
            }
        }
        assert!(correct >= 18, "{correct}/20");
        // A scene of neither class is further from every training code than the test scenes.
        let other = RgbImage::from_pixel(48, 48, Rgb([240, 240, 40]));
        let p = clf.classify(&other);
        assert!(p.variance > variance, "{} vs {variance}", p.variance);
    }

    #[test]
    fn baseline_aegp_is_bit_identical_for_a_seed() {
        let (a, b) = (trained(7), trained(7));
        assert_eq!(a.losses(), b.losses());
        for c in 0..2 {
            let q = toy(c, 555 + c as u64);
            let (pa, pb) = (a.classify(&q), b.classify(&q));
            assert_eq!(pa.class, pb.class);
            let bits = |p: &AegpPrediction| {
                let mut v: Vec<u64> = p.scores.iter().map(|s| s.to_bits()).collect();
                v.push(p.variance.to_bits());
                v
            };
            assert_eq!(bits(&pa), bits(&pb));
        }
        assert_ne!(a.losses(), trained(8).losses());
    }

    #[test]
    fn baseline_aegp_refuses_a_class_without_images() {
        let img = toy(0, 1);
        assert_eq!(
            AegpClassifier::train(small(0), &[vec![&img], vec![]]).unwrap_err(),
            AegpError::EmptyClass(1)
        );
        assert_eq!(
            AegpClassifier::train(small(0), &[]).unwrap_err(),
            AegpError::Empty
        );
    }
}
