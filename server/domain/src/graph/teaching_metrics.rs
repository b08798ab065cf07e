//! How much a demonstration cost its teacher, as the paper's user study reports it (Sec. V,
//! Table II): its duration, the path length of the end effector, and the smoothness of its
//! speed profile as the spectral arc length (SPARC, Balasubramanian et al. 2015: the arc
//! length of the normalised Fourier magnitude spectrum of the speed, up to 10 Hz, where it is
//! above 5 % of its peak; more negative is less smooth).

use super::Sample;

/// The rate recordings sample the task timeline at: the authors' recordings and the
/// simulator's demonstrators record at 20 Hz, so task time `t` is `t / 20` s.
pub const SAMPLE_RATE_HZ: f64 = 20.0;
/// SPARC's highest frequency considered, Hz.
const SPARC_CUTOFF_HZ: f64 = 10.0;
/// SPARC's amplitude threshold: the spectrum is cut where it falls below this share of its
/// peak.
const SPARC_AMPLITUDE: f64 = 0.05;
/// SPARC's zero padding: the FFT length is the recording's, rounded up to a power of two,
/// times 2^4.
const SPARC_PAD_LEVEL: u32 = 4;

/// A demonstration's teaching metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeachingMetrics {
    /// From its first sample to its last, seconds.
    pub duration_s: f64,
    /// The end effector's path, metres.
    pub path_length_m: f64,
    /// SPARC of its speed profile; `None` for a recording that never moves (or has under two
    /// samples): it has no speed profile to be smooth or not.
    pub sparc: Option<f64>,
}

impl TeachingMetrics {
    /// The metrics of `samples`, taken at [`SAMPLE_RATE_HZ`].
    pub fn of(samples: &[Sample]) -> Self {
        let steps: Vec<f64> = samples
            .windows(2)
            .map(|w| distance(w[0].pose.position, w[1].pose.position))
            .collect();
        let speed: Vec<f64> = steps.iter().map(|d| d * SAMPLE_RATE_HZ).collect();
        TeachingMetrics {
            duration_s: samples.len().saturating_sub(1) as f64 / SAMPLE_RATE_HZ,
            path_length_m: steps.iter().sum(),
            sparc: sparc(&speed, SAMPLE_RATE_HZ),
        }
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// SPARC of the speed profile `speed` sampled at `rate` Hz; `None` when it is empty or zero
/// everywhere (no spectrum to normalise) or not finite.
pub fn sparc(speed: &[f64], rate: f64) -> Option<f64> {
    if speed.is_empty() || !speed.iter().all(|v| v.is_finite()) {
        return None;
    }
    let n = speed.len().next_power_of_two() << SPARC_PAD_LEVEL;
    let magnitude = fft_magnitudes(speed, n);
    let peak = magnitude.iter().copied().fold(0.0, f64::max);
    if peak <= 0.0 {
        return None;
    }
    // Bins from 0 Hz up to the cut-off, normalised to the peak.
    let df = rate / n as f64;
    let upto = ((SPARC_CUTOFF_HZ / df).floor() as usize + 1).min(n);
    let spectrum: Vec<f64> = magnitude[..upto].iter().map(|m| m / peak).collect();
    // From the first to the last bin at or above the amplitude threshold.
    let first = spectrum.iter().position(|m| *m >= SPARC_AMPLITUDE)?;
    let last = spectrum.iter().rposition(|m| *m >= SPARC_AMPLITUDE)?;
    if last == first {
        return Some(0.0);
    }
    let span = (last - first) as f64 * df;
    let arc: f64 = spectrum[first..=last]
        .windows(2)
        .map(|w| ((df / span).powi(2) + (w[1] - w[0]).powi(2)).sqrt())
        .sum();
    Some(-arc)
}

/// `|X_k|` of the `n`-point DFT of `signal` zero-padded to `n` (a power of two), by an
/// iterative radix-2 FFT.
fn fft_magnitudes(signal: &[f64], n: usize) -> Vec<f64> {
    let bits = n.trailing_zeros();
    let mut re = vec![0.0; n];
    let mut im = vec![0.0; n];
    for (i, v) in signal.iter().enumerate() {
        re[i.reverse_bits() >> (usize::BITS - bits)] = *v;
    }
    let mut len = 2;
    while len <= n {
        let angle = -2.0 * std::f64::consts::PI / len as f64;
        for start in (0..n).step_by(len) {
            for k in 0..len / 2 {
                let (s, c) = (angle * k as f64).sin_cos();
                let (a, b) = (start + k, start + k + len / 2);
                let (tr, ti) = (re[b] * c - im[b] * s, re[b] * s + im[b] * c);
                (re[b], im[b]) = (re[a] - tr, im[a] - ti);
                (re[a], im[a]) = (re[a] + tr, im[a] + ti);
            }
        }
        len <<= 1;
    }
    re.iter().zip(&im).map(|(r, i)| r.hypot(*i)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Pose;
    use seeswitch_digest::Digest;

    /// The DFT by its definition, to hold the FFT to.
    fn dft_magnitudes(signal: &[f64], n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let (mut re, mut im) = (0.0, 0.0);
                for (t, v) in signal.iter().enumerate() {
                    let a = -2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
                    re += v * a.cos();
                    im += v * a.sin();
                }
                re.hypot(im)
            })
            .collect()
    }

    /// A minimum-jerk reach of `metres` in `seconds`, sampled at 20 Hz.
    fn reach(metres: f64, seconds: f64) -> Vec<Sample> {
        let n = (seconds * SAMPLE_RATE_HZ) as u32 + 1;
        (0..n)
            .map(|t| {
                let s = t as f64 / (n - 1) as f64;
                let x = metres * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5));
                Sample {
                    t,
                    pose: Pose {
                        position: [0.4 + x, 0.0, 0.3],
                        orientation: [1.0, 0.0, 0.0, 0.0],
                    },
                    gripper: 0.0,
                    frame: Digest::of(b"f"),
                }
            })
            .collect()
    }

    #[test]
    fn the_fft_is_the_dft() {
        let signal: Vec<f64> = (0..37).map(|i| ((i * 7) % 11) as f64 - 3.0).collect();
        let (fast, slow) = (fft_magnitudes(&signal, 64), dft_magnitudes(&signal, 64));
        assert!(fast.iter().zip(&slow).all(|(a, b)| (a - b).abs() < 1e-9));
    }

    #[test]
    fn a_smooth_reach_has_its_length_duration_and_a_sparc_near_the_known_value() {
        let m = TeachingMetrics::of(&reach(0.5, 2.0));
        assert!((m.duration_s - 2.0).abs() < 1e-9, "{m:?}");
        assert!((m.path_length_m - 0.5).abs() < 1e-6, "{m:?}");
        // A single minimum-jerk movement's SPARC is about −1.6 (Balasubramanian 2015).
        let s = m.sparc.unwrap();
        assert!((-1.9..-1.4).contains(&s), "{s}");
        // Two reaches with a stop between are less smooth; a still recording has none.
        let mut twice = reach(0.25, 1.0);
        let back = reach(0.25, 1.0);
        let end = twice.last().unwrap().pose.position[0] - 0.4;
        for mut s in back.into_iter().skip(1) {
            s.pose.position[0] += end;
            twice.push(s);
        }
        let jerky = TeachingMetrics::of(&twice).sparc.unwrap();
        assert!(jerky < s - 0.3, "{jerky} vs {s}");
        let still: Vec<Sample> = reach(0.0, 1.0);
        assert_eq!(TeachingMetrics::of(&still).sparc, None);
        assert_eq!(TeachingMetrics::of(&still[..1]).duration_s, 0.0);
    }

    proptest::proptest! {
        /// Whatever the path: its length is at least the distance from start to end, its
        /// duration is its samples' span at 20 Hz, and a SPARC, where there is one, is at most
        /// zero (minus an arc length).
        #[test]
        fn metrics_are_bounded_for_any_path(
            steps in proptest::collection::vec((-0.01f64..0.01, -0.01f64..0.01, -0.01f64..0.01), 1..300)
        ) {
            let mut at = [0.4, 0.0, 0.3];
            let mut samples = vec![reach(0.0, 1.0)[0].clone()];
            for (i, (dx, dy, dz)) in steps.iter().enumerate() {
                at = [at[0] + dx, at[1] + dy, at[2] + dz];
                let mut s = samples[0].clone();
                s.t = i as u32 + 1;
                s.pose.position = at;
                samples.push(s);
            }
            let m = TeachingMetrics::of(&samples);
            let straight = distance(samples[0].pose.position, at);
            proptest::prop_assert!(m.path_length_m >= straight - 1e-12);
            proptest::prop_assert!((m.duration_s - steps.len() as f64 / SAMPLE_RATE_HZ).abs() < 1e-9);
            if let Some(s) = m.sparc {
                proptest::prop_assert!(s <= 0.0, "{}", s);
            }
        }
    }
}
