//! The statistics LeRobot normalises with (`meta/stats.json`, and `stats/<feature>/<stat>`
//! per episode): per dimension of a vector feature, per channel of an image feature, the
//! minimum, maximum, mean, standard deviation (population), count and the quantiles
//! q01, q10, q50, q90, q99. Ours are exact (numpy's linear interpolation between order
//! statistics), where LeRobot estimates quantiles from histograms. Image values are scaled to
//! `[0, 1]` and computed over a sample of each episode's frames, the sample LeRobot takes
//! ([`image_sample`]); `count` is then the number of frames sampled.

use image::RgbImage;

/// The quantiles LeRobot keeps, with their names.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];

/// The statistics of one feature: each holds one value per dimension (or channel).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Smallest value.
    pub min: Vec<f64>,
    /// Largest value.
    pub max: Vec<f64>,
    /// Mean.
    pub mean: Vec<f64>,
    /// Population standard deviation.
    pub std: Vec<f64>,
    /// The values at [`QUANTILES`], in that order.
    pub quantiles: [Vec<f64>; 5],
    /// How many rows (frames) they were computed over.
    pub count: u64,
}

impl FeatureStats {
    /// Each statistic but `count` with its LeRobot name, in LeRobot's order.
    pub fn named(&self) -> Vec<(&'static str, &[f64])> {
        let mut all: Vec<(&'static str, &[f64])> = vec![
            ("min", &self.min),
            ("max", &self.max),
            ("mean", &self.mean),
            ("std", &self.std),
        ];
        for ((_, name), values) in QUANTILES.iter().zip(&self.quantiles) {
            all.push((name, values));
        }
        all
    }

    /// As `stats.json` holds it: `{"min": [...], …, "count": [n]}`; an image's values one
    /// per channel, each as `[[v]]` (LeRobot's shape `(3, 1, 1)`).
    pub fn to_json(&self, image: bool) -> serde_json::Value {
        let mut out = serde_json::Map::new();
        for (name, values) in self.named() {
            let value = if image {
                serde_json::json!(values.iter().map(|v| [[*v]]).collect::<Vec<_>>())
            } else {
                serde_json::json!(values)
            };
            out.insert(name.to_string(), value);
        }
        out.insert("count".into(), serde_json::json!([self.count]));
        serde_json::Value::Object(out)
    }
}

/// The statistics of a vector feature given as its columns: `columns[d]` holds dimension
/// `d` of every row.
pub fn vector_stats(columns: &[Vec<f64>]) -> FeatureStats {
    let count = columns.first().map_or(0, |c| c.len() as u64);
    let mut stats = FeatureStats {
        min: Vec::new(),
        max: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
        quantiles: Default::default(),
        count,
    };
    for column in columns {
        let mut sorted = column.clone();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len().max(1) as f64;
        let mean = sorted.iter().sum::<f64>() / n;
        let variance = sorted.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        stats.min.push(sorted.first().copied().unwrap_or(0.0));
        stats.max.push(sorted.last().copied().unwrap_or(0.0));
        stats.mean.push(mean);
        stats.std.push(variance.sqrt());
        for (i, (q, _)) in QUANTILES.iter().enumerate() {
            let at = |k: usize| sorted.get(k).copied().unwrap_or(0.0);
            stats.quantiles[i].push(interpolate(*q, sorted.len(), at));
        }
    }
    stats
}

/// numpy's default (linear) quantile `q` of `len` sorted values, the `k`-th being `at(k)`.
fn interpolate(q: f64, len: usize, at: impl Fn(usize) -> f64) -> f64 {
    if len == 0 {
        return 0.0;
    }
    let position = q * (len - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    let (a, b) = (at(low), at(high));
    a + (position - low as f64) * (b - a)
}

/// Per-channel histograms of 8-bit RGB pixels: exact statistics of every pixel seen.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelHistogram {
    counts: [[u64; 256]; 3],
    frames: u64,
}

impl Default for ChannelHistogram {
    fn default() -> Self {
        ChannelHistogram {
            counts: [[0; 256]; 3],
            frames: 0,
        }
    }
}

impl ChannelHistogram {
    /// Counts every pixel of `frame`.
    pub fn add(&mut self, frame: &RgbImage) {
        for pixel in frame.pixels() {
            for (channel, value) in pixel.0.iter().enumerate() {
                self.counts[channel][usize::from(*value)] += 1;
            }
        }
        self.frames += 1;
    }

    /// Adds `other`'s counts to these.
    pub fn merge(&mut self, other: &ChannelHistogram) {
        for (mine, theirs) in self.counts.iter_mut().zip(&other.counts) {
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a += b;
            }
        }
        self.frames += other.frames;
    }

    /// The statistics of the pixels counted, per channel, scaled to `[0, 1]`; `count` is
    /// the number of frames.
    pub fn stats(&self) -> FeatureStats {
        let mut stats = FeatureStats {
            min: Vec::new(),
            max: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            quantiles: Default::default(),
            count: self.frames,
        };
        for counts in &self.counts {
            let total: u64 = counts.iter().sum();
            let n = total.max(1) as f64;
            let mean = weighted(counts, |value| value) / n;
            let variance = weighted(counts, |value| (value - mean).powi(2)) / n;
            let seen = || counts.iter().enumerate().filter(|(_, c)| **c > 0);
            stats
                .min
                .push(seen().next().map_or(0, |(v, _)| v) as f64 / 255.0);
            stats
                .max
                .push(seen().next_back().map_or(0, |(v, _)| v) as f64 / 255.0);
            stats.mean.push(mean / 255.0);
            stats.std.push(variance.sqrt() / 255.0);
            for (i, (q, _)) in QUANTILES.iter().enumerate() {
                let at = |k: usize| order_statistic(counts, k as u64);
                stats.quantiles[i].push(interpolate(*q, total as usize, at) / 255.0);
            }
        }
        stats
    }
}

/// `Σ count(v) · f(v)` over the 256 values of a histogram.
fn weighted(counts: &[u64; 256], f: impl Fn(f64) -> f64) -> f64 {
    counts
        .iter()
        .enumerate()
        .map(|(value, count)| *count as f64 * f(value as f64))
        .sum()
}

/// The `k`-th smallest value (0-based) a histogram counts.
fn order_statistic(counts: &[u64; 256], k: u64) -> f64 {
    let mut below = 0;
    for (value, count) in counts.iter().enumerate() {
        below += count;
        if below > k {
            return value as f64;
        }
    }
    255.0
}

/// The frames of an episode of `len` whose pixels the image statistics count, as LeRobot
/// samples them (`compute_stats.sample_indices`): all of an episode under 100 frames, else
/// `len^0.75` of them (at least 100, at most 10 000) evenly spaced, first and last included.
pub fn image_sample(len: usize) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    let least = len.min(100);
    let wanted = ((len as f64).powf(0.75) as usize).min(10_000).max(least);
    if wanted == 1 {
        return vec![0];
    }
    let step = (len - 1) as f64 / (wanted - 1) as f64;
    let mut picked: Vec<usize> = (0..wanted)
        .map(|i| (i as f64 * step).round_ties_even() as usize)
        .collect();
    picked.dedup();
    picked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_stats_are_numpys_min_max_mean_std_and_linear_quantiles() {
        // numpy: np.quantile([1, 2, 3, 4, 10], [.01, .1, .5, .9, .99]) = 1.04 1.4 3 7.6 9.76
        let stats = vector_stats(&[vec![4.0, 1.0, 10.0, 3.0, 2.0], vec![5.0; 5]]);
        assert_eq!(stats.count, 5);
        assert_eq!(
            (stats.min[0], stats.max[0], stats.mean[0]),
            (1.0, 10.0, 4.0)
        );
        assert!((stats.std[0] - 10f64.sqrt()).abs() < 1e-12, "{stats:?}");
        let expected = [1.04, 1.4, 3.0, 7.6, 9.76];
        for (q, e) in stats.quantiles.iter().zip(expected) {
            assert!((q[0] - e).abs() < 1e-9, "{q:?} vs {e}");
            assert_eq!(q[1], 5.0);
        }
        assert_eq!(stats.std[1], 0.0);
    }

    #[test]
    fn image_stats_are_per_channel_in_zero_to_one_and_merge_exactly() {
        let red = RgbImage::from_pixel(4, 2, image::Rgb([255, 0, 51]));
        let dark = RgbImage::from_pixel(4, 2, image::Rgb([0, 0, 51]));
        let (mut a, mut b, mut both) = Default::default();
        ChannelHistogram::add(&mut a, &red);
        ChannelHistogram::add(&mut b, &dark);
        ChannelHistogram::add(&mut both, &red);
        ChannelHistogram::add(&mut both, &dark);
        a.merge(&b);
        assert_eq!(a, both);
        let stats = both.stats();
        assert_eq!(stats.count, 2);
        assert_eq!(stats.mean, vec![0.5, 0.0, 0.2]);
        assert_eq!(stats.std, vec![0.5, 0.0, 0.0]);
        assert_eq!((stats.min[0], stats.max[0]), (0.0, 1.0));
        assert_eq!(stats.quantiles[2], vec![0.5, 0.0, 0.2]);
        let json = stats.to_json(true);
        assert_eq!(json["mean"], serde_json::json!([[[0.5]], [[0.0]], [[0.2]]]));
        assert_eq!(json["count"], serde_json::json!([2]));
    }

    #[test]
    fn image_sample_takes_lerobots_frames() {
        assert_eq!(image_sample(3), vec![0, 1, 2]);
        assert_eq!(image_sample(1), vec![0]);
        let long = image_sample(1000);
        // numpy: estimate_num_samples(1000) = 177, the first and last frames included.
        assert_eq!(long.len(), 177);
        assert_eq!((long[0], long[176]), (0, 999));
        assert_eq!(image_sample(150).len(), 100);
    }
}
