//! Gaussian-process classification of latent codes, the decision stage of the AEGP baseline
//! ([`super::aegp`]): one latent function per class, each a GP regression on ±1 targets
//! (label regression, Rasmussen & Williams 2006, Sec. 6.5), all sharing one RBF kernel
//!
//! ```text
//! k(a, b) = exp(−‖a − b‖² / (2ℓ²)),   ℓ = median distance between training codes
//! ```
//!
//! and one noise variance σ². With `L Lᵀ = K + σ²I` (Cholesky), class `c`'s posterior mean at
//! `x` is `k(x)ᵀ (K + σ²I)⁻¹ y_c` and the posterior variance, shared by every class since
//! they share inputs and kernel, is `1 − ‖L⁻¹ k(x)‖²`: near 0 close to the training codes,
//! 1 far from all of them, which makes it an anomaly score.

use super::aegp::AegpError;

/// The GP's hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpConfig {
    /// Noise variance σ² added to the kernel's diagonal (the signal variance is 1).
    pub noise: f64,
    /// RBF length-scale ℓ; `None`: the median distance between training codes.
    pub length_scale: Option<f64>,
}

impl Default for GpConfig {
    /// σ² = 0.01 (training targets are fitted to about ±0.01) and the median heuristic.
    fn default() -> Self {
        GpConfig {
            noise: 1e-2,
            length_scale: None,
        }
    }
}

/// A GP's answer at one input.
#[derive(Clone, Debug, PartialEq)]
pub struct GpPrediction {
    /// Posterior mean of each class's latent function (about +1 on its own training codes,
    /// −1 on the others').
    pub mean: Vec<f64>,
    /// Posterior variance of the latent functions, in [0, 1].
    pub variance: f64,
}

/// A fitted one-vs-rest GP classifier.
#[derive(Clone, Debug, PartialEq)]
pub struct GpClassifier {
    inputs: Vec<Vec<f64>>,
    length_scale: f64,
    /// Lower Cholesky factor of `K + σ²I`, row-major `n × n`.
    chol: Vec<f64>,
    /// Per training input, per class: `(K + σ²I)⁻¹ y`.
    alpha: Vec<Vec<f64>>,
    classes: usize,
}

fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The median of the distances between distinct pairs; 1 when there is no positive one (a
/// single code, or identical codes), since any scale then fits.
fn median_distance(inputs: &[Vec<f64>]) -> f64 {
    let mut d: Vec<f64> = Vec::new();
    for (i, a) in inputs.iter().enumerate() {
        for b in &inputs[i + 1..] {
            d.push(squared_distance(a, b).sqrt());
        }
    }
    d.sort_by(f64::total_cmp);
    let m = if d.is_empty() {
        0.0
    } else if d.len() % 2 == 1 {
        d[d.len() / 2]
    } else {
        0.5 * (d[d.len() / 2 - 1] + d[d.len() / 2])
    };
    if m > 0.0 && m.is_finite() {
        m
    } else {
        1.0
    }
}

/// The lower Cholesky factor of the symmetric `n × n` matrix `a` (row-major).
pub fn cholesky(a: &[f64], n: usize) -> Result<Vec<f64>, AegpError> {
    let mut l = vec![0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            if i == j {
                let d = a[i * n + i] - s;
                if !(d > 0.0 && d.is_finite()) {
                    return Err(AegpError::NotPositiveDefinite);
                }
                l[i * n + i] = d.sqrt();
            } else {
                l[i * n + j] = (a[i * n + j] - s) / l[j * n + j];
            }
        }
    }
    Ok(l)
}

/// Solves `L v = b` for lower-triangular `L`.
fn forward_substitute(l: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut v = vec![0f64; n];
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l[i * n + k] * v[k]).sum();
        v[i] = (b[i] - s) / l[i * n + i];
    }
    v
}

/// Solves `Lᵀ v = b` for lower-triangular `L`.
fn back_substitute(l: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut v = vec![0f64; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|k| l[k * n + i] * v[k]).sum();
        v[i] = (b[i] - s) / l[i * n + i];
    }
    v
}

impl GpClassifier {
    /// Fits the GP to `inputs` (all of one length) labelled `labels` (each `< classes`).
    pub fn fit(
        config: &GpConfig,
        inputs: &[Vec<f32>],
        labels: &[usize],
        classes: usize,
    ) -> Result<GpClassifier, AegpError> {
        if inputs.is_empty() || classes == 0 {
            return Err(AegpError::Empty);
        }
        if inputs.len() != labels.len() || inputs.iter().any(|x| x.len() != inputs[0].len()) {
            return Err(AegpError::InputSizes);
        }
        if let Some(&label) = labels.iter().find(|&&c| c >= classes) {
            return Err(AegpError::Label { label, classes });
        }
        let inputs: Vec<Vec<f64>> = inputs
            .iter()
            .map(|x| x.iter().map(|&v| f64::from(v)).collect())
            .collect();
        let length_scale = config
            .length_scale
            .unwrap_or_else(|| median_distance(&inputs));
        let n = inputs.len();
        let mut k = vec![0f64; n * n];
        for i in 0..n {
            for j in 0..n {
                k[i * n + j] = rbf(&inputs[i], &inputs[j], length_scale);
            }
            k[i * n + i] += config.noise;
        }
        let chol = cholesky(&k, n)?;
        let mut alpha = vec![vec![0f64; classes]; n];
        for c in 0..classes {
            let y: Vec<f64> = labels
                .iter()
                .map(|&l| if l == c { 1.0 } else { -1.0 })
                .collect();
            let a = back_substitute(&chol, n, &forward_substitute(&chol, n, &y));
            for (row, v) in alpha.iter_mut().zip(a) {
                row[c] = v;
            }
        }
        Ok(GpClassifier {
            inputs,
            length_scale,
            chol,
            alpha,
            classes,
        })
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// The length-scale in use.
    pub fn length_scale(&self) -> f64 {
        self.length_scale
    }

    /// Posterior mean per class and the posterior variance at `x`.
    pub fn predict(&self, x: &[f32]) -> GpPrediction {
        let x: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let ks: Vec<f64> = self
            .inputs
            .iter()
            .map(|t| rbf(t, &x, self.length_scale))
            .collect();
        let mut mean = vec![0f64; self.classes];
        for (k, a) in ks.iter().zip(&self.alpha) {
            for (m, a) in mean.iter_mut().zip(a) {
                *m += k * a;
            }
        }
        let v = forward_substitute(&self.chol, ks.len(), &ks);
        let variance = (1.0 - v.iter().map(|v| v * v).sum::<f64>()).clamp(0.0, 1.0);
        GpPrediction { mean, variance }
    }
}

fn rbf(a: &[f64], b: &[f64], length_scale: f64) -> f64 {
    (-squared_distance(a, b) / (2.0 * length_scale * length_scale)).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baseline_cholesky_factors_and_refuses_indefinite_matrices() {
        let a = [4.0, 2.0, 0.4, 2.0, 5.0, 1.0, 0.4, 1.0, 3.0];
        let l = cholesky(&a, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let llt: f64 = (0..3).map(|k| l[i * 3 + k] * l[j * 3 + k]).sum();
                assert!((llt - a[i * 3 + j]).abs() < 1e-12);
            }
            for j in i + 1..3 {
                assert_eq!(l[i * 3 + j], 0.0);
            }
        }
        let x = back_substitute(&l, 3, &forward_substitute(&l, 3, &[1.0, 2.0, 3.0]));
        for i in 0..3 {
            let ax: f64 = (0..3).map(|j| a[i * 3 + j] * x[j]).sum();
            assert!((ax - [1.0, 2.0, 3.0][i]).abs() < 1e-12);
        }
        assert!(matches!(
            cholesky(&[1.0, 2.0, 2.0, 1.0], 2),
            Err(AegpError::NotPositiveDefinite)
        ));
    }

    #[test]
    fn baseline_gp_interpolates_its_training_points() {
        let inputs = vec![
            vec![0.0, 0.0],
            vec![1.0, 0.2],
            vec![0.3, 1.5],
            vec![2.0, 2.0],
            vec![-1.0, 0.5],
        ];
        let labels = [0, 1, 2, 1, 0];
        let cfg = GpConfig {
            noise: 1e-9,
            length_scale: None,
        };
        let gp = GpClassifier::fit(&cfg, &inputs, &labels, 3).unwrap();
        assert!(gp.length_scale() > 0.5 && gp.length_scale() < 3.0);
        for (x, &l) in inputs.iter().zip(&labels) {
            let p = gp.predict(x);
            for (c, m) in p.mean.iter().enumerate() {
                let want = if c == l { 1.0 } else { -1.0 };
                assert!((m - want).abs() < 1e-4, "{x:?} class {c}: {m}");
            }
            assert!(p.variance < 1e-4, "{}", p.variance);
        }
        // Far from every training point: the prior (mean 0, variance 1).
        let far = gp.predict(&[50.0, -50.0]);
        assert!(far.mean.iter().all(|m| m.abs() < 1e-9), "{far:?}");
        assert!((far.variance - 1.0).abs() < 1e-9);
        // With noise it smooths instead: training targets are approached, not met.
        let smooth = GpClassifier::fit(&GpConfig::default(), &inputs, &labels, 3).unwrap();
        let m = smooth.predict(&inputs[0]).mean[0];
        assert!(m < 1.0 && m > 0.8, "{m}");
    }

    #[test]
    fn baseline_gp_median_heuristic_handles_degenerate_inputs() {
        assert_eq!(median_distance(&[vec![1.0]]), 1.0);
        assert_eq!(median_distance(&[vec![1.0], vec![1.0]]), 1.0);
        assert_eq!(median_distance(&[vec![0.0], vec![1.0], vec![3.0]]), 2.0);
        assert!(matches!(
            GpClassifier::fit(&GpConfig::default(), &[vec![0.0]], &[1], 1),
            Err(AegpError::Label {
                label: 1,
                classes: 1
            })
        ));
    }
}
